"""Live preview while dragging a finger over a 2D sheet (issue 16, item 5): at every step of the drag the
fixed-contact solution at the node under the finger, from the factorisation in memory; the run at the drag's end."""

import numpy as np

from app.solve import build_model, solve_fixed_contacts
from app.viewer.commands import DragPlacement
from tests.viewer.conftest import run_to_completion


def drag(session, finger, node, phase="update"):
    position = np.array([*(session.mesh.nodes[node] * 1.05), 0.01])
    session.submit(DragPlacement(finger, position, phase))
    assert session.wait_idle()


def test_each_drag_step_shows_the_fixed_contact_solution_at_the_node_under_the_finger(viewer):
    session = viewer.session
    scenario = session.scenario
    surface = session.scene.surface
    reference = build_model(scenario)
    boundary = session.mesh.boundary
    for node in (int(boundary[5]), int(boundary[9])):
        drag(session, "A", node)
        assert session.model.status == "live preview" and session.placements["A"] != node, "previewed, not yet applied"
        placements = {**session.placements, "A": node}
        expected = solve_fixed_contacts(scenario.model_copy(update={}), reference.mesh, reference.reduction, placements)
        frame = session.model.frames[0]
        shown = {name: frame.contact_forces_n[k, :2] for k, name in enumerate(frame.contact_finger)}
        assert frame.contact_nodes[frame.contact_finger.index("A")] == node
        if expected.resistance is not None:
            for name, force in expected.resistance.forces.items():
                np.testing.assert_allclose(shown[name], force, rtol=1e-9, atol=1e-12)
            assert f"work {expected.resistance.work:.3g} J" in session.model.reason
        else:
            for name, force in expected.squeeze["stable"].contact_forces_per_rho.items():
                np.testing.assert_allclose(shown[name], 1e-3 * np.asarray(force), rtol=1e-9, atol=1e-12)
        stable = np.asarray(expected.squeeze["stable"].direction)
        path = session.model.trajectories_m["F1"]
        direction = (path[1] - path[0])[:2]
        np.testing.assert_allclose(direction / np.linalg.norm(direction), stable[:2] / np.linalg.norm(stable[:2]), atol=1e-6)
        assert session.scene.surface is surface, "the drag redraws the frame, not the mesh"


def test_the_drag_end_applies_the_placement_and_runs_the_frictional_scenario(viewer, resist_document):
    session = viewer.session
    node = int(session.mesh.boundary[7])
    drag(session, "A", node)
    drag(session, "A", node, phase="end")
    assert session.placements["A"] == node
    run_to_completion(session, timeout_s=30.0)
    assert session.model.status == resist_document["status"] and len(session.model.frames) == len(resist_document["frames"])


def test_a_refused_placement_previews_nothing(viewer):
    session = viewer.session
    f1 = session.placements["F1"]
    before = session.model
    drag(session, "A", f1)  # on F1's node: the scenario refuses two fingers on one node
    assert session.model is before and session.model.status != "live preview"
