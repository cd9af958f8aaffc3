import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.factorization import cholmod_available
from solver.reduced import ContactReduction

from tests.support import boundary_node_near, cross2


def random_contacts(mesh, m, seed):
    return np.random.default_rng(seed).choice(mesh.boundary, size=m, replace=False)


def relative_error(x, reference):
    return np.abs(x - reference).max() / np.abs(reference).max()


@pytest.mark.parametrize(("m", "seed"), [(2, 0), (3, 1), (5, 2), (12, 3)])
def test_sparse_equals_spectral(mesh, sparse, spectral, m, seed):
    contacts = random_contacts(mesh, m, seed)
    fast, reference = sparse.blocks(contacts), spectral.blocks(contacts)
    assert relative_error(fast.C, reference.C) < 1e-8
    assert relative_error(fast.E, reference.E) < 1e-8
    delta = np.random.default_rng(seed).normal(scale=1e-3, size=(m, 2))
    field, forces = sparse.solve(contacts, delta)
    field_ref, forces_ref = spectral.solve(contacts, delta)
    assert relative_error(field, field_ref) < 1e-8
    assert relative_error(forces, forces_ref) < 1e-8


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_sparse_equals_spectral_on_generated_contact_sets(ellipse, ellipse_sparse, ellipse_spectral, data):
    fast, reference = ellipse_sparse, ellipse_spectral
    size = data.draw(st.integers(min_value=2, max_value=10))
    candidates = st.sampled_from(ellipse.boundary.tolist())
    contacts = data.draw(st.lists(candidates, min_size=size, max_size=size, unique=True))
    assert relative_error(fast.reduced_stiffness(contacts), reference.reduced_stiffness(contacts)) < 1e-8


def test_C_is_the_schur_complement_of_K(mesh, stiffness, sparse):
    """C is the stiffness seen through the contact DOFs with the rest free (an independent route)."""
    contacts = random_contacts(mesh, 6, 11)
    c = sparse.contact_dofs(contacts)
    interior = np.setdiff1d(np.arange(stiffness.shape[0]), c)
    K = stiffness.toarray()
    schur = K[np.ix_(c, c)] - K[np.ix_(c, interior)] @ np.linalg.solve(K[np.ix_(interior, interior)], K[np.ix_(interior, c)])
    assert relative_error(sparse.reduced_stiffness(contacts), schur) < 1e-9


@pytest.mark.parametrize("m", [2, 3, 7])
def test_theorem_3_3_1(mesh, sparse, m):
    blocks = sparse.blocks(random_contacts(mesh, m, m))
    A, B, C, E = blocks.A, blocks.B, blocks.C, blocks.E
    scale = np.abs(C).max()
    assert np.linalg.matrix_rank(B) == 3  # (1)
    np.testing.assert_allclose(C, C.T, atol=1e-12 * scale)  # (2) symmetric, PSD, null(C) = col(B)
    eigenvalues, eigenvectors = np.linalg.eigh(C)
    assert eigenvalues.min() > -1e-10 * scale
    null_C = eigenvectors[:, eigenvalues < 1e-10 * scale]
    assert null_C.shape[1] == 3
    np.testing.assert_allclose(np.linalg.svd(sla.orth(B).T @ null_C, compute_uv=False), 1.0, atol=1e-8)
    AC = A @ C  # (3) rank 2m − 3 with the single eigenvalue 1
    assert np.linalg.matrix_rank(AC, tol=1e-8) == 2 * m - 3
    spectrum = np.sort(np.linalg.eigvals(AC).real)
    np.testing.assert_allclose(spectrum[3:], 1.0, atol=1e-8)
    np.testing.assert_allclose(spectrum[:3], 0.0, atol=1e-8)
    assert np.linalg.matrix_rank(np.hstack([AC, E]), tol=1e-8) == 2 * m  # (4) col(AC) ⊕ col(E)
    np.testing.assert_allclose(E.T @ AC, 0.0, atol=1e-8)  # and col(AC) = null(Eᵀ)


