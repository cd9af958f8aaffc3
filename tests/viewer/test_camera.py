"""The initial camera: the framed points fit the image, the view direction and elevation."""

import numpy as np
import pytest

from app.pickup import first_contact_nodes, rested_mesh
from app.scenario import load_scenario
from app.solve import build_mesh, first_contacts
from app.viewer.camera import ASSUMED_ASPECT, FILL, framed_points, initial_view
from app.viewer.planar import model_from_scenario
from app.viewer.solid import model_from_pickup_scenario
from tests.viewer.conftest import EXAMPLES


def project(view, points, aspect=ASSUMED_ASPECT):
    """Normalised device coordinates (k, 2) and depths (k,) of world points seen by `view` (+z up)."""
    forward = view.look_at_m - view.position_m
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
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
