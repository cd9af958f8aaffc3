import numpy as np
import pytest
import scipy.sparse.linalg as spla

from solver.fem import (
    GRAVITY,
    gravity_loads,
    isotropic_elasticity,
    rigid_modes,
    tetrahedral_stiffness,
    tetrahedral_stresses,
)
from solver.mesh3d import Mesh3D, box_mesh, sphere_mesh

E, NU = 5.0e4, 0.3


@pytest.fixture(scope="module")
def distorted_box():
    mesh = box_mesh((0.08, 0.06, 0.05), 0.02)
    rng = np.random.default_rng(5)
    interior = np.setdiff1d(np.arange(mesh.n_nodes), mesh.surface_nodes)
    nodes = mesh.nodes.copy()
    nodes[interior] += rng.uniform(-0.004, 0.004, size=(len(interior), 3))
    return Mesh3D(nodes, mesh.tets, mesh.surface)


@pytest.fixture(scope="module")
def small_sphere():
    return sphere_mesh(0.05, 80)


@pytest.mark.parametrize("name", ["distorted_box", "small_sphere"])
def test_stiffness_is_symmetric_psd_with_the_six_rigid_modes_as_null_space(request, name):
    mesh = request.getfixturevalue(name)
    K = tetrahedral_stiffness(mesh.nodes, mesh.tets, E, NU).toarray()
    np.testing.assert_allclose(K, K.T, atol=1e-12 * np.abs(K).max())
    eigenvalues, eigenvectors = np.linalg.eigh(K)
    tolerance = 1e-10 * eigenvalues[-1]
    assert eigenvalues.min() > -tolerance
    assert int(np.sum(eigenvalues > tolerance)) == 3 * mesh.n_nodes - 6
    Q = rigid_modes(mesh.nodes)  # Theorem 5.1.1 / (5.3)
    np.testing.assert_allclose(Q.T @ Q, np.eye(6), atol=1e-12)
    np.testing.assert_allclose(np.linalg.svd(Q.T @ eigenvectors[:, :6], compute_uv=False), 1.0, atol=1e-8)


def test_patch_test_reproduces_constant_strain_on_a_distorted_tet_mesh(distorted_box):
    mesh = distorted_box
    K = tetrahedral_stiffness(mesh.nodes, mesh.tets, E, NU).tocsc()
    u0 = np.array([1e-4, -2e-4, 3e-4])
    H = np.array([[2e-3, 5e-4, -1e-3], [-1e-3, -3e-3, 4e-4], [6e-4, 1e-3, 1.5e-3]])
    exact = u0 + mesh.nodes @ H.T
    fixed = (3 * mesh.surface_nodes[:, None] + np.arange(3)).ravel()
    free = np.setdiff1d(np.arange(3 * mesh.n_nodes), fixed)
    assert len(free) > 0
    u = exact.ravel().copy()
    u[free] = spla.spsolve(K[free][:, free], -K[free][:, fixed] @ u[fixed])
    np.testing.assert_allclose(u, exact.ravel(), atol=1e-10 * np.abs(exact).max())
    strain = np.array([H[0, 0], H[1, 1], H[2, 2], H[0, 1] + H[1, 0], H[0, 2] + H[2, 0], H[1, 2] + H[2, 1]])
    stresses = tetrahedral_stresses(mesh.nodes, mesh.tets, u.reshape(-1, 3), E, NU)
    expected = isotropic_elasticity(E, NU) @ strain
    np.testing.assert_allclose(stresses, np.broadcast_to(expected, stresses.shape), rtol=1e-7, atol=1e-9 * np.abs(expected).max())


def energy_density_eq_5_2(strain, E, nu):
    ex, ey, ez, gxy, gxz, gyz = strain
    return E / (2 * (1 + nu)) * (ex**2 + ey**2 + ez**2 + nu / (1 - 2 * nu) * (ex + ey + ez) ** 2 + 0.5 * (gxy**2 + gxz**2 + gyz**2))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_element_energy_equals_the_strain_energy_of_eq_5_2(distorted_box, seed):
    rng = np.random.default_rng(seed)
    H = rng.normal(scale=1e-3, size=(3, 3))
    nu = rng.uniform(-0.5, 0.45)
    mesh = distorted_box
    u = (mesh.nodes @ H.T + rng.normal(scale=1e-4, size=3)).ravel()
    K = tetrahedral_stiffness(mesh.nodes, mesh.tets, E, nu)
    strain = [H[0, 0], H[1, 1], H[2, 2], H[0, 1] + H[1, 0], H[0, 2] + H[2, 0], H[1, 2] + H[2, 1]]
    assert 0.5 * u @ (K @ u) == pytest.approx(mesh.volume * energy_density_eq_5_2(strain, E, nu), rel=1e-10)
    assert mesh.volume == pytest.approx(0.08 * 0.06 * 0.05, rel=1e-12)