def test_theorem_3_3_2(mesh, sparse):
    i, j = random_contacts(mesh, 2, 5)
    blocks = sparse.blocks([i, j])
    p_i, p_j = mesh.nodes[i], mesh.nodes[j]
    u = np.concatenate([p_j - p_i, p_i - p_j]) / (np.sqrt(2) * np.linalg.norm(p_i - p_j))
    np.testing.assert_allclose(blocks.B.T @ u, 0.0, atol=1e-14)  # û ⟂ null(C) = col(B)
    expected = np.outer(u, u) / (u @ blocks.A @ u)
    assert relative_error(blocks.C, expected) < 1e-12


def test_solve_reproduces_contact_displacements_and_leaves_other_nodes_free(mesh, stiffness, sparse):
    contacts = random_contacts(mesh, 4, 9)
    delta = np.random.default_rng(3).normal(scale=1e-3, size=(4, 2))
    field, forces = sparse.solve(contacts, delta)
    np.testing.assert_allclose(field[contacts], delta, atol=1e-14)
    nodal_forces = (stiffness @ field.ravel()).reshape(-1, 2)
    scale = np.abs(forces).max()
    np.testing.assert_allclose(nodal_forces[contacts], forces, atol=1e-9 * scale)
    others = np.setdiff1d(np.arange(mesh.n_nodes), contacts)
    np.testing.assert_allclose(nodal_forces[others], 0.0, atol=1e-9 * scale)
    assert np.abs(forces.sum(axis=0)).max() < 1e-10 * scale  # equilibrium
    moment = cross2(mesh.nodes[contacts], forces).sum()
    assert abs(moment) < 1e-10 * scale * np.abs(mesh.nodes).max()


@pytest.mark.skipif(not cholmod_available(), reason="CHOLMOD backend not installed")
def test_backends_agree(mesh, stiffness, sparse):
    superlu = ContactReduction(stiffness, mesh.nodes, factorization="superlu")
    cholmod = ContactReduction(stiffness, mesh.nodes, factorization="cholmod")
    contacts = random_contacts(mesh, 5, 4)
    assert relative_error(superlu.reduced_stiffness(contacts), cholmod.reduced_stiffness(contacts)) < 1e-10


def test_flexibility_columns_are_computed_once_per_dof(mesh, stiffness):
    red = ContactReduction(stiffness, mesh.nodes)
    solves = []
    original = red._solve_free
    red._solve_free = lambda rhs: (solves.append(rhs.shape[1]), original(rhs))[1]
    first = random_contacts(mesh, 6, 2)
    red.reduced_stiffness(first)
    assert sum(solves) == 12
    extra = np.setdiff1d(mesh.boundary, first)[0]
    red.reduced_stiffness(np.append(first, extra))  # one more node: two more solves
    assert sum(solves) == 14
    red.reduced_stiffness(first[::-1])  # any reordering or subset: none
    assert sum(solves) == 14


