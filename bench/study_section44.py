"""Thesis §4.4 investigated to the end (issue 13, item 7).

The printed configuration (`examples/resist_convex_printed.json`) ends `resisted` because the adversary A slips
at once. This study measures why, explanation by explanation, through the library API only
(`app.solve.solve_scenario` on modified scenario documents):

1. **A's force angle against its friction cone along the push** (figure `a_force_angle.svg`): the
   angle of A's total force from A's tip axis (the inward normal at its first contact), for the
   printed example with μ = 0.4, for the same A glued to its tip (the force A would need to stick),
   and for the reproduced configuration; F2's angle in `f2_force_angle.svg`.
2. **The explanations one by one** (table `explanations`): mesh size (edge 2.6, 1.8, 1.3 mm), ν,
   pre-squeeze depth, a smooth outline instead of the 48-vertex polygon, semicircular tips (the
   contact arc's extent from the tip axis, and whether half-discs overlap), each for A at the
   printed point and for A at a point whose normal is inside the cone.
3. **A's placement** (table `placements`, figure `placement_sweep.svg`): every boundary node of the
   lower-left arc, at the printed and at a 4× pre-squeeze; then lines F1–F2 parallel to the printed
   squeeze direction, offset sideways, at the printed squeeze.
4. **The reproduction**: A moved to the in-cone point and the pre-squeeze deepened; the smallest
   deepening that lets A complete its push (bisection); the same run at four mesh sizes.

States along the push are the end states of the same scenario with A's translation shortened
(Algorithm 1 is causal: the state at distance s of the full push is the end of a push of length s);
the study checks that the shortened runs' events are a prefix of the full run's.

    .venv/bin/python -m bench.study_section44 [--out bench/out/section44] [--quick]

Writes `results.json` (every number), `tables.md` (the tables) and the SVG figures under --out.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np

from app.scenario import ScenarioError, parse_scenario
from app.solve import build_mesh, solve_scenario
from solver.grasp import outward_normal

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "resist_convex_printed.json"
MU = 0.4
CONE_DEG = math.degrees(math.atan(MU))  # 21.80°
GLUED_MU = 1.0e6  # "glued" A: μ so large that no C event can occur (the scenario refuses inf)
TYPES = "ABCD"
FORCE_FLOOR = 1e-9  # N: forces below this are round-off (the example's forces are 0.1–20 N)

# The outline of the example (its description): x = 0.0511 cos t, y = 0.0471 sin t (1 + 0.059 cos t).
SEMI_X, SEMI_Y, EGG = 0.0511, 0.0471, 0.059

# The in-cone placement of A used throughout: the boundary node of the 2.6 mm mesh whose inward
# normal is 21.1° from â (node 87; the printed point snaps to node 84, 28.1° from â).
IN_CONE_POINT = (-0.04054, -0.02733)
REPRODUCTION_SCALE = 4.0  # pre-squeeze depth, × the printed (0.00068, 0.002)
MESHES = (0.0026, 0.0018, 0.0013, 0.0009)


# --------------------------------------------------------------------------- scenarios


def load_example() -> dict:
    return json.loads(EXAMPLE.read_text())


def outline(vertices: int) -> list[list[float]]:
    t = np.linspace(0.0, 2.0 * np.pi, vertices, endpoint=False)
    x, y = SEMI_X * np.cos(t), SEMI_Y * np.sin(t) * (1.0 + EGG * np.cos(t))
    return np.round(np.column_stack([x, y]), 6).tolist()


def variant(
    base: dict,
    *,
    edge_length: float | None = None,
    nu: float | None = None,
    squeeze_scale: float = 1.0,
    a_point=None,
    a_node: int | None = None,
    a_mu: float | None = None,
    f1_point=None,
    f2_point=None,
    vertices: int | None = None,
    push_scale: float = 1.0,
    object_scale: float = 1.0,
) -> dict:
    """A copy of the scenario document `base` with the given changes. object_scale enlarges the
    outline, its mesh size and the finger points (not the tips, the squeeze or the push)."""
    doc = copy.deepcopy(base)
    if edge_length is not None:
        doc["object"]["edge_length"] = edge_length
    if vertices is not None:
        doc["object"]["vertices"] = outline(vertices)
    if nu is not None:
        doc["material"]["nu"] = nu
    doc["squeeze"]["F1"] = [squeeze_scale * v for v in base["squeeze"]["F1"]]
    doc["squeeze"]["F2"] = [squeeze_scale * v for v in base["squeeze"]["F2"]]
    finger_a = doc["fingers"]["A"]
    if a_point is not None:
        finger_a.pop("node", None)
        finger_a["point"] = [float(a_point[0]), float(a_point[1])]
    if a_node is not None:
        finger_a.pop("point", None)
        finger_a["node"] = int(a_node)
    if a_mu is not None:
        finger_a["mu"] = a_mu
    if f1_point is not None:
        doc["fingers"]["F1"] = {**doc["fingers"]["F1"], "point": [float(v) for v in f1_point]}
    if f2_point is not None:
        doc["fingers"]["F2"] = {**doc["fingers"]["F2"], "point": [float(v) for v in f2_point]}
    doc["adversary"]["translation"] = [push_scale * v for v in base["adversary"]["translation"]]
    if object_scale != 1.0:
        doc["object"]["vertices"] = [[object_scale * x, object_scale * y] for x, y in doc["object"]["vertices"]]
        doc["object"]["edge_length"] *= object_scale
        for name in ("F1", "F2", "A"):
            if "point" in doc["fingers"][name]:
                doc["fingers"][name]["point"] = [object_scale * v for v in doc["fingers"][name]["point"]]
    return doc


def solve(doc: dict) -> dict:
    return solve_scenario(parse_scenario(doc))


# --------------------------------------------------------------------------- measurements


def push_vector(doc: dict) -> np.ndarray:
    return np.array(doc["adversary"]["translation"], dtype=float)


def tip_axis(result: dict, name: str) -> np.ndarray:
    """Unit inward normal (tip → object) at the finger's first contact node, on the undeformed mesh."""
    nodes = np.array(result["mesh"]["nodes"])
    boundary = np.array(result["mesh"]["boundary"])
    return -outward_normal(nodes, boundary, result["fingers"][name]["node"])


