import numpy as np
import pytest

from solver.fem import gravity_loads, tetrahedral_stiffness
from solver.mesh3d import box_mesh, ellipsoid_mesh, sphere_mesh
from solver.reduced import ContactReduction

MATERIAL = dict(E=5.0e4, nu=0.03)
MASS = 0.42


def relative_error(x, reference):
    return np.abs(x - reference).max() / np.abs(reference).max()


class Body:
    """A mesh with its stiffness, gravity and both reductions."""

    def __init__(self, mesh):
        self.mesh = mesh
        self.K = tetrahedral_stiffness(mesh.nodes, mesh.tets, **MATERIAL)
        self.G = gravity_loads(mesh.nodes, mesh.tets, MASS)
        self.sparse = ContactReduction(self.K, mesh.nodes)
        self.spectral = ContactReduction(self.K, mesh.nodes, method="spectral")

    def contacts(self, m, seed):
        return np.random.default_rng(seed).choice(self.mesh.surface_nodes, size=m, replace=False)


@pytest.fixture(scope="module", params=["sphere", "ellipsoid", "box"])
def body(request):
    meshes = {
        "sphere": lambda: sphere_mesh(0.05, 90),  # centred at the origin, as in §5.5
        "ellipsoid": lambda: ellipsoid_mesh((0.05, 0.035, 0.03), 0.016, center=(0.01, -0.02, 0.03)),
        "box": lambda: box_mesh((0.06, 0.04, 0.03), 0.012, center=(0.0, 0.0, 0.015)),
    }
    return Body(meshes[request.param]())


@pytest.mark.parametrize(("m", "seed"), [(3, 0), (4, 1), (9, 2)])
def test_sparse_equals_spectral_with_and_without_gravity(body, m, seed):
    contacts = body.contacts(m, seed)
    fast, reference = body.sparse.blocks(contacts), body.spectral.blocks(contacts)
    for name in "CEH":
        assert relative_error(getattr(fast, name), getattr(reference, name)) < 1e-8, name
    assert relative_error(body.sparse.load_deflection(body.G), body.spectral.load_deflection(body.G)) < 1e-8
    delta = np.random.default_rng(seed).normal(scale=1e-3, size=(m, 3))
    for load in (None, body.G):
        field, forces = body.sparse.solve(contacts, delta, load=load)
        field_ref, forces_ref = body.spectral.solve(contacts, delta, load=load)
        assert relative_error(field, field_ref) < 1e-8
        assert relative_error(forces, forces_ref) < 1e-8


def test_blocks_updated_along_a_contact_sequence_equal_fresh_spectral_ones(body, monkeypatch):
    """Contact sets growing, shrinking and reordered one node at a time, as in the event engine: the
    sparse blocks, mostly derived from the previous set's by bordered-inverse updates (and with the
    surface rows stored first), equal the spectral ones computed afresh."""
    import solver.reduced as reduced

    fresh = []
    original = reduced._schur_reduce
    monkeypatch.setattr(reduced, "_schur_reduce", lambda A, B: (fresh.append(len(A)), original(A, B))[1])
    surface = body.mesh.surface_nodes
    sparse = ContactReduction(body.K, body.mesh.nodes)
    sparse.prioritize_rows((3 * surface[:, None] + np.arange(3)).ravel())
    rng = np.random.default_rng(11)
    contacts = list(rng.choice(surface, size=12, replace=False))
    steps = 60
    for step in range(steps):
        if rng.random() < 0.45 and len(contacts) > 8:
            contacts.pop(int(rng.integers(len(contacts))))
        else:
            contacts.append(int(rng.choice(np.setdiff1d(surface, contacts))))
        if step % 10 == 9:
            rng.shuffle(contacts)
        fast, reference = sparse.blocks(np.array(contacts)), body.spectral.blocks(np.array(contacts))
        for name in "ACEH":
            assert relative_error(getattr(fast, name), getattr(reference, name)) < 1e-8, (step, name)
    assert len(fresh) < steps // 4


