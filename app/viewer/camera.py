"""Cameras of a scene model: the initial view, the presets and the view of an event (pure NumPy, no viser).

World frame: metres, +z up. A 3D pickup scene is seen from the side, slightly from above, across the
F1–F2 axis (F1 on the left), so both tips, the object between them and the table are visible; a 2D sheet
is seen from the −y side, steeply from above, so its plane reads like the thesis' figures (x to the right).
A scene with a table is a solid.

The presets (`PRESETS`, `preset_view`) show what the overview hides: each finger's contact patch face-on,
the table contacts from below and the table gap from the side; `event_view` turns the camera to an event's
node. Every view keeps `up_m` up: +z, or when it looks (nearly) straight up or down, the horizontal
direction that puts the F1→F2 axis (x on a sheet) to the image's right, as in the overview.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from app.viewer.scene_data import FingerPose, FrameView, ObjectGeometry, SceneModel

SOLID_ELEVATION_DEG = 25.0
SHEET_ELEVATION_DEG = 60.0
FOV_DEG = 45.0
ASSUMED_ASPECT = 1.1  # the canvas beside the fixed control panel of a 1280 × 800 window
FILL = 0.8  # fraction of the half-width and half-height the framed points may fill
CONTEXT_TIP_RADII = 2.0  # a patch or an event node is framed with this many tip radii around it
CONTEXT_SIZE_FRACTION = 0.15  # the same margin, as a fraction of the object's size, in a scene without tips
SIDE_RAISE_FRACTION = 0.01  # the side view's camera is this fraction of the object's size above the table
NEAR_VERTICAL_DEG = 10.0  # a view closer than this to vertical keeps a horizontal direction up instead of +z

OVERVIEW = "overview"
TABLE_FROM_BELOW = "table patch from below"
SIDE_AT_TABLE = "side at table level"
FINGER_OF_PATCH_PRESET = {"F1 patch": "F1", "F2 patch": "F2"}
PRESETS = (OVERVIEW, *FINGER_OF_PATCH_PRESET, TABLE_FROM_BELOW, SIDE_AT_TABLE)

Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class CameraView:
    """`position_m` and `look_at_m` (3,) in the world frame, vertical field of view `fov_rad`, clip planes,
    and `up_m` (3,) unit: the world direction the view keeps up (viser's camera `up_direction`, the axis
    its orbit controls turn about), never along the view direction; the image's up is `up_m` made
    orthogonal to it (`image_up`)."""

    position_m: np.ndarray
    look_at_m: np.ndarray
    fov_rad: float
    near_m: float
    far_m: float
    up_m: np.ndarray = field(default_factory=Z.copy)

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit view direction."""
        return unit(self.look_at_m - self.position_m)

    @property
    def right(self) -> np.ndarray:
        """(3,) unit direction of the image's +x."""
        return image_axes(self.forward, self.up_m)[0]

    @property
    def image_up(self) -> np.ndarray:
        """(3,) unit direction of the image's +y, orthogonal to `forward`."""
        return image_axes(self.forward, self.up_m)[1]


def unit(vector: np.ndarray) -> np.ndarray:
    """`vector` (3,) scaled to length 1."""
    vector = np.asarray(vector, dtype=float)
    return vector / np.linalg.norm(vector)


def image_axes(forward: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3,) unit directions of the image's +x and +y for a view along `forward` keeping `up` (not along it) up."""
    forward = unit(forward)
    right = unit(np.cross(forward, up))
    return right, np.cross(right, forward)


