import numpy as np
import pytest

from solver.squeeze import pure_squeeze, stable_squeeze

from tests.support import boundary_node_near


@pytest.fixture(scope="module")
def pair(ellipse):
    return boundary_node_near(ellipse, (-0.04, -0.04)), boundary_node_near(ellipse, (0.02, 0.05))


def test_stable_squeeze_is_eq_3_14_with_energy_3_16(ellipse, ellipse_sparse, pair):
    i, j = pair
    result = stable_squeeze(ellipse_sparse, i, j)
    p_i, p_j = ellipse.nodes[i], ellipse.nodes[j]
    expected = np.concatenate([p_j - p_i, p_i - p_j]) / (np.sqrt(2) * np.linalg.norm(p_j - p_i))
    np.testing.assert_allclose(result.direction, expected, atol=1e-15)
    C = ellipse_sparse.reduced_stiffness([i, j])
    assert result.energy_per_rho2 == pytest.approx(0.5 * expected @ C @ expected, rel=1e-10)
    f_i, f_j = result.contact_forces
    np.testing.assert_allclose(f_i, -f_j, atol=1e-12 * np.linalg.norm(f_i))
    assert np.dot(f_i, p_j - p_i) > 0.99 * np.linalg.norm(f_i) * np.linalg.norm(p_j - p_i)  # pushes toward j


def test_stable_squeeze_minimises_potential_energy_among_squeezes_of_equal_size(ellipse, ellipse_sparse, pair):
    i, j = pair
    C = ellipse_sparse.reduced_stiffness([i, j])
    u = stable_squeeze(ellipse_sparse, i, j).direction
    best = -0.5 * u @ C @ u  # Π of (3.13) for ρ = 1
    random = np.random.default_rng(0).normal(size=(2000, 4))
    random /= np.linalg.norm(random, axis=1, keepdims=True)
    potentials = -0.5 * np.einsum("ki,ij,kj->k", random, C, random)
    assert np.all(potentials >= best)


def test_pure_squeeze_has_no_rigid_body_component(mesh, sparse):
    i, j = (int(k) for k in np.random.default_rng(2).choice(mesh.boundary, 2, replace=False))
    pure = pure_squeeze(sparse, i, j)
    field, forces = sparse.solve([i, j], pure.direction.reshape(2, 2) * 1e-3)
    rigid_part = sparse.rigid_modes.T @ field.ravel()
    assert np.abs(rigid_part).max() < 1e-12 * np.abs(field).max()
    stable = stable_squeeze(sparse, i, j)
    field_stable, _ = sparse.solve([i, j], stable.direction.reshape(2, 2) * 1e-3)
    assert np.abs(sparse.rigid_modes.T @ field_stable.ravel()).max() > 1e-6 * np.abs(field_stable).max()
    # (3.17), and the pure squeeze stores less energy and needs smaller forces than the stable one.
    C = sparse.reduced_stiffness([i, j])
    assert pure.energy_per_rho2 == pytest.approx(0.5 * pure.direction @ C @ pure.direction, rel=1e-10)
    assert pure.energy_per_rho2 <= stable.energy_per_rho2
    assert np.linalg.norm(pure.contact_forces) <= np.linalg.norm(stable.contact_forces)
    np.testing.assert_allclose(np.linalg.norm(pure.direction), 1.0)


def test_squeeze_of_coincident_nodes_is_rejected(sparse):
    with pytest.raises(ValueError, match="repeated"):
        stable_squeeze(sparse, 3, 3)