def test_prioritised_rows_and_blocked_products_change_no_result(body):
    """Columns stored with the surface rows first (some cached before, some after the reordering),
    products restricted to rows and batched over several force sets: the same numbers as K⁺ itself."""
    surface = body.mesh.surface_nodes
    rows = (3 * surface[:, None] + np.arange(3)).ravel()
    rng = np.random.default_rng(5)
    before, after = (np.sort(rng.choice(rows, 12, replace=False)) for _ in range(2))
    plain = ContactReduction(body.K, body.mesh.nodes)
    ordered = ContactReduction(body.K, body.mesh.nodes)
    ordered.flexibility(before)
    ordered.prioritize_rows(rows)
    dofs = np.concatenate([before, after])
    forces = rng.normal(size=len(dofs))
    np.testing.assert_allclose(ordered.flexibility(dofs), plain.flexibility(dofs), rtol=0, atol=1e-15)
    np.testing.assert_allclose(ordered.flexibility_block(rows[::5], dofs), plain.flexibility(dofs)[rows[::5]], rtol=0, atol=1e-15)
    full = plain.apply_flexibility(dofs, forces)
    for reduction in (plain, ordered):
        np.testing.assert_allclose(reduction.apply_flexibility(dofs, forces), full, rtol=0, atol=1e-15)
        np.testing.assert_allclose(reduction.apply_flexibility(dofs, forces, rows), full[rows], rtol=0, atol=1e-15)
        np.testing.assert_allclose(reduction.apply_flexibility(dofs, forces, rows[3:40]), full[rows[3:40]], rtol=0, atol=1e-15)
    batch = ordered.apply_flexibility_batch([before, dofs], [forces[:12], forces])
    np.testing.assert_allclose(batch[:, 1], full, rtol=0, atol=1e-15)
    np.testing.assert_allclose(batch[:, 0], plain.apply_flexibility(before, forces[:12]), rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="distinct"):
        ordered.prioritize_rows(np.array([0, 0]))


@pytest.mark.parametrize("method", ["sparse", "spectral"])
def test_gravity_solution_is_the_equilibrium_of_eq_5_5(body, method):
    """K Δ = F + G with F zero off the contacts, the contacts displaced as specified, forces balancing the weight."""
    reduction = getattr(body, method)
    contacts = body.contacts(6, 7)
    delta = np.random.default_rng(3).normal(scale=5e-4, size=(6, 3))
    field, forces = reduction.solve(contacts, delta, load=body.G)
    np.testing.assert_allclose(field[contacts], delta, atol=1e-13)
    nodal = (body.K @ field.ravel() - body.G).reshape(-1, 3)
    scale = MASS * 9.8
    np.testing.assert_allclose(nodal[contacts], forces, atol=1e-8 * scale)
    others = np.setdiff1d(np.arange(body.mesh.n_nodes), contacts)
    np.testing.assert_allclose(nodal[others], 0.0, atol=1e-8 * scale)
    loads = body.G.reshape(-1, 3)
    np.testing.assert_allclose(forces.sum(axis=0), [0.0, 0.0, scale], atol=1e-10 * scale)
    points = body.mesh.nodes
    moment = np.cross(points[contacts], forces).sum(axis=0) + np.cross(points, loads).sum(axis=0)
    np.testing.assert_allclose(moment, 0.0, atol=1e-10 * scale * np.abs(points).max())


def test_a_rigid_support_under_gravity_holds_the_weight_and_the_body_sags(body):
    """Contacts held still: the forces carry exactly the weight and the free nodes move down on average."""
    contacts = body.contacts(5, 11)
    field, forces = body.sparse.solve(contacts, np.zeros((5, 3)), load=body.G)
    assert forces[:, 2].sum() == pytest.approx(MASS * 9.8, rel=1e-10)
    work = body.G @ field.ravel()
    assert work > 0  # gravity does positive work on the sag: ½ΔᵀKΔ = ½ΔᵀG > 0
    assert 0.5 * field.ravel() @ (body.K @ field.ravel()) == pytest.approx(0.5 * work, rel=1e-8)