def fitted_view(
    look_at_m: np.ndarray, forward: np.ndarray, up: np.ndarray, points_m: np.ndarray, aspect: float, size_m: float
) -> CameraView:
    """The camera looking along `forward` at `look_at_m`, keeping `up` up, from the distance at which all
    `points_m` (k, 3) are in front of it and project inside FILL of the image's half-width and half-height
    (perspective, `aspect` = width / height). `size_m` sets the clip planes: the near one at 1% of it (or
    half the nearest point's depth), the far one 100 sizes beyond the look-at point."""
    look_at, forward = np.asarray(look_at_m, dtype=float), unit(forward)
    right, image_up = image_axes(forward, up)
    relative = np.asarray(points_m, dtype=float) - look_at
    x, y, depth = np.abs(relative @ right), np.abs(relative @ image_up), relative @ forward
    tan_half_v = np.tan(np.radians(FOV_DEG) / 2)
    distance = float(
        max(
            np.max(x / (FILL * tan_half_v * aspect) - depth),
            np.max(y / (FILL * tan_half_v) - depth),
            np.max(-depth) + 0.01 * size_m,
            1e-3,
        )
    )
    nearest = float(np.min(distance + depth))
    return CameraView(
        position_m=look_at - distance * forward,
        look_at_m=look_at,
        fov_rad=float(np.radians(FOV_DEG)),
        near_m=min(0.01 * size_m, 0.5 * nearest),
        far_m=100.0 * (distance + size_m),
        up_m=unit(up),
    )


def kept_up(forward: np.ndarray, across: np.ndarray) -> np.ndarray:
    """(3,) the direction a view along `forward` keeps up: +z, or within NEAR_VERTICAL_DEG of vertical the
    direction orthogonal to it that puts the horizontal `across` to the image's right."""
    forward = unit(forward)
    if abs(forward[2]) < np.cos(np.radians(NEAR_VERTICAL_DEG)):
        return Z.copy()
    return unit(np.cross(across, forward))


def across_axis(model: SceneModel) -> np.ndarray:
    """(3,) unit horizontal direction the overview shows left to right: F1→F2 at the first frame in a solid
    with both fingers, else x."""
    fingers = model.steps[0].fingers
    if model.table_height_m is not None and {"F1", "F2"} <= set(fingers):
        axis = fingers["F2"].position_m - fingers["F1"].position_m
        axis = np.array([axis[0], axis[1], 0.0])
        if np.linalg.norm(axis) > 1e-9:
            return unit(axis)
    return np.array([1.0, 0.0, 0.0])


def framed_points(model: SceneModel) -> np.ndarray:
    """(k, 3) points the first view must show: the object's surface and each tip of the first frame as the
    corners of its bounding cube, and the trajectories."""
    points = [model.geometry.rest_vertices_m.astype(float), *tip_corners_m(model, model.steps[0].fingers)]
    points.extend(path.astype(float) for path in model.trajectories_m.values())
    return np.vstack(points)


def tip_corners_m(model: SceneModel, fingers: dict[str, FingerPose]) -> list[np.ndarray]:
    """Per tip in `fingers`, the (8, 3) corners of its bounding cube."""
    cube = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    return [pose.position_m + model.tips[name].radius_m * cube for name, pose in fingers.items()]


def initial_view(model: SceneModel, aspect: float = ASSUMED_ASPECT) -> CameraView:
    """A camera looking at the centre of `framed_points` from the distance at which all of them project inside
    FILL of the image's half-width and half-height (perspective, `aspect` = width / height)."""
    points = framed_points(model)
    center = 0.5 * (points.min(axis=0) + points.max(axis=0))
    across = across_axis(model)
    elevation = np.radians(SOLID_ELEVATION_DEG if model.table_height_m is not None else SHEET_ELEVATION_DEG)
    forward = np.cos(elevation) * np.cross(Z, across) - np.sin(elevation) * Z
    return fitted_view(center, forward, Z, points, aspect, float(np.linalg.norm(np.ptp(points, axis=0))))


def contact_positions_m(geometry: ObjectGeometry, frame: FrameView, body: str) -> np.ndarray:
    """(k, 3) deformed positions of the nodes `body` ("F1", "F2", "table") touches in `frame`."""
    nodes = frame.contact_nodes[np.array([name == body for name in frame.contact_finger], dtype=bool)]
    return geometry.marker_positions_m(nodes, frame.displacements_m).astype(float)


def contact_centroid(geometry: ObjectGeometry, frame: FrameView, body: str) -> np.ndarray | None:
    """(3,) centroid of the deformed nodes `body` touches in `frame`, None when it touches none."""
    positions = contact_positions_m(geometry, frame, body)
    return positions.mean(axis=0) if len(positions) else None


