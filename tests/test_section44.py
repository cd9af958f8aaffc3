"""Thesis §4.4 (issue 13, item 7): why the bundled example's adversary slips at once, and a
configuration that resists A's full push with events of several types.

Pinned physically, at two mesh refinements (edge 2.6 and 1.8 mm), through the scenario pipeline:

- A's push â = (0.0024, 0.0044) makes 28° with A's inward normal at the printed placement (a corner
  of the 48-vertex outline), outside A's friction cone (atan 0.4 = 21.8°). Glued to its tip, A's
  force over the first, stick-only interval (where it grows affinely from zero) has f_t/f_n > μ,
  so A with μ = 0.4 slides from a = 0: the bundled run's "A slips" is reached at once, not after
  0.54 mm (the engine only checks after its next event).
- With A's first contact where its normal is 21° from â, glued A's ratio is below μ and A sticks
  at first; but the printed pre-squeeze (2.1 mm) cannot hold F2: A's push unloads F2 until all its
  contacts slide (on their cone) before half the push.
- With A there and the pre-squeeze 4× deeper, A completes its 5.01 mm push and the resistance has
  events of at least three types; the tips do not overlap and every contact lies on the front half
  of its tip (semicircular tips as in the thesis behave the same).

The study behind this is bench/study_section44.py.
"""

from __future__ import annotations

import copy
import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from app.scenario import parse_scenario
from app.solve import solve_scenario
from solver.grasp import outward_normal

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "resist_convex_printed.json"
MU = 0.4
PRINTED_CORNER = (-0.04425, -0.02235)  # the outline vertex the printed A point snaps to on the example's mesh
IN_CONE_POINT = (-0.04054, -0.02733)  # a boundary node whose inward normal is 21.1° from â
MESHES = (0.0026, 0.0018)


@cache
def solved(edge_length: float, a_point: tuple[float, float], squeeze_scale: float = 1.0, a_mu: float = MU) -> dict:
    document = json.loads(EXAMPLE.read_text())
    document["object"]["edge_length"] = edge_length
    document["fingers"]["A"] = {"point": list(a_point), "tip_radius": 0.02, "mu": a_mu}
    document["squeeze"]["F1"] = [squeeze_scale * v for v in document["squeeze"]["F1"]]
    return solve_scenario(parse_scenario(copy.deepcopy(document)))


def glued(edge_length, a_point, squeeze_scale=1.0):
    return solved(edge_length, a_point, squeeze_scale, a_mu=1e6)


def axis(result: dict, name: str) -> np.ndarray:
    """Inward unit normal (tip axis) at the finger's first contact node."""
    mesh = result["mesh"]
    return -outward_normal(np.array(mesh["nodes"]), np.array(mesh["boundary"]), result["fingers"][name]["node"])


PUSH = np.array([0.0024, 0.0044])  # A's translation a, m


def frames(result: dict) -> list[dict]:
    return [f for f in result["frames"] if f["phase"] == "resistance"]


def events(result: dict) -> list[dict]:
    return [e for e in result["events"] if e["phase"] == "resistance"]


def first_interval_ratio(result: dict) -> float:
    """f_t/f_n of A's force (on A's tip axis) at the end of the first resistance interval with A
    loaded; A sticks there, so its force grew affinely from zero and the ratio held all along."""
    n = axis(result, "A")
    t = np.array([-n[1], n[0]])
    for frame in frames(result):
        force = np.array(frame["fingers"]["A"]["force"])
        if frame["parameter"] > 0 and np.linalg.norm(force) > 0:
            return float((force @ t) / (force @ n))
    raise AssertionError("A never loaded")


def contact_ratios(result: dict, frame: dict, name: str) -> list[tuple[str, float]]:
    """(mode, |f_t|/f_n) of each contact of `name`, on the tip normal at the node."""
    nodes = np.array(result["mesh"]["nodes"])
    finger = frame["fingers"][name]
    center = np.array(finger["position"])
    rows = []
    for contact in finger["contacts"]:
        point = nodes[contact["node"]] + np.array(frame["displacements"][contact["node"]])
        normal = (point - center) / np.linalg.norm(point - center)
        force = np.array(contact["force"])
        rows.append((contact["mode"], abs(force @ np.array([-normal[1], normal[0]])) / (force @ normal)))
    return rows


def angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))))


