"""The initial camera: the framed points fit the image, the view direction and elevation."""

import numpy as np
import pytest

from app.pickup import first_contact_nodes, rested_mesh
from app.scenario import load_scenario
from app.solve import build_mesh, first_contacts
from app.viewer.camera import (
    ASSUMED_ASPECT,
    FILL,
    NEAR_VERTICAL_DEG,
    PRESETS,
    SIDE_AT_TABLE,
    TABLE_FROM_BELOW,
    available_presets,
    contact_centroid,
    event_view,
    framed_points,
    initial_view,
    magnified,
    preset_view,
)
from app.viewer.planar import model_from_scenario
from app.viewer.scene_data import FingerPose, FrameView
from app.viewer.solid import model_from_pickup_scenario
from tests.viewer.conftest import EXAMPLES


def project(view, points, aspect=ASSUMED_ASPECT):
    """Normalised device coordinates (k, 2) and depths (k,) of world points seen by `view` (keeping view.up_m up)."""
    forward = view.look_at_m - view.position_m
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, view.up_m)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    relative = points - view.position_m
    depth = relative @ forward
    tan_half = np.tan(view.fov_rad / 2)
    return np.column_stack([relative @ right / (depth * tan_half * aspect), relative @ up / (depth * tan_half)]), depth


def elevation_deg(view):
    forward = view.look_at_m - view.position_m
    return np.degrees(np.arcsin(-forward[2] / np.linalg.norm(forward)))


@pytest.fixture(scope="module")
def pickup_model():
    scenario = load_scenario(EXAMPLES / "pickup_sphere.json")
    mesh, height = rested_mesh(scenario)
    return model_from_pickup_scenario(scenario, mesh, height, first_contact_nodes(scenario, mesh))


@pytest.fixture(scope="module")
def sheet_model():
    scenario = load_scenario(EXAMPLES / "resist_convex.json")
    mesh = build_mesh(scenario.object)
    return model_from_scenario(scenario, mesh, first_contacts(scenario, mesh))


@pytest.mark.parametrize("which", ["pickup_model", "sheet_model"])
def test_the_framed_points_fill_the_image_exactly(which, request):
    model = request.getfixturevalue(which)
    view = initial_view(model)
    points = framed_points(model)
    ndc, depth = project(view, points)
    assert np.all(depth > view.near_m) and np.all(depth < view.far_m), "nothing is clipped"
    assert np.abs(ndc).max() == pytest.approx(FILL, rel=1e-9), "the closest camera that fits: one point touches the margin"
    assert np.all(np.abs(ndc) <= FILL * (1 + 1e-9))
    assert np.linalg.norm(view.look_at_m - 0.5 * (points.min(axis=0) + points.max(axis=0))) < 1e-12


def test_a_pickup_scene_is_seen_slightly_from_above_across_the_fingers(pickup_model):
    view = initial_view(pickup_model)
    assert 15 <= elevation_deg(view) <= 35, "looking slightly down"
    fingers = pickup_model.frames[0].fingers
    f1, f2 = fingers["F1"].position_m, fingers["F2"].position_m
    forward = view.look_at_m - view.position_m
    axis = np.array([*(f2 - f1)[:2], 0.0])
    assert abs(forward @ axis) < 1e-9 * np.linalg.norm(forward) * np.linalg.norm(axis), "the F1–F2 axis is across the view"
    ndc, _ = project(view, np.array([f1, f2]))
    assert ndc[0, 0] < -0.3 and ndc[1, 0] > 0.3, "F1 on the left, F2 on the right, well apart"
    centre = pickup_model.geometry.rest_vertices_m.mean(axis=0)
    below, _ = project(view, np.array([[centre[0], centre[1], pickup_model.table_height_m]]))
    assert -1 < below[0, 1] < 0, "the table under the object is in the lower half of the image"


def test_a_sheet_is_seen_steeply_from_the_minus_y_side(sheet_model):
    view = initial_view(sheet_model)
    assert elevation_deg(view) == pytest.approx(60.0)
    forward = view.look_at_m - view.position_m
    assert forward[0] == pytest.approx(0.0, abs=1e-12) and forward[1] > 0, "x to the right, as in the thesis' figures"