def magnified(model: SceneModel, frame: FrameView, magnification: float) -> FrameView:
    """`frame` as the scene draws it at a deformation magnification (`Scene.show`): the displacements times
    `magnification`, each tip moved from its first pose on the timeline by `magnification` times its travel.
    Presets and event views of the returned frame aim at what is drawn."""
    first: dict[str, np.ndarray] = {}
    for step in model.steps:
        for name, pose in step.fingers.items():
            first.setdefault(name, pose.position_m)
    fingers = {
        name: FingerPose(position_m=first[name] + magnification * (pose.position_m - first[name]), wxyz=pose.wxyz)
        for name, pose in frame.fingers.items()
    }
    return dataclasses.replace(frame, displacements_m=magnification * frame.displacements_m, fingers=fingers)


def available_presets(model: SceneModel) -> tuple[str, ...]:
    """The presets `preset_view` can show for `model`: all but the overview need a solid (a table), a
    finger's patch a tip that appears on the timeline."""
    if model.table_height_m is None:
        return (OVERVIEW,)
    present = {name for step in model.steps for name in step.fingers} & set(model.tips)
    return tuple(p for p in PRESETS if p not in FINGER_OF_PATCH_PRESET or FINGER_OF_PATCH_PRESET[p] in present)


def preset_view(model: SceneModel, preset: str, frame: FrameView | None = None, aspect: float = ASSUMED_ASPECT) -> CameraView:
    """The camera of `preset` (one of `available_presets(model)`) at `frame` (the first frame if None).

    - "overview": `initial_view`.
    - "F1 patch", "F2 patch": `patch_view`, the finger's contact patch face-on.
    - "table patch from below": `table_view`, the table contacts through the table.
    - "side at table level": `side_view`, the table edge-on, so that a lift shows as a gap.

    Raises:
        ValueError: `preset` is unknown, or does not apply to `model` (a 2D sheet has no table, no
            face-on patch: only its overview); the GUI offers only `available_presets`, so a silent
            fallback would hide a wiring mistake.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown camera preset {preset!r}: one of {', '.join(PRESETS)}")
    if preset not in available_presets(model):
        raise ValueError(f"camera preset {preset!r} does not apply to this scene: it offers {', '.join(available_presets(model))}")
    if preset == OVERVIEW:
        return initial_view(model, aspect)
    frame = model.frames[0] if frame is None else frame
    if preset in FINGER_OF_PATCH_PRESET:
        return patch_view(model, frame, FINGER_OF_PATCH_PRESET[preset], aspect)
    if preset == TABLE_FROM_BELOW:
        return table_view(model, frame, aspect)
    return side_view(model, frame, aspect)


def context_radius_m(model: SceneModel) -> float:
    """How far around a patch or an event node a close view shows: CONTEXT_TIP_RADII of the largest tip."""
    if not model.tips:
        return CONTEXT_SIZE_FRACTION * model.geometry.size_m
    return CONTEXT_TIP_RADII * max(tip.radius_m for tip in model.tips.values())


def close_view(model: SceneModel, target_m: np.ndarray, forward: np.ndarray, extra_points_m: np.ndarray, aspect: float) -> CameraView:
    """Looking along `forward` at `target_m`, framing `context_radius_m` around it in the image plane and
    `extra_points_m` (k, 3)."""
    up = kept_up(forward, across_axis(model))
    right, image_up = image_axes(forward, up)
    margin = context_radius_m(model) * np.array([right, -right, image_up, -image_up])
    points = np.vstack([target_m + margin, extra_points_m.reshape(-1, 3)])
    return fitted_view(target_m, forward, up, points, aspect, model.geometry.size_m)


def patch_view(model: SceneModel, frame: FrameView, finger: str, aspect: float = ASSUMED_ASPECT) -> CameraView:
    """`finger`'s contact patch face-on: looking at the centroid of its contacts in `frame` (deformed), or
    without contacts at the object's surface vertex nearest to the tip's centre, from outside along the
    line from there through the tip's centre, with `context_radius_m` around it.

    The camera looks through the tip: the patch lies on the tip's surface, so every line of sight less than
    90° from the contact normal passes through the tip, and a view from the side clear of it would be edge-on
    again. The tip is translucent and only its flat cap faces the camera, so the patch's stick/slide
    markers show through one translucent layer; their force arrows, along the normal, are seen end-on.
    The line through the tip's centre is the contact normal of the deformed patch (a sphere's), where the
    rest normals would not follow the object turning in the grasp. A tip absent from `frame` is taken at
    its first pose on the timeline.
    """
    geometry = model.geometry
    pose = frame.fingers[finger] if finger in frame.fingers else next(s.fingers[finger] for s in model.steps if finger in s.fingers)
    tip_centre = np.asarray(pose.position_m, dtype=float)
    contacts = contact_positions_m(geometry, frame, finger)
    if len(contacts):
        target = contacts.mean(axis=0)
    else:
        surface = geometry.surface_vertices_m(frame.displacements_m).astype(float)
        target = surface[np.argmin(np.linalg.norm(surface - tip_centre, axis=1))]
    axis = tip_centre - target
    if np.linalg.norm(axis) < 1e-9 * geometry.size_m:
        nearest = np.argmin(np.linalg.norm(geometry.marker_nodes_m[geometry.pickable_nodes] - target, axis=1))
        axis = geometry.outward[geometry.pickable_nodes[nearest]].astype(float)
    return close_view(model, target, -axis, contacts, aspect)


def table_view(model: SceneModel, frame: FrameView, aspect: float = ASSUMED_ASPECT) -> CameraView:
    """The table contacts from below, through the table: looking up (+z) at their centroid in `frame`
    (deformed), or without table contacts at the object's lowest point, framing the object's outline so the
    patch is seen within it; F1→F2 runs to the image's right, as in the overview."""
    assert model.table_height_m is not None
    surface = model.geometry.surface_vertices_m(frame.displacements_m).astype(float)
    contacts = contact_positions_m(model.geometry, frame, "table")
    target = contacts.mean(axis=0) if len(contacts) else surface[np.argmin(surface[:, 2])]
    under = np.array([[target[0], target[1], model.table_height_m]])  # keeps the camera below the table when lifted
    return fitted_view(target, Z, kept_up(Z, across_axis(model)), np.vstack([surface, contacts, under]), aspect, model.geometry.size_m)


