"""solver.planning: every screened pair's metrics equal the per-pair computation of solver.squeeze and
solver.resistance (to 1e-10), on the conftest's ellipse and L-shape, for random pairs."""

import numpy as np
import pytest

from solver.grasp import outward_normal
from solver.planning import (
    AdversaryPush,
    Preload,
    boundary_block,
    fan_directions,
    fan_works,
    friction_margin,
    loop_normals,
    ordered_pairs,
    screen_pairs,
    tips_clear,
    unordered_pairs,
)
from solver.resistance import optimal_resistance
from solver.squeeze import pure_squeeze, stable_squeeze

RTOL = 1e-10
MU = (0.4, 0.6)
A_TRANSLATION = (0.0024, 0.0044)


def close(actual, expected, scale=None):
    """|actual − expected| ≤ 1e-10 of the expected's size (or of `scale`)."""
    expected = np.asarray(expected, dtype=float)
    size = np.abs(expected).max() if scale is None else scale
    np.testing.assert_allclose(actual, expected, rtol=0, atol=RTOL * size)


@pytest.fixture(scope="module")
def block(mesh, sparse):
    return boundary_block(sparse, mesh.boundary, mesh.boundary)


def random_pairs(block, count=25, seed=0):
    adversary = len(block.nodes) // 3
    pairs = unordered_pairs(len(block.nodes), (adversary,))
    rows = np.random.default_rng(seed).choice(len(pairs), size=count, replace=False)
    return adversary, pairs[rows]


def test_the_block_is_the_flexibility_of_the_boundary(mesh, sparse, block):
    dofs = (2 * mesh.boundary[:5, None] + np.arange(2)).ravel()
    close(block.flexibility[:10, :10], sparse.blocks(mesh.boundary[:5]).A)
    for k in (0, 7, len(mesh.boundary) - 1):
        np.testing.assert_allclose(block.normals[k], outward_normal(mesh.nodes, mesh.boundary, int(mesh.boundary[k])), atol=1e-15)
    np.testing.assert_allclose(block.rigid[:10], sparse.rigid_modes[dofs])
    np.testing.assert_allclose(loop_normals(mesh.nodes[mesh.boundary]), block.normals)


@pytest.mark.parametrize("kind", ["stable", "pure"])
@pytest.mark.parametrize("preload", [Preload("stable", 0.004), Preload("pure", 0.003)], ids=["stable-preload", "pure-preload"])
def test_screened_metrics_equal_the_per_pair_computation(mesh, sparse, block, kind, preload):
    adversary, pairs = random_pairs(block)
    screen = screen_pairs(block, pairs, MU, AdversaryPush(adversary, A_TRANSLATION, kind), preload)
    k = int(block.nodes[adversary])
    a = np.array(A_TRANSLATION)
    for row, (first, second) in enumerate(pairs):
        i, j = int(block.nodes[first]), int(block.nodes[second])
        stable, pure = stable_squeeze(sparse, i, j), pure_squeeze(sparse, i, j)
        close(screen.stable_energy[row], stable.energy_per_rho2)
        close(screen.pure_energy[row], pure.energy_per_rho2)
        normals = np.array([outward_normal(mesh.nodes, mesh.boundary, node) for node in (i, j)])
        close(screen.squeeze_margin[row], friction_margin(stable.contact_forces, normals, np.array(MU)), scale=1.0)
        assert screen.admissible[row] == bool(np.all(friction_margin(stable.contact_forces, normals, np.array(MU)) >= 0))
        reference = optimal_resistance(sparse, [i], [j], [k], a, kind)
        assert screen.resistible[row] == reference.resistible
        if not reference.resistible:
            continue
        close(screen.translations[row], np.array([reference.d1, reference.d2]))
        close(screen.work[row], reference.work)
        close(screen.work_per_finger[row], reference.work_per_finger, scale=abs(reference.work))
        preload_forces = preload.depth * (stable if preload.kind == "stable" else pure).contact_forces
        end = friction_margin(preload_forces + reference.forces[:2], normals, np.array(MU))
        close(screen.resistance_margin[row], end, scale=1.0)


@pytest.mark.parametrize("kind", ["stable", "pure"])
def test_the_work_form_gives_the_optimal_work_against_any_direction(mesh, sparse, block, kind):
    adversary, pairs = random_pairs(block, count=6, seed=1)
    screen = screen_pairs(block, pairs, MU, AdversaryPush(adversary, A_TRANSLATION, kind))
    fan = fan_directions(A_TRANSLATION, 60.0, 5)
    works = fan_works(screen, fan)
    assert works.shape == (6, 5)
    close(works[:, 2], screen.work)  # the middle of the fan is the adversary's own translation
    k = int(block.nodes[adversary])
    for row, (first, second) in enumerate(pairs):
        for column, translation in enumerate(fan):
            reference = optimal_resistance(sparse, [int(block.nodes[first])], [int(block.nodes[second])], [k], translation, kind)
            close(works[row, column], reference.work)


def test_fan_directions_keep_the_length_and_span_the_half_angle():
    fan = fan_directions((3.0, 4.0), 30.0, 3)
    np.testing.assert_allclose(np.linalg.norm(fan, axis=1), 5.0)
    angles = np.degrees(np.arctan2(fan[:, 1], fan[:, 0])) - np.degrees(np.arctan2(4.0, 3.0))
    np.testing.assert_allclose(angles, [-30.0, 0.0, 30.0], atol=1e-12)
    np.testing.assert_allclose(fan_directions((3.0, 4.0), 30.0, 1), [[3.0, 4.0]])
    with pytest.raises(ValueError):
        fan_directions((1.0, 0.0), 10.0, 0)


def test_pairs_and_their_counts():
    assert unordered_pairs(5).tolist() == [[0, 1], [0, 2], [0, 3], [0, 4], [1, 2], [1, 3], [1, 4], [2, 3], [2, 4], [3, 4]]
    assert len(unordered_pairs(6, (2,))) == 10 and 2 not in unordered_pairs(6, (2,))
    ordered = ordered_pairs(4, (0,))
    assert len(ordered) == 6 and {tuple(p) for p in ordered} == {(a, b) for a in (1, 2, 3) for b in (1, 2, 3) if a != b}


def test_friction_margin_is_the_angle_left_in_the_cone():
    inward_force = np.array([[0.0, -1.0], [1.0, -1.0], [0.0, 1.0]])  # on an outward normal (0, 1)
    normals = np.array([[0.0, 1.0]] * 3)
    np.testing.assert_allclose(friction_margin(inward_force, normals, np.array(1.0)), [np.pi / 4, 0.0, -3 * np.pi / 4], atol=1e-15)


def test_tips_clear_refuses_overlapping_tips(block):
    adversary = 0
    pairs = unordered_pairs(len(block.nodes), (adversary,))
    clear = tips_clear(block, pairs, (0.01, 0.01), adversary, 0.01)
    centres = block.positions + 0.01 * block.normals
    distances = np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1)
    assert np.all(clear <= (distances >= 0.02))
    assert not np.all(clear) and np.any(clear)


def test_pairs_through_the_adversary_or_repeated_are_refused(block):
    push = AdversaryPush(3, A_TRANSLATION)
    with pytest.raises(ValueError, match="three distinct nodes"):
        screen_pairs(block, np.array([[1, 3]]), MU, push)
    with pytest.raises(ValueError, match="three distinct nodes"):
        screen_pairs(block, np.array([[1, 1]]), MU, push)
    with pytest.raises(ValueError, match="local node indices"):
        screen_pairs(block, np.array([[1, len(block.nodes)]]), MU, push)
