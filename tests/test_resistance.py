import numpy as np
import pytest
import scipy.linalg as sla

from solver.fem import plane_stress_stiffness
from solver.mesh import polygon_mesh
from solver.reduced import ContactReduction
from solver.resistance import optimal_resistance, resistance_work

from tests.support import FOAM, boundary_node_near, cross2

FIGURE_4_2 = dict(p_i=(-0.03537, -0.04685), p_j=(-0.01256, 0.05212), p_k=(0.05900, 0.00502), a=(-0.01, 0.0))


def point_contacts(mesh):
    return [boundary_node_near(mesh, FIGURE_4_2[key]) for key in ("p_i", "p_j", "p_k")]


def stable_constraints(nodes, I, J, K):
    """Rows of (4.10) as a matrix acting on (d1, d2) and on a: Σδ_t = 0, Σ p_t × δ_t = 0."""
    rows_x, rows_a = [], []
    for axis in range(2):
        unit = np.eye(2)[axis]
        rows_x.append(np.concatenate([len(I) * unit, len(J) * unit]))
        rows_a.append(len(K) * unit)
    moment = lambda S: np.array([-nodes[S, 1].sum(), nodes[S, 0].sum()])  # Σ p × (·)
    rows_x.append(np.concatenate([moment(I), moment(J)]))
    rows_a.append(moment(K))
    return np.array(rows_x), np.array(rows_a)


def literal_stable_point_resistance(red, i, j, k, a):
    """§4.1.1 exactly as written: d2 = −d1 − a (4.3), η from (4.6), then the parabola (4.7) in τ."""
    C = red.reduced_stiffness([i, j, k])
    p_i, p_j, p_k = red.nodes[[i, j, k]]
    L = np.vstack([np.eye(2), -np.eye(2), np.zeros((2, 2))])
    l = np.concatenate([np.zeros(2), -a, np.zeros(2)])
    m0 = np.concatenate([np.zeros(2), -a, a])
    H = L.T @ C @ L
    c = 0.5 * (L.T @ C @ m0 + L.T @ C @ l)
    omega = 0.5 * l @ C @ m0
    t = (p_i - p_j) / np.linalg.norm(p_i - p_j)
    n = np.array([-t[1], t[0]])
    eta = cross2(p_j - p_k, a) / np.linalg.norm(p_i - p_j)
    b2 = t @ H @ t
    b1 = (eta * n @ H + c) @ t
    b0 = omega + eta * (0.5 * eta * n @ H + c) @ n
    tau = -b1 / b2
    return tau * t + eta * n, b0 - b1**2 / (2 * b2)