def side_view(model: SceneModel, frame: FrameView, aspect: float = ASSUMED_ASPECT) -> CameraView:
    """The table edge-on: looking horizontally across the F1–F2 axis (from the overview's side) from just
    above the table's height, framing the deformed object, the tips and the table under the object in
    `frame`, so a lift shows as a gap between the object and the table's line. The table's line is the
    horizon, at the middle of the image: the scene fills its upper half."""
    assert model.table_height_m is not None
    surface = model.geometry.surface_vertices_m(frame.displacements_m).astype(float)
    height = model.table_height_m + SIDE_RAISE_FRACTION * model.geometry.size_m
    low, high = surface.min(axis=0), surface.max(axis=0)
    table_under = np.array([[x, y, model.table_height_m] for x in (low[0], high[0]) for y in (low[1], high[1])])
    points = np.vstack([surface, *tip_corners_m(model, frame.fingers), table_under])
    center = 0.5 * (points.min(axis=0) + points.max(axis=0))
    look_at = np.array([center[0], center[1], height])
    return fitted_view(look_at, np.cross(Z, across_axis(model)), Z, points, aspect, model.geometry.size_m)


def event_view(model: SceneModel, frame: FrameView, node: int, aspect: float = ASSUMED_ASPECT) -> CameraView:
    """Follow an event: look at `node` (deformed in `frame`) from outside, along the object's outward normal
    there (for a node inside the object, with no normal, the direction from the object's centre), with
    `context_radius_m` around it. On a 2D sheet (normals +z) it looks straight down, x to the right."""
    geometry = model.geometry
    target = geometry.marker_positions_m(np.array([node]), frame.displacements_m)[0].astype(float)
    normal = geometry.outward[node].astype(float)
    if np.linalg.norm(normal) < 0.5:
        surface = geometry.surface_vertices_m(frame.displacements_m).astype(float)
        normal = target - 0.5 * (surface.min(axis=0) + surface.max(axis=0))
        if np.linalg.norm(normal) < 1e-9 * geometry.size_m:
            normal = Z.copy()
    return close_view(model, target, -normal, target, aspect)
