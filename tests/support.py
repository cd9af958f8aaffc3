"""Shared test data and helpers."""

import numpy as np
import pytest

FOAM = dict(E=2.0e5, nu=0.3, thickness=0.01)


def boundary_node_near(mesh, point) -> int:
    """The boundary node closest to `point` (metres)."""
    loop = mesh.boundary
    return int(loop[np.argmin(np.linalg.norm(mesh.nodes[loop] - np.asarray(point), axis=1))])


def cross2(a, b):
    """z-component of the cross product of 2D vectors (..., 2)."""
    a, b = np.asarray(a), np.asarray(b)
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def check_mechanics(problem, frame, tolerance=1e-8):
    """Equilibrium, Coulomb's law and non-penetration of one frame."""
    rest = problem.rest
    forces = frame.forces
    scale = np.abs(forces).max()
    assert np.abs(forces.sum(axis=0)).max() <= tolerance * scale
    assert abs(cross2(rest[frame.nodes], forces).sum()) <= tolerance * scale * np.abs(rest).max()
    for t, node in enumerate(frame.nodes):
        finger = problem.bodies[frame.body[t]]
        tip = finger.shape
        relative = frame.relative[t]
        assert abs(tip.gap(relative[None])[0]) < 1e-12  # contact nodes lie on the tip surface
        np.testing.assert_allclose(rest[node] + frame.displacements[node], frame.centers[frame.body[t]] + relative, atol=1e-15)
        normal, tangent = tip.normal(tip.coordinate(relative)), tip.tangent(tip.coordinate(relative))
        f_n, f_t = forces[t] @ normal, forces[t] @ tangent
        assert f_n >= -1e-9 * scale  # compressive
        if frame.sliding[t]:  # on the cone, opposing the slip
            assert f_t == pytest.approx(-frame.slip_sign[t] * finger.mu * f_n, abs=1e-9 * scale)
        else:
            assert abs(f_t) <= finger.mu * f_n + 1e-9 * scale
    free = np.setdiff1d(problem.boundary, frame.nodes)
    points = rest[free] + frame.displacements[free]
    for k, finger in enumerate(problem.bodies):
        assert finger.shape.gap(points - frame.centers[k]).min() > -1e-12


def oblique_push(length: float = 0.006):
    """F1 pushes obliquely, (1, 0.15) per unit ρ, into an elliptical sheet (μ = 0.1) while F2 holds:
    (problem, run, velocities) with sticking and sliding contacts."""
    from solver.contact.engine import Body
    from solver.contact.planar import advance, initial_state
    from solver.contact.planar_state import ContactProblem
    from solver.fem import plane_stress_stiffness
    from solver.grasp import touching_center
    from solver.mesh import ellipse_mesh
    from solver.reduced import ContactReduction
    from solver.tips import CircularTip

    mesh = ellipse_mesh((0.05, 0.04), 0.004)
    red = ContactReduction(plane_stress_stiffness(mesh.nodes, mesh.triangles, **FOAM), mesh.nodes)
    fingers = (Body("F1", CircularTip(0.02), 0.1), Body("F2", CircularTip(0.02), 0.1))
    problem = ContactProblem(red, mesh.boundary, fingers)
    i, j = boundary_node_near(mesh, (-0.05, 0.0)), boundary_node_near(mesh, (0.05, 0.0))
    centers = np.array([touching_center(mesh.nodes, mesh.boundary, n, 0.02) for n in (i, j)])
    velocities = np.array([[1.0, 0.15], [0.0, 0.0]])
    return problem, advance(problem, initial_state(problem, centers, [[i], [j]]), length, velocities), velocities