def hand_built_frame(model, shift_m=(0.0, 0.0, 0.0), fingers_touch=True, table_touches=True):
    """A pickup frame built from the preview's geometry (no solve): the object and the tips moved by `shift_m`;
    F1's and F2's contacts the surface nodes within 1.25 tip radii of their tip's centre, the table's those
    within 4 mm of it."""
    geometry, start = model.geometry, model.frames[0]
    shift = np.asarray(shift_m, dtype=float)
    surface, rest = geometry.pickable_nodes, geometry.marker_nodes_m.astype(float)
    nodes, bodies = [], []
    for name, pose in start.fingers.items():
        if fingers_touch:
            touching = surface[np.linalg.norm(rest[surface] - pose.position_m, axis=1) < 1.25 * model.tips[name].radius_m]
            nodes.extend(touching)
            bodies.extend([name] * len(touching))
    if table_touches:
        touching = surface[rest[surface, 2] < model.table_height_m + 0.004]
        nodes.extend(touching)
        bodies.extend(["table"] * len(touching))
    return FrameView(
        label="hand-built",
        phase="squeeze",
        parameter=0.0,
        displacements_m=np.tile(shift, (len(rest), 1)),
        fingers={name: FingerPose(pose.position_m + shift, pose.wxyz) for name, pose in start.fingers.items()},
        contact_nodes=np.array(nodes, dtype=np.int64),
        contact_finger=tuple(bodies),
        contact_sliding=np.zeros(len(nodes), dtype=bool),
        contact_forces_n=np.zeros((len(nodes), 3)),
    )


@pytest.fixture(scope="module")
def squeezed(pickup_model):
    """Shifted sideways so that aiming at rest positions instead of deformed ones would show."""
    return hand_built_frame(pickup_model, shift_m=(0.003, -0.002, 0.0))


@pytest.fixture(scope="module")
def lifted(pickup_model):
    return hand_built_frame(pickup_model, shift_m=(0.0, 0.0, 0.02), table_touches=False)


def contact_nodes_of(frame, body):
    return frame.contact_nodes[[name == body for name in frame.contact_finger]]


def deformed_surface(model, frame):
    return model.geometry.surface_vertices_m(frame.displacements_m).astype(float)


def tip_corners(model, frame):
    cube = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    return np.vstack([pose.position_m + model.tips[name].radius_m * cube for name, pose in frame.fingers.items()])


def assert_well_formed(view, points):
    """Unit up not along the view, an orthonormal image basis, and `points` between the clip planes."""
    forward = view.forward
    assert np.linalg.norm(view.up_m) == pytest.approx(1.0)
    assert abs(view.up_m @ forward) < np.cos(np.radians(NEAR_VERTICAL_DEG)) + 1e-9, "the kept up is never along the view"
    assert np.linalg.norm(view.image_up) == pytest.approx(1.0) and abs(view.image_up @ forward) < 1e-12
    assert view.image_up @ view.up_m > 0
    _, depth = project(view, points)
    assert np.all(depth > view.near_m) and np.all(depth < view.far_m), "nothing is clipped"


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0)))


def test_a_solid_offers_every_preset_and_a_sheet_only_the_overview(pickup_model, sheet_model):
    assert available_presets(pickup_model) == PRESETS
    assert available_presets(sheet_model) == ("overview",)
    for preset in PRESETS[1:]:
        with pytest.raises(ValueError, match=preset):
            preset_view(sheet_model, preset)
    with pytest.raises(ValueError, match="unknown"):
        preset_view(pickup_model, "top")


def test_the_overview_preset_is_the_initial_view(pickup_model, squeezed):
    preset, initial = preset_view(pickup_model, "overview", squeezed), initial_view(pickup_model)
    assert np.array_equal(preset.position_m, initial.position_m) and np.array_equal(preset.look_at_m, initial.look_at_m)
    assert np.array_equal(preset.up_m, [0.0, 0.0, 1.0])