def signed_angle(vector: np.ndarray, axis: np.ndarray) -> float:
    """Angle (degrees) of `vector` from `axis`, counter-clockwise positive."""
    return math.degrees(math.atan2(axis[0] * vector[1] - axis[1] * vector[0], axis @ vector))


def normal_angle_to_push(result: dict, doc: dict) -> float:
    """Angle (degrees) between A's push â and A's inward normal: |it| > atan μ puts â outside A's cone."""
    return signed_angle(push_vector(doc), tip_axis(result, "A"))


def finger_force_angle(result: dict, frame: dict, name: str) -> float | None:
    force = np.array(frame["fingers"][name]["force"])
    if np.linalg.norm(force) < FORCE_FLOOR:  # an unloaded finger (round-off) has no direction
        return None
    return signed_angle(force, tip_axis(result, name))


def contact_geometry(result: dict, frame: dict, name: str):
    """Per contact node of `name` in `frame`: (node, mode, f_t/f_n on its own tip normal, polar angle from the tip axis, °)."""
    nodes = np.array(result["mesh"]["nodes"])
    finger = frame["fingers"][name]
    center = np.array(finger["position"])
    axis = tip_axis(result, name)
    rows = []
    for contact in finger["contacts"]:
        node = contact["node"]
        point = nodes[node] + np.array(frame["displacements"][node])
        normal = (point - center) / np.linalg.norm(point - center)
        tangent = np.array([-normal[1], normal[0]])
        force = np.array(contact["force"])
        f_n = force @ normal
        ratio = (force @ tangent) / f_n if f_n > FORCE_FLOOR else None
        rows.append((node, contact["mode"], ratio, signed_angle(normal, axis)))
    return rows


def resistance_frames(result: dict) -> list[dict]:
    return [frame for frame in result["frames"] if frame["phase"] == "resistance"]


def resistance_events(result: dict) -> list[dict]:
    return [event for event in result["events"] if event["phase"] == "resistance"]


def half_disc(center: np.ndarray, axis: np.ndarray, radius: float, points: int = 96) -> np.ndarray:
    """Convex polygon of a semicircular tip: the half-disc of `radius` on the object's side of its centre."""
    base = math.atan2(axis[1], axis[0])
    angles = np.linspace(base - math.pi / 2, base + math.pi / 2, points)
    return center + radius * np.column_stack([np.cos(angles), np.sin(angles)])


def convex_overlap(p: np.ndarray, q: np.ndarray) -> bool:
    """True when the convex polygons p and q (k, 2) share interior (separating-axis test)."""
    for polygon in (p, q):
        edges = np.roll(polygon, -1, axis=0) - polygon
        for edge in edges:
            if np.linalg.norm(edge) == 0:
                continue
            normal = np.array([-edge[1], edge[0]])
            a, b = p @ normal, q @ normal
            if a.max() <= b.min() + 1e-12 * abs(b.min()) or b.max() <= a.min() + 1e-12 * abs(a.min()):
                return False
    return True


def tip_clearance(result: dict, other: str = "F2") -> dict:
    """A's tip against `other`'s: centre distance at the start and end of the resistance (m), and
    whether full discs / semicircular tips overlap there."""
    out = {}
    radius_a = result["fingers"]["A"]["tip_radius"]
    radius_o = result["fingers"][other]["tip_radius"]
    axis_a, axis_o = tip_axis(result, "A"), tip_axis(result, other)
    frames = resistance_frames(result)
    for label, frame in (("start", frames[0]), ("end", frames[-1])):
        center_a = np.array(frame["fingers"]["A"]["position"])
        center_o = np.array(frame["fingers"][other]["position"])
        distance = float(np.linalg.norm(center_a - center_o))
        out[f"distance_{label}_mm"] = 1000 * distance
        out[f"discs_overlap_{label}"] = distance < radius_a + radius_o
        out[f"half_discs_overlap_{label}"] = convex_overlap(half_disc(center_a, axis_a, radius_a), half_disc(center_o, axis_o, radius_o))
    return out


def max_contact_arc(result: dict) -> float:
    """Largest |polar angle| (°) of any contact node from its tip's axis, over every frame of both phases.

    Below 90° every contact lies on the front half of the circle: a semicircular tip (the thesis')
    and the engine's full circle then give identical mechanics."""
    largest = 0.0
    for frame in result["frames"]:
        for name in frame["fingers"]:
            for _, _, _, angle in contact_geometry(result, frame, name):
                largest = max(largest, abs(angle))
    return largest


