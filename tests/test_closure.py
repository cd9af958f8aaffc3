import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

from solver.closure import force_closure, pickup_force_closure, primitive_wrenches
from solver.mesh3d import THESIS_SPHERE_RESOLUTION, sphere_mesh

R = 0.05


def triad(mu):
    """Three contacts at 120° on the equator of a sphere, normals through the centre."""
    angles = np.radians([90.0, 210.0, 330.0])
    points = R * np.column_stack([np.cos(angles), np.sin(angles), np.zeros(3)])
    return points, -points / R, mu


def pinch_and_table(mu):
    """Two antipodal fingers on the y axis and the table under the sphere."""
    points = np.array([[0.0, R, 0.0], [0.0, -R, 0.0], [0.0, 0.0, -R]])
    return points, -points / R, mu


def resists_every_wrench(points, normals, mu, samples=40):
    """Independent route: each of ±e_k and random wrenches is a non-negative combination of the primitives."""
    W = primitive_wrenches(points, normals, mu)
    targets = np.vstack([np.eye(6), -np.eye(6), np.random.default_rng(0).normal(size=(samples, 6))])
    for target in targets:
        result = linprog(np.zeros(W.shape[1]), A_eq=W, b_eq=target, bounds=[(0, None)] * W.shape[1], method="highs")
        if result.status != 0:
            return False
    return True


@pytest.mark.parametrize("configuration", [triad(0.3), triad(0.05), pinch_and_table(0.8), pinch_and_table(0.2)])
def test_frictional_three_contact_grasps_are_force_closure(configuration):
    result = force_closure(*configuration)
    assert result.force_closure and result.rank == 6 and result.margin > 0
    assert resists_every_wrench(*configuration)


@pytest.mark.parametrize(
    "configuration",
    [
        triad(0.0),  # frictionless: 3 wrenches cannot span R⁶ (7 are needed)
        pinch_and_table(0.0),
        (np.array([[0.0, R, 0.0], [0.0, -R, 0.0]]), np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]]), 2.0),  # no torque about the finger axis
        (np.array([[0.0, R, 0.0], [0.0, 0.0, 0.0], [0.0, -R, 0.0]]), np.array([[0, -1.0, 0], [0, 0, 1.0], [0, 1.0, 0]]), 0.8),  # collinear
        (
            np.array([[0.0, 0.0, -R], [0.02, 0.0, -R], [0.0, 0.02, -R]]),
            np.tile([0.0, 0.0, 1.0], (3, 1)),
            0.8,
        ),  # all on the table: cannot pull down
    ],
)
def test_grasps_that_cannot_resist_some_wrench_are_not_force_closure(configuration):
    assert not force_closure(*configuration).force_closure
    assert not resists_every_wrench(*configuration)


def test_force_closure_is_invariant_under_rigid_motion_and_scale():
    points, normals, mu = pinch_and_table(0.5)
    rotation = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    moved = 3.0 * points @ rotation.T + [1.0, -2.0, 0.5]
    original, transformed = force_closure(points, normals, mu), force_closure(moved, normals @ rotation.T, mu)
    assert original.force_closure and transformed.force_closure
    # Translation and scale leave the wrenches unchanged; a rotation turns the cone edges about the
    # normals differently (their tangent frames are not covariant), so the margin moves a little.
    scaled = force_closure(2.0 * points + [0.3, 0.1, -0.2], normals, mu)
    assert scaled.margin == pytest.approx(original.margin, rel=1e-9)
    assert transformed.margin == pytest.approx(original.margin, rel=0.1)


@pytest.mark.parametrize("tilt_deg", [60.0, 100.0])
def test_lp_test_agrees_with_the_wrench_by_wrench_route_across_friction(tilt_deg):
    """Fingers tilted away from antipodal, table below: closure appears at some μ; both routes agree everywhere."""
    tilt = np.radians(tilt_deg)
    points = np.array([[0.0, R, 0.0], [0.0, -R * np.cos(tilt), R * np.sin(tilt)], [0.0, 0.0, -R]])
    normals = -points / R
    verdicts = []
    for mu in (0.0, 0.05, 0.1, 0.2, 0.4, 0.8, 1.6):
        verdict = force_closure(points, normals, mu).force_closure
        assert verdict == resists_every_wrench(points, normals, mu, samples=10)
        verdicts.append(verdict)
    assert verdicts == sorted(verdicts)  # monotone in μ: cones only grow
    assert not verdicts[0] and verdicts[-1]


def test_algorithm_2_step_1_on_the_thesis_sphere():
    mesh = sphere_mesh(R, THESIS_SPHERE_RESOLUTION)
    surface = mesh.surface_nodes

    def nearest(point):
        return int(surface[np.argmin(np.linalg.norm(mesh.nodes[surface] - point, axis=1))])

    i, j = nearest([-0.00756, -0.0416, 0.0135]), nearest([-0.0110, 0.0529, 0.0141])
    centroids = mesh.nodes[mesh.surface].mean(axis=1)
    table = tuple(int(k) for k in mesh.surface[np.argmin(centroids[:, 2])])
    assert pickup_force_closure(mesh, (i, j), table, 0.8, 0.8).force_closure
    assert not pickup_force_closure(mesh, (i, j), table, 0.0, 0.0).force_closure
    with pytest.raises(ValueError, match="table_triangle"):
        pickup_force_closure(mesh, (i, j), (i, j, table[0]), 0.8, 0.8)
    interior = int(np.setdiff1d(np.arange(mesh.n_nodes), surface)[0])
    with pytest.raises(ValueError, match="finger_nodes"):
        pickup_force_closure(mesh, (i, interior), table, 0.8, 0.8)


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        (dict(friction=-0.1), "friction"),
        (dict(friction=float("nan")), "friction"),
        (dict(inward_normals=np.zeros((3, 3))), "inward_normals"),
        (dict(inward_normals=np.ones((2, 3))), "inward_normals"),
        (dict(points=np.ones((3, 2))), "points"),
        (dict(cone_edges=2), "cone_edges"),
    ],
)
def test_bad_arguments_are_named(kwargs, argument):
    points, normals, mu = triad(0.3)
    arguments = dict(points=points, inward_normals=normals, friction=mu) | kwargs
    with pytest.raises(ValueError, match=f"^{argument}"):
        force_closure(**arguments)
