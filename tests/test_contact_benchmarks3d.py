"""The 3D event engine against analytic contact mechanics: Hertz and Cattaneo–Mindlin (linear tetrahedra)."""

import numpy as np
import pytest

from solver.analytic3d import (
    cattaneo_stick_zones_3d,
    contact_modulus,
    dundurs_beta,
    hemisphere_on_plane,
    hertz_approach,
    hertz_contact_radius,
    hertz_load,
    hertz_peak_pressure,
    hertz_surface_deflection,
    indented_block,
    measure_hertz_3d,
    mindlin_stick_ratio,
    press,
)
from solver.contact.solid import slip_opposition
from solver.mesh3d import QualityBounds
from solver.tips3d import HemisphericalTip, Platen, TablePlane


def test_hertz_formulas_are_consistent():
    E_star, R, P = contact_modulus(1e6, 0.3), 0.01, 0.2
    a = hertz_contact_radius(P, R, E_star)
    assert hertz_load(a, R, E_star) == pytest.approx(P, rel=1e-12)
    assert hertz_approach(P, R, E_star) == pytest.approx(a**2 / R, rel=1e-12)
    # The pressure integrates to P, the surface deflection is continuous at r = a and equals δ at r = 0.
    r = np.linspace(0, a, 20001)
    p = hertz_peak_pressure(P, R, E_star) * np.sqrt(1 - (r / a) ** 2)
    assert np.trapezoid(2 * np.pi * r * p, r) == pytest.approx(P, rel=1e-4)
    assert hertz_surface_deflection(0.0, P, R, E_star) == pytest.approx(a**2 / R, rel=1e-12)
    inside, outside = hertz_surface_deflection(np.array([a * (1 - 1e-9), a * (1 + 1e-9)]), P, R, E_star)
    assert inside == pytest.approx(outside, rel=1e-6)
    # Inside the contact the deflection is the sphere's shape: δ − r²/(2R).
    assert hertz_surface_deflection(0.5 * a, P, R, E_star) == pytest.approx(a**2 / R - (0.5 * a) ** 2 / (2 * R), rel=1e-12)
    assert mindlin_stick_ratio(0.5) == pytest.approx(0.7937, abs=1e-4)
    assert dundurs_beta(0.5) == 0.0 and dundurs_beta(0.45) == pytest.approx(0.0909, abs=1e-4)


def test_set_ups_name_a_bad_argument():
    with pytest.raises(ValueError, match="contact_elements"):
        hemisphere_on_plane(0)
    with pytest.raises(ValueError, match="contact_ratio"):
        indented_block(3, contact_ratio=float("nan"))


def test_a_node_slides_on_the_sphere_in_any_direction():
    tip = HemisphericalTip(0.01)
    start = tip.project(np.array([0.3, -0.2, -1.0]))
    basis = tip.tangent_basis(start[None])[0]
    normal = start / np.linalg.norm(start)
    assert np.allclose(basis @ basis.T, np.eye(2), atol=1e-12) and np.allclose(basis @ normal, 0, atol=1e-12)
    coordinates = np.array([[2e-3, -1e-3]])
    position, derivative, normal_derivative = tip.slide(start[None], basis[None], coordinates)
    assert np.linalg.norm(position[0]) == pytest.approx(0.01, rel=1e-12)
    for j in range(2):
        step = np.zeros((1, 2))
        step[0, j] = 1e-7
        ahead = tip.slide(start[None], basis[None], coordinates + step)[0]
        behind = tip.slide(start[None], basis[None], coordinates - step)[0]
        assert np.allclose((ahead - behind)[0] / 2e-7, derivative[0, j], atol=1e-7)
        assert np.allclose(normal_derivative[0, j], derivative[0, j] / 0.01)
        assert derivative[0, j] @ position[0] == pytest.approx(0, abs=1e-15)  # tangent to the sphere
    at_onset = tip.slide(start[None], basis[None], np.zeros((1, 2)))[1][0]
    assert np.allclose(at_onset, basis, atol=1e-12)  # ξ is metres along t̂₁, t̂₂ at onset


