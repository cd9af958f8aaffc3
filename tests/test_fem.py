import numpy as np
import pytest
import scipy.sparse.linalg as spla

from solver.fem import (
    element_stresses,
    plane_stress_elasticity,
    plane_stress_stiffness,
    rigid_modes,
)
from solver.mesh import Mesh2D, polygon_mesh

from tests.support import FOAM


def test_stiffness_is_symmetric_psd_with_rigid_null_space(mesh, stiffness):
    K = stiffness.toarray()
    n = mesh.n_nodes
    np.testing.assert_allclose(K, K.T, atol=1e-12 * np.abs(K).max())
    eigenvalues, eigenvectors = np.linalg.eigh(K)
    tolerance = 1e-10 * eigenvalues[-1]
    assert np.all(eigenvalues > -tolerance)
    assert int(np.sum(eigenvalues > tolerance)) == 2 * n - 3
    Q = rigid_modes(mesh.nodes)
    np.testing.assert_allclose(Q.T @ Q, np.eye(3), atol=1e-12)
    # The three zero-eigenvalue eigenvectors span exactly the rigid modes (3.7).
    null = eigenvectors[:, :3]
    np.testing.assert_allclose(np.linalg.svd(Q.T @ null, compute_uv=False), 1.0, atol=1e-8)


def test_rigid_motions_store_no_strain_energy(mesh, stiffness):
    rng = np.random.default_rng(1)
    motion = rigid_modes(mesh.nodes) @ rng.normal(size=3)
    scale = np.abs(stiffness).max() * np.linalg.norm(motion) ** 2
    assert abs(motion @ (stiffness @ motion)) < 1e-13 * scale


def test_rigid_modes_follow_eq_3_7(ellipse):
    Q = rigid_modes(ellipse.nodes)
    n = ellipse.n_nodes
    np.testing.assert_allclose(Q[0::2, 0], 1 / np.sqrt(n))
    np.testing.assert_allclose(Q[1::2, 1], 1 / np.sqrt(n))
    rotation = np.column_stack([-ellipse.nodes[:, 1], ellipse.nodes[:, 0]]).ravel()
    rotation -= Q[:, :2] @ (Q[:, :2].T @ rotation)
    np.testing.assert_allclose(Q[:, 2], rotation / np.linalg.norm(rotation), atol=1e-15)


def distorted_mesh():
    mesh = polygon_mesh([(0, 0), (0.1, 0), (0.1, 0.06), (0, 0.06)], 0.012)
    rng = np.random.default_rng(7)
    interior = np.setdiff1d(np.arange(mesh.n_nodes), mesh.boundary)
    nodes = mesh.nodes.copy()
    nodes[interior] += rng.uniform(-0.003, 0.003, size=(len(interior), 2))
    return Mesh2D(nodes, mesh.triangles, mesh.boundary)


def test_patch_test_reproduces_constant_strain_on_distorted_mesh():
    mesh = distorted_mesh()
    E, nu, thickness = 3.0e6, 0.35, 0.002
    K = plane_stress_stiffness(mesh.nodes, mesh.triangles, E, nu, thickness).tocsc()
    u0 = np.array([1e-4, -2e-4])
    H = np.array([[2e-3, 5e-4], [-1e-3, -3e-3]])
    exact = u0 + mesh.nodes @ H.T
    fixed = (2 * mesh.boundary[:, None] + np.arange(2)).ravel()
    free = np.setdiff1d(np.arange(2 * mesh.n_nodes), fixed)
    u = exact.ravel().copy()
    u[free] = spla.spsolve(K[free][:, free], -K[free][:, fixed] @ u[fixed])
    np.testing.assert_allclose(u, exact.ravel(), atol=1e-10 * np.abs(exact).max())
    strain = np.array([H[0, 0], H[1, 1], H[0, 1] + H[1, 0]])
    stresses = element_stresses(mesh.nodes, mesh.triangles, u.reshape(-1, 2), E, nu)
    expected = plane_stress_elasticity(E, nu) @ strain
    np.testing.assert_allclose(stresses, np.broadcast_to(expected, stresses.shape), rtol=1e-8)


def test_strain_energy_of_uniform_stretch_equals_eq_3_3():
    mesh = distorted_mesh()
    E, nu, h = 1.0e5, 0.25, 0.004
    K = plane_stress_stiffness(mesh.nodes, mesh.triangles, E, nu, h)
    ex, ey, gxy = 1e-3, -4e-4, 6e-4
    u = np.column_stack([ex * mesh.nodes[:, 0] + gxy * mesh.nodes[:, 1], ey * mesh.nodes[:, 1]]).ravel()
    area = 0.1 * 0.06
    density = E / (1 - nu**2) * (ex**2 + 2 * nu * ex * ey + ey**2) + E / (2 * (1 + nu)) * gxy**2
    assert 0.5 * u @ (K @ u) == pytest.approx(0.5 * h * area * density, rel=1e-12)


@pytest.mark.parametrize(
    ("argument", "kwargs"),
    [
        ("E", dict(E=0.0)),
        ("E", dict(E=float("nan"))),
        ("E", dict(E=-5.0)),
        ("nu", dict(nu=0.5)),
        ("nu", dict(nu=-1.0)),
        ("nu", dict(nu=float("inf"))),
        ("thickness", dict(thickness=0.0)),
        ("thickness", dict(thickness=float("nan"))),
    ],
)
def test_bad_material_is_rejected_by_name(ellipse, argument, kwargs):
    parameters = {**FOAM, **kwargs}
    with pytest.raises(ValueError, match=f"^{argument}"):
        plane_stress_stiffness(ellipse.nodes, ellipse.triangles, **parameters)
