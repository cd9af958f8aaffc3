"""Algorithm 1: resisting a translating adversary under friction, interval by interval."""

import numpy as np
import pytest

from app.frictional import add_adversary
from solver.contact.engine import Body
from solver.contact.planar import advance, initial_state
from solver.contact.planar_state import ContactProblem
from solver.fem import plane_stress_stiffness
from solver.grasp import ADVERSARY, F1, F2, resist_adversary, touching_center
from solver.mesh import ellipse_mesh
from solver.reduced import ContactReduction
from solver.resistance import resistance_work
from solver.tips import CircularTip
from tests.support import FOAM, boundary_node_near, check_mechanics, cross2

A_TRANSLATION = np.array([0.0024, 0.0044])


@pytest.fixture(scope="module")
def grasped():
    """An elliptical sheet squeezed between F1 (below) and F2 (above), A touching it at the lower left."""
    mesh = ellipse_mesh((0.05, 0.045), 0.004)
    red = ContactReduction(plane_stress_stiffness(mesh.nodes, mesh.triangles, **FOAM), mesh.nodes)
    fingers = tuple(Body(name, CircularTip(0.02), 0.4) for name in ("F1", "F2", "A"))
    i, j, k = (boundary_node_near(mesh, p) for p in [(-0.008, -0.045), (0.008, 0.045), (-0.035, -0.032)])
    pair = ContactProblem(red, mesh.boundary, fingers[:2])
    centers = np.array([touching_center(mesh.nodes, mesh.boundary, n, 0.02) for n in (i, j)])
    squeeze = np.array([[0.0, 0.003], [0.0, 0.0]])
    squeezed = advance(pair, initial_state(pair, centers, [[i], [j]]), 1.0, squeeze).state
    problem = ContactProblem(red, mesh.boundary, fingers)
    start = add_adversary(squeezed, mesh, k, 0.02)
    from dataclasses import replace

    return mesh, problem, replace(start, parameter=0.0)


@pytest.fixture(scope="module")
def runs(grasped):
    _, problem, start = grasped
    return {kind: resist_adversary(problem, start, A_TRANSLATION, kind) for kind in ("stable", "pure")}


def intervals(run):
    frames = run.advance.frames
    return list(zip(frames[:-1], frames[1:]))


def test_every_resistance_frame_obeys_the_mechanics(grasped, runs):
    _, problem, _ = grasped
    for run in runs.values():
        assert len(run.advance.events) >= 3
        for frame in run.advance.frames[1:]:
            check_mechanics(problem, frame)


def test_stable_resistance_moves_the_fingers_as_eq_4_10_demands_in_every_interval(grasped, runs):
    mesh, _, _ = grasped
    for before, after in intervals(runs["stable"]):
        moves = after.centers - before.centers
        if np.linalg.norm(moves[ADVERSARY]) < 1e-12:
            continue
        counts = [np.count_nonzero(before.body == k) for k in (F1, F2, ADVERSARY)]
        total = sum(count * moves[k] for k, count in zip((F1, F2, ADVERSARY), counts))
        np.testing.assert_allclose(total, 0.0, atol=1e-12)
        moment = sum(cross2(mesh.nodes[before.nodes[before.body == k]], moves[k]).sum() for k in (F1, F2, ADVERSARY))
        assert abs(moment) < 1e-13


def test_pure_resistance_leaves_no_rigid_body_motion_in_every_interval(grasped, runs):
    _, problem, _ = grasped
    for before, after in intervals(runs["pure"]):
        moves = after.centers - before.centers
        if np.linalg.norm(moves[ADVERSARY]) < 1e-12:
            continue
        blocks = problem.reduction.blocks(before.nodes)
        delta = moves[before.body].ravel()
        assert np.abs(blocks.E.T @ delta).max() < 1e-9 * np.linalg.norm(delta)


def test_the_adversary_moves_along_a_and_the_run_ends_by_the_rules(runs):
    for run in runs.values():
        frames = run.advance.frames
        travel = frames[-1].centers[ADVERSARY] - frames[0].centers[ADVERSARY]
        assert cross2(travel, A_TRANSLATION) == pytest.approx(0.0, abs=1e-15)
        assert travel @ A_TRANSLATION > 0
        last = run.advance.state
        if run.reason == "A completed its translation":
            np.testing.assert_allclose(travel, A_TRANSLATION, atol=1e-15)
        elif run.status == "resisted":
            assert last.all_sliding(ADVERSARY) or not np.any(last.body == ADVERSARY)
        else:
            assert any(last.all_sliding(k) or not np.any(last.body == k) for k in (F1, F2))
        assert run.status in ("resisted", "failed")


def test_optimal_directions_do_less_interval_work_than_an_arbitrary_direction_for_f2(grasped, runs):
    """Per interval Algorithm 1 minimises W̃ (eq. 4.13 with the fixed-segment work 4.2) among stable
    resistances; an arbitrary F2 direction (§4.4, Table 4.2) with d1 from the stable condition does more."""
    _, problem, start = grasped
    optimal = runs["stable"]
    psi2 = optimal.advance.frames[1].centers[F2] - optimal.advance.frames[0].centers[F2]
    angle = np.arctan2(psi2[1], psi2[0]) - np.radians(40)
    direction = np.array([np.cos(angle), np.sin(angle)])
    arbitrary = resist_adversary(problem, start, A_TRANSLATION, "arbitrary", direction)
    assert len(arbitrary.advance.frames) > 2
    a_unit = A_TRANSLATION / np.linalg.norm(A_TRANSLATION)
    I, J, K = (start.contacts_of(k).tolist() for k in (F1, F2, ADVERSARY))

    def first_interval_work(run):
        before, after = intervals(run)[0]
        moves = (after.centers - before.centers) / (after.parameter - before.parameter)
        return resistance_work(problem.reduction, I, J, K, moves[F1], moves[F2], a_unit)

    assert first_interval_work(optimal) < first_interval_work(arbitrary)
    for before, after in intervals(arbitrary):  # F2 keeps to its direction, forward
        move = after.centers[F2] - before.centers[F2]
        if np.linalg.norm(move) > 1e-15:
            assert cross2(move, direction) == pytest.approx(0.0, abs=1e-15)
            assert move @ direction > 0
