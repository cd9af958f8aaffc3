"""Exhaustive screening of 3D pickup grasps (issue 17): every pair of surface vertices from one block of K⁺,
equal to the per-pair reduced stiffness; the friction cone's margin against the sphere's geometry; Algorithm 2's
force-closure test on the best pairs; bad input refused."""

import numpy as np
import pytest

from solver.closure import pickup_force_closure
from solver.mesh3d import sphere_mesh
from solver.pickup import SECTION_5_5_SPHERE, resting_solid, surface_vertex_normals
from solver.planning import reachable_vertices, screen_pickup, screen_surface_pairs, surface_block, unordered_pairs


@pytest.fixture(scope="module")
def solid():
    mesh = sphere_mesh(SECTION_5_5_SPHERE["radius"], 328, interior_coarsening=2.0)
    return resting_solid(mesh, SECTION_5_5_SPHERE["E"], SECTION_5_5_SPHERE["nu"], SECTION_5_5_SPHERE["mass"])


@pytest.fixture(scope="module")
def screened(solid):
    mesh = solid.mesh
    surface = mesh.surface_nodes
    block = surface_block(solid.reduction, surface, surface_vertex_normals(mesh.nodes, mesh.surface)[surface])
    pairs = unordered_pairs(len(surface))
    return block, screen_surface_pairs(block, pairs, 0.8)


def test_every_pair_of_the_thesis_sphere_is_screened(screened):
    block, screen = screened
    assert len(block.nodes) == 328 and len(screen.pairs) == 328 * 327 // 2 == 53_628


def test_screened_squeezes_equal_the_per_pair_reduced_stiffness(solid, screened):
    """The reduced stiffness (3.9) of two point contacts, C = A⁻¹ − A⁻¹B(BᵀA⁻¹B)⁺BᵀA⁻¹ (the pseudo-inverse: two
    points leave the rotation about their axis free, Theorem 5.3.1), is rank one: its stable energy ½ûᵀCû, its
    force on each finger and the pure squeeze's energy (δ̄ along Aû) equal the screen's to 1e-10."""
    block, screen = screened
    rng = np.random.default_rng(3)
    for row in rng.choice(len(screen.pairs), 12, replace=False):
        i, j = (int(block.nodes[k]) for k in screen.pairs[row])
        dofs = np.concatenate([3 * i + np.arange(3), 3 * j + np.arange(3)])
        A = solid.reduction.flexibility_block(dofs, dofs)
        B = solid.reduction.rigid_modes[dofs]
        A_inverse = np.linalg.inv(0.5 * (A + A.T))
        C = A_inverse - A_inverse @ B @ np.linalg.pinv(B.T @ A_inverse @ B, rcond=1e-10) @ B.T @ A_inverse
        p_i, p_j = solid.mesh.nodes[i], solid.mesh.nodes[j]
        u = np.concatenate([p_j - p_i, p_i - p_j]) / (np.sqrt(2.0) * np.linalg.norm(p_i - p_j))
        assert np.linalg.matrix_rank(C, tol=1e-8 * np.abs(C).max()) == 1
        assert 0.5 * u @ C @ u == pytest.approx(screen.stable_energy[row], rel=1e-10)
        assert np.linalg.norm((C @ u)[:3]) == pytest.approx(screen.squeeze_force[row], rel=1e-10)
        Au = A @ u
        pure = Au / np.linalg.norm(Au)
        assert 0.5 * pure @ C @ pure == pytest.approx(screen.pure_energy[row], rel=1e-10)
        assert screen.pure_energy[row] <= screen.stable_energy[row] * (1 + 1e-12), "the pure squeeze is the softer (Theorem 3.4.1)"


def test_the_cone_margin_follows_the_spheres_geometry(solid, screened):
    """On a sphere the chord p_i→p_j makes the angle (π − θ)/2 with the inward normal at p_i (θ the central angle),
    so the margin is atan μ − (π − θ)/2, to the faceted mesh's normals (a few degrees)."""
    block, screen = screened
    center = solid.mesh.nodes.mean(axis=0)
    radial = block.positions - center
    i, j = screen.pairs[:, 0], screen.pairs[:, 1]
    cosine = np.einsum("pi,pi->p", radial[i], radial[j]) / np.linalg.norm(radial[i], axis=1) / np.linalg.norm(radial[j], axis=1)
    expected = np.arctan(0.8) - 0.5 * (np.pi - np.arccos(np.clip(cosine, -1, 1)))
    assert np.abs(screen.squeeze_margin[:, 0] - expected).max() < np.radians(4.0)
    assert np.array_equal(screen.admissible, np.all(screen.squeeze_margin >= 0, axis=1))
    near_antipodal = cosine < -np.cos(np.radians(10))
    assert np.all(screen.admissible[near_antipodal]), "a squeeze through the centre is inside both cones"


def test_the_pickup_screen_keeps_reachable_pairs_and_ranks_force_closure_first(solid):
    result = screen_pickup(solid, 0.02, 0.8, 0.8, closure_limit=40)
    block, screen = result.block, result.screen
    centres = block.positions + 0.02 * block.normals
    assert np.all(centres[:, 2] >= solid.table_height + 0.02 - 1e-12), "no tip enters the table"
    assert not np.isin(block.nodes, solid.table_triangle).any()
    assert result.closure_tested.sum() == 40 and np.all(screen.admissible[result.closure_tested])
    best = result.order[0]
    assert result.force_closure[best]
    fingers = tuple(int(n) for n in block.nodes[screen.pairs[best]])
    assert pickup_force_closure(solid.mesh, fingers, tuple(solid.table_triangle.tolist()), 0.8, 0.8).force_closure
    margins = screen.squeeze_margin.min(axis=1)[result.order[: result.force_closure.sum()]]
    assert np.all(np.diff(margins) <= 1e-15), "force-closure pairs by decreasing margin"


def test_bad_input_is_refused(solid):
    with pytest.raises(ValueError, match="tip_radius"):
        screen_pickup(solid, 0.0, 0.8, 0.8)
    with pytest.raises(ValueError, match="closure_limit"):
        screen_pickup(solid, 0.02, 0.8, 0.8, closure_limit=-1)
    with pytest.raises(ValueError, match="distinct"):
        block = surface_block(solid.reduction, solid.mesh.surface_nodes[:3], np.tile([0.0, 0.0, 1.0], (3, 1)))
        screen_surface_pairs(block, np.array([[1, 1]]), 0.8)
    with pytest.raises(ValueError, match="unit vectors"):
        surface_block(solid.reduction, solid.mesh.surface_nodes[:3], np.zeros((3, 3)))
    assert not reachable_vertices(np.array([[0.0, 0.0, 0.001]]), np.array([[0.0, 0.0, -1.0]]), 0.0, 0.02)[0]