def test_platen_is_the_table_turned():
    table, plate = TablePlane(), Platen((0.0, 0.0, -2.0))
    assert np.allclose(plate.unit_normal, [0, 0, -1]) and table.normal_vector == (0.0, 0.0, 1.0)
    points = np.array([[0.1, 0.2, 0.3], [0.0, -0.1, -0.2]])
    assert np.allclose(plate.gap(points), -table.gap(points))
    assert np.allclose(plate.entry_parameter(-points, np.tile([0, 0, 1.0], (2, 1))), [0.3, np.inf])  # below, rising
    assert np.allclose(table.tangent_basis(points[:1])[0], [[1, 0, 0], [0, 1, 0]])
    assert np.allclose(np.abs(plate.tangent_basis(points[:1])[0]), [[1, 0, 0], [0, 1, 0]])
    with pytest.raises(ValueError, match="normal_vector"):
        Platen((0.0, 0.0, 0.0))


# --------------------------------------------------------------------------- Hertz
@pytest.fixture(scope="module")
def sphere_series():
    """Elastic hemisphere (R = 10 mm, E = 1 MPa, ν = 0.3) on the frictionless table, a → 0.1R, 2–4 elements per a."""
    series = {}
    for k in (2, 3, 4):
        model = hemisphere_on_plane(k)
        run = press(model)
        series[k] = (model, run, measure_hertz_3d(model, run))
    return series


@pytest.fixture(scope="module")
def block_series():
    """Rigid frictionless fingertip (R = 10 mm) into a 30a × 30a × 15a bonded block (E = 1 MPa, ν = 0.3), a → 0.1R."""
    series = {}
    for k in (3, 4):
        model = indented_block(k)
        run = press(model)
        series[k] = (model, run, measure_hertz_3d(model, run))
    return series


def test_graded_meshes_meet_the_quality_bounds(sphere_series, block_series):
    bounds = QualityBounds()
    for model, _, _ in [*sphere_series.values(), *block_series.values()]:
        assert model.mesh.radius_edge_ratios().max() <= bounds.max_radius_edge_ratio
        assert model.mesh.dihedral_angles_deg().min() >= bounds.min_dihedral_deg
        # Locally refined: the elements at the contact are at least 5 times smaller than the largest.
        lengths = np.linalg.norm(model.mesh.nodes[model.mesh.surface] - model.mesh.nodes[np.roll(model.mesh.surface, 1, axis=1)], axis=2)
        near = (
            np.linalg.norm(model.mesh.nodes[model.mesh.surface].mean(axis=1) - model.mesh.nodes[model.center_node], axis=1)
            < model.target_radius
        )
        assert np.median(lengths[near]) < 1.25 * model.spacing and lengths.max() > 5 * model.spacing


@pytest.mark.parametrize("series", ["sphere_series", "block_series"])
def test_hertz_within_5_percent_and_one_element_on_the_refined_mesh(series, request):
    _, _, measured = request.getfixturevalue(series)[4]
    assert measured.contact_ratio <= 0.15  # small strain
    assert measured.events >= 20
    assert abs(measured.radius_error) < 0.05
    assert measured.radius_error_elements <= 1.0  # every contact edge within one element size
    assert abs(measured.pressure_error) < 0.05
    assert abs(measured.approach_error) < 0.05


@pytest.mark.parametrize("series", ["sphere_series", "block_series"])
def test_hertz_errors_decrease_under_refinement(series, request):
    levels = request.getfixturevalue(series)
    ks = sorted(levels)
    for name in ("radius_error", "pressure_error", "approach_error"):
        errors = [abs(getattr(levels[k][2], name)) for k in ks]
        assert all(later < earlier for earlier, later in zip(errors, errors[1:])), (name, errors)


@pytest.mark.parametrize("series", ["sphere_series", "block_series"])
def test_frictionless_contact_mechanics_at_every_frame(series, request):
    model, run, _ = request.getfixturevalue(series)[3]
    problem, shape = model.problem, model.problem.bodies[model.body].shape
    for frame in run.frames[1:]:
        mine = frame.body == model.body
        normals = shape.normal(frame.relative[mine])
        forces = frame.forces[mine]
        normal_forces = np.einsum("ij,ij->i", forces, normals)
        assert np.all(frame.slip_dofs[mine] == 2)  # every node on the frictionless body slides freely
        assert np.all(normal_forces >= -1e-12 * model.load(frame))
        assert np.abs(forces - normal_forces[:, None] * normals).max() <= 1e-8 * model.load(frame)
        assert np.abs(shape.gap(frame.relative[mine])).max() <= 1e-12 * model.radius  # on the body
        # No body load: the contact forces balance, force and moment (small displacements: about the rest positions).
        assert np.abs(frame.forces.sum(axis=0)).max() <= 1e-8 * model.load(frame)
        moments = np.cross(model.mesh.nodes[frame.nodes], frame.forces).sum(axis=0)
        assert np.abs(moments).max() <= 1e-8 * model.load(frame) * model.radius
        free = np.setdiff1d(problem.candidates, frame.nodes)
        for k, body in enumerate(problem.bodies):
            gaps = body.shape.gap(model.mesh.nodes[free] + frame.displacements[free] - frame.centers[k])
            assert gaps.min() >= -1e-9 * model.radius


