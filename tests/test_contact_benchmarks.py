"""The event engine against analytic contact mechanics (plane stress, linear triangles)."""

import numpy as np
import pytest

from solver.analytic import cattaneo_stick_zones, measure_hertz, platen_block
from solver.contact.planar import advance


@pytest.fixture(scope="module")
def hertz_series():
    return {k: measure_hertz(k) for k in (4, 8, 16, 32)}


def test_hertz_half_width_and_peak_pressure_within_3_percent_at_16_elements(hertz_series):
    sixteen = hertz_series[16]
    assert abs(sixteen.half_width_error) < 0.03
    assert abs(sixteen.peak_pressure_error) < 0.03


def test_hertz_errors_decrease_under_refinement(hertz_series):
    b_errors = [abs(hertz_series[k].half_width_error) for k in (4, 8, 16, 32)]
    p_errors = [abs(hertz_series[k].peak_pressure_error) for k in (4, 8, 16, 32)]
    assert all(later < earlier for earlier, later in zip(b_errors, b_errors[1:]))
    assert all(later < earlier for earlier, later in zip(p_errors, p_errors[1:]))


@pytest.fixture(scope="module")
def stick_zones():
    return cattaneo_stick_zones(elements=16, mu=0.5)


@pytest.mark.parametrize("target", [0.25, 0.5, 0.75])
def test_cattaneo_mindlin_stick_zone_half_width(stick_zones, target):
    zone = min(stick_zones, key=lambda z: abs(z.tangential_ratio - target))
    assert abs(zone.tangential_ratio - target) < 0.05
    assert abs(zone.half_width - zone.expected) < 0.03  # both per b


def test_stick_zone_shrinks_monotonically_and_sits_toward_the_trailing_edge(stick_zones):
    ratios = [zone.tangential_ratio for zone in stick_zones]
    assert all(later >= earlier - 1e-12 for earlier, later in zip(ratios, ratios[1:]))
    for earlier, later in zip(stick_zones, stick_zones[1:]):
        assert later.stick_nodes <= earlier.stick_nodes
        assert later.half_width <= earlier.half_width + 1e-9
    loaded = [zone for zone in stick_zones if zone.tangential_ratio > 0.2]
    assert all(-0.3 < zone.offset < 0 for zone in loaded)  # the tip moves +x: trailing edge at −x
    assert all(abs(zone.normal_load_ratio - 1) < 0.01 for zone in stick_zones)  # P barely drops


def platen_force(mu):
    block = platen_block(mu)
    run = advance(block.problem, block.state, 1e-4, np.array([[0.0, -1.0], [0.0, 0.0], [0.0, 0.0]]))
    return -run.state.body_force(0)[1], block


def test_frictionless_platens_compress_uniformly():
    force, block = platen_force(0.0)
    strain = 1e-4 / block.height
    assert force == pytest.approx(1.0e5 * strain * block.width * 0.01, rel=1e-10)  # σ = Eε over the face


def test_rough_platen_force_lies_between_frictionless_and_bonded_and_grows_with_mu():
    frictionless, _ = platen_force(0.0)
    bonded, _ = platen_force(None)
    forces = [platen_force(mu)[0] for mu in (0.05, 0.1, 0.2, 0.4)]
    assert frictionless < forces[0]
    assert all(later > earlier for earlier, later in zip(forces, forces[1:]))
    assert forces[-1] <= bonded * (1 + 1e-12)
    assert bonded > 1.03 * frictionless  # the platens' restraint of the Poisson bulge is felt