def summarize(result: dict, doc: dict) -> dict:
    """The numbers of one run: outcome, events by type, where A first slides, Table 4.1 analogue."""
    length = float(np.linalg.norm(push_vector(doc)))
    events = resistance_events(result)
    counts = Counter(event["type"] for event in events)
    phase = result["phases"].get("resistance")
    travelled = phase["parameter_range"][1] if phase else 0.0
    a_slide = [event["parameter"] for event in events if event["type"] == "C" and event["finger"] == "A"]
    a_sliding_all = None
    for frame in resistance_frames(result):
        contacts = frame["fingers"]["A"]["contacts"]
        if contacts and all(c["mode"] == "slide" for c in contacts):
            a_sliding_all = frame["parameter"]
            break
    force = result.get("force_along_translation", {})
    return {
        "status": result["status"],
        "reason": result["reason"],
        "nodes": len(result["mesh"]["nodes"]),
        "A_node": result["fingers"]["A"]["node"],
        "normal_angle_to_push_deg": normal_angle_to_push(result, doc),
        "travelled_mm": 1000 * travelled,
        "fraction_of_push": travelled / length,
        "completed": result["reason"] == "A completed its translation",
        "counts": {kind: counts.get(kind, 0) for kind in TYPES},
        "event_types": sum(1 for kind in TYPES if counts.get(kind, 0) > 0),
        "A_first_slide_mm": None if not a_slide else 1000 * a_slide[0],
        "A_all_sliding_from_mm": None if a_sliding_all is None else 1000 * a_sliding_all,
        "force_along_translation": {name: force[name] for name in ("F1", "F2") if name in force},
        "work": {name: result["work"][name] for name in ("F1", "F2")} if "work" in result else None,
        "translations_mm": {name: [1000 * v for v in phase["translations"][name]] for name in ("F1", "F2")} if phase else None,
        "max_contact_arc_deg": max_contact_arc(result),
        **tip_clearance(result),
    }


def attempt(doc: dict) -> dict:
    """summarize(solve(doc)), or {"refused": message} for a scenario the application refuses
    (A placed on a node a grasping finger already touches, a tip overlapping the object)."""
    try:
        return summarize(solve(doc), doc)
    except ScenarioError as error:
        return {"refused": str(error)}


def stick_trial(doc: dict) -> dict:
    """A glued to its tip: the ratio f_t/f_n of A's force over the first, stick-only interval of the
    resistance, where A's force grows affinely from zero, so the ratio is exact and constant there.
    Above μ, A cannot stick for any distance: it slides from a = 0."""
    glued = copy.deepcopy(doc)
    glued["fingers"]["A"]["mu"] = GLUED_MU
    try:
        result = solve(glued)
    except ScenarioError as error:
        return {"ratio": None, "angle_deg": None, "up_to_mm": None, "refused": str(error)}
    axis = tip_axis(result, "A")
    tangent = np.array([-axis[1], axis[0]])
    for frame in resistance_frames(result):
        contacts = frame["fingers"]["A"]["contacts"]
        force = np.array(contacts[0]["force"]) if contacts else np.zeros(2)
        if frame["parameter"] > 0 and np.linalg.norm(force) > FORCE_FLOOR:
            return {
                "ratio": float((force @ tangent) / (force @ axis)),
                "angle_deg": signed_angle(force, axis),
                "up_to_mm": 1000 * frame["parameter"],
            }
    return {"ratio": None, "angle_deg": None, "up_to_mm": None}


def along_push(doc: dict, samples: int, names=("A", "F2")) -> dict:
    """Force angles of `names` from their tip axes along the push: the full run's frames plus the
    end states of the same push shortened to k/samples of its length. Also checks that every
    shortened run's resistance events are a prefix of the full run's (same type, finger, node;
    parameter within 1e-9 of the push)."""
    full = solve(doc)
    length = float(np.linalg.norm(push_vector(doc)))
    reference = [(e["type"], e["finger"], e["node"], e["parameter"]) for e in resistance_events(full)]
    points = {name: [] for name in names}
    ratios = {name: [] for name in names}
    worst_prefix = 0.0
    prefix_ok = True
    runs = [full]
    end = full["phases"]["resistance"]["parameter_range"][1]
    for k in range(1, samples):
        s = k / samples
        if s * length >= end:
            break
        shortened = solve(_shortened(doc, s))
        mine = [(e["type"], e["finger"], e["node"], e["parameter"]) for e in resistance_events(shortened)]
        for ours, theirs in zip(mine, reference):
            if ours[:3] != theirs[:3]:
                prefix_ok = False
            worst_prefix = max(worst_prefix, abs(ours[3] - theirs[3]) / length)
        if len(mine) > len(reference):
            prefix_ok = False
        runs.append(shortened)
    for run in runs:
        for frame in resistance_frames(run):
            for name in names:
                angle = finger_force_angle(run, frame, name)
                if angle is not None:
                    points[name].append((frame["parameter"] / length, angle))
                rows = [r for r in contact_geometry(run, frame, name) if r[2] is not None and r[1] == "stick"]
                if rows:
                    ratios[name].append((frame["parameter"] / length, max(abs(r[2]) for r in rows)))
    for name in names:
        points[name] = sorted({(round(s, 12), a) for s, a in points[name]})
        ratios[name] = sorted({(round(s, 12), r) for s, r in ratios[name]})
    return {
        "summary": summarize(full, doc),
        "angle_deg": points,
        "max_sticking_ratio": ratios,
        "shortened_runs": len(runs) - 1,
        "events_prefix_consistent": prefix_ok,
        "worst_event_parameter_difference_per_push": worst_prefix,
    }


def _shortened(doc: dict, fraction: float) -> dict:
    shorter = copy.deepcopy(doc)
    shorter["adversary"]["translation"] = [fraction * v for v in doc["adversary"]["translation"]]
    return shorter


