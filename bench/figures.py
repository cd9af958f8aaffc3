"""The validation and benchmark figures of the documentation, drawn from the benches' JSON output.

Reads `events.json` (`bench.bench_events --hertz --cattaneo ...`), `contact3d.json`
(`bench.bench_contact3d`) and `pickup.json` (`bench.bench_pickup`) from `--data` and writes to `--out`:

- `hertz_convergence.svg`: |FE − Hertz|/Hertz of the contact size (2D half-width b, 3D radius a) and
  of the peak pressure p0 against the elements across it, log-log, with the observed order;
- `cattaneo_stick_zone_2d.svg`, `cattaneo_stick_zone_3d.svg`: the stick zone at every stick→slip
  event against Q/μP, over Cattaneo–Mindlin's c/b = √(1 − Q/μP) and c/a = (1 − Q/μP)^(1/3);
- `cost_per_event.svg`: wall time per event time against the mesh nodes, 2D and 3D engines;
- `cost_per_contact.svg`: the same by tenth of the longest runs, against the contact nodes then.

The SVG is written by hand (no plotting dependency), like `bench.study_section44.Plot`, with log axes.

    .venv/bin/python -m bench.figures [--data bench/out] [--out docs/assets]
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CATTANEO_TOLERANCE_2D = 0.03
"""c/b within 0.03 of √(1 − Q/μP) (tests/test_contact_benchmarks.py, 16 elements per b)."""
CATTANEO_TOLERANCE_3D = 0.1
"""c/a within 0.1 of (1 − Q/μP)^(1/3) at Q/μP = 0.25 and 0.75, 0.05 at 0.5 (tests/test_contact_benchmarks3d.py, k = 4)."""
BLUE, RED, GREEN, PURPLE, ORANGE, GREY = "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#7f7f7f"


# --------------------------------------------------------------------------- the chart


@dataclass(frozen=True)
class Axis:
    label: str
    lo: float
    hi: float
    log: bool = False
    ticks: tuple[float, ...] = ()  # labelled ticks; default: 1-2-5 per decade (log) or about six round values

    def fraction(self, value: float) -> float:
        if self.log:
            return (math.log10(value) - math.log10(self.lo)) / (math.log10(self.hi) - math.log10(self.lo))
        return (value - self.lo) / (self.hi - self.lo)

    def contains(self, value: float) -> bool:
        return self.lo <= value <= self.hi and (value > 0 or not self.log)

    def tick_values(self) -> list[float]:
        if self.ticks:
            return [t for t in self.ticks if self.contains(t)]
        if self.log:
            decades = range(math.floor(math.log10(self.lo)), math.ceil(math.log10(self.hi)) + 1)
            steps = (1, 2, 5) if math.log10(self.hi / self.lo) <= 4 else (1,)
            return [m * 10.0**d for d in decades for m in steps if self.contains(m * 10.0**d)]
        raw = (self.hi - self.lo) / 6
        magnitude = 10 ** math.floor(math.log10(raw))
        step = min(m * magnitude for m in (1, 2, 2.5, 5, 10) if m * magnitude >= raw)
        first = math.ceil(self.lo / step - 1e-9) * step
        return [first + k * step for k in range(int((self.hi - first) / step + 1e-9) + 1)]


@dataclass(frozen=True)
class Series:
    """Points joined by a line (`line` "solid", "dashed", "dotted" or "none"), with markers.

    hollow: per point, drawn open instead of filled (e.g. where the FE value is below the analytic one).
    """

    label: str
    points: tuple[tuple[float, float], ...]
    color: str
    marker: str = "circle"  # circle | square | triangle | diamond | none
    line: str = "solid"
    hollow: tuple[bool, ...] = ()


@dataclass(frozen=True)
class Band:
    """The region between two curves sampled at the same x."""

    label: str
    lower: tuple[tuple[float, float], ...]
    upper: tuple[tuple[float, float], ...]
    color: str


@dataclass(frozen=True)
class Chart:
    title: str
    x: Axis
    y: Axis
    items: tuple[Series | Band, ...]
    notes: tuple[str, ...] = ()  # lines under the legend
    width: int = 780
    height: int = 450


MARGINS = {"left": 72, "right": 250, "top": 42, "bottom": 56}
"""Around the plot area, px; the legend and the notes fill the right one."""


DASHES = {"solid": "", "dashed": ' stroke-dasharray="7,4"', "dotted": ' stroke-dasharray="2,3"'}


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _wrap(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + ([line] if line else [])


def _marker(shape: str, cx: float, cy: float, color: str, hollow: bool) -> str:
    fill = "white" if hollow else color
    style = f'fill="{fill}" stroke="{color}" stroke-width="1.6"'
    if shape == "circle":
        return f'<circle cx="{cx:.1f}" cy="{cy:.1f}" r="4" {style}/>'
    if shape == "square":
        return f'<rect x="{cx - 3.6:.1f}" y="{cy - 3.6:.1f}" width="7.2" height="7.2" {style}/>'
    if shape == "triangle":
        return f'<polygon points="{cx:.1f},{cy - 4.8:.1f} {cx + 4.4:.1f},{cy + 3.4:.1f} {cx - 4.4:.1f},{cy + 3.4:.1f}" {style}/>'
    if shape == "diamond":
        return f'<polygon points="{cx:.1f},{cy - 5:.1f} {cx + 4.5:.1f},{cy:.1f} {cx:.1f},{cy + 5:.1f} {cx - 4.5:.1f},{cy:.1f}" {style}/>'
    return ""


def render(chart: Chart) -> str:
    """The chart as a standalone SVG document."""
    m, w, h = MARGINS, chart.width, chart.height
    x0, x1, y0, y1 = m["left"], w - m["right"], h - m["bottom"], m["top"]

    def px(value: float) -> float:
        return x0 + chart.x.fraction(value) * (x1 - x0)

    def py(value: float) -> float:
        return y0 - chart.y.fraction(value) * (y0 - y1)

    def inside(point: tuple[float, float]) -> bool:
        return chart.x.contains(point[0]) and chart.y.contains(point[1])

    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
        'font-family="DejaVu Sans, Arial, sans-serif" font-size="12">',
        f"<title>{_escape(chart.title)}</title>",
        f'<rect width="{w}" height="{h}" fill="white"/>',
        f'<text x="{x0}" y="24" font-size="14" font-weight="bold">{_escape(chart.title)}</text>',
    ]
    for value in chart.x.tick_values():
        out.append(f'<line x1="{px(value):.1f}" y1="{y0}" x2="{px(value):.1f}" y2="{y1}" stroke="#e6e6e6"/>')
        out.append(f'<text x="{px(value):.1f}" y="{y0 + 16}" text-anchor="middle">{value:g}</text>')
    for value in chart.y.tick_values():
        out.append(f'<line x1="{x0}" y1="{py(value):.1f}" x2="{x1}" y2="{py(value):.1f}" stroke="#e6e6e6"/>')
        out.append(f'<text x="{x0 - 6}" y="{py(value) + 4:.1f}" text-anchor="end">{value:g}</text>')
    for item in chart.items:
        if isinstance(item, Band):
            outline = [p for p in (*item.lower, *reversed(item.upper)) if chart.x.contains(p[0])]
            clipped = [(x, min(max(y, chart.y.lo), chart.y.hi)) for x, y in outline]
            path = " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y in clipped)
            out.append(f'<polygon points="{path}" fill="{item.color}" opacity="0.18"/>')
            continue
        shown = [(p, k < len(item.hollow) and item.hollow[k]) for k, p in enumerate(item.points) if inside(p)]
        if item.line != "none" and len(shown) > 1:
            path = " ".join(f"{px(x):.1f},{py(y):.1f}" for (x, y), _ in shown)
            out.append(f'<polyline points="{path}" fill="none" stroke="{item.color}" stroke-width="1.8"{DASHES[item.line]}/>')
        out.extend(_marker(item.marker, px(x), py(y), item.color, hollow) for (x, y), hollow in shown)
    out.append(f'<rect x="{x0}" y="{y1}" width="{x1 - x0}" height="{y0 - y1}" fill="none" stroke="black"/>')
    out.append(f'<text x="{(x0 + x1) / 2:.1f}" y="{h - 16}" text-anchor="middle">{_escape(chart.x.label)}</text>')
    mid = (y0 + y1) / 2
    out.append(f'<text x="18" y="{mid:.1f}" text-anchor="middle" transform="rotate(-90 18 {mid:.1f})">{_escape(chart.y.label)}</text>')
    lx, ly = x1 + 14, y1 + 8
    for item in chart.items:
        if isinstance(item, Band):
            out.append(f'<rect x="{lx}" y="{ly - 8}" width="30" height="10" fill="{item.color}" opacity="0.18"/>')
        else:
            if item.line != "none":
                out.append(
                    f'<line x1="{lx}" y1="{ly - 3}" x2="{lx + 30}" y2="{ly - 3}" stroke="{item.color}" stroke-width="1.8"{DASHES[item.line]}/>'
                )
            out.append(_marker(item.marker, lx + 15, ly - 3, item.color, False))
        lines = _wrap(item.label, 27)
        out.extend(f'<text x="{lx + 36}" y="{ly + 14 * k}">{_escape(part)}</text>' for k, part in enumerate(lines))
        ly += 14 * len(lines) + 7
    ly += 6
    for note in chart.notes:
        lines = _wrap(note, 34)
        out.extend(f'<text x="{lx}" y="{ly + 13 * k}" font-size="11" fill="#444">{_escape(part)}</text>' for k, part in enumerate(lines))
        ly += 13 * len(lines) + 6
    out.append("</svg>")
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- what the figures show


def observed_order(elements: Sequence[float], errors: Sequence[float]) -> float:
    """p in |error| ≈ C·k^(−p): minus the least-squares slope of log|error| on log k."""
    slope = np.polyfit(np.log(np.asarray(elements, float)), np.log(np.abs(np.asarray(errors, float))), 1)[0]
    return float(-slope)


@dataclass(frozen=True)
class Convergence:
    """One Hertz error series: relative errors (FE − Hertz)/Hertz against the elements across the contact."""

    label: str
    elements: tuple[float, ...]
    errors: tuple[float, ...]

    @property
    def order(self) -> float:
        return observed_order(self.elements, self.errors)


def hertz_series(events: dict, contact3d: dict) -> dict[str, Convergence]:
    """The 2D (bench_events --hertz) and 3D (bench_contact3d) Hertz errors, keyed "2d b", "3d sphere p0", ..."""
    series = {}
    rows2d = events.get("hertz", [])
    if rows2d:
        ks = tuple(float(r["elements_per_half_width"]) for r in rows2d)
        series["2d b"] = Convergence("2D, half-width b", ks, tuple(r["half_width_error"] for r in rows2d))
        series["2d p0"] = Convergence("2D, peak pressure p0", ks, tuple(r["peak_pressure_error"] for r in rows2d))
    for setup, name in (("sphere", "3D sphere on plane"), ("block", "3D tip into block")):
        rows = [r for r in contact3d.get("hertz", []) if r["setup"] == setup]
        if len(rows) < 2:
            continue
        ks = tuple(float(r["elements_per_a"]) for r in rows)
        series[f"3d {setup} a"] = Convergence(f"{name}, radius a", ks, tuple(r["radius_error"] for r in rows))
        series[f"3d {setup} p0"] = Convergence(f"{name}, p0", ks, tuple(r["pressure_error"] for r in rows))
    return series


@dataclass(frozen=True)
class StickZones:
    """The stick zones of one Cattaneo–Mindlin run: Q/μP, the FE stick size and the analytic one."""

    elements: float
    ratios: tuple[float, ...]
    measured: tuple[float, ...]
    expected: tuple[float, ...]

    def deviations(self, up_to: float = 1.0) -> np.ndarray:
        """FE − analytic stick size (per b or a) at the zones with Q/μP ≤ `up_to`."""
        keep = np.asarray(self.ratios) <= up_to
        return (np.asarray(self.measured) - np.asarray(self.expected))[keep]


def stick_zones_2d(events: dict) -> list[StickZones]:
    return [
        StickZones(
            float(run["elements_per_half_width"]),
            tuple(z["tangential_ratio"] for z in run["zones"]),
            tuple(z["stick_half_width"] for z in run["zones"]),
            tuple(z["expected"] for z in run["zones"]),
        )
        for run in events.get("cattaneo", [])
    ]


def stick_zones_3d(contact3d: dict) -> list[StickZones]:
    return [
        StickZones(
            float(run["elements_per_a"]),
            tuple(z["tangential_ratio"] for z in run["zones"]),
            tuple(z["stick_radius"] for z in run["zones"]),
            tuple(z["expected"] for z in run["zones"]),
        )
        for run in contact3d.get("cattaneo", [])
    ]


@dataclass(frozen=True)
class Cost:
    """Mean wall time per event time, ms, of one run on a mesh of `nodes` nodes."""

    nodes: int
    ms: float
    event_times: int
    repeats: int  # each interval's cost is its least over this many identical runs


def costs_per_event(events: dict, contact3d: dict, pickup: list) -> dict[str, list[Cost]]:
    """By engine and set-up: the 2D and 3D Hertz presses and the pickup's rest (gravity ramp, sparse).

    The pickup's squeeze is left out: with the trial lift test its event times include trial lifts.
    """
    out: dict[str, list[Cost]] = {}
    for r in events.get("cost_per_event", []):
        cost = Cost(r["nodes"], 1e3 * r["press_s"] / r["event_times"], r["event_times"], r["repeats"])
        out.setdefault("2D Hertz press (cylinder on block)", []).append(cost)
    for setup, name in (("sphere", "3D Hertz press, sphere on plane"), ("block", "3D Hertz press, tip into block")):
        for r in contact3d.get("hertz", []):
            if r["setup"] == setup:
                out.setdefault(name, []).append(Cost(r["nodes"], 1e3 * r["press_s"] / r["event_times"], r["event_times"], r["repeats"]))
    for r in pickup:
        if r.get("method") == "sparse" and "error" not in r and r["per_phase"]["rest"][1]:
            ms, count = r["per_phase"]["rest"]
            out.setdefault("3D pickup, rest (gravity ramp)", []).append(Cost(r["nodes"], ms, count, 1))
    return {name: sorted(runs, key=lambda c: c.nodes) for name, runs in out.items()}


# --------------------------------------------------------------------------- the figures


def _span(values: Sequence[float], pad: float = 1.6) -> tuple[float, float]:
    """A log-axis range around positive values, on 1-2-5 steps."""
    steps = [m * 10.0**d for d in range(-6, 7) for m in (1, 2, 5)]
    lo, hi = min(values) / pad, max(values) * pad
    return max(s for s in steps if s <= lo), min(s for s in steps if s >= hi)


def hertz_chart(series: dict[str, Convergence]) -> Chart:
    styles = {
        "2d": (BLUE, "square"),
        "3d sphere": (GREEN, "circle"),
        "3d block": (PURPLE, "triangle"),
    }
    items = []
    for key, conv in series.items():
        setup, quantity = key.rsplit(" ", 1)
        color, marker = styles[setup]
        items.append(
            Series(
                f"{conv.label} (order {conv.order:.2f})",
                tuple((k, 100 * abs(e)) for k, e in zip(conv.elements, conv.errors)),
                color,
                marker,
                "dashed" if quantity == "p0" else "solid",
                tuple(e < 0 for e in conv.errors),
            )
        )
    ks = [k for conv in series.values() for k in conv.elements]
    errors = [100 * abs(e) for conv in series.values() for e in conv.errors]
    x = Axis("elements across the contact (2D: per half-width b; 3D: per radius a)", 1.6, 40, log=True, ticks=(2, 3, 4, 6, 8, 16, 32))
    lo, hi = _span(errors)
    anchor_k, anchor_e = min(ks), max(errors)
    reference = Series("order 1 (reference slope)", ((anchor_k, anchor_e), (8 * anchor_k, anchor_e / 8)), GREY, "none", "dotted")
    return Chart(
        "Hertz under refinement: FE against Hertz at the FE load",
        x,
        Axis("|FE − Hertz| / Hertz (%)", lo, hi, log=True),
        (*items, reference),
        (
            "Solid: contact size; dashed: p0. Filled: FE above Hertz; open: below.",
            "Order: least-squares slope of log|error| on log k over all points.",
        ),
    )


def cattaneo_chart(runs: list[StickZones], dimension: int) -> Chart:
    q = np.linspace(0.0, 0.9, 46)
    if dimension == 2:
        exact, tolerance, size = np.sqrt(1 - q), CATTANEO_TOLERANCE_2D, "b"
        label, per = "Cattaneo–Mindlin: c/b = √(1−Q/μP)", "elements per b"
    else:
        exact, tolerance, size = np.cbrt(1 - q), CATTANEO_TOLERANCE_3D, "a"
        label, per = "Cattaneo–Mindlin: c/a = (1−Q/μP)^(1/3)", "elements per a"
    colors = (BLUE, ORANGE, GREEN, PURPLE, RED)
    markers = ("square", "circle", "triangle", "diamond", "circle")
    points = [
        Series(f"FE, {run.elements:g} {per}", tuple(zip(run.ratios, run.measured)), colors[k % 5], markers[k % 5], "none")
        for k, run in enumerate(runs)
    ]
    band = Band(
        f"±{tolerance:g}{size} around it: the tests' tolerance{'' if dimension == 2 else ' (0.05a at Q/μP = 0.5)'}",
        tuple(zip(q, exact - tolerance)),
        tuple(zip(q, exact + tolerance)),
        GREY,
    )
    notes = (
        ("Rigid cylinder on a plane-stress block, μ = 0.5, P held (displacement control).",)
        if dimension == 2
        else ("Rigid sphere on a block, ν = 0.45, μ = 0.5; c and a from tributary areas.",)
    )
    return Chart(
        f"Cattaneo–Mindlin stick zone, {dimension}D: stick size at each stick→slip event",
        Axis("Q / μP (tangential over limit load)", 0.0, 0.9),
        Axis(f"c / {size}: stick zone {'half-width' if dimension == 2 else 'radius'} over the contact's", 0.25, 1.05),
        (band, Series(label, tuple(zip(q, exact)), "black", "none", "solid"), *points),
        notes,
    )


def _runs(repeats: int) -> str:
    return "one run" if repeats == 1 else f"fastest of {repeats} runs"


def cost_chart(costs: dict[str, list[Cost]]) -> Chart:
    styles = ((BLUE, "square"), (GREEN, "circle"), (PURPLE, "triangle"), (ORANGE, "diamond"))
    items = tuple(
        Series(f"{name}; {_runs(runs[0].repeats)}", tuple((c.nodes, c.ms) for c in runs), *styles[k % len(styles)])
        for k, (name, runs) in enumerate(costs.items())
    )
    nodes = [c.nodes for runs in costs.values() for c in runs]
    ms = [c.ms for runs in costs.values() for c in runs]
    return Chart(
        "Cost per event time against the mesh size",
        Axis("mesh nodes", *_span(nodes, 1.3), log=True),
        Axis("wall time per event time (ms)", *_span(ms), log=True),
        items,
        (
            "Event time: one interval (locate the next event, settle it, record the frame); simultaneous events share one.",
            "Fastest of n runs: each interval's least over n identical runs. Shared 2-core machine: indicative.",
        ),
    )


def contact_cost_chart(events: dict, contact3d: dict) -> Chart:
    """Per tenth of the finest run of each set-up: ms per event time against the contact nodes then."""
    runs = []
    finest_2d = max(events.get("cost_per_event", []), key=lambda r: r["nodes"], default=None)
    if finest_2d and finest_2d["tenths"]:
        runs.append((f"2D Hertz press, {finest_2d['nodes']} nodes; {_runs(finest_2d['repeats'])}", finest_2d["tenths"]))
    for setup, name in (("sphere", "3D sphere on plane"), ("block", "3D tip into block")):
        rows = [r for r in contact3d.get("hertz", []) if r["setup"] == setup and r["tenths"]]
        if rows:
            finest = max(rows, key=lambda r: r["nodes"])
            runs.append((f"{name}, {finest['nodes']} nodes; {_runs(finest['repeats'])}", finest["tenths"]))
    styles = ((BLUE, "square"), (GREEN, "circle"), (PURPLE, "triangle"))
    items = tuple(
        Series(label, tuple((t["contacts"], t["ms"]) for t in tenths), *styles[k % len(styles)]) for k, (label, tenths) in enumerate(runs)
    )
    contacts = [t["contacts"] for _, tenths in runs for t in tenths]
    ms = [t["ms"] for _, tenths in runs for t in tenths]
    return Chart(
        "Cost per event time along a run, against the contact set",
        Axis("contact nodes (all bodies) at the start of the event time", 0.0, 1.1 * max(contacts)),
        Axis("ms per event time, mean over a tenth of the run", 0.0, 1.15 * max(ms)),
        items,
        ("Each point: one tenth of the run's event times, in order; the contact set grows along the press.",),
    )


def write_figures(data: Path, out: Path) -> list[Path]:
    """Draw every figure whose JSON is in `data` into `out`; the files written."""

    def load(name: str, empty):
        path = data / name
        return json.loads(path.read_text()) if path.exists() else empty

    events, contact3d, pickup = load("events.json", {}), load("contact3d.json", {}), load("pickup.json", [])
    charts = {}
    series = hertz_series(events, contact3d)
    if series:
        charts["hertz_convergence.svg"] = hertz_chart(series)
    if events.get("cattaneo"):
        charts["cattaneo_stick_zone_2d.svg"] = cattaneo_chart(stick_zones_2d(events), 2)
    if contact3d.get("cattaneo"):
        charts["cattaneo_stick_zone_3d.svg"] = cattaneo_chart(stick_zones_3d(contact3d), 3)
    costs = costs_per_event(events, contact3d, pickup)
    if costs:
        charts["cost_per_event.svg"] = cost_chart(costs)
    if events.get("cost_per_event") or contact3d.get("hertz"):
        charts["cost_per_contact.svg"] = contact_cost_chart(events, contact3d)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, chart in charts.items():
        (out / name).write_text(render(chart), encoding="utf-8")
        written.append(out / name)
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("bench/out"), help="the benches' JSON files")
    parser.add_argument("--out", type=Path, default=Path("docs/assets"), help="where to write the SVG files")
    args = parser.parse_args()
    for path in write_figures(args.data, args.out):
        print(path)


if __name__ == "__main__":
    main()