def test_stable_point_contacts_match_the_thesis_construction(mesh, sparse):
    i, j, k = point_contacts(mesh)
    a = np.array(FIGURE_4_2["a"])
    result = optimal_resistance(sparse, [i], [j], [k], a, "stable")
    d1, work = literal_stable_point_resistance(sparse, i, j, k, a)
    np.testing.assert_allclose(result.d1, d1, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(result.d2, -d1 - a, rtol=1e-9, atol=1e-15)
    assert result.work == pytest.approx(work, rel=1e-9)


def test_pure_point_contacts_match_the_thesis_construction(mesh, sparse):
    """§4.1.2: δ̄ = Uτ over an orthonormal basis U of col(AC); a = Qτ (4.8); W quadratic in the free τ."""
    i, j, k = point_contacts(mesh)
    a = np.array(FIGURE_4_2["a"])
    blocks = sparse.blocks([i, j, k])
    U = sla.orth(blocks.A @ blocks.C)
    Q = U[4:6]
    tau_particular = np.linalg.pinv(Q) @ a
    free = sla.null_space(Q)[:, 0]

    def work(s):
        delta = U @ (tau_particular + s * free)
        return 0.5 * np.concatenate([delta[:4], np.zeros(2)]) @ blocks.C @ delta

    w0, w1, w2 = work(-1e-3), work(0.0), work(1e-3)  # exact parabola: its vertex from three samples
    s_best = 1e-3 * (w0 - w2) / (2 * (w0 - 2 * w1 + w2))
    delta = U @ (tau_particular + s_best * free)
    result = optimal_resistance(sparse, [i], [j], [k], a, "pure")
    np.testing.assert_allclose(result.d1, delta[:2], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(result.d2, delta[2:4], rtol=1e-6, atol=1e-12)
    assert result.work == pytest.approx(work(s_best), rel=1e-8)


def segment_sets(mesh, seed):
    """Three disjoint runs of consecutive boundary nodes (contact segments), sizes 3, 2, 4."""
    loop = mesh.boundary
    start = np.random.default_rng(seed).integers(len(loop))
    pick = lambda offset, size: [int(loop[(start + offset + s) % len(loop)]) for s in range(size)]
    b = len(loop)
    return pick(0, 3), pick(b // 3, 2), pick(2 * b // 3, 4)


@pytest.mark.parametrize("kind", ["stable", "pure"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_segment_resistance_is_in_equilibrium_meets_its_constraint_and_is_minimal(mesh, sparse, kind, seed):
    I, J, K = segment_sets(mesh, seed)
    a = np.random.default_rng(seed).normal(scale=2e-3, size=2)
    result = optimal_resistance(sparse, I, J, K, a, kind)
    assert result.resistible
    nodes = mesh.nodes[result.contact_nodes]
    force_scale = np.abs(result.forces).max()
    np.testing.assert_allclose(result.forces.sum(axis=0), 0.0, atol=1e-10 * force_scale)
    assert abs(cross2(nodes, result.forces).sum()) < 1e-10 * force_scale * np.abs(nodes).max()
    delta = np.vstack([np.tile(result.d1, (len(I), 1)), np.tile(result.d2, (len(J), 1)), np.tile(a, (len(K), 1))])
    field, forces = sparse.solve(result.contact_nodes, delta)
    np.testing.assert_allclose(forces, result.forces, atol=1e-10 * force_scale)
    if kind == "stable":  # (4.10)
        np.testing.assert_allclose(delta.sum(axis=0), 0.0, atol=1e-15)
        assert abs(cross2(nodes, delta).sum()) < 1e-13
        G, G_a = stable_constraints(mesh.nodes, I, J, K)
    else:  # no rigid-body component in the displacement field
        assert np.abs(sparse.rigid_modes.T @ field.ravel()).max() < 1e-10 * np.abs(field).max()
        blocks = sparse.blocks(result.contact_nodes)
        from solver.resistance import finger_selection

        selection = finger_selection((len(I), len(J), len(K)), 2)
        G, G_a = blocks.E.T @ selection[:, :4], blocks.E.T @ selection[:, 4:]
    x = np.concatenate([result.d1, result.d2])
    np.testing.assert_allclose(G @ x + G_a @ a, 0.0, atol=1e-12)
    assert result.work == pytest.approx(resistance_work(sparse, I, J, K, result.d1, result.d2, a), rel=1e-10)
    assert result.work == pytest.approx(result.work_per_finger.sum())
    feasible = sla.null_space(G)
    rng = np.random.default_rng(seed + 10)
    for _ in range(200):
        step = feasible @ rng.normal(size=feasible.shape[1]) * rng.uniform(1e-6, 1e-2)
        other = x + step
        assert resistance_work(sparse, I, J, K, other[:2], other[2:], a) >= result.work - 1e-12 * abs(result.work)


@pytest.mark.parametrize("kind", ["stable", "pure"])
def test_minimum_work_scales_with_the_square_of_a(mesh, sparse, kind):
    I, J, K = segment_sets(mesh, 4)
    a = np.array([1.5e-3, -0.7e-3])
    once = optimal_resistance(sparse, I, J, K, a, kind)
    thrice = optimal_resistance(sparse, I, J, K, 3 * a, kind)
    assert thrice.work == pytest.approx(9 * once.work, rel=1e-9)
    np.testing.assert_allclose(thrice.d1, 3 * once.d1, rtol=1e-9)
    assert once.work > 0


def test_segments_of_one_node_reduce_to_point_contacts(mesh, sparse):
    i, j, k = point_contacts(mesh)
    a = np.array(FIGURE_4_2["a"])
    d1, work = literal_stable_point_resistance(sparse, i, j, k, a)
    segment = optimal_resistance(sparse, [i], [j], [k], a, "stable")
    assert segment.work == pytest.approx(work, rel=1e-9)
    np.testing.assert_allclose(segment.forces.shape, (3, 2))


def test_figure_4_2_relations_hold_for_a_comparable_set_up(ellipse, ellipse_sparse):
    """Figure 4.2: the three forces sum to zero, their moments balance, and δ_i + δ_j + a = 0."""
    i, j, k = point_contacts(ellipse)
    a = np.array(FIGURE_4_2["a"])
    result = optimal_resistance(ellipse_sparse, [i], [j], [k], a, "stable")
    np.testing.assert_allclose(result.d1 + result.d2 + a, 0.0, atol=1e-15)
    forces = result.forces
    np.testing.assert_allclose(forces.sum(axis=0), 0.0, atol=1e-10 * np.abs(forces).max())
    assert abs(cross2(ellipse.nodes[[i, j, k]], forces).sum()) < 1e-10 * np.abs(forces).max()
    # As in the figure: both fingers give way along −a by about half each; the adversary is pushed back.
    assert 0.2 * 0.01 < result.d1[0] < 0.8 * 0.01 and 0.2 * 0.01 < result.d2[0] < 0.8 * 0.01
    assert forces[2, 0] < 0 and forces[0, 0] > 0 and forces[1, 0] > 0
    assert result.work > 0


def test_adversary_that_cannot_be_resisted_gives_a_typed_result():
    """Finger contact centroids that coincide leave no moment arm (4.11): a cannot be resisted."""
    square = polygon_mesh([(-0.05, -0.05), (0.05, -0.05), (0.05, 0.05), (-0.05, 0.05)], 0.01)
    K_matrix = plane_stress_stiffness(square.nodes, square.triangles, **FOAM)
    red = ContactReduction(K_matrix, square.nodes)
    corners = [boundary_node_near(square, p) for p in [(-0.05, -0.05), (0.05, 0.05), (0.05, -0.05), (-0.05, 0.05)]]
    I, J, K = corners[:2], corners[2:], [boundary_node_near(square, (0.05, 0.0))]
    blocked = optimal_resistance(red, I, J, K, np.array([0.0, 1e-3]), "stable")
    assert not blocked.resistible and blocked.d1 is None and blocked.work is None
    along = optimal_resistance(red, I, J, K, np.array([1e-3, 0.0]), "stable")  # zero moment: resistible
    assert along.resistible and along.work > 0


@pytest.mark.parametrize(
    ("I", "J", "K", "a", "kind", "message"),
    [
        ([], [2], [5], (0.0, 1e-3), "stable", "^I"),
        ([1], [1], [5], (0.0, 1e-3), "stable", "repeated"),
        ([1], [2], [5], (0.0, float("nan")), "stable", "^a"),
        ([1], [2], [5], (0.0, 1e-3, 0.0), "stable", "^a"),
        ([1], [2], [5], (0.0, 1e-3), "rigid", "^kind"),
    ],
)
def test_bad_input_is_rejected(sparse, I, J, K, a, kind, message):
    with pytest.raises(ValueError, match=message):
        optimal_resistance(sparse, I, J, K, np.array(a), kind)
