"""Convergence study of the pickup's lift decision on the §5.5 set-up (issue 13).

For spheres of increasing surface resolution (the thesis' 328 vertices, then uniform meshes), each
in a fresh process, the fingertips placed by `--placement` (default "surface": the same grasp on
every mesh; "node": at the surface nodes nearest to the finger points, as the thesis):

- the physical lift test (`lift_criterion="trial"`): the lift depth (the squeeze depth of the first
  configuration from which lifting succeeds), the lift height at release, the number of trial lifts
  (and of those the engine could not follow, which count as not lifting) and the wall time;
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
from dataclasses import replace
from pathlib import Path

THESIS_RESOLUTION = 328


def run_case(resolution: int, placement: str, queue) -> None:
    from solver.mesh3d import sphere_mesh
    from solver.pickup import SECTION_5_5, SECTION_5_5_SPHERE, pick_up, resting_solid

    start = time.perf_counter()
    mesh = sphere_mesh(SECTION_5_5_SPHERE["radius"], resolution, interior_coarsening=2.0 if resolution == THESIS_RESOLUTION else 1.0)
    solid = resting_solid(mesh, SECTION_5_5_SPHERE["E"], SECTION_5_5_SPHERE["nu"], SECTION_5_5_SPHERE["mass"])
    prepared = time.perf_counter()
    row = {"resolution": resolution, "nodes": mesh.n_nodes, "prepare_s": prepared - start}
    trial = pick_up(solid, replace(SECTION_5_5, lift_criterion="trial", placement=placement))
    row.update(
        status=trial.status,
        reason=trial.reason,
        lift_depth=trial.lift_depth,
        release_height=trial.release_height,
        trials=len(trial.lift_tests),
        trial_s=time.perf_counter() - prepared,
        unfollowed=sum("could not follow" in test.reason for test in trial.lift_tests),
        events={phase: len(run.events) for phase, run in trial.phases.items()},
    )
    for criterion in ("area", "count"):
        tic = time.perf_counter()
        held = pick_up(solid, replace(SECTION_5_5, eta=1e-9, lift_criterion=criterion, placement=placement))
        valid = [test for test in held.lift_tests if test.contacts >= 3 and "underconstrained" not in test.reason]
        best = min(valid, key=lambda test: test.ratio) if valid else None
        row[criterion] = {
            "best_ratio": None if best is None else best.ratio,
            "at_depth": None if best is None else best.parameter,
            "seconds": time.perf_counter() - tic,
        }
    queue.put(row)


def svg_plot(rows: list[dict]) -> str:
    """Lift depth and release height (mm) against surface vertices, as SVG (`bench.study_section44.Plot`)."""
    from bench.study_section44 import Plot

    lifted = [r for r in rows if r.get("lift_depth") is not None]
    if not lifted:
        return ""
    heights = [1e3 * r[key] for r in lifted for key in ("lift_depth", "release_height") if r[key] is not None]
    plot = Plot(
        "The lift decision under refinement (§5.5 set-up, trial lift test)",
        "surface vertices",
        "mm",
        (0, 1.1 * max(r["resolution"] for r in lifted)),
        (0, 1.15 * max(heights)),
    )
    plot.line([(r["resolution"], 1e3 * r["lift_depth"]) for r in lifted], "#1f77b4", "lift depth")
    plot.line(
        [(r["resolution"], 1e3 * r["release_height"]) for r in lifted if r["release_height"] is not None], "#d62728", "release height"
    )
    return plot.svg()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resolutions", type=int, nargs="+", default=[328, 1000, 2000])
    parser.add_argument(
        "--placement",
        choices=("surface", "node"),
        default="surface",
        help="tips at the surface points nearest to the finger points (the same grasp on every mesh) or at the nearest nodes (the thesis)",
    )
    parser.add_argument("--out", type=Path, default=Path("bench/out/lift_convergence"))
    args = parser.parse_args()
    rows = []
    for resolution in args.resolutions:
        queue = multiprocessing.get_context("spawn").Queue()
        process = multiprocessing.get_context("spawn").Process(target=run_case, args=(resolution, args.placement, queue))
        process.start()
        rows.append(queue.get())
        process.join()
        print(json.dumps(rows[-1]), flush=True)
    print()
    print(
        "| surface vertices | nodes | status | lift depth (mm) | release height (mm) | trials (not followed) | time (s) "
        "| best area fraction (at mm) | best count fraction (at mm) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:

        def mm(value):
            return "—" if value is None else f"{1e3 * value:.2f}"

        def best(criterion):
            entry = r[criterion]
            return "—" if entry["best_ratio"] is None else f"{entry['best_ratio']:.3f} ({mm(entry['at_depth'])})"

        print(
            f"| {r['resolution']} | {r['nodes']} | {r['status']} | {mm(r['lift_depth'])} | {mm(r['release_height'])} | "
            f"{r['trials']} ({r['unfollowed']}) | {r['trial_s']:.1f} | {best('area')} | {best('count')} |"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1))
    (args.out / "lift_convergence.svg").write_text(svg_plot(rows))


if __name__ == "__main__":
    main()