@pytest.mark.parametrize("finger", ["F1", "F2"])
def test_a_finger_patch_is_seen_face_on_through_the_tip(pickup_model, squeezed, finger):
    view = preset_view(pickup_model, f"{finger} patch", squeezed)
    nodes = contact_nodes_of(squeezed, finger)
    assert len(nodes) >= 3
    patch = pickup_model.geometry.marker_positions_m(nodes, squeezed.displacements_m).astype(float)
    normal = pickup_model.geometry.outward[nodes].astype(float).mean(axis=0)
    assert angle_deg(view.forward, -normal) < 5.0, "looking at the patch against its outward normal"
    centre, _ = project(view, patch.mean(axis=0)[None])
    assert np.abs(centre).max() < 1e-9, "the deformed patch's centroid at the image centre"
    ndc, depth = project(view, patch)
    assert np.all(np.abs(ndc) <= FILL)
    tip = squeezed.fingers[finger].position_m
    _, tip_depth = project(view, tip[None])
    assert tip_depth[0] < depth.mean(), "the camera is on the tip's side of the patch"
    radius = pickup_model.tips[finger].radius_m
    outline, _ = project(view, tip + radius * np.array([view.right, -view.right, view.image_up, -view.image_up]))
    assert np.all(np.abs(outline) < FILL), "the whole tip with some context around it"
    assert np.abs(outline).max() > 0.2, "close enough to read the patch"
    assert_well_formed(view, np.vstack([patch, deformed_surface(pickup_model, squeezed)]))


def test_a_finger_without_contacts_is_aimed_at_the_surface_nearest_its_tip(pickup_model):
    frame = hand_built_frame(pickup_model, fingers_touch=False)
    view = preset_view(pickup_model, "F1 patch", frame)
    surface = deformed_surface(pickup_model, frame)
    tip = frame.fingers["F1"].position_m
    assert np.allclose(view.look_at_m, surface[np.argmin(np.linalg.norm(surface - tip, axis=1))])
    assert view.forward @ (tip - view.look_at_m) < 0, "seen from the tip's side"
    assert_well_formed(view, surface)


def test_the_table_patch_is_seen_from_below_with_f1_on_the_left(pickup_model, squeezed):
    view = preset_view(pickup_model, TABLE_FROM_BELOW, squeezed)
    assert view.position_m[2] < pickup_model.table_height_m
    assert view.forward @ [0.0, 0.0, 1.0] > 0.9
    assert abs(view.up_m[2]) < 1e-12, "a horizontal up"
    centroid = contact_centroid(pickup_model.geometry, squeezed, "table")
    centre, _ = project(view, centroid[None])
    assert np.abs(centre).max() < 1e-9
    table = pickup_model.geometry.marker_positions_m(contact_nodes_of(squeezed, "table"), squeezed.displacements_m)
    assert np.all(np.abs(project(view, table.astype(float))[0]) <= FILL)
    tips, _ = project(view, np.array([squeezed.fingers["F1"].position_m, squeezed.fingers["F2"].position_m]))
    assert tips[0, 0] < tips[1, 0], "F1 on the left, as in the overview"
    assert_well_formed(view, deformed_surface(pickup_model, squeezed))


def test_a_lifted_object_is_seen_from_below_the_table_at_its_lowest_point(pickup_model, lifted):
    view = preset_view(pickup_model, TABLE_FROM_BELOW, lifted)
    surface = deformed_surface(pickup_model, lifted)
    assert np.allclose(view.look_at_m, surface[np.argmin(surface[:, 2])])
    assert view.position_m[2] < pickup_model.table_height_m
    assert_well_formed(view, surface)


def test_the_side_view_shows_a_lift_as_a_gap_above_the_table(pickup_model, squeezed, lifted):
    gaps = []
    for frame in (squeezed, lifted):
        view = preset_view(pickup_model, SIDE_AT_TABLE, frame)
        assert elevation_deg(view) == pytest.approx(0.0, abs=1e-9)
        raise_m = view.position_m[2] - pickup_model.table_height_m
        assert 0 < raise_m <= 0.02 * pickup_model.geometry.size_m, "just above the table's height"
        surface = deformed_surface(pickup_model, frame)
        framed = np.vstack([surface, tip_corners(pickup_model, frame)])
        ndc, _ = project(view, framed)
        assert np.all(np.abs(ndc) <= FILL * (1 + 1e-9)), "object and tips framed"
        lowest = surface[np.argmin(surface[:, 2])]
        below = np.array([lowest, [lowest[0], lowest[1], pickup_model.table_height_m]])
        ends, _ = project(view, below)
        assert np.all(np.abs(ends) < 1), "the table's line under the object is in the image"
        gaps.append(ends[0, 1] - ends[1, 1])
        tips, _ = project(view, np.array([frame.fingers["F1"].position_m, frame.fingers["F2"].position_m]))
        assert tips[0, 0] < tips[1, 0], "F1 on the left, as in the overview"
        assert_well_formed(view, framed)
    assert abs(gaps[0]) < 0.02 and gaps[1] > 0.1, "resting: no gap; lifted by 2 cm: a clear one"


