"""In-process viewer on 127.0.0.1, port 0: handle contents against frame data, editing, runs, batches."""

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from app.pickup import rested_mesh
from app.scenario import load_scenario
from app.solve import solve_scenario
from app.viewer.commands import (
    Cancel, DragPlacement, EditScenario, LoadScenario, Run, SaveScenario, SelectFrame, ShowResult, StepEvent, TogglePlay,
)
from tests.viewer.conftest import EXAMPLES, canned_solve, run_to_completion, start_viewer
from tests.viewer.synthetic import frictional_document, sheet_mesh
from tests.viewer.wire import WireClient, decode_batch


def extruded(points, thickness):
    n = len(points)
    return np.vstack([np.column_stack([points, np.zeros(n)]), np.column_stack([points, np.full(n, thickness)])])


def sorted_rows(a):
    a = np.asarray(a, dtype=float).reshape(-1, 3)
    return a[np.lexsort(a.T[::-1])]


def show(session, index):
    session.submit(SelectFrame(index))
    assert session.wait_idle()


def notifications(frames):
    return [m for raw in frames for m in decode_batch(raw) if m["type"] in ("NotificationShowMessage", "NotificationUpdateMessage")]


def test_preview_shows_the_scenario_before_any_run(viewer):
    session = viewer.session
    assert session.model.frames[0].phase == "preview"
    assert set(session.placements) == {"F1", "F2", "A"}
    for name, node in session.placements.items():
        assert node in session.mesh.boundary
        np.testing.assert_allclose(session.scene.placements[name].position, [*session.mesh.nodes[node], 0.01], atol=1e-6)
    assert "not solved" in session.panels.status.content


@pytest.mark.parametrize("index", [0, 4, 8])
def test_frame_handles_equal_the_frame_data(viewer, resist_document, index):
    session = viewer.session
    run_to_completion(session)
    frames = resist_document["frames"]
    assert session.panels.frame.max == len(frames) - 1
    show(session, index)
    frame, nodes = frames[index], np.array(resist_document["mesh"]["nodes"])
    thickness = resist_document["material"]["thickness"]
    deformed = nodes + np.array(frame["displacements"])
    np.testing.assert_allclose(session.scene.surface.vertices, extruded(deformed, thickness), atol=1e-7)
    size = session.model.geometry.size_m
    contacts = [c for finger in frame["fingers"].values() for c in finger["contacts"]]
    expected = {mode: [[*deformed[c["node"]], thickness + 0.01 * size] for c in contacts if c["mode"] == mode] for mode in ("stick", "slide")}
    np.testing.assert_allclose(sorted_rows(session.scene.stick.points), sorted_rows(expected["stick"]), atol=1e-6)
    np.testing.assert_allclose(sorted_rows(session.scene.slide.points), sorted_rows(expected["slide"]), atol=1e-6)
    arrows = session.scene.forces.points
    assert arrows.shape == (len(contacts), 2, 3)
    forces = np.array([[*c["force"], 0.0] for c in contacts])
    np.testing.assert_allclose(arrows[:, 1] - arrows[:, 0], session.model.force_scale_m_per_n * forces, atol=1e-6)
    largest = max(np.linalg.norm(c["force"]) for f in frames for fg in f["fingers"].values() for c in fg["contacts"])
    assert session.model.force_scale_m_per_n * largest == pytest.approx(0.2 * size)
    for name, finger in frame["fingers"].items():
        assert session.scene.tips[name].visible
        np.testing.assert_allclose(session.scene.tips[name].position, [*finger["position"], 0.0], atol=1e-9)
    hidden = set(session.scene.tips) - set(frame["fingers"])
    assert all(not session.scene.tips[name].visible for name in hidden)
    assert session.panels.frame.value == index
    for k in frame["events"]:
        event = resist_document["events"][k]
        assert f"{event['type']} · {event['finger']} node {event['node']}" in session.panels.frame_label.content