def line_points(offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the line parallel to the printed squeeze direction (0.00068, 0.002), `offset` metres to
    its left of the origin, crosses the outline: (upper, lower) points."""
    u = np.array([0.00068, 0.002]) / np.linalg.norm([0.00068, 0.002])
    w = np.array([-u[1], u[0]])
    t = np.linspace(0.0, 2.0 * np.pi, 20001)
    curve = np.column_stack([SEMI_X * np.cos(t), SEMI_Y * np.sin(t) * (1.0 + EGG * np.cos(t))])
    side = curve @ w - offset
    crossing = np.flatnonzero(np.sign(side[:-1]) != np.sign(side[1:]))
    points = curve[crossing]
    along = points @ u
    return points[np.argmax(along)], points[np.argmin(along)]


# --------------------------------------------------------------------------- SVG (no plotting library)


class Plot:
    """A minimal line/scatter chart written as SVG by hand (matplotlib is not a dependency)."""

    def __init__(self, title, xlabel, ylabel, xlim, ylim, width=760, height=440):
        self.title, self.xlabel, self.ylabel = title, xlabel, ylabel
        self.xlim, self.ylim = xlim, ylim
        self.width, self.height = width, height
        self.left, self.right, self.top, self.bottom = 70, 220, 40, 55
        self.items: list[str] = []
        self.legend: list[tuple[str, str, str]] = []

    def x(self, value):
        span = self.width - self.left - self.right
        return self.left + (value - self.xlim[0]) / (self.xlim[1] - self.xlim[0]) * span

    def y(self, value):
        span = self.height - self.top - self.bottom
        return self.height - self.bottom - (value - self.ylim[0]) / (self.ylim[1] - self.ylim[0]) * span

    def band(self, y0, y1, color, label):
        x0, x1 = self.x(self.xlim[0]), self.x(self.xlim[1])
        top, bottom = self.y(min(y1, self.ylim[1])), self.y(max(y0, self.ylim[0]))
        self.items.append(
            f'<rect x="{x0:.1f}" y="{top:.1f}" width="{x1 - x0:.1f}" height="{bottom - top:.1f}" fill="{color}" opacity="0.35"/>'
        )
        self.legend.append(("band", color, label))

    def xband(self, x0, x1, color, label):
        left, right = self.x(max(x0, self.xlim[0])), self.x(min(x1, self.xlim[1]))
        top, bottom = self.y(self.ylim[1]), self.y(self.ylim[0])
        self.items.append(
            f'<rect x="{left:.1f}" y="{top:.1f}" width="{right - left:.1f}" height="{bottom - top:.1f}" fill="{color}" opacity="0.35"/>'
        )
        self.legend.append(("band", color, label))

    def hline(self, value, color, label=None, dash="6,4"):
        self.items.append(
            f'<line x1="{self.x(self.xlim[0]):.1f}" y1="{self.y(value):.1f}" x2="{self.x(self.xlim[1]):.1f}" '
            f'y2="{self.y(value):.1f}" stroke="{color}" stroke-width="1.5" stroke-dasharray="{dash}"/>'
        )
        if label:
            self.legend.append(("dash", color, label))

    def vline(self, value, color, label=None, dash="2,3"):
        self.items.append(
            f'<line x1="{self.x(value):.1f}" y1="{self.y(self.ylim[0]):.1f}" x2="{self.x(value):.1f}" '
            f'y2="{self.y(self.ylim[1]):.1f}" stroke="{color}" stroke-width="1.2" stroke-dasharray="{dash}"/>'
        )
        if label:
            self.legend.append(("dash", color, label))

    def line(self, points, color, label, markers=True):
        points = [(px, py) for px, py in points if self.ylim[0] <= py <= self.ylim[1]]
        if not points:
            return
        path = " ".join(f"{self.x(px):.1f},{self.y(py):.1f}" for px, py in points)
        self.items.append(f'<polyline points="{path}" fill="none" stroke="{color}" stroke-width="2"/>')
        if markers:
            for px, py in points:
                self.items.append(f'<circle cx="{self.x(px):.1f}" cy="{self.y(py):.1f}" r="2.2" fill="{color}"/>')
        self.legend.append(("line", color, label))

    def scatter(self, points, color, label, shape="circle"):
        for px, py in points:
            if not (self.ylim[0] <= py <= self.ylim[1] and self.xlim[0] <= px <= self.xlim[1]):
                continue
            cx, cy = self.x(px), self.y(py)
            if shape == "circle":
                self.items.append(f'<circle cx="{cx:.1f}" cy="{cy:.1f}" r="4" fill="none" stroke="{color}" stroke-width="1.8"/>')
            else:
                self.items.append(f'<rect x="{cx - 3.5:.1f}" y="{cy - 3.5:.1f}" width="7" height="7" fill="{color}"/>')
        self.legend.append((shape, color, label))

    def svg(self) -> str:
        w, h = self.width, self.height
        out = [
            (
                f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
                'font-family="DejaVu Sans, Arial, sans-serif" font-size="12">'
            ),
            f'<rect width="{w}" height="{h}" fill="white"/>',
            f'<text x="{self.left}" y="22" font-size="14" font-weight="bold">{_escape(self.title)}</text>',
        ]
        x0, x1 = self.x(self.xlim[0]), self.x(self.xlim[1])
        y0, y1 = self.y(self.ylim[0]), self.y(self.ylim[1])
        for value in _ticks(*self.xlim):
            out.append(f'<line x1="{self.x(value):.1f}" y1="{y0:.1f}" x2="{self.x(value):.1f}" y2="{y1:.1f}" stroke="#e6e6e6"/>')
            out.append(f'<text x="{self.x(value):.1f}" y="{y0 + 16:.1f}" text-anchor="middle">{_fmt(value)}</text>')
        for value in _ticks(*self.ylim):
            out.append(f'<line x1="{x0:.1f}" y1="{self.y(value):.1f}" x2="{x1:.1f}" y2="{self.y(value):.1f}" stroke="#e6e6e6"/>')
            out.append(f'<text x="{x0 - 6:.1f}" y="{self.y(value) + 4:.1f}" text-anchor="end">{_fmt(value)}</text>')
        out.extend(self.items)
        out.append(f'<rect x="{x0:.1f}" y="{y1:.1f}" width="{x1 - x0:.1f}" height="{y0 - y1:.1f}" fill="none" stroke="black"/>')
        out.append(f'<text x="{(x0 + x1) / 2:.1f}" y="{h - 14}" text-anchor="middle">{_escape(self.xlabel)}</text>')
        out.append(
            f'<text x="18" y="{(y0 + y1) / 2:.1f}" text-anchor="middle" transform="rotate(-90 18 {(y0 + y1) / 2:.1f})">{_escape(self.ylabel)}</text>'
        )
        lx, ly = x1 + 14, y1 + 8
        for kind, color, label in self.legend:
            if kind == "band":
                out.append(f'<rect x="{lx}" y="{ly - 8}" width="18" height="10" fill="{color}" opacity="0.35"/>')
            elif kind == "dash":
                out.append(
                    f'<line x1="{lx}" y1="{ly - 3}" x2="{lx + 18}" y2="{ly - 3}" stroke="{color}" stroke-width="1.5" stroke-dasharray="6,4"/>'
                )
            elif kind == "line":
                out.append(f'<line x1="{lx}" y1="{ly - 3}" x2="{lx + 18}" y2="{ly - 3}" stroke="{color}" stroke-width="2"/>')
            elif kind == "circle":
                out.append(f'<circle cx="{lx + 9}" cy="{ly - 3}" r="4" fill="none" stroke="{color}" stroke-width="1.8"/>')
            else:
                out.append(f'<rect x="{lx + 5.5}" y="{ly - 6.5}" width="7" height="7" fill="{color}"/>')
            for k, part in enumerate(_wrap(label, 26)):
                out.append(f'<text x="{lx + 24}" y="{ly + 14 * k:.1f}">{_escape(part)}</text>')
            ly += 14 * len(_wrap(label, 26)) + 8
        out.append("</svg>")
        return "\n".join(out) + "\n"


def _ticks(lo, hi, count=6):
    raw = (hi - lo) / count
    magnitude = 10 ** math.floor(math.log10(raw))
    step = min((m * magnitude for m in (1, 2, 2.5, 5, 10) if m * magnitude >= raw), default=raw)
    first = math.ceil(lo / step) * step
    return [first + k * step for k in range(int((hi - first) / step + 1e-9) + 1)]


def _fmt(value):
    return f"{value:g}" if abs(value) >= 1e-9 else "0"


def _escape(text):
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _wrap(text, width):
    words, lines, line = text.split(), [], ""
    for word in words:
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + ([line] if line else [])


# --------------------------------------------------------------------------- the study


def code_state() -> dict:
    """The commit measured and the files changed in the work tree then (read-only git queries)."""

    def git(*args):
        try:
            return subprocess.run(["git", *args], check=False, cwd=ROOT, capture_output=True, text=True, timeout=20).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    changed = [line[3:] for line in git("--no-optional-locks", "status", "--porcelain").splitlines() if len(line) > 3]
    return {"commit": git("rev-parse", "HEAD").strip(), "changed_files": changed}


def study(quick: bool = False) -> dict:
    base = load_example()
    started = time.perf_counter()
    out: dict = {
        "code": code_state(),
        "mu": MU,
        "cone_deg": CONE_DEG,
        "push": base["adversary"]["translation"],
        "printed_squeeze": base["squeeze"]["F1"],
    }

    # 1. A's force angle along the push --------------------------------------------------------
    samples = 10 if quick else 25
    printed = variant(base)
    glued = variant(base, a_mu=GLUED_MU)
    in_cone = variant(base, a_point=IN_CONE_POINT)
    reproduced = variant(base, a_point=IN_CONE_POINT, squeeze_scale=REPRODUCTION_SCALE)
    out["along_push"] = {
        "printed": along_push(printed, samples),
        "printed_A_glued": along_push(glued, samples),
        "in_cone_printed_squeeze": along_push(in_cone, samples),
        "reproduced": along_push(reproduced, samples),
    }
    out["stick_trial"] = {"printed": stick_trial(printed), "in_cone": stick_trial(in_cone), "reproduced": stick_trial(reproduced)}

    # 2. The explanations one by one, for A at the printed point and at the in-cone point --------
    cases = [
        ("printed example (edge 2.6 mm, ν 0.45, squeeze ×1)", {}),
        ("mesh: edge 1.8 mm", {"edge_length": 0.0018}),
        ("mesh: edge 1.3 mm", {"edge_length": 0.0013}),
        ("ν = 0.2", {"nu": 0.2}),
        ("ν = 0.3", {"nu": 0.3}),
        ("ν = 0.49", {"nu": 0.49}),
        ("pre-squeeze ×0.5", {"squeeze_scale": 0.5}),
        ("pre-squeeze ×2", {"squeeze_scale": 2.0}),
        ("pre-squeeze ×3", {"squeeze_scale": 3.0}),
        ("pre-squeeze ×4", {"squeeze_scale": 4.0}),
        ("smooth outline (480 vertices)", {"vertices": 480}),
        ("object ×2 (204 × 188 mm; tips, squeeze, push as printed)", {"object_scale": 2.0}),
    ]
    if quick:
        cases = cases[:3] + cases[9:10]
    explanations = []
    for label, changes in cases:
        row = {"case": label}
        for where, point in (("printed_A", base["fingers"]["A"]["point"]), ("in_cone_A", IN_CONE_POINT)):
            doc = variant(base, a_point=point, **changes)
            row[where] = {**summarize(solve(doc), doc), "stick_trial": stick_trial(doc)}
        explanations.append(row)
    out["explanations"] = explanations

    # 3. A's placement along the lower-left arc (printed F1, F2) ----------------------------------
    mesh = build_mesh(parse_scenario(base).object)
    a_unit = np.array(base["adversary"]["translation"]) / np.linalg.norm(base["adversary"]["translation"])
    first = solve(base)
    taken = {first["fingers"]["F1"]["node"], first["fingers"]["F2"]["node"]}
    squeezed = {
        c["node"]
        for frame in first["frames"]
        if frame["phase"] == "squeeze"
        for name in ("F1", "F2")
        for c in frame["fingers"][name]["contacts"]
    }
    placements = []
    for node in mesh.boundary.tolist():
        inward = -outward_normal(mesh.nodes, mesh.boundary, node)
        angle = signed_angle(a_unit, inward)
        if not (-30.0 <= angle <= 35.0) or node in taken | squeezed:
            continue
        if quick and node % 3:
            continue
        row = {"node": node, "point": mesh.nodes[node].tolist(), "normal_angle_to_push_deg": angle}
        doc = variant(base, a_node=node)
        row["stick_trial"] = stick_trial(doc)
        for scale in (1.0, REPRODUCTION_SCALE):
            doc = variant(base, a_node=node, squeeze_scale=scale)
            row[f"squeeze_x{scale:g}"] = attempt(doc)
        placements.append(row)
    out["placements"] = placements

    offsets = (-0.01, -0.005, 0.005, 0.01) if not quick else (-0.005, 0.005)
    lines = []
    for offset in offsets:
        upper, lower = line_points(offset)
        best = None
        tried = 0
        for row in placements:
            if abs(row["normal_angle_to_push_deg"]) > 24.0:
                continue
            doc = variant(base, a_node=row["node"], f1_point=upper, f2_point=lower)
            summary = attempt(doc)
            if "refused" in summary:  # A on a node F2 touches, or a tip overlapping the object
                continue
            tried += 1
            if best is None or summary["fraction_of_push"] > best["fraction_of_push"]:
                best = {**summary, "node": row["node"]}
        lines.append(
            {"offset_mm": 1000 * offset, "F1_point": upper.tolist(), "F2_point": lower.tolist(), "placements_tried": tried, "best": best}
        )
    out["grasp_lines_printed_squeeze"] = lines

    # 4. The reproduction: smallest deepening, and four meshes -------------------------------------
    low, high = 1.0, REPRODUCTION_SCALE
    for _ in range(4 if quick else 7):
        middle = 0.5 * (low + high)
        doc = variant(base, a_point=IN_CONE_POINT, squeeze_scale=middle)
        if summarize(solve(doc), doc)["completed"]:
            high = middle
        else:
            low = middle
    printed_depth = float(np.linalg.norm(base["squeeze"]["F1"]))
    out["smallest_squeeze_scale"] = {
        "completes_at": high,
        "fails_at": low,
        "printed_depth_mm": 1000 * printed_depth,
        "depth_mm": 1000 * high * printed_depth,
    }
    out["reproduction_meshes"] = []
    for h in MESHES if not quick else MESHES[:2]:
        doc = variant(base, a_point=IN_CONE_POINT, squeeze_scale=REPRODUCTION_SCALE, edge_length=h)
        t0 = time.perf_counter()
        result = solve(doc)
        seconds = time.perf_counter() - t0
        out["reproduction_meshes"].append({"edge_length_mm": 1000 * h, "seconds": seconds, **summarize(result, doc)})
    out["seconds"] = time.perf_counter() - started
    return out


# --------------------------------------------------------------------------- reporting


def _f(value, digits=2):
    if value is None:
        return "–"
    return f"{value:.{digits}f}"


def _counts(counts):
    return " ".join(f"{k} {counts[k]}" for k in TYPES)


def _outcome(s):
    if "refused" in s:
        return "refused"
    if s["completed"]:
        return "completes"
    if s["reason"] == "A slips":
        return "A slips"
    if "F2 slide" in s["reason"]:
        return "F2 slides"
    if "F1 slide" in s["reason"]:
        return "F1 slides"
    return s["reason"]


def tables(out: dict) -> str:
    md = []
    md.append(f"μ = {MU}: A's cone half-angle atan μ = {CONE_DEG:.2f}°.\n")
    md.append("### A's force along the push (figures a_force_angle.svg, f2_force_angle.svg)\n")
    md.append(
        "| run | A's normal vs â, ° | stick-trial f_t/f_n of A | A slides from, mm | A all sliding from, mm | outcome | at, mm (of 5.01) | events A B C D |"
    )
    md.append("|---|---:|---:|---:|---:|---|---:|---|")
    trials = out["stick_trial"]
    for key, label, trial in (
        ("printed", "printed example", trials["printed"]),
        ("printed_A_glued", "printed, A glued (μ_A = 1e6)", None),
        ("in_cone_printed_squeeze", "A in cone, printed squeeze", trials["in_cone"]),
        ("reproduced", f"A in cone, squeeze ×{REPRODUCTION_SCALE:g}", trials["reproduced"]),
    ):
        s = out["along_push"][key]["summary"]
        md.append(
            f"| {label} | {s['normal_angle_to_push_deg']:.1f} | {_f(trial['ratio'], 3) if trial else '–'} | {_f(s['A_first_slide_mm'], 3)} | "
            f"{_f(s['A_all_sliding_from_mm'], 3)} | {_outcome(s)} | {s['travelled_mm']:.2f} | {_counts(s['counts'])} |"
        )
    glued = out["along_push"]["printed_A_glued"]["angle_deg"]["A"]
    if glued:
        md.append(
            f"\nPrinted example with A glued: A's force angle from its axis ranges {min(a for _, a in glued):.1f}° … {max(a for _, a in glued):.1f}° over the push it makes (cone {CONE_DEG:.1f}°)."
        )
    for key in out["along_push"]:
        run = out["along_push"][key]
        md.append(
            f"- `{key}`: {run['shortened_runs']} shortened runs, events a prefix of the full run's: {run['events_prefix_consistent']}, "
            f"largest event-parameter difference {run['worst_event_parameter_difference_per_push']:.1e} of the push"
        )
    md.append("\n### Explanations one by one\n")
    md.append(
        "| case | A | nodes | A's normal vs â, ° | stick-trial f_t/f_n | outcome | at, mm | events A B C D | F1 along d1, N (start → end) | F2 along d2, N | max contact arc, ° | A–F2 centres, mm |"
    )
    md.append("|---|---|---:|---:|---:|---|---:|---|---|---|---:|---:|")
    for row in out["explanations"]:
        for where, label in (("printed_A", "printed"), ("in_cone_A", "in cone")):
            s = row[where]
            force = s["force_along_translation"]
            f1 = f"{force['F1']['start']:.2f} → {force['F1']['end']:.2f}" if "F1" in force else "–"
            f2 = f"{force['F2']['start']:.2f} → {force['F2']['end']:.2f}" if "F2" in force else "–"
            md.append(
                f"| {row['case']} | {label} | {s['nodes']} | {s['normal_angle_to_push_deg']:.1f} | {_f(s['stick_trial']['ratio'], 3)} | {_outcome(s)} | "
                f"{s['travelled_mm']:.2f} | {_counts(s['counts'])} | {f1} | {f2} | {s['max_contact_arc_deg']:.1f} | {s['distance_start_mm']:.1f} |"
            )
    md.append("\n### A's placement along the lower-left arc (printed F1, F2; figure placement_sweep.svg)\n")
    md.append(
        f"| node | point, mm | A's normal vs â, ° | stick-trial f_t/f_n | squeeze ×1: outcome, at mm, events | squeeze ×{REPRODUCTION_SCALE:g}: outcome, at mm, events | A–F2 centres, mm | discs overlap | half-discs overlap |"
    )
    md.append("|---:|---|---:|---:|---|---|---:|---|---|")

    def cell(s):
        if "refused" in s:
            return "refused (" + s["refused"].split(":")[1].strip()[:40] + ")"
        return f"{_outcome(s)}, {s['travelled_mm']:.2f}, {_counts(s['counts'])}"

    for row in out["placements"]:
        one, deep = row["squeeze_x1"], row[f"squeeze_x{REPRODUCTION_SCALE:g}"]
        known = one if "refused" not in one else deep
        clearance = (
            f"{known['distance_start_mm']:.1f} | {'yes' if known['discs_overlap_start'] else 'no'} | "
            f"{'yes' if known['half_discs_overlap_start'] or known['half_discs_overlap_end'] else 'no'}"
            if "refused" not in known
            else "– | – | –"
        )
        md.append(
            f"| {row['node']} | ({1000 * row['point'][0]:.1f}, {1000 * row['point'][1]:.1f}) | {row['normal_angle_to_push_deg']:.1f} | {_f(row['stick_trial']['ratio'], 3)} | "
            f"{cell(one)} | {cell(deep)} | {clearance} |"
        )
    md.append("\n### Grasp lines parallel to the printed squeeze, offset sideways (printed squeeze depth; A at every in-cone node)\n")
    md.append("| offset, mm | placements | furthest push, mm (of 5.01) | by A at node | outcome | events A B C D | A–F2 centres, mm |")
    md.append("|---:|---:|---:|---:|---|---|---:|")
    for line in out["grasp_lines_printed_squeeze"]:
        b = line["best"]
        if b is None:
            md.append(f"| {line['offset_mm']:+.1f} | 0 | – | – | – | – | – |")
            continue
        md.append(
            f"| {line['offset_mm']:+.1f} | {line['placements_tried']} | {b['travelled_mm']:.2f} | {b['node']} | {_outcome(b)} | {_counts(b['counts'])} | {b['distance_start_mm']:.1f} |"
        )
    sm = out["smallest_squeeze_scale"]
    md.append(
        f"\nSmallest pre-squeeze with which A (in cone) completes its push: ×{sm['completes_at']:.3f} of the printed {sm['printed_depth_mm']:.2f} mm "
        f"({sm['depth_mm']:.2f} mm); ×{sm['fails_at']:.3f} fails.\n"
    )
    md.append(f"### The reproduction (A in cone, pre-squeeze ×{REPRODUCTION_SCALE:g}) at {len(out['reproduction_meshes'])} meshes\n")
    md.append(
        "| edge, mm | nodes | outcome | events A B C D | types | F1 along d1, N | F2 along d2, N | d1, d2, mm | work F1, F2, mJ | A–F2 centres start/end, mm | half-discs overlap | max contact arc, ° | solve, s |"
    )
    md.append("|---:|---:|---|---|---:|---|---|---|---|---|---|---:|---:|")
    for s in out["reproduction_meshes"]:
        force = s["force_along_translation"]
        md.append(
            f"| {s['edge_length_mm']:.1f} | {s['nodes']} | {_outcome(s)} | {_counts(s['counts'])} | {s['event_types']} | "
            f"{force['F1']['start']:.2f} → {force['F1']['end']:.2f} | {force['F2']['start']:.2f} → {force['F2']['end']:.2f} | "
            f"({s['translations_mm']['F1'][0]:.2f}, {s['translations_mm']['F1'][1]:.2f}), ({s['translations_mm']['F2'][0]:.2f}, {s['translations_mm']['F2'][1]:.2f}) | "
            f"{1000 * s['work']['F1']:.2f}, {1000 * s['work']['F2']:.2f} | {s['distance_start_mm']:.1f} / {s['distance_end_mm']:.1f} | "
            f"{'yes' if s['half_discs_overlap_start'] or s['half_discs_overlap_end'] else 'no'} | {s['max_contact_arc_deg']:.1f} | {s['seconds']:.2f} |"
        )
    md.append("\nThesis (Table 4.1, events): F1 2.098 → 8.136 N, F2 −2.566 → −1.23 N; work 10.1, −1.5 mJ; events A 7, B 0, C 3, D 2.")
    md.append(f"\nStudy time: {out['seconds']:.1f} s.")
    return "\n".join(md) + "\n"


def figures(out: dict, directory: Path) -> list[str]:
    written = []
    runs = out["along_push"]
    plot = Plot(
        "A's force angle from its tip axis along the push",
        "fraction of A's push a (5.01 mm)",
        "angle of A's force from its axis, °",
        (0, 1),
        (-10, 40),
    )
    plot.band(-CONE_DEG, CONE_DEG, "#9ecae1", f"A's friction cone ±{CONE_DEG:.1f}°")
    plot.hline(runs["printed"]["summary"]["normal_angle_to_push_deg"], "#888888", "printed: â from A's normal")
    plot.line(runs["printed_A_glued"]["angle_deg"]["A"], "#d62728", "printed, A glued: the force A needs to stick")
    plot.line(runs["printed"]["angle_deg"]["A"], "#ff7f0e", "printed, μ 0.4 (bundled example)")
    plot.line(runs["in_cone_printed_squeeze"]["angle_deg"]["A"], "#2ca02c", "A in cone, printed squeeze")
    plot.line(runs["reproduced"]["angle_deg"]["A"], "#1f77b4", f"A in cone, squeeze ×{REPRODUCTION_SCALE:g} (reproduction)")
    (directory / "a_force_angle.svg").write_text(plot.svg())
    written.append("a_force_angle.svg")

    plot = Plot(
        "F2's force angle from its tip axis along the push",
        "fraction of A's push a (5.01 mm)",
        "angle of F2's force from its axis, °",
        (0, 1),
        (-40, 40),
    )
    plot.band(-CONE_DEG, CONE_DEG, "#9ecae1", f"F2's friction cone ±{CONE_DEG:.1f}°")
    plot.line(runs["in_cone_printed_squeeze"]["angle_deg"]["F2"], "#2ca02c", "A in cone, printed squeeze")
    plot.line(runs["reproduced"]["angle_deg"]["F2"], "#1f77b4", f"A in cone, squeeze ×{REPRODUCTION_SCALE:g}")
    plot.line(runs["printed"]["angle_deg"]["F2"], "#ff7f0e", "printed example")
    (directory / "f2_force_angle.svg").write_text(plot.svg())
    written.append("f2_force_angle.svg")

    plot = Plot("Where A can be placed", "angle between â and A's inward normal, °", "fraction of the push completed", (-32, 37), (0, 1.05))
    overlapping = [r["normal_angle_to_push_deg"] for r in out["placements"] if r["squeeze_x1"].get("discs_overlap_start")]
    if overlapping:
        plot.xband(-90.0, max(overlapping), "#cccccc", "A's tip overlaps F2's (centres < 40 mm) at or left of this edge")
    plot.vline(-CONE_DEG, "#1f77b4", f"±atan μ = ±{CONE_DEG:.1f}°")
    plot.vline(CONE_DEG, "#1f77b4")
    key = f"squeeze_x{REPRODUCTION_SCALE:g}"
    for scale_key, color, label in (("squeeze_x1", "#d62728", "printed squeeze"), (key, "#1f77b4", f"squeeze ×{REPRODUCTION_SCALE:g}")):
        rows = out["placements"]
        for reason, shape, text in (("A slips", "circle", "A slips"), ("F2 slides", "square", "F2 slides")):
            points = [(r["normal_angle_to_push_deg"], r[scale_key]["fraction_of_push"]) for r in rows if _outcome(r[scale_key]) == reason]
            plot.scatter(points, color, f"{label}: {text}", shape)
        done = [(r["normal_angle_to_push_deg"], r[scale_key]["fraction_of_push"]) for r in rows if r[scale_key].get("completed")]
        plot.scatter(done, "#2ca02c" if scale_key != "squeeze_x1" else "#ff7f0e", f"{label}: completes", "square")
    (directory / "placement_sweep.svg").write_text(plot.svg())
    written.append("placement_sweep.svg")
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "section44")
    parser.add_argument("--quick", action="store_true", help="fewer samples and cases (a smoke run)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    out = study(quick=args.quick)
    out["figures"] = figures(out, args.out)
    (args.out / "results.json").write_text(json.dumps(out, indent=1, default=float) + "\n")
    text = tables(out)
    (args.out / "tables.md").write_text(text)
    print(text)
    print(f"wrote {args.out}/results.json, tables.md, " + ", ".join(out["figures"]))


if __name__ == "__main__":
    main()