def surface_node(model, pick):
    nodes = model.geometry.pickable_nodes
    return int(nodes[pick(model.geometry.marker_nodes_m[nodes])])


@pytest.mark.parametrize(
    "which",
    [
        lambda model: model.frames[0].contact_nodes[0],
        lambda model: surface_node(model, lambda x: np.argmin(x[:, 2])),
        lambda model: surface_node(model, lambda x: np.argmax(x[:, 2])),
        lambda model: surface_node(model, lambda x: np.argmax(x[:, 0])),
    ],
    ids=["F1 placement", "bottom", "top", "side"],
)
def test_an_event_view_looks_at_its_node_from_outside_along_the_normal(pickup_model, squeezed, which):
    node = int(which(pickup_model))
    view = event_view(pickup_model, squeezed, node)
    target = pickup_model.geometry.marker_positions_m(np.array([node]), squeezed.displacements_m).astype(float)
    centre, _ = project(view, target)
    assert np.abs(centre).max() < 1e-9, "the event's deformed node at the image centre"
    outward = pickup_model.geometry.outward[node].astype(float)
    assert view.forward @ outward < -0.999, "looking at the node against its outward normal"
    surface = deformed_surface(pickup_model, squeezed)
    middle = surface.mean(axis=0)
    assert np.linalg.norm(view.position_m - middle) > np.linalg.norm(surface - middle, axis=1).max(), "outside the sphere"
    radius = pickup_model.tips["F1"].radius_m
    neighbourhood, _ = project(view, target + radius * np.array([view.right, -view.right, view.image_up, -view.image_up]))
    assert np.all(np.abs(neighbourhood) < FILL) and np.abs(neighbourhood).max() > 0.2
    assert_well_formed(view, surface)


def test_an_event_at_an_interior_node_is_seen_from_the_object_centre_outwards(pickup_model, squeezed):
    geometry = pickup_model.geometry
    interior = np.setdiff1d(np.arange(len(geometry.marker_nodes_m)), geometry.pickable_nodes)
    surface = deformed_surface(pickup_model, squeezed)
    middle = 0.5 * (surface.min(axis=0) + surface.max(axis=0))
    node = int(interior[np.argmax(np.linalg.norm(geometry.marker_nodes_m[interior] - middle, axis=1))])
    view = event_view(pickup_model, squeezed, node)
    target = geometry.marker_positions_m(np.array([node]), squeezed.displacements_m)[0].astype(float)
    assert np.abs(project(view, target[None])[0]).max() < 1e-9
    assert angle_deg(view.forward, middle - target) < 1e-6
    assert_well_formed(view, surface)


def test_an_event_on_a_sheet_is_seen_from_above_with_x_to_the_right(sheet_model):
    frame = sheet_model.frames[0]
    node = int(frame.contact_nodes[0])
    view = event_view(sheet_model, frame, node)
    assert view.forward @ [0.0, 0.0, -1.0] > 0.999
    assert view.right @ [1.0, 0.0, 0.0] > 0.999, "x to the right, y up, as in the thesis' figures"
    target = sheet_model.geometry.marker_positions_m(np.array([node]), frame.displacements_m).astype(float)
    assert np.abs(project(view, target)[0]).max() < 1e-9
    assert_well_formed(view, sheet_model.geometry.surface_vertices_m(frame.displacements_m).astype(float))


def test_a_magnified_frame_moves_the_object_and_the_tips_as_drawn(pickup_model, squeezed):
    start = pickup_model.frames[0]
    tripled = magnified(pickup_model, squeezed, 3.0)
    assert np.allclose(tripled.displacements_m, 3.0 * squeezed.displacements_m)
    for name, pose in squeezed.fingers.items():
        travel = pose.position_m - start.fingers[name].position_m
        assert np.allclose(tripled.fingers[name].position_m, start.fingers[name].position_m + 3.0 * travel)
    same = magnified(pickup_model, squeezed, 1.0)
    assert np.allclose(same.displacements_m, squeezed.displacements_m)
    view = preset_view(pickup_model, "F2 patch", tripled)
    assert np.allclose(view.look_at_m, contact_centroid(pickup_model.geometry, tripled, "F2"))
