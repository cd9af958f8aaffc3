"""The initial camera of a scene model: what is framed, from where (pure NumPy, no viser).

World frame: metres, +z up. A 3D pickup scene is seen from the side, slightly from above, across the
F1–F2 axis (F1 on the left), so both tips, the object between them and the table are visible; a 2D sheet
is seen from the −y side, steeply from above, so its plane reads like the thesis' figures (x to the right).
A scene with a table is a solid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.viewer.scene_data import SceneModel

SOLID_ELEVATION_DEG = 25.0
SHEET_ELEVATION_DEG = 60.0
FOV_DEG = 45.0
ASSUMED_ASPECT = 1.1  # the canvas beside the fixed control panel of a 1280 × 800 window
FILL = 0.8  # fraction of the half-width and half-height the framed points may fill


@dataclass(frozen=True)
class CameraView:
    """`position_m` and `look_at_m` (3,) in the world frame, vertical field of view `fov_rad`, clip planes."""

    position_m: np.ndarray
    look_at_m: np.ndarray
    fov_rad: float
    near_m: float
    far_m: float


def framed_points(model: SceneModel) -> np.ndarray:
    """(k, 3) points the first view must show: the object's surface and each tip of the first frame as the
    corners of its bounding cube, and the trajectories."""
    points = [model.geometry.rest_vertices_m.astype(float)]
    cube = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    for name, pose in model.steps[0].fingers.items():
        points.append(pose.position_m + model.tips[name].radius_m * cube)
    points.extend(path.astype(float) for path in model.trajectories_m.values())
    return np.vstack(points)


def initial_view(model: SceneModel, aspect: float = ASSUMED_ASPECT) -> CameraView:
    """A camera looking at the centre of `framed_points` from the distance at which all of them project inside
    FILL of the image's half-width and half-height (perspective, `aspect` = width / height)."""
    points = framed_points(model)
    center = 0.5 * (points.min(axis=0) + points.max(axis=0))
    up = np.array([0.0, 0.0, 1.0])
    solid = model.table_height_m is not None
    fingers = model.steps[0].fingers
    across = np.array([1.0, 0.0, 0.0])
    if solid and {"F1", "F2"} <= set(fingers):
        axis = fingers["F2"].position_m - fingers["F1"].position_m
        axis = np.array([axis[0], axis[1], 0.0])
        if np.linalg.norm(axis) > 1e-9:
            across = axis / np.linalg.norm(axis)
    elevation = np.radians(SOLID_ELEVATION_DEG if solid else SHEET_ELEVATION_DEG)
    forward = np.cos(elevation) * np.cross(up, across) - np.sin(elevation) * up
    camera_up = np.cross(across, forward)
    relative = points - center
    x, y, depth = np.abs(relative @ across), np.abs(relative @ camera_up), relative @ forward
    tan_half_v = np.tan(np.radians(FOV_DEG) / 2)
    distance = float(
        max(
            np.max(x / (FILL * tan_half_v * aspect) - depth),
            np.max(y / (FILL * tan_half_v) - depth),
            1e-3,
        )
    )
    size = float(np.linalg.norm(np.ptp(points, axis=0)))
    return CameraView(
        position_m=center - distance * forward,
        look_at_m=center,
        fov_rad=float(np.radians(FOV_DEG)),
        near_m=0.01 * size,
        far_m=100.0 * (distance + size),
    )