def test_load_none_and_zero_load_agree_and_superpose(body):
    contacts = body.contacts(4, 5)
    delta = np.random.default_rng(8).normal(scale=1e-3, size=(4, 3))
    plain = body.sparse.solve(contacts, delta)
    zero = body.sparse.solve(contacts, delta, load=np.zeros_like(body.G))
    for a, b in zip(plain, zero):
        np.testing.assert_allclose(a, b, atol=1e-15 * np.abs(a).max())
    gravity_only = body.sparse.solve(contacts, np.zeros((4, 3)), load=body.G)
    both = body.sparse.solve(contacts, delta, load=body.G)
    for a, b, c in zip(plain, gravity_only, both):
        np.testing.assert_allclose(a + b, c, atol=1e-12 * np.abs(c).max())


def test_thesis_right_hand_side_when_the_frame_is_the_centre_of_mass():
    """For the symmetric §5.5 sphere centred at its centre of mass, −QᵀG is (0, 0, mg/√n, 0, 0, 0) of (5.7)."""
    mesh = sphere_mesh(0.05, 90)
    mesh = mesh.translated(-mesh.center_of_mass())
    G = gravity_loads(mesh.nodes, mesh.tets, MASS)
    reduction = ContactReduction(tetrahedral_stiffness(mesh.nodes, mesh.tets, **MATERIAL), mesh.nodes)
    rhs = -reduction.rigid_modes.T @ G
    weight = MASS * 9.8
    assert rhs[2] == pytest.approx(weight / np.sqrt(mesh.n_nodes), rel=1e-12)
    np.testing.assert_allclose(rhs[:2], 0.0, atol=1e-14 * weight)
    # The rotation rows vanish only if the nodes' centroid is also on the vertical through the
    # centre of mass (the modes turn about the nodes' centroid); for this mesh they are small.
    offset = np.linalg.norm((mesh.nodes.mean(axis=0))[:2])
    assert np.abs(rhs[3:]).max() <= 10 * weight * offset / (0.05 * np.sqrt(mesh.n_nodes)) + 1e-14 * weight
    contacts = mesh.surface_nodes[:5]
    blocks = reduction.blocks(contacts)
    _, forces = reduction.solve(contacts, np.zeros((5, 3)), load=G)
    deflection = reduction.load_deflection(G)[reduction.contact_dofs(contacts)]
    expected = -blocks.C @ deflection + blocks.E @ rhs  # (5.10) with the sign derived from (5.7)
    np.testing.assert_allclose(forces.ravel(), expected, atol=1e-12 * weight)


def test_theorem_5_3_1_collinear_contacts_are_rejected_non_collinear_accepted():
    mesh = box_mesh((0.06, 0.04, 0.03), 0.01)
    reduction = ContactReduction(tetrahedral_stiffness(mesh.nodes, mesh.tets, **MATERIAL), mesh.nodes)
    x, y, z = mesh.nodes.T
    edge = np.flatnonzero(np.isclose(y, y.min()) & np.isclose(z, z.min()))  # nodes along one box edge
    assert len(edge) >= 4
    for contacts in (edge[:2], edge[:3], edge):
        with pytest.raises(ValueError, match="contact_nodes.*collinear.*Theorem 5.3.1"):
            reduction.blocks(contacts)
        M = bordered_matrix(reduction, contacts)
        assert np.linalg.matrix_rank(M, tol=1e-9 * np.abs(M).max()) == len(M) - 1  # one free rotation
    off_line = np.flatnonzero(np.isclose(y, y.max()) & np.isclose(z, z.max()))[:1]
    for contacts in (np.append(edge[:2], off_line), np.append(edge, off_line)):
        blocks = reduction.blocks(contacts)
        M = bordered_matrix(reduction, contacts)
        assert np.linalg.matrix_rank(M, tol=1e-9 * np.abs(M).max()) == len(M)
        size = 3 * len(contacts)
        identity = M @ np.block([[blocks.C, blocks.E], [blocks.E.T, blocks.H]])
        np.testing.assert_allclose(identity, np.eye(size + 6), atol=1e-8)