@pytest.mark.parametrize("edge_length", MESHES)
def test_at_the_printed_placement_the_adversary_slides_from_the_start(edge_length):
    result = solved(edge_length, PRINTED_CORNER)
    cone = np.degrees(np.arctan(MU))
    assert angle_deg(PUSH, axis(result, "A")) > cone + 5.0  # â lies outside A's cone
    assert abs(first_interval_ratio(glued(edge_length, PRINTED_CORNER))) > 1.1 * MU  # sticking would need more than μ
    first = events(result)[0]
    assert (first["type"], first["finger"], first["parameter"]) == ("C", "A", 0.0)  # so A slips at a = 0
    start = frames(result)[1]
    assert start["parameter"] == 0.0 and all(c["mode"] == "slide" for c in start["fingers"]["A"]["contacts"])
    assert result["status"] == "resisted" and result["reason"] == "A slips"
    # wherever A is loaded, its sliding force sits on its cone (tangential/normal ratio μ)
    for frame in (f for f in frames(result) if f["parameter"] > 0):
        assert all(mode == "slide" and ratio == pytest.approx(MU, rel=1e-6) for mode, ratio in contact_ratios(result, frame, "A"))


@pytest.mark.parametrize("edge_length", MESHES)
def test_in_cone_the_adversary_sticks_but_the_printed_squeeze_cannot_hold_f2(edge_length):
    result = solved(edge_length, IN_CONE_POINT)
    assert angle_deg(PUSH, axis(result, "A")) < np.degrees(np.arctan(MU))  # â inside A's cone
    assert abs(first_interval_ratio(glued(edge_length, IN_CONE_POINT))) < 0.9 * MU
    slides = [e["parameter"] for e in events(result) if e["type"] == "C" and e["finger"] == "A"]
    assert not slides or slides[0] > 0.1 * np.linalg.norm(PUSH)  # A sticks at first
    assert result["status"] == "failed" and result["reason"] == "all contacts of F2 slide"
    end = frames(result)[-1]
    assert end["parameter"] < 0.5 * np.linalg.norm(PUSH)
    # F2, unloaded by A's push, reached its cone: every one of its contacts slides with |f_t| = μ f_n
    assert all(mode == "slide" and ratio == pytest.approx(MU, rel=1e-6) for mode, ratio in contact_ratios(result, end, "F2"))
    force = result["force_along_translation"]["F2"]
    assert abs(force["end"]) < 0.5 * abs(force["start"])


@pytest.mark.parametrize("edge_length", MESHES)
def test_a_deeper_presqueeze_resists_the_full_push_with_events_of_several_types(edge_length):
    result = solved(edge_length, IN_CONE_POINT, squeeze_scale=4.0)
    assert result["status"] == "resisted" and result["reason"] == "A completed its translation"
    assert frames(result)[-1]["parameter"] == pytest.approx(np.linalg.norm(PUSH), rel=1e-12)
    counts = result["counts"]
    assert sum(counts[kind] > 0 for kind in "ABCD") >= 3, counts
    assert counts["A"] >= 3  # A's contact grows as in the thesis (A 7, B 0, C 3, D 2)
    for frame in frames(result):  # A never slips as a whole, F1 and F2 never do
        for name in ("F1", "F2", "A"):
            contacts = frame["fingers"][name]["contacts"]
            assert contacts and not all(c["mode"] == "slide" for c in contacts)
    # Table 4.1's signs: F1 loaded by A, F2 pulling and unloading
    force = result["force_along_translation"]
    assert 0 < force["F1"]["start"] < force["F1"]["end"]
    assert force["F2"]["start"] < force["F2"]["end"] < 0
    # real tips: A's and F2's discs (radius 0.02) stay apart, and every contact is on a tip's front half
    for frame in (frames(result)[0], frames(result)[-1]):
        gap = np.linalg.norm(np.subtract(frame["fingers"]["A"]["position"], frame["fingers"]["F2"]["position"]))
        assert gap > 0.04
    nodes = np.array(result["mesh"]["nodes"])
    for frame in result["frames"]:
        for name, finger in frame["fingers"].items():
            for contact in finger["contacts"]:
                point = nodes[contact["node"]] + np.array(frame["displacements"][contact["node"]])
                assert angle_deg(point - np.array(finger["position"]), axis(result, name)) < 60.0