def test_single_tetrahedron_energy_under_a_random_linear_field():
    nodes = np.array([[0.0, 0.0, 0.0], [0.03, 0.002, -0.001], [0.004, 0.025, 0.003], [0.002, -0.003, 0.02]])
    tets = np.array([[0, 1, 2, 3]])
    H = np.random.default_rng(4).normal(scale=1e-3, size=(3, 3))
    u = (nodes @ H.T).ravel()
    volume = np.linalg.det(nodes[1:] - nodes[0]) / 6
    K = tetrahedral_stiffness(nodes, tets, E, 0.2)
    strain = [H[0, 0], H[1, 1], H[2, 2], H[0, 1] + H[1, 0], H[0, 2] + H[2, 0], H[1, 2] + H[2, 1]]
    assert 0.5 * u @ (K @ u) == pytest.approx(volume * energy_density_eq_5_2(strain, E, 0.2), rel=1e-12)


def test_gravity_vector_properties_of_section_5_2(small_sphere):
    mass = 0.42
    mesh = small_sphere.translated([0.013, -0.021, 0.2])  # off the origin: the general identities
    G = gravity_loads(mesh.nodes, mesh.tets, mass)
    x, y, z = mesh.nodes.T
    zero = np.zeros(mesh.n_nodes)
    t_x, t_y, t_z = (np.column_stack([zero + (k == a) for a in range(3)]).ravel() for k in range(3))
    r_x = np.column_stack([zero, -z, y]).ravel()
    r_y = np.column_stack([z, zero, -x]).ravel()
    r_z = np.column_stack([-y, x, zero]).ravel()
    xc, yc, _ = mesh.center_of_mass()
    weight = mass * GRAVITY
    assert t_z @ G == pytest.approx(-weight, rel=1e-13)
    for mode in (t_x, t_y, r_z):
        assert abs(mode @ G) < 1e-14 * weight
    assert r_x @ G == pytest.approx(-weight * yc, rel=1e-12)
    assert r_y @ G == pytest.approx(weight * xc, rel=1e-12)
    centred = mesh.translated(-mesh.center_of_mass())  # the thesis' frame: orthogonal to all but t_z
    G0 = gravity_loads(centred.nodes, centred.tets, mass)
    Q = rigid_modes(centred.nodes)
    projections = Q.T @ G0
    assert projections[2] == pytest.approx(-weight / np.sqrt(mesh.n_nodes), rel=1e-12)
    raw = np.stack([t_x, t_y, r_z]) @ G0
    np.testing.assert_allclose(raw, 0.0, atol=1e-14 * weight)
    cx, cy, cz = centred.nodes.T
    assert abs(np.column_stack([zero, -cz, cy]).ravel() @ G0) < 1e-13 * weight * 0.05
    assert abs(np.column_stack([cz, zero, -cx]).ravel() @ G0) < 1e-13 * weight * 0.05


def test_gravity_shares_each_element_weight_equally_by_volume():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=float) * 0.1
    tets = np.array([[0, 1, 2, 3], [1, 2, 3, 4]])
    tets[1] = tets[1][[0, 2, 1, 3]] if np.linalg.det(nodes[tets[1][1:]] - nodes[tets[1][0]]) < 0 else tets[1]
    volumes = np.abs([np.linalg.det(nodes[t[1:]] - nodes[t[0]]) / 6 for t in tets])
    G = gravity_loads(nodes, tets, 2.0).reshape(-1, 3)
    share = 2.0 * GRAVITY * volumes / volumes.sum() / 4
    expected = np.array([share[0], share[0] + share[1], share[0] + share[1], share[0] + share[1], share[1]])
    np.testing.assert_allclose(G[:, 2], -expected, rtol=1e-14)
    np.testing.assert_allclose(G[:, :2], 0.0)


@pytest.mark.parametrize(
    ("argument", "call"),
    [
        ("E", lambda n, t: tetrahedral_stiffness(n, t, 0.0, 0.3)),
        ("nu", lambda n, t: tetrahedral_stiffness(n, t, 1e4, 0.5)),
        ("mass", lambda n, t: gravity_loads(n, t, -1.0)),
        ("mass", lambda n, t: gravity_loads(n, t, float("nan"))),
        ("tets", lambda n, t: tetrahedral_stiffness(n, t[:, [0, 2, 1, 3]], 1e4, 0.3)),
        ("tets", lambda n, t: gravity_loads(n, t[:, :3], 1.0)),
        ("nodes", lambda n, t: tetrahedral_stiffness(n[:, :2], t, 1e4, 0.3)),
    ],
)
def test_bad_inputs_are_rejected_by_name(distorted_box, argument, call):
    with pytest.raises(ValueError, match=f"^{argument}"):
        call(distorted_box.nodes, distorted_box.tets)