def test_prefetch_solves_the_nearest_candidates_with_a_request_and_changes_no_result(mesh, stiffness):
    """`prefetch_near`: the columns of the PREFETCH nodes nearest to a requested candidate come with it
    in the same solve (one solve, 2·(1 + PREFETCH) right-hand sides); a contact set that grows into
    them needs no new solve, and its blocks equal those of a reduction without the hint."""
    count = 5
    plain, hinted = ContactReduction(stiffness, mesh.nodes), ContactReduction(stiffness, mesh.nodes)
    hinted.prefetch_near(mesh.boundary, count)
    solves = []
    original = hinted._solve_free
    hinted._solve_free = lambda rhs: (solves.append(rhs.shape[1]), original(rhs))[1]
    loop = mesh.boundary
    hinted.reduced_stiffness(loop[:2])
    assert solves == [2 * (2 + count)]
    distance = np.linalg.norm(mesh.nodes[loop][:, None] - mesh.nodes[loop[:2]][None], axis=2).min(axis=1)
    nearest = loop[2:][np.argsort(distance[2:], kind="stable")[:count]]
    assert hinted.is_cached(hinted.contact_dofs(nearest)).all()
    grown = np.concatenate([loop[:2], nearest])
    hinted.reduced_stiffness(grown)
    assert len(solves) == 1, "the grown set's columns were all prefetched"
    for contacts in (loop[:2], grown, loop[: 3 + count]):
        assert relative_error(hinted.reduced_stiffness(contacts), plain.reduced_stiffness(contacts)) < 1e-12
    new = np.setdiff1d(loop[: 3 + count], grown)  # the one set above that needs columns: its new nodes and 5 more
    assert solves[1:] == [2 * (len(new) + count)]


def test_prefetch_refuses_bad_hints(mesh, stiffness):
    red = ContactReduction(stiffness, mesh.nodes)
    with pytest.raises(ValueError, match="count"):
        red.prefetch_near(mesh.boundary, -1)
    with pytest.raises(ValueError, match="out of range"):
        red.prefetch_near(np.array([0, mesh.n_nodes]))


def test_a_partly_filled_column_block_never_reads_its_unfilled_columns(mesh, stiffness):
    """A block of cached columns is allocated uninitialised; a product over most of a block must not
    touch the rest (garbage times a zero weight is NaN when the garbage is NaN: a solve that failed
    at random, seen in CI)."""
    red = ContactReduction(stiffness, mesh.nodes)
    dofs = np.arange(40)
    red.cache_columns(dofs)
    red._chunks[0][:, 40:] = np.nan  # what uninitialised memory may hold
    forces = np.linspace(-1.0, 1.0, 40)
    applied = red.apply_flexibility(dofs, forces)
    assert np.all(np.isfinite(applied))
    assert np.allclose(applied, red.flexibility(dofs) @ forces, rtol=1e-12, atol=1e-18)


def test_rigid_translation_of_all_contacts_gives_no_force(mesh, sparse):
    contacts = random_contacts(mesh, 5, 8)
    field, forces = sparse.solve(contacts, np.tile([2e-3, -1e-3], (5, 1)))
    assert np.abs(forces).max() < 1e-10 * np.abs(sparse.reduced_stiffness(contacts)).max() * 2e-3
    np.testing.assert_allclose(field, np.tile([2e-3, -1e-3], (mesh.n_nodes, 1)), atol=1e-12)


@pytest.mark.parametrize(
    ("contacts", "message"),
    [
        ([3], "at least 2"),
        ([3, 3], "repeated"),
        ([3, 10_000], "out of range"),
        ([-1, 4], "out of range"),
        ([[1, 2]], "1-D"),
        ([1.5, 2.0], "integer"),
    ],
)
def test_bad_contact_sets_are_rejected(sparse, contacts, message):
    with pytest.raises(ValueError, match=f"contact_nodes.*{message}|{message}"):
        sparse.reduced_stiffness(contacts)


def test_bad_displacements_are_rejected(ellipse, sparse):
    contacts = [boundary_node_near(ellipse, (0.06, 0)), boundary_node_near(ellipse, (-0.06, 0))]
    with pytest.raises(ValueError, match="contact_displacements"):
        sparse.solve(contacts, [[0.0, float("nan")], [0.0, 0.0]])
    with pytest.raises(ValueError, match="contact_displacements"):
        sparse.solve(contacts, [[0.0, 0.0]])


def test_bad_method_and_shape_are_rejected(mesh, stiffness):
    with pytest.raises(ValueError, match="method"):
        ContactReduction(stiffness, mesh.nodes, method="dense")
    with pytest.raises(ValueError, match="K must have shape"):
        ContactReduction(stiffness[:-2, :-2], mesh.nodes)