# --------------------------------------------------------------------------- Cattaneo–Mindlin
@pytest.fixture(scope="module")
def cattaneo():
    """Block and tip as above at 4 elements per a, ν = 0.45 (Dundurs β = 0.09), μ = 0.5, preloaded by 3 P.

    With the exact circular cone, 3 elements per a leave the stick radius at Q = 0.75 μP 0.10 a
    short of Mindlin's (a stick zone about two elements across); 4 bring it to 0.04 a."""
    return cattaneo_stick_zones_3d(4, mu=0.5, nu=0.45)


def nearest_zone(run, target):
    return min(run.zones, key=lambda zone: abs(zone.tangential_ratio - target))


def test_mindlin_stick_radius_at_half_the_limit(cattaneo):
    zone = nearest_zone(cattaneo, 0.5)
    assert abs(zone.tangential_ratio - 0.5) < 0.05
    assert abs(zone.area_radius / zone.contact_radius - zone.expected) < 0.05  # c within 0.05 a


@pytest.mark.parametrize("target", [0.25, 0.75])
def test_mindlin_stick_radius_at_a_quarter_and_three_quarters(cattaneo, target):
    zone = nearest_zone(cattaneo, target)
    assert abs(zone.tangential_ratio - target) < 0.05
    assert abs(zone.area_radius / zone.contact_radius - zone.expected) < 0.1


def test_stick_zone_shrinks_monotonically_under_a_constant_normal_load(cattaneo):
    zones = cattaneo.zones
    assert len(zones) >= 15 and zones[-1].tangential_ratio > 0.75
    for earlier, later in zip(zones, zones[1:]):
        assert later.tangential_ratio >= earlier.tangential_ratio - 1e-9
        assert later.stick_nodes <= earlier.stick_nodes and later.area_radius < earlier.area_radius
    assert all(abs(zone.normal_load_ratio - 1) < 0.01 for zone in zones)  # P barely changes (β ≠ 0)
    assert all(abs(zone.offset) < 0.1 for zone in zones)  # nearly concentric


def tip_forces(cattaneo, frame):
    """Normal and tangential force magnitudes (m,) on the tip's contacts and their slip modes."""
    model, problem = cattaneo.model, cattaneo.tangential_problem
    mine = frame.body == model.body
    normals = problem.bodies[model.body].shape.normal(frame.relative[mine])
    f_n = np.einsum("ij,ij->i", frame.forces[mine], normals)
    f_t = np.linalg.norm(frame.forces[mine] - f_n[:, None] * normals, axis=1)
    return f_n, f_t, frame.slip_dofs[mine]


def tip_opposition(cattaneo, frame):
    """cos(−f_t, slip velocity) of the frictional sliders on the tip, in tip-contact order."""
    on_tip = frame.body[frame.slip_dofs == 1] == cattaneo.model.body
    return slip_opposition(cattaneo.tangential_problem, frame)[on_tip]


def test_coulomb_at_every_frame_of_the_tangential_phase(cattaneo):
    """The circular cone exactly: sticking tip contacts inside it, sliding ones on it to 1e-9 of the
    largest force, their friction opposite their slip velocity (maximum dissipation)."""
    mu = cattaneo.mu
    sliders = 0
    for frame in cattaneo.tangential.frames:
        f_n, f_t, modes = tip_forces(cattaneo, frame)
        sticking, sliding = modes == 0, modes == 1
        scale = f_n.max()
        assert np.all(f_n >= -1e-9 * scale)
        assert np.all(f_t[sticking] <= mu * f_n[sticking] + 1e-9 * scale)
        assert np.all(np.abs(f_t[sliding] - mu * f_n[sliding]) <= 1e-9 * scale)
        assert np.all(tip_opposition(cattaneo, frame) >= 1 - 1e-9)
        sliders += int(sliding.sum())
    assert sliders > 50
