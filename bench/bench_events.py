"""Benchmark: the event-driven engine on the bundled §4.4 example and on growing meshes.

Times the whole pre-grasp + Algorithm 1 of `examples/resist_convex.json` (about 2k nodes), split
into meshing/factorisation, squeeze and resistance; events per second; and the cost per event
against the number of past events (it must not grow). Also the 2D Hertz convergence table.

    .venv/bin/python bench/bench_events.py [--repeat 3] [--hertz]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from app.frictional import solve_frictional
from app.scenario import load_scenario
from app.solve import build_model, first_contacts
from solver.analytic import indentation_block, measure_hertz, press_until_half_width

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "resist_convex.json"


def time_example(repeat: int) -> None:
    scenario = load_scenario(EXAMPLE)
    rows = []
    for _ in range(repeat):
        start = time.perf_counter()
        model = build_model(scenario)
        nodes = first_contacts(scenario, model.mesh)
        built = time.perf_counter()
        stamps = []

        def progress(phase: str, fraction: float) -> None:
            stamps.append((phase, time.perf_counter()))

        result = solve_frictional(scenario, model.mesh, model.reduction, nodes, progress)
        done = time.perf_counter()
        squeeze_end = max((t for phase, t in stamps if phase == "squeeze"), default=built)
        rows.append(
            dict(
                build=built - start,
                squeeze=squeeze_end - built,
                resistance=done - squeeze_end,
                total=done - start,
                events=len(result.events),
                nodes=len(result.mesh.nodes),
                status=result.status,
            )
        )
    best = min(rows, key=lambda row: row["total"])
    print(f"resist_convex: {best['nodes']} nodes, {best['events']} events, status {best['status']}")
    print("| mesh + factorisation s | squeeze s | resistance s | total s | events/s |")
    print("|---:|---:|---:|---:|---:|")
    rate = best["events"] / (best["squeeze"] + best["resistance"])
    print(f"| {best['build']:.3f} | {best['squeeze']:.3f} | {best['resistance']:.3f} | {best['total']:.3f} | {rate:.0f} |")


def time_per_event() -> None:
    """Cost per interval in successive quarters of a long run (Hertz, 32 elements per half-width)."""
    block = indentation_block(32)
    stamps = [time.perf_counter()]
    run = press_until_half_width(block, 32, progress=lambda fraction: stamps.append(time.perf_counter()))
    quarters = np.array_split(np.diff(stamps), 4)
    print(f"Hertz k=32 ({block.mesh.n_nodes} nodes, {len(run.events)} events): ms per interval, by quarter of the run")
    print("| quarter | 1 | 2 | 3 | 4 |")
    print("|---|---:|---:|---:|---:|")
    print("| ms per interval | " + " | ".join(f"{1e3 * q.mean():.1f}" for q in quarters) + " |")


def hertz_table() -> None:
    print("| elements per half-width | nodes | b error | p0 error |")
    print("|---:|---:|---:|---:|")
    for k in (4, 8, 16, 32):
        m = measure_hertz(k)
        print(f"| {k} | {m.nodes} | {100 * m.half_width_error:+.2f} % | {100 * m.peak_pressure_error:+.2f} % |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--hertz", action="store_true", help="also print the Hertz convergence table")
    args = parser.parse_args()
    time_example(args.repeat)
    time_per_event()
    if args.hertz:
        hertz_table()


if __name__ == "__main__":
    main()