def bordered_matrix(reduction, contacts):
    """M of (5.8) assembled directly from K⁺ columns and the rigid modes (no rank check)."""
    dofs = reduction.contact_dofs(np.asarray(contacts))
    A = reduction.flexibility(dofs)[dofs]
    B = reduction.rigid_modes[dofs]
    return np.block([[A, B], [B.T, np.zeros((6, 6))]])


def test_gravity_deflection_costs_one_solve_and_is_cached():
    mesh = box_mesh((0.04, 0.03, 0.02), 0.01)
    K = tetrahedral_stiffness(mesh.nodes, mesh.tets, **MATERIAL)
    reduction = ContactReduction(K, mesh.nodes)
    solves = []
    original = reduction._solve_free
    reduction._solve_free = lambda rhs: (solves.append(1 if np.ndim(rhs) == 1 else rhs.shape[1]), original(rhs))[1]
    G = gravity_loads(mesh.nodes, mesh.tets, 0.1)
    contacts = mesh.surface_nodes[[0, 5, 17]]
    reduction.solve(contacts, np.zeros((3, 3)), load=G)
    assert sum(solves) == 9 + 1
    reduction.solve(contacts, np.zeros((3, 3)), load=G.copy())
    assert sum(solves) == 10
    np.testing.assert_allclose(K @ reduction.load_deflection(G), G - reduction.rigid_modes @ (reduction.rigid_modes.T @ G), atol=1e-12)


def test_bad_loads_are_rejected_by_name():
    mesh = box_mesh((0.04, 0.03, 0.02), 0.01)
    reduction = ContactReduction(tetrahedral_stiffness(mesh.nodes, mesh.tets, **MATERIAL), mesh.nodes)
    contacts = mesh.surface_nodes[[0, 5, 17]]
    with pytest.raises(ValueError, match="^load must have shape"):
        reduction.solve(contacts, np.zeros((3, 3)), load=np.zeros(7))
    bad = np.zeros(3 * mesh.n_nodes)
    bad[4] = np.nan
    with pytest.raises(ValueError, match="^load: entries must be finite"):
        reduction.solve(contacts, np.zeros((3, 3)), load=bad)


def test_hertz_order_of_magnitude_for_the_sphere_on_a_rigid_plane():
    """Sanity, not accuracy: a §5.5 sphere pinned on its lowest nodes under its weight.

    Holding the bottom cap (nodes within the Hertz radius a = (3PR/4E*)^(1/3) of the lowest point) on
    the plane and letting gravity act, the centre's approach must be of the order of the Hertz
    approach δ = a²/R (≈ 4 mm here, a/R ≈ 0.29: beyond small strain, numerics.md §4–5), and the
    total contact force equals the weight exactly. A bonded cap is stiffer than frictionless
    Hertz contact, and the coarse mesh is stiffer still, so the approach is below δ.
    """
    R, E, nu = 0.05, 5.0e4, 0.03
    mesh = sphere_mesh(R, 328)
    P = MASS * 9.8
    a = (3 * P * R / (4 * E / (1 - nu**2))) ** (1 / 3)
    assert a == pytest.approx(0.0146, abs=2e-4)  # numerics.md §4
    z = mesh.nodes[:, 2]
    cap = mesh.surface_nodes[np.hypot(*mesh.nodes[mesh.surface_nodes, :2].T) < a]
    cap = cap[z[cap] < 0]
    assert len(cap) >= 3
    reduction = ContactReduction(tetrahedral_stiffness(mesh.nodes, mesh.tets, E, nu), mesh.nodes)
    G = gravity_loads(mesh.nodes, mesh.tets, MASS)
    field, forces = reduction.solve(cap, np.zeros((len(cap), 3)), load=G)
    assert forces[:, 2].sum() == pytest.approx(P, rel=1e-10)
    assert np.all(forces[:, 2] > 0)
    centre = np.argmin(np.linalg.norm(mesh.nodes, axis=1))
    approach = -field[centre, 2]
    assert 0.2 * a**2 / R < approach < 1.2 * a**2 / R