def test_slider_moved_from_a_tab_shows_that_frame(viewer, resist_document):
    session = viewer.session
    run_to_completion(session)
    session.panels.frame.value = 3
    assert session.wait_idle()
    assert session.frame == 3
    displacements = np.array(resist_document["frames"][3]["displacements"])
    np.testing.assert_allclose(session.scene.surface.vertices[: len(displacements), :2], np.array(resist_document["mesh"]["nodes"]) + displacements, atol=1e-7)


def test_click_ray_through_a_node_places_the_finger_on_it(viewer):
    session = viewer.session
    mesh = session.mesh
    node = int(mesh.boundary[len(mesh.boundary) // 3])
    assert node not in session.placements.values()
    session.panels.place.value = "F2"
    target = np.array([*mesh.nodes[node] * 0.995, 0.01])
    origin = np.array([0.0, -0.06, 0.1])
    session.on_surface_click(SimpleNamespace(ray_origin=origin, ray_direction=target - origin, client=None, client_id=None))
    assert session.wait_idle()
    assert session.scenario.fingers.F2.node == node and session.placements["F2"] == node
    np.testing.assert_allclose(session.scene.placements["F2"].position, [*mesh.nodes[node], 0.01], atol=1e-6)
    tip_center = session.scene.tips["F2"].position[:2]
    assert np.linalg.norm(tip_center - mesh.nodes[node]) == pytest.approx(0.02), "the previewed tip touches the new node"
    assert np.linalg.norm(tip_center) > np.linalg.norm(mesh.nodes[node]), "from outside"
    assert f"F2 → node {node}" in session.panels.edit_line.content


def test_gizmo_drag_snaps_to_the_nearest_boundary_node(viewer):
    session = viewer.session
    node = int(session.mesh.boundary[10])
    dropped = np.array([*(session.mesh.nodes[node] * 1.08), 0.01])
    session.submit(DragPlacement("A", dropped, "end"))
    assert session.wait_idle()
    assert session.placements["A"] == node
    np.testing.assert_allclose(session.scene.gizmos["A"].position, [*session.mesh.nodes[node], 0.01], atol=1e-6)


def test_invalid_edits_are_refused_with_the_reason(viewer):
    session = viewer.session
    tab = WireClient(viewer.server)
    try:
        tab.receive()
        before = session.scenario
        original_nu = before.material.nu
        session.panels.material["nu"].value = 0.7
        assert session.wait_idle()
        session.submit(EditScenario(("fingers", "F2", "node"), session.placements["F1"]))
        assert session.wait_idle()
        session.submit(EditScenario(("fingers", "F1", "node"), 3.5))
        assert session.wait_idle()
        bodies = [m["props"]["body"] for m in notifications(tab.receive())]
    finally:
        tab.close()
    assert session.scenario == before
    assert session.panels.material["nu"].value == pytest.approx(original_nu), "the refused value is reverted in the GUI"
    assert any(body.startswith("material.nu:") and "0.5" in body for body in bodies), bodies
    assert any("touches the same boundary node" in body for body in bodies), bodies
    assert any("not a whole node number" in body for body in bodies), bodies


def test_valid_edits_change_the_scenario(viewer):
    session = viewer.session
    session.panels.finger_inputs["F1"]["mu"].value = 0.8
    session.panels.adversary_translation.value = (0.001, 0.003)
    session.panels.squeeze_kind.value = "stable"
    session.panels.squeeze_depth.value = 0.003
    assert session.wait_idle()
    scenario = session.scenario
    assert scenario.fingers.F1.mu == 0.8
    assert scenario.adversary.translation == (0.001, 0.003)
    assert scenario.squeeze.kind == "stable" and scenario.squeeze.depth == 0.003
    assert session.panels.squeeze_depth.visible and not session.panels.squeeze_f1.visible


def test_frame_change_with_a_large_mesh_is_one_batch_to_every_tab(tmp_path):
    document = frictional_document(sheet_mesh(20_000), n_frames=6)
    app = start_viewer(tmp_path, solve=canned_solve(document))
    tabs = []
    try:
        session = app.session
        run_to_completion(session)
        n_vertices = 2 * len(document["mesh"]["nodes"])
        assert n_vertices >= 36_000
        tabs = [WireClient(app.server), WireClient(app.server)]
        for tab in tabs:
            tab.receive()
        show(session, 4)
        for tab in tabs:
            frames = tab.receive()
            assert len(frames) == 1, "a frame change must reach each tab as one websocket message"
            messages = decode_batch(frames[0])
            updated = {m["name"]: m for m in messages if m["type"] == "SceneNodeUpdateMessage"}
            assert {"/object/surface", "/object/edge", "/forces"} <= set(updated)
            assert "vertices" in updated["/object/surface"]["updates"]
            assert {m["name"] for m in messages if m["type"] == "SetPositionMessage"} == {"/fingers/F1", "/fingers/F2"}
            assert any(m["type"] == "GuiUpdateMessage" and m["updates"].get("value") == 4 for m in messages), "the slider moves too"
            assert len(frames[0]) > n_vertices * 12, "the batch carries the new vertex positions"
    finally:
        for tab in tabs:
            tab.close()
        app.stop()


def test_step_and_play_walk_the_timeline(viewer, resist_document):
    session = viewer.session
    run_to_completion(session)
    event_frames = sorted({k for k, f in enumerate(resist_document["frames"]) if f["events"]})
    session.submit(StepEvent(+1))
    assert session.wait_idle()
    assert session.frame == min(event_frames + [k for k in session.model.phase_boundaries() if k > 0])
    session.submit(StepEvent(-1))
    assert session.wait_idle()
    assert session.frame == 0
    session.panels.speed.value = 30.0
    session.submit(TogglePlay())
    assert session.wait_idle() and session.playing
    deadline = time.monotonic() + 5.0
    while session.playing and time.monotonic() < deadline:
        time.sleep(0.05)
    assert session.wait_idle()
    assert not session.playing and session.frame == len(resist_document["frames"]) - 1
    assert session.frame_changes >= len(resist_document["frames"])


def test_run_reports_progress_keeps_the_gui_responsive_and_cancels(tmp_path):
    started, cancelled = threading.Event(), threading.Event()

    def slow_solve(scenario, progress=None):
        started.set()
        try:
            for k in range(1000):
                progress("squeeze", k / 1000)
                time.sleep(0.01)
        except Exception:
            cancelled.set()
            raise
        raise AssertionError("the solve should have been cancelled")

    app = start_viewer(tmp_path, solve=slow_solve)
    tab = WireClient(app.server)
    try:
        session = app.session
        tab.receive()
        session.submit(Run())
        assert started.wait(5.0)
        time.sleep(0.3)
        t0 = time.monotonic()
        show(session, 0)
        assert time.monotonic() - t0 < 1.0, "the writer is not blocked by the solve"
        assert session.job is not None and session.panels.cancel.visible and session.panels.run.disabled
        session.submit(Run())
        session.submit(Cancel())
        assert cancelled.wait(5.0)
        deadline = time.monotonic() + 5.0
        while session.job is not None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert session.wait_idle()
        messages = notifications(tab.receive())
    finally:
        tab.close()
        app.stop()
    titles_bodies = [(m["props"]["title"], m["props"]["body"]) for m in messages]
    assert all(m["props"]["loading"] for m in messages if m["props"]["title"] == "Solving")
    assert any(title == "Solving" and body.startswith("squeeze: ") for title, body in titles_bodies)
    assert any("already in progress" in body for _, body in titles_bodies)
    assert any(title == "Run cancelled" for title, _ in titles_bodies)
    assert session.model.frames[0].phase == "preview" and not session.panels.cancel.visible


def test_real_solve_replaces_the_timeline(tmp_path):
    app = start_viewer(tmp_path)
    try:
        session = app.session
        run_to_completion(session)
        model = session.model
        expected = solve_scenario(session.scenario)
        assert model.status == expected["status"]
        assert len(model.frames) == len(expected["frames"]) and len(model.events) == len(expected["events"])
        assert session.panels.frame.max == len(expected["frames"]) - 1 and session.panels.force_plot.visible
        assert session.panels.events.content.count("\n| ") == len(expected["events"]), "one table row per event"
    finally:
        app.stop()


def test_fixed_contacts_result_draws_the_resisting_forces(tmp_path):
    app = start_viewer(tmp_path, scenario=EXAMPLES / "fixed_contacts.json")
    try:
        session = app.session
        run_to_completion(session)
        assert session.model.status == "resisted"
        arrows = session.scene.forces.points
        assert arrows.shape == (3, 2, 3) and np.all(np.linalg.norm(arrows[:, 1] - arrows[:, 0], axis=1) > 0)
    finally:
        app.stop()


def test_save_then_load_a_scenario(viewer, tmp_path):
    session = viewer.session
    node = int(session.mesh.boundary[7])
    session.submit(EditScenario(("fingers", "A", "node"), node))
    session.submit(SaveScenario("moved a"))
    session.submit(SaveScenario("moved_a"))
    assert session.wait_idle()
    assert (tmp_path / "saved" / "moved_a.json").is_file() and not (tmp_path / "saved" / "moved a.json").exists()
    assert "saved: moved_a" in session.panels.source.options
    session.submit(LoadScenario("example: resist_convex"))
    assert session.wait_idle()
    assert session.placements["A"] != node
    session.submit(LoadScenario("saved: moved_a"))
    assert session.wait_idle()
    assert session.placements["A"] == node and session.scenario.fingers.A.node == node


def test_a_3d_pickup_example_previews_the_rested_object_and_edits_finger_nodes(viewer):
    session = viewer.session
    tab = WireClient(viewer.server)
    try:
        tab.receive()
        session.submit(LoadScenario("example: pickup_sphere"))
        assert session.wait_idle()
        scenario = session.scenario
        assert scenario.analysis == "pickup" and session.model.frames[0].phase == "preview"
        mesh, height = rested_mesh(scenario)
        surface_nodes = mesh.surface_nodes
        np.testing.assert_allclose(sorted_rows(session.scene.surface.vertices), sorted_rows(mesh.nodes[surface_nodes]), atol=1e-6)
        assert mesh.nodes[:, 2].min() == pytest.approx(height, abs=1e-9), "the object stands on the table"
        table = session.scene.table
        assert table.position[2] + 0.5 * table.dimensions[2] == pytest.approx(height, abs=1e-9)
        assert set(session.placements) == {"F1", "F2"}
        for name, node in session.placements.items():
            point = np.asarray(getattr(scenario.fingers, name).point)
            assert node == surface_nodes[np.argmin(np.linalg.norm(mesh.nodes[surface_nodes] - point, axis=1))], "snapped like the solve"
            np.testing.assert_allclose(session.scene.placements[name].position, mesh.nodes[node], atol=1e-6)
            tip = session.scene.tips[name]
            assert tip.visible
            gap = np.linalg.norm(mesh.nodes[surface_nodes] - tip.position, axis=1).min()
            assert gap == pytest.approx(scenario.fingers.tip_radius, rel=1e-3), "the previewed tip touches the surface"
        assert session.panels.finger_inputs["F1"]["node"].value == session.placements["F1"]
        session.submit(EditScenario(("material",), {"E": 1.0e5, "nu": 0.3, "thickness": 0.01}))
        session.submit(EditScenario(("fingers", "F2", "node"), session.placements["F1"]))
        session.submit(EditScenario(("fingers", "F2", "node"), int(np.setdiff1d(np.arange(mesh.n_nodes), surface_nodes)[0])))
        assert session.wait_idle()
        assert session.scenario == scenario, "refused edits leave the scenario as it was"
        node = int(surface_nodes[len(surface_nodes) // 2])
        assert node not in session.placements.values()
        session.panels.place.value = "F2"
        target = mesh.nodes[node]
        origin = target + 0.3 * (target - mesh.center_of_mass())
        session.on_surface_click(SimpleNamespace(ray_origin=origin, ray_direction=target - origin, client=None, client_id=None))
        session.submit(EditScenario(("fingers", "F1", "tip_radius"), 0.015))
        assert session.wait_idle()
        bodies = [m["props"]["body"] for m in notifications(tab.receive())]
    finally:
        tab.close()
    assert any("material: does not apply to 3D pickup scenarios" in body for body in bodies), bodies
    assert any("touch the same surface node" in body for body in bodies), bodies
    assert any("is not on the object's surface" in body for body in bodies), bodies
    assert session.scenario.fingers.F2.node == node and session.placements["F2"] == node
    assert session.scenario.fingers.tip_radius == 0.015 and session.scene.model.tips["F2"].radius_m == 0.015
    assert session.model.frames[0].phase == "preview" and "Edited: fingers.F1.tip_radius" in session.panels.edit_line.content
    np.testing.assert_allclose(session.scene.placements["F2"].position, mesh.nodes[node], atol=1e-6)


def pickup_frame_indices(document):
    frames = document["frames"]
    first_squeeze = next(k for k, f in enumerate(frames) if f["phase"] == "squeeze" and f["events"])
    return [0, first_squeeze, len(frames) - 1]


@pytest.mark.parametrize("which", [0, 1, 2])
def test_pickup_frame_handles_equal_the_frame_data(pickup_viewer, pickup_document, which):
    session = pickup_viewer.session
    frames = pickup_document["frames"]
    index = pickup_frame_indices(pickup_document)[which]
    assert session.panels.frame.max == len(frames) - 1 and len(session.model.events) == len(pickup_document["events"])
    show(session, index)
    frame = frames[index]
    nodes = np.array(pickup_document["mesh"]["nodes"])
    deformed = nodes + np.array(frame["displacements"])
    surface_nodes = np.unique(pickup_document["mesh"]["surface"])
    np.testing.assert_allclose(sorted_rows(session.scene.surface.vertices), sorted_rows(deformed[surface_nodes]), atol=1e-6)
    assert len(session.scene.surface.faces) == len(pickup_document["mesh"]["surface"])
    size = session.model.geometry.size_m
    lift = np.array([0.0, 0.0, 0.01 * size])
    contacts = [c for body in frame["bodies"].values() for c in body["contacts"]]
    assert contacts, "every pickup frame has contacts"
    for mode, handle in (("stick", session.scene.stick), ("slide", session.scene.slide)):
        expected = [deformed[c["node"]] + lift for c in contacts if c["mode"] == mode]
        np.testing.assert_allclose(sorted_rows(handle.points), sorted_rows(expected), atol=1e-6)
    arrows = session.scene.forces.points
    assert arrows.shape == (len(contacts), 2, 3)
    np.testing.assert_allclose(arrows[:, 1] - arrows[:, 0], session.model.force_scale_m_per_n * np.array([c["force"] for c in contacts]), atol=1e-6)
    for name in ("F1", "F2"):
        tip = session.scene.tips[name]
        assert tip.visible == (name in frame["bodies"])
        if name in frame["bodies"]:
            np.testing.assert_allclose(tip.position, frame["bodies"][name]["position"], atol=1e-9)
    table = session.scene.table
    assert table is not None
    assert table.position[2] + 0.5 * table.dimensions[2] == pytest.approx(pickup_document["table"]["height"], abs=1e-9)
    for name, path in pickup_document["trajectories"].items():
        np.testing.assert_allclose(session.scene.trajectories[name].points[:, 0], np.array(path)[:-1], atol=1e-6)
    for k in frame["events"][:1]:
        event = pickup_document["events"][k]
        assert f"{index} · {event['type']} · {event['body']} node {event['node']}" in session.panels.frame_label.content


def test_pickup_plots_follow_the_fingers(pickup_viewer, pickup_document):
    session = pickup_viewer.session
    frames, plots = pickup_document["frames"], session.model.plots
    assert session.panels.force_plot.visible and not session.panels.no_plots.visible
    assert len(plots.x) == len(frames) and np.all(np.diff(plots.x) >= 0)
    squeeze = [k for k, f in enumerate(frames) if f["phase"] == "squeeze"]
    assert plots.x[squeeze[-1]] == pytest.approx(pickup_document["phases"]["squeeze"]["parameter_range"][1])
    for name in ("F1", "F2"):
        start, end = (np.array(frames[k]["bodies"][name]["position"]) for k in (squeeze[0], squeeze[-1]))
        direction = (end - start) / np.linalg.norm(end - start)
        k = squeeze[-1]
        assert plots.force_along_translation_n[name][k] == pytest.approx(np.dot(frames[k]["bodies"][name]["force"], direction))
        assert plots.force_along_translation_n[name][k] > 0, "the squeezing finger pushes along its travel"
        assert plots.force_along_translation_n[name][0] == 0.0 and plots.work_j[name][0] == 0.0, "no finger at rest"
        assert plots.work_j[name][squeeze[-1]] > 0
    np.testing.assert_allclose(session.panels.work_plot.data[0], plots.x * 1e3)


def test_pickup_frame_change_is_one_batch(pickup_viewer, pickup_document):
    session = pickup_viewer.session
    index = pickup_frame_indices(pickup_document)[1]
    tab = WireClient(pickup_viewer.server)
    try:
        tab.receive()
        show(session, index)
        frames = tab.receive()
    finally:
        tab.close()
    assert len(frames) == 1, "a frame change must reach the tab as one websocket message"
    messages = decode_batch(frames[0])
    updated = {m["name"]: m for m in messages if m["type"] == "SceneNodeUpdateMessage"}
    assert {"/object/surface", "/forces"} <= set(updated), "a sphere has no feature edges to update"
    assert "vertices" in updated["/object/surface"]["updates"]
    assert {m["name"] for m in messages if m["type"] == "SetPositionMessage"} == {"/fingers/F1", "/fingers/F2"}


def test_a_pickup_result_is_shown_from_the_console_command(viewer, pickup_document):
    session = viewer.session
    scenario = load_scenario(EXAMPLES / "pickup_sphere.json")
    session.submit(ShowResult(scenario, pickup_document, "run 7: pickup_sphere"))
    assert session.wait_idle()
    assert session.scenario == scenario and session.model.status == pickup_document["status"]
    assert len(session.model.frames) == len(pickup_document["frames"]) and session.model.table_height_m == pickup_document["table"]["height"]
    assert "run 7" in session.panels.edit_line.content


def test_real_pickup_solve_replaces_the_timeline(tmp_path, pickup_document):
    app = start_viewer(tmp_path, scenario=EXAMPLES / "pickup_sphere.json")
    try:
        session = app.session
        assert session.model.frames[0].phase == "preview" and len(session.model.frames) == 1
        run_to_completion(session, timeout_s=60.0)
        model = session.model
        assert model.status == pickup_document["status"] and model.status != "not solved"
        assert len(model.frames) == len(pickup_document["frames"]) and len(model.events) == len(pickup_document["events"])
        assert session.panels.frame.max == len(pickup_document["frames"]) - 1
        assert session.panels.events.content.count("\n| ") == min(len(pickup_document["events"]), 200)
        assert {f.phase for f in model.frames} == {f["phase"] for f in pickup_document["frames"]}
    finally:
        app.stop()
