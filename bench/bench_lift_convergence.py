"""Convergence study of the pickup's lift decision on the §5.5 set-up (issue 13).

For spheres of increasing surface resolution (the thesis' 328 vertices, then uniform meshes), each
in a fresh process:

- the physical lift test (`lift_criterion="trial"`): the lift depth (the squeeze depth of the first
  configuration from which lifting succeeds), the lift height at release, the number of trial lifts
  and the wall time;
- the thesis' test made mesh-independent (`"area"`) and as printed (`"count"`): the smallest sliding
  fraction any lift test reaches during the squeeze to its limit, and the depth where it does.

Prints a Markdown table and writes `lift_convergence.svg` (depth and release height against the
surface vertices) to `--out`.

    .venv/bin/python -m bench.bench_lift_convergence                          # 328, 1000, 2000
    .venv/bin/python -m bench.bench_lift_convergence --resolutions 328 1000 2000 5000
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from pathlib import Path

SPHERE = dict(radius=0.05, E=5e4, nu=0.03, mass=0.42)
THESIS_RESOLUTION = 328
PARAMETERS = dict(
    finger_points=((-0.00756, -0.0416, 0.0135), (-0.0110, 0.0529, 0.0141)), tip_radius=0.02,
    mu_finger=0.8, mu_table=0.8, d1=(-0.0505, 0.9570, -0.2856), d2=(-0.0196, -0.9331, -0.3590),
    s=1.0, max_depth=0.025, eta=0.2, lift_height=0.02,
)


def run_case(resolution: int, queue) -> None:
    from solver.mesh3d import sphere_mesh
    from solver.pickup import PickupParameters, pick_up, resting_solid

    start = time.perf_counter()
    mesh = sphere_mesh(SPHERE["radius"], resolution, interior_coarsening=2.0 if resolution == THESIS_RESOLUTION else 1.0)
    solid = resting_solid(mesh, SPHERE["E"], SPHERE["nu"], SPHERE["mass"])
    prepared = time.perf_counter()
    row = {"resolution": resolution, "nodes": mesh.n_nodes, "prepare_s": prepared - start}
    trial = pick_up(solid, PickupParameters(**PARAMETERS, lift_criterion="trial"))
    row.update(
        status=trial.status, reason=trial.reason, lift_depth=trial.lift_depth, release_height=trial.release_height,
        trials=len(trial.lift_tests), trial_s=time.perf_counter() - prepared,
        events={phase: len(run.events) for phase, run in trial.phases.items()},
    )
    for criterion in ("area", "count"):
        tic = time.perf_counter()
        held = pick_up(solid, PickupParameters(**{**PARAMETERS, "eta": 1e-9}, lift_criterion=criterion))
        valid = [test for test in held.lift_tests if test.contacts >= 3 and "underconstrained" not in test.reason]
        best = min(valid, key=lambda test: test.ratio) if valid else None
        row[criterion] = {
            "best_ratio": None if best is None else best.ratio, "at_depth": None if best is None else best.parameter,
            "seconds": time.perf_counter() - tic,
        }
    queue.put(row)


def svg_plot(rows: list[dict]) -> str:
    """Lift depth and release height (mm) against surface vertices (log scale), as a small SVG."""
    import math

    points = [r for r in rows if r.get("lift_depth") is not None]
    width, height, left, bottom, top, right = 560, 320, 60, 40, 20, 150
    xs = [math.log10(r["resolution"]) for r in points]
    values = [1e3 * r["lift_depth"] for r in points] + [1e3 * r["release_height"] for r in points if r["release_height"]]
    if not points or not values:
        return ""
    x0, x1 = min(xs) - 0.1, max(xs) + 0.1
    y0, y1 = 0.0, max(values) * 1.15

    def X(x):
        return left + (x - x0) / (x1 - x0) * (width - left - right)

    def Y(y):
        return height - bottom - (y - y0) / (y1 - y0) * (height - bottom - top)

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" font-size="12">',
           f'<rect width="{width}" height="{height}" fill="white"/>',
           f'<line x1="{left}" y1="{Y(0)}" x2="{width - right}" y2="{Y(0)}" stroke="black"/>',
           f'<line x1="{left}" y1="{Y(0)}" x2="{left}" y2="{top}" stroke="black"/>']
    for r, x in zip(points, xs):
        out.append(f'<text x="{X(x)}" y="{height - bottom + 16}" text-anchor="middle">{r["resolution"]}</text>')
    for k in range(6):
        y = y0 + (y1 - y0) * k / 5
        out.append(f'<text x="{left - 6}" y="{Y(y) + 4}" text-anchor="end">{y:.1f}</text>')
    out.append(f'<text x="{(left + width - right) / 2}" y="{height - 6}" text-anchor="middle">surface vertices</text>')
    out.append(f'<text x="14" y="{top + 10}">mm</text>')
    for key, colour, label in (("lift_depth", "#1f77b4", "lift depth"), ("release_height", "#d62728", "release height")):
        series = [(X(x), Y(1e3 * r[key])) for r, x in zip(points, xs) if r.get(key) is not None]
        out.append('<polyline fill="none" stroke="{}" stroke-width="2" points="{}"/>'.format(colour, " ".join(f"{a:.1f},{b:.1f}" for a, b in series)))
        out.extend(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="4" fill="{colour}"/>' for a, b in series)
        legend_y = top + 20 + 20 * (key == "release_height")
        out.append(f'<line x1="{width - right + 10}" y1="{legend_y}" x2="{width - right + 30}" y2="{legend_y}" stroke="{colour}" stroke-width="2"/>')
        out.append(f'<text x="{width - right + 36}" y="{legend_y + 4}">{label}</text>')
    out.append("</svg>")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resolutions", type=int, nargs="+", default=[328, 1000, 2000])
    parser.add_argument("--out", type=Path, default=Path("bench/out/lift_convergence"))
    args = parser.parse_args()
    rows = []
    for resolution in args.resolutions:
        queue = multiprocessing.get_context("spawn").Queue()
        process = multiprocessing.get_context("spawn").Process(target=run_case, args=(resolution, queue))
        process.start()
        rows.append(queue.get())
        process.join()
        print(json.dumps(rows[-1]), flush=True)
    print()
    print("| surface vertices | nodes | status | lift depth (mm) | release height (mm) | trials | time (s) | best area fraction (at mm) | best count fraction (at mm) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        def mm(value):
            return "—" if value is None else f"{1e3 * value:.2f}"

        def best(criterion):
            entry = r[criterion]
            return "—" if entry["best_ratio"] is None else f"{entry['best_ratio']:.3f} ({mm(entry['at_depth'])})"

        print(
            f"| {r['resolution']} | {r['nodes']} | {r['status']} | {mm(r['lift_depth'])} | {mm(r['release_height'])} | "
            f"{r['trials']} | {r['trial_s']:.1f} | {best('area')} | {best('count')} |"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1))
    (args.out / "lift_convergence.svg").write_text(svg_plot(rows))


if __name__ == "__main__":
    main()
