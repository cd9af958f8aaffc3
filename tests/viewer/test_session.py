"""In-process viewer on 127.0.0.1, port 0: handle contents against frame data, editing, runs, batches."""

import json
import os
import time
from types import SimpleNamespace

import numpy as np
import pytest

from app.pickup import rested_mesh
from app.results import parse_result
from app.scenario import load_scenario
from app.solve import solve_scenario
from app.solve_pool import SolveLimits
from solver.fem import GRAVITY
from app.viewer.commands import (
    Cancel,
    DragPlacement,
    EditScenario,
    LoadScenario,
    Run,
    SaveScenario,
    SelectFrame,
    ShowResult,
    StepEvent,
    TogglePlay,
)
from app.viewer.panels import TYPING_SETTLE_S
from app.viewer.scene_data import event_caption
from tests.viewer.conftest import EXAMPLES, run_to_completion, start_viewer
from tests.viewer.solves import CannedSolve, GatedSolve, RecordingSolve, SlowSolve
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
        np.testing.assert_allclose(session.scene.placement_m(name), [*session.mesh.nodes[node], 0.01], atol=1e-6)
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
    expected = {
        mode: [[*deformed[c["node"]], thickness + 0.01 * size] for c in contacts if c["mode"] == mode] for mode in ("stick", "slide")
    }
    np.testing.assert_allclose(sorted_rows(session.scene.stick.points), sorted_rows(expected["stick"]), atol=1e-6)
    np.testing.assert_allclose(sorted_rows(session.scene.slide.points), sorted_rows(expected["slide"]), atol=1e-6)
    arrows = session.scene.forces.points
    forces = np.array([[*c["force"], 0.0] for c in contacts if any(c["force"])]).reshape(-1, 3)
    assert arrows.shape == (len(forces), 2, 3), "one arrow per loaded contact"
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
        assert event_caption(event["type"], event["finger"], event["node"]) in session.panels.frame_label.content


def test_slider_moved_from_a_tab_shows_that_frame(viewer, resist_document):
    session = viewer.session
    run_to_completion(session)
    session.panels.frame.value = 3
    assert session.wait_idle()
    assert session.frame == 3
    displacements = np.array(resist_document["frames"][3]["displacements"])
    np.testing.assert_allclose(
        session.scene.surface.vertices[: len(displacements), :2], np.array(resist_document["mesh"]["nodes"]) + displacements, atol=1e-7
    )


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
    np.testing.assert_allclose(session.scene.placement_m("F2"), [*mesh.nodes[node], 0.01], atol=1e-6)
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
    # A widget's callbacks run on viser's thread pool: under load the last edit is queued after a first wait_idle.
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not (session.scenario.squeeze is not None and session.scenario.squeeze.depth == 0.003):
        time.sleep(0.02)
    assert session.wait_idle()
    scenario = session.scenario
    assert scenario.fingers.F1.mu == 0.8
    assert scenario.adversary.translation == (0.001, 0.003)
    assert scenario.squeeze.kind == "stable" and scenario.squeeze.depth == 0.003
    assert session.panels.squeeze_depth.visible and not session.panels.squeeze_f1.visible


def test_frame_change_with_a_large_mesh_is_one_batch_to_every_tab(tmp_path):
    document = frictional_document(sheet_mesh(20_000), n_frames=6)
    app = start_viewer(tmp_path, solve=CannedSolve.of(document))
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


