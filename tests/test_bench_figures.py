"""The documentation's validation and benchmark figures (`bench.figures`) from the committed bench output.

The physics each figure shows is checked on the JSON it is drawn from (bench/out/*.json, written by
`bench.bench_events --hertz --cattaneo 8 16 32`, `bench.bench_contact3d` and `bench.bench_pickup`),
not on pixels; the figures are regenerated into a temporary directory and must equal docs/assets/.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from bench.figures import (
    CATTANEO_TOLERANCE_2D,
    CATTANEO_TOLERANCE_3D,
    costs_per_event,
    hertz_series,
    observed_order,
    stick_zones_2d,
    stick_zones_3d,
    write_figures,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "bench" / "out"
ASSETS = ROOT / "docs" / "assets"
FIGURES = (
    "hertz_convergence.svg",
    "cattaneo_stick_zone_2d.svg",
    "cattaneo_stick_zone_3d.svg",
    "cost_per_event.svg",
    "cost_per_contact.svg",
)


def committed(name: str):
    path = DATA / name
    assert path.exists(), f"{path.relative_to(ROOT)} is missing: it is the committed output the figures are drawn from"
    return json.loads(path.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def events() -> dict:
    return committed("events.json")


@pytest.fixture(scope="module")
def contact3d() -> dict:
    return committed("contact3d.json")


@pytest.fixture(scope="module")
def pickup() -> list:
    return committed("pickup.json")


def test_every_figure_is_written_as_svg_and_equals_the_documented_one(tmp_path, events, contact3d, pickup):
    written = write_figures(DATA, tmp_path)
    assert sorted(path.name for path in written) == sorted(FIGURES)
    for path in written:
        root = ET.parse(path).getroot()
        assert root.tag == "{http://www.w3.org/2000/svg}svg"
        assert root.find("{http://www.w3.org/2000/svg}title").text
        assert len(root.findall(".//{http://www.w3.org/2000/svg}polyline")) >= 1
        drawn, documented = path.read_text(encoding="utf-8"), (ASSETS / path.name).read_text(encoding="utf-8")
        assert drawn == documented, f"docs/assets/{path.name} is stale: run python -m bench.figures"


def test_observed_order_recovers_a_power_law():
    ks = [2.0, 4.0, 8.0, 16.0]
    assert observed_order(ks, [0.3 * k**-1.5 for k in ks]) == pytest.approx(1.5, rel=1e-12)
    assert observed_order(ks, [-0.3 * k**-2 for k in ks]) == pytest.approx(2.0, rel=1e-12)  # the sign does not matter


def test_hertz_errors_decrease_under_refinement_at_an_order_above_one_half(events, contact3d):
    series = hertz_series(events, contact3d)
    assert set(series) == {"2d b", "2d p0", "3d sphere a", "3d sphere p0", "3d block a", "3d block p0"}
    for key, convergence in series.items():
        assert len(convergence.elements) >= 3, key
        assert list(convergence.elements) == sorted(convergence.elements), key
        assert convergence.order > 0.5, key
        assert abs(convergence.errors[-1]) < abs(convergence.errors[0]) / 3, key
    assert all(abs(convergence.errors[-1]) < 0.02 for convergence in series.values())  # the finest meshes: within 2 % of Hertz


def test_2d_stick_zones_lie_within_the_tolerance_of_cattaneo_mindlin(events):
    runs = stick_zones_2d(events)
    assert [run.elements for run in runs] == [8, 16, 32]
    for run in runs:
        assert len(run.ratios) >= 10 and max(run.ratios) > 0.8
        assert np.all(np.abs(run.deviations(up_to=0.75)) <= CATTANEO_TOLERANCE_2D)
        assert np.all(np.abs(run.deviations()) <= 1.15 * CATTANEO_TOLERANCE_2D)  # beyond 0.75: up to 0.033 b
        assert np.allclose(run.expected, np.sqrt(1 - np.asarray(run.ratios)))
        assert np.all(np.diff(run.measured) <= 1e-9)  # the stick zone only shrinks


def test_3d_stick_zones_lie_within_the_tolerance_of_cattaneo_mindlin(contact3d):
    runs = stick_zones_3d(contact3d)
    assert [run.elements for run in runs] == [3, 4, 6]
    for run in runs:
        assert np.allclose(run.expected, np.cbrt(1 - np.asarray(run.ratios)))
        assert np.all(np.diff(run.measured) < 1e-9)
        if run.elements < 4:
            continue  # at 3 elements per a the stick zone at 0.75 is about two elements across (documented: 0.10 a short)
        assert np.all(np.abs(run.deviations(up_to=0.75)) <= CATTANEO_TOLERANCE_3D)
        half = int(np.argmin(np.abs(np.asarray(run.ratios) - 0.5)))
        assert abs(run.measured[half] - run.expected[half]) <= 0.05


def test_cost_per_event_covers_both_engines_and_does_not_grow_with_past_events(events, contact3d, pickup):
    costs = costs_per_event(events, contact3d, pickup)
    assert {"2D Hertz press (cylinder on block)", "3D Hertz press, sphere on plane", "3D Hertz press, tip into block"} <= set(costs)
    assert all(cost.ms > 0 and cost.event_times > 0 for runs in costs.values() for cost in runs)
    for run in events["cost_per_event"]:
        first, *_, last = run["quarters_ms"]
        assert last < 1.5 * first, run["elements_per_half_width"]
