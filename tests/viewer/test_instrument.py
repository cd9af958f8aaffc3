"""The viewer as an instrument (issue 16, items 1–2): field colouring with its colour bar, mesh edges, camera
presets and "follow the event", and the lift made visible (gap, centre of mass)."""

import numpy as np
import pytest

from app.viewer.camera import event_view, magnified, preset_view
from app.viewer.commands import SelectFrame, SetCamera, SetView
from app.viewer.fields import FIELDS, field_range, von_mises_3d
from app.viewer.panels import lift_readout
from app.viewer.scene import surface_edges
from solver.fem import lumped_mass_fractions, tetrahedral_stresses


def choose(session, handle, value):
    handle.value = value
    session.submit(SetView())
    assert session.wait_idle()


def label_of(key):
    return next(spec.label for spec in FIELDS if spec.key == key)


def test_colouring_by_von_mises_draws_the_frames_stress_with_its_range(pickup_viewer, pickup_document):
    session = pickup_viewer.session
    frame = len(pickup_document["frames"]) // 2
    session.submit(SelectFrame(frame))
    choose(session, session.panels.field, label_of("von_mises"))
    scene = session.scene
    assert scene.field_surface is not None and scene.field_surface.visible and not scene.surface.visible
    mesh = pickup_document["mesh"]
    nodes, tets = np.asarray(mesh["nodes"]), np.asarray(mesh["tets"])
    displacements = session.model.frames[frame].displacements_m
    stress_kpa = 1e-3 * von_mises_3d(
        tetrahedral_stresses(nodes, tets, displacements, pickup_document["material"]["E"], pickup_document["material"]["nu"])
    )
    surface = session.model.field_source.surface
    drawn = stress_kpa[surface.face_element]
    shown = scene.shown_field
    assert (shown.low, shown.high) == pytest.approx(field_range(drawn), rel=1e-9), "the colour bar spans the drawn elements' stresses"
    assert shown.spec.unit == "kPa" and "kPa" in session.panels.colour_bar.content
    assert shown.high > 0.1, "a squeezed sphere is stressed"
    choose(session, session.panels.field, label_of("none"))
    assert session.scene.surface.visible and not session.scene.field_surface.visible and session.panels.colour_bar.content == ""


def test_contact_pressure_is_coloured_on_contact_nodes_only(pickup_viewer, pickup_document):
    session = pickup_viewer.session
    last = len(pickup_document["frames"]) - 1
    session.submit(SelectFrame(last))
    choose(session, session.panels.field, label_of("contact_normal_force"))
    shown = session.scene.shown_field
    frame = session.model.frames[last]
    normals = session.model.field_source.model.outward_normals[frame.contact_nodes]
    compressive = -np.einsum("ij,ij->i", frame.contact_forces_n, normals)
    summed = np.bincount(frame.contact_nodes, weights=compressive, minlength=len(normals))[np.unique(frame.contact_nodes)]
    assert shown.largest == pytest.approx(summed.max(), rel=1e-9) and shown.smallest == pytest.approx(summed.min(), rel=1e-9)
    assert shown.largest > 0, "a finger presses the object"


def test_mesh_edges_are_every_edge_of_the_drawn_surface(pickup_viewer):
    session = pickup_viewer.session
    assert not session.scene.mesh_edges.visible
    choose(session, session.panels.mesh_edges, True)
    faces = session.model.geometry.faces
    edges = session.scene.mesh_edges.points
    assert session.scene.mesh_edges.visible and len(edges) == len(surface_edges(faces)) == 3 * len(faces) // 2, "a closed surface: E = 3F/2"


@pytest.mark.parametrize("preset", ["F1 patch", "F2 patch", "table patch from below", "side at table level", "overview"])
def test_a_camera_preset_turns_the_camera_to_that_view(pickup_viewer, preset):
    session = pickup_viewer.session
    last = len(session.model.frames) - 1
    session.submit(SelectFrame(last))
    session.submit(SetCamera(preset))
    assert session.wait_idle()
    expected = preset_view(session.model, preset, magnified(session.model, session.model.frames[last], 1.0))
    camera = session.server.initial_camera
    np.testing.assert_allclose(camera.position, expected.position_m, atol=1e-9)
    np.testing.assert_allclose(camera.look_at, expected.look_at_m, atol=1e-9)
    np.testing.assert_allclose(camera.up, expected.up_m, atol=1e-12)
    assert preset in session.panels.camera.options


def test_following_events_turns_the_camera_to_each_events_node(pickup_viewer):
    session = pickup_viewer.session
    choose(session, session.panels.follow_event, True)
    event = next(e for e in session.model.events if e.phase == "squeeze")
    session.submit(SelectFrame(event.frame))
    assert session.wait_idle()
    first = session.model.events[session.model.steps[event.frame].events[0]]
    expected = event_view(session.model, session.model.frames[event.frame], first.node)
    np.testing.assert_allclose(session.server.initial_camera.look_at, expected.look_at_m, atol=1e-9)
    node = session.model.geometry.marker_nodes_m[first.node] + session.model.frames[event.frame].displacements_m[first.node]
    np.testing.assert_allclose(expected.look_at_m, node, atol=1e-6)


def test_the_centre_of_mass_is_recorded_and_rises_with_the_carried_object(pickup_document):
    nodes, tets = np.asarray(pickup_document["mesh"]["nodes"]), np.asarray(pickup_document["mesh"]["tets"])
    fractions = lumped_mass_fractions(nodes, tets)
    assert fractions.sum() == pytest.approx(1.0, abs=1e-12)
    frames = pickup_document["frames"]
    carry = [f for f in frames if f["phase"] == "carry"]
    assert len(carry) >= 2 and pickup_document["status"] == "lifted"
    rise = np.asarray(carry[-1]["center_of_mass"]) - np.asarray(carry[0]["center_of_mass"])
    travel = np.asarray(carry[-1]["bodies"]["F1"]["position"]) - np.asarray(carry[0]["bodies"]["F1"]["position"])
    np.testing.assert_allclose(rise, travel, atol=1e-9, err_msg="released and all sticking, the object moves with the fingers")
    unloaded, rested = (f for f in frames if f["phase"] == "rest" and f["load_factor"] in (0.0, 1.0))
    np.testing.assert_allclose(unloaded["center_of_mass"], fractions @ nodes, atol=1e-15)
    assert rested["center_of_mass"][2] < unloaded["center_of_mass"][2] - 1e-4, "gravity lowers the resting object's centre of mass"


def test_the_lift_readout_shows_the_gap_and_the_centre_of_mass(pickup_viewer):
    model = pickup_viewer.session.model
    assert "gap to the table **0 mm**" in lift_readout(model, 0)
    last = len(model.frames) - 1
    frame = model.frames[last]
    lowest = (model.geometry.rest_vertices_m[:, 2] + frame.displacements_m[model.geometry.vertex_node, 2]).min()
    assert f"gap to the table **{(lowest - model.table_height_m) * 1e3:.3g} mm**" in lift_readout(model, last)
    assert lowest - model.table_height_m > 1e-3, "carried: clear of the table"
    assert model.center_of_mass_m is not None and len(model.center_of_mass_m) == len(model.frames)
    assert pickup_viewer.session.scene.center_of_mass is not None