def wait_for_file(path, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    return path.exists()


def wait_until_ended(pid, timeout_s=5.0):
    """True once the worker process `pid` has ended (killed and reaped by the solve pool)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.02)
    return False


def wait_for_no_job(session, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while session.job is not None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert session.job is None, "the run did not end in time"
    assert session.wait_idle()


def test_run_reports_progress_keeps_the_gui_responsive_and_cancels(tmp_path):
    started = tmp_path / "started"
    app = start_viewer(tmp_path, solve=SlowSolve(started))
    tab = WireClient(app.server)
    try:
        session = app.session
        tab.receive()
        session.submit(Run())
        assert wait_for_file(started, 10.0)
        time.sleep(0.3)
        t0 = time.monotonic()
        show(session, 0)
        assert time.monotonic() - t0 < 1.0, "the writer is not blocked by the solve"
        assert session.job is not None and session.panels.cancel.visible and session.panels.run.disabled
        worker = session.job.job.pid
        assert worker is not None and worker != os.getpid(), "the solve runs in a worker process"
        session.submit(Run())
        session.submit(Cancel())
        assert wait_until_ended(worker), "cancel kills the worker"
        wait_for_no_job(session)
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


def test_a_run_over_its_time_limit_is_stopped_with_the_reason(tmp_path):
    """The viewer's Run has the console's limits: past the time limit its worker is killed and the run fails, saying why."""
    started = tmp_path / "started"
    app = start_viewer(tmp_path, solve=SlowSolve(started), limits=SolveLimits(time_limit_s=0.5))
    tab = WireClient(app.server)
    try:
        session = app.session
        tab.receive()
        began = time.monotonic()
        session.submit(Run())
        assert wait_for_file(started, 10.0)
        worker = session.job.job.pid
        assert wait_until_ended(worker), "the time limit kills the worker"
        wait_for_no_job(session)
        elapsed_s = time.monotonic() - began
        messages = notifications(tab.receive())
    finally:
        tab.close()
        app.stop()
    assert elapsed_s < 5.0, elapsed_s  # the solve alone would take 10 s
    failed = [m["props"]["body"] for m in messages if m["props"]["title"] == "Run failed"]
    assert failed == ["time limit of 0.5 s exceeded; the worker was killed"], failed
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


def test_a_3d_pickup_example_previews_the_rested_object_and_places_fingers(viewer):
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
        assert table.vertices[:, 2].max() == pytest.approx(height, abs=1e-7), "the table's top is the solve's table height"
        assert np.all(table.vertices[:, :2].min(axis=0) < mesh.nodes[:, :2].min(axis=0)) and np.all(
            table.vertices[:, :2].max(axis=0) > mesh.nodes[:, :2].max(axis=0)
        )
        assert set(session.placements) == {"F1", "F2"}
        for name, node in session.placements.items():
            point = np.asarray(getattr(scenario.fingers, name).point)
            assert node == surface_nodes[np.argmin(np.linalg.norm(mesh.nodes[surface_nodes] - point, axis=1))], "snapped like the solve"
            np.testing.assert_allclose(session.scene.placement_m(name), mesh.nodes[node], atol=1e-6)
            tip = session.scene.tips[name]
            assert tip.visible
            gap = np.linalg.norm(mesh.nodes[surface_nodes] - tip.position, axis=1).min()
            assert gap == pytest.approx(scenario.fingers.tip_radius, rel=1e-3), "the previewed tip touches the surface"
        assert session.panels.finger_inputs["F1"]["node"].value == session.placements["F1"]
        session.submit(EditScenario(("material", "thickness"), 0.01))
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
        session.submit(EditScenario(("fingers", "tip_radius"), 0.015))
        assert session.wait_idle()
        bodies = [m["props"]["body"] for m in notifications(tab.receive())]
    finally:
        tab.close()
    assert any(body.startswith("material.thickness: Extra inputs are not permitted") for body in bodies), bodies
    assert any("touch the same surface node" in body for body in bodies), bodies
    assert any("is not on the object's surface" in body for body in bodies), bodies
    assert session.scenario.fingers.F2.node == node and session.placements["F2"] == node
    assert session.scenario.fingers.tip_radius == 0.015 and session.scene.model.tips["F2"].radius_m == 0.015
    assert session.model.frames[0].phase == "preview" and "Edited: fingers.tip_radius" in session.panels.edit_line.content
    np.testing.assert_allclose(session.scene.placement_m("F2"), mesh.nodes[node], atol=1e-6)


def pickup_frame_indices(document):
    frames = document["frames"]
    first_squeeze = next(k for k, f in enumerate(frames) if f["phase"] == "squeeze" and f["events"])
    return [0, first_squeeze, len(frames) - 1]


def assert_pickup_frame_shown(session, document, index):
    """The scene's handles show frame `index` of the pickup result `document`."""
    show(session, index)
    frame = document["frames"][index]
    nodes = np.array(document["mesh"]["nodes"])
    deformed = nodes + np.array(frame["displacements"])
    surface_nodes = np.unique(document["mesh"]["surface"])
    np.testing.assert_allclose(sorted_rows(session.scene.surface.vertices), sorted_rows(deformed[surface_nodes]), atol=1e-6)
    assert len(session.scene.surface.faces) == len(document["mesh"]["surface"])
    standoff = 0.01 * session.model.geometry.size_m
    contacts = [c for body in frame["bodies"].values() for c in body["contacts"]]
    assert contacts, "every pickup frame has contacts"
    centroid = deformed[surface_nodes].mean(axis=0)
    for mode, handle in (("stick", session.scene.stick), ("slide", session.scene.slide)):
        nodes_of_mode = [c["node"] for c in contacts if c["mode"] == mode]
        assert len(handle.points) == len(nodes_of_mode)
        for node in nodes_of_mode:
            offset = handle.points - deformed[node]
            k = np.argmin(np.linalg.norm(offset, axis=1))
            assert np.linalg.norm(offset[k]) == pytest.approx(standoff, rel=1e-4), "a marker stands off its node"
            assert offset[k] @ (deformed[node] - centroid) > 0.9 * standoff * np.linalg.norm(deformed[node] - centroid), (
                "outside the sphere"
            )
    arrows = session.scene.forces.points
    forces = np.array([c["force"] for c in contacts if any(c["force"])]).reshape(-1, 3)
    assert arrows.shape == (len(forces), 2, 3), "one arrow per loaded contact"
    np.testing.assert_allclose(arrows[:, 1] - arrows[:, 0], session.model.force_scale_m_per_n * forces, atol=1e-6)
    markers = np.vstack([session.scene.stick.points, session.scene.slide.points])
    assert all(np.linalg.norm(markers - head, axis=1).min() < 1e-6 for head in arrows[:, 1]), "each arrow ends at its contact marker"
    for name in ("F1", "F2"):
        tip = session.scene.tips[name]
        assert tip.visible == (name in frame["bodies"])
        if name in frame["bodies"]:
            np.testing.assert_allclose(tip.position, frame["bodies"][name]["position"], atol=1e-9)
    table = session.scene.table
    assert table is not None
    assert table.vertices[:, 2].max() == pytest.approx(document["table"]["height"], abs=1e-7)
    for name, path in document["trajectories"].items():
        np.testing.assert_allclose(session.scene.trajectories[name].points[:, 0], np.array(path)[:-1], atol=1e-6)
    for k in frame["events"][:1]:
        event = document["events"][k]
        assert f"{index} · {event_caption(event['type'], event['body'], event['node'])}" in session.panels.frame_label.content


@pytest.mark.parametrize("which", [0, 1, 2])
def test_pickup_frame_handles_equal_the_frame_data(pickup_viewer, pickup_document, which):
    session = pickup_viewer.session
    assert session.panels.frame.max == len(pickup_document["frames"]) - 1 and len(session.model.events) == len(pickup_document["events"])
    assert_pickup_frame_shown(session, pickup_document, pickup_frame_indices(pickup_document)[which])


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
    session.submit(ShowResult(scenario, parse_result(pickup_document), "run 7: pickup_sphere"))
    assert session.wait_idle()
    assert session.scenario == scenario and session.model.status == pickup_document["status"]
    assert (
        len(session.model.frames) == len(pickup_document["frames"]) and session.model.table_height_m == pickup_document["table"]["height"]
    )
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


SMALL_PICKUP = {
    "schema": 1,
    "name": "small_sphere",
    "analysis": "pickup",
    "object": {"shape": "sphere", "radius": 0.05, "resolution": 150},
    "material": {"E": 5e4, "nu": 0.3, "mass": 0.42},
    "fingers": {"F1": {"point": [0, -0.05, 0]}, "F2": {"point": [0, 0.05, 0]}, "tip_radius": 0.01, "mu": 0.8},
    "pickup": {"d1": [0, 1, 0], "d2": [0, -1, 0], "max_depth": 0.001, "lift_height": 0.01, "table_mu": 0.8},
}
PICKUP_EDITS = {  # widget (folder, key) -> a valid new value
    ("material", "mass"): 0.3,
    ("material", "E"): 6.0e4,
    ("material", "nu"): 0.25,
    ("tips", "tip_radius"): 0.012,
    ("tips", "mu"): 0.7,
    ("plan", "d1"): (0.0, 1.0, -0.2),
    ("plan", "d2"): (0.0, -1.0, -0.2),
    ("plan", "s"): 0.5,
    ("plan", "max_depth"): 0.003,
    ("plan", "eta"): 0.3,
    ("plan", "lift_height"): 0.015,
    ("plan", "table_mu"): 0.6,
}


def pickup_widget(panels, folder, key):
    return {"material": panels.material, "tips": panels.pickup_tips, "plan": panels.pickup_plan}[folder][key]


@pytest.fixture
def small_pickup(tmp_path):
    """A viewer on a coarse pickup sphere (150 surface nodes, solves in well under a second) whose Run calls the
    real solver and records (scenario, result document) of every solve."""
    path = tmp_path / "small_sphere.json"
    path.write_text(json.dumps(SMALL_PICKUP))
    (tmp_path / "solved").mkdir()
    recording = RecordingSolve(tmp_path / "solved")
    app = start_viewer(tmp_path, solve=recording, scenario=path)
    yield app, recording
    app.stop()


def test_pickup_widgets_edit_the_scenario_and_the_schema_refuses_invalid_values(small_pickup):
    app, _ = small_pickup
    session, panels = app.session, app.session.panels
    assert panels.pickup_folder.visible and panels.material["mass"].visible
    assert not (panels.squeeze_folder.visible or panels.adversary_folder.visible or panels.material["thickness"].visible)
    assert not panels.finger_folders["A"].visible and tuple(panels.place.options) == ("F1", "F2")
    before = session.scenario
    invalid = {
        ("plan", "eta"): (1.5, "pickup.eta: Input should be less than or equal to 1"),
        ("material", "mass"): (-0.1, "material.mass: Input should be greater than 0"),
        ("material", "nu"): (0.5, "material.nu: Input should be less than 0.5"),
        ("plan", "d1"): ((0.0, 0.0, 0.0), "d1 must be non-zero"),
        ("tips", "mu"): (0.0, "fingers.mu: Input should be greater than 0"),
        ("plan", "s"): (-1.0, "pickup.s: Input should be greater than or equal to 0"),
        ("plan", "lift_height"): (0.0, "pickup.lift_height: Input should be greater than 0"),
        ("tips", "tip_radius"): (-0.01, "fingers.tip_radius: Input should be greater than 0"),
    }
    tab = WireClient(app.server)
    try:
        tab.receive()
        for (folder, key), (value, _) in invalid.items():
            pickup_widget(panels, folder, key).value = value
            assert session.wait_idle()
        bodies = [m["props"]["body"] for m in notifications(tab.receive())]
    finally:
        tab.close()
    assert session.scenario == before, "refused edits leave the scenario as it was"
    for (folder, key), (value, reason) in invalid.items():
        assert any(reason in body for body in bodies), (reason, bodies)
        assert pickup_widget(panels, folder, key).value != value, f"{key}: the refused value is reverted in the GUI"
    assert panels.pickup_plan["eta"].value == before.pickup.eta and panels.material["mass"].value == before.material.mass

    for (folder, key), value in PICKUP_EDITS.items():
        pickup_widget(panels, folder, key).value = value
    assert session.wait_idle()
    scenario = session.scenario
    assert (scenario.material.mass, scenario.material.E, scenario.material.nu) == (0.3, 6.0e4, 0.25)
    assert (scenario.fingers.tip_radius, scenario.fingers.mu) == (0.012, 0.7)
    plan = scenario.pickup
    assert (plan.d1, plan.d2, plan.s, plan.max_depth, plan.eta, plan.lift_height, plan.table_mu) == (
        (0.0, 1.0, -0.2),
        (0.0, -1.0, -0.2),
        0.5,
        0.003,
        0.3,
        0.015,
        0.6,
    )
    assert scenario.fingers.F1.point == tuple(SMALL_PICKUP["fingers"]["F1"]["point"]), "placements are kept"
    model = session.model
    assert model.frames[0].phase == "preview" and model.tips["F1"].radius_m == 0.012
    d1 = np.array(plan.d1) / np.linalg.norm(plan.d1)
    d2 = np.array(plan.d2) / np.linalg.norm(plan.d2)
    for name, travel in (("F1", 0.003 * d1), ("F2", 0.5 * 0.003 * d2)):
        path = model.trajectories_m[name]
        np.testing.assert_allclose(path[0], model.frames[0].fingers[name].position_m, atol=1e-7)
        np.testing.assert_allclose(path[-1] - path[0], travel, atol=1e-7), "the preview draws the planned squeeze"


def test_a_run_after_pickup_edits_solves_the_edited_scenario(small_pickup):
    app, recording = small_pickup
    session, panels = app.session, app.session.panels
    for (folder, key), value in PICKUP_EDITS.items():
        pickup_widget(panels, folder, key).value = value
    assert session.wait_idle()
    edited = session.scenario
    run_to_completion(session)
    solved = recording.solved()
    assert len(solved) == 1 and solved[0][0] == edited, "Run solves the scenario as edited"
    document = solved[0][1]
    frames = document["frames"]
    model = session.model
    assert model.status == document["status"] != "not solved"
    assert len(model.frames) == len(frames) and panels.frame.max == len(frames) - 1 and not session.edited_since_run
    assert document["fingers"]["F1"]["tip_radius"] == 0.012 and document["fingers"]["F2"]["mu"] == 0.7
    assert document["table"]["mu"] == 0.6 and document["eta"] == 0.3

    weight = 0.3 * GRAVITY
    rest = [f for f in frames if f["phase"] == "rest"][-1]
    assert rest["load_factor"] == 1.0
    (
        np.testing.assert_allclose(rest["bodies"]["table"]["force"], [0.0, 0.0, weight], atol=1e-9 * weight),
        "the table carries the edited mass",
    )
    for frame in frames:
        total = sum(np.array(body["force"]) for body in frame["bodies"].values())
        (
            np.testing.assert_allclose(total, [0.0, 0.0, frame["load_factor"] * weight], atol=1e-8 * weight),
            "equilibrium with the edited weight",
        )
    squeeze = [f for f in frames if f["phase"] == "squeeze"]
    travel = {name: np.subtract(squeeze[-1]["bodies"][name]["position"], squeeze[0]["bodies"][name]["position"]) for name in ("F1", "F2")}
    depth = np.linalg.norm(travel["F1"])
    assert 0 < depth <= 0.003 * (1 + 1e-9)
    d1 = np.array([0.0, 1.0, -0.2]) / np.linalg.norm([0.0, 1.0, -0.2])
    d2 = np.array([0.0, -1.0, -0.2]) / np.linalg.norm([0.0, -1.0, -0.2])
    np.testing.assert_allclose(travel["F1"], depth * d1, atol=1e-12), "F1 squeezes along the edited d̂1"
    np.testing.assert_allclose(travel["F2"], 0.5 * depth * d2, atol=1e-12), "F2 along s·d̂2"

    first_squeeze = next(k for k, f in enumerate(frames) if f["phase"] == "squeeze")
    for index in (0, first_squeeze, len(frames) - 1):
        assert_pickup_frame_shown(session, document, index)


def test_a_pickup_run_is_cancelled_inside_the_solver(tmp_path):
    """Cancel reaches the real 3D solver: its worker is killed mid-solve, the timeline stays the preview."""
    path = tmp_path / "small_sphere.json"
    path.write_text(json.dumps(SMALL_PICKUP))
    in_solver, release = tmp_path / "in-solver", tmp_path / "release"
    app = start_viewer(tmp_path, solve=GatedSolve(in_solver, release), scenario=path)
    tab = WireClient(app.server)
    try:
        session = app.session
        tab.receive()
        session.submit(Run())
        assert wait_for_file(in_solver, 10.0)
        t0 = time.monotonic()
        show(session, 0)
        assert time.monotonic() - t0 < 1.0, "the writer is not blocked by the 3D solve"
        assert session.job is not None and panels_running(session)
        worker = session.job.job.pid
        session.submit(Cancel())
        assert session.wait_idle()
        assert wait_until_ended(worker), "cancel kills the worker inside the solver"
        release.touch()
        wait_for_no_job(session, timeout_s=10.0)
        titles = [m["props"]["title"] for m in notifications(tab.receive())]
    finally:
        release.touch()
        tab.close()
        app.stop()
    assert "Solving" in titles and "Run cancelled" in titles
    assert session.model.frames[0].phase == "preview" and not panels_running(session)


def panels_running(session):
    return session.panels.cancel.visible and session.panels.run.disabled


def test_keystrokes_from_a_tab_are_applied_once_the_field_settles(small_pickup):
    """A tab sends a number field's value at every keystroke: typing 0.35 passes through 0, which must not be
    refused; a value that stays invalid still is, once the field settles."""
    app, _ = small_pickup
    session, eta = app.session, app.session.panels.pickup_plan["eta"]
    tab = WireClient(app.server)
    try:
        tab.receive()
        for value in (0.0, 0.0, 0.3, 0.35):
            tab.type_value(eta, value)
            time.sleep(0.1)
        time.sleep(TYPING_SETTLE_S + 0.3)
        assert session.wait_idle()
        typed = notifications(tab.receive())
        assert session.scenario.pickup.eta == 0.35
        assert not [m for m in typed if m["props"]["title"] == "Refused"], "no refusal on the way to a valid value"
        tab.type_value(eta, 0.0)
        time.sleep(TYPING_SETTLE_S + 0.3)
        assert session.wait_idle()
        bodies = [m["props"]["body"] for m in notifications(tab.receive())]
    finally:
        tab.close()
    assert bodies == ["pickup.eta: Input should be greater than 0"]
    assert session.scenario.pickup.eta == 0.35 and eta.value == 0.35, "refused once settled, and the field reverts"
