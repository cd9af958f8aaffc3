"""Benchmark: the event-driven engine on the bundled §4.4 example and on growing meshes.

Times the whole pre-grasp + Algorithm 1 of `examples/resist_convex.json` (about 2k nodes), split
into meshing/factorisation, squeeze and resistance; events per second; and the cost per event time
of the 2D Hertz press at 4 to 32 elements per half-width (the least of `--repeat` runs), by quarter
of the run (it must not grow with the number of past events). `--hertz` adds the 2D Hertz
convergence table, `--cattaneo K ...` the 2D Cattaneo–Mindlin stick zones at K elements per
half-width. Prints Markdown tables and writes the raw numbers to `--json`, which `bench.figures` plots.

    .venv/bin/python -m bench.bench_events [--repeat 3] [--hertz] [--cattaneo 8 16 32] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from app.frictional import solve_frictional
from app.scenario import load_scenario
from app.solve import build_model, first_contacts
from bench.event_costs import by_part, contacts_per_interval, interval_seconds
from solver.analytic import cattaneo_stick_zones, indentation_block, measure_hertz, press_until_half_width

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "resist_convex.json"
HERTZ_ELEMENTS = (4, 8, 16, 32)


def time_example(repeat: int) -> dict:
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
                build_s=built - start,
                squeeze_s=squeeze_end - built,
                resistance_s=done - squeeze_end,
                total_s=done - start,
                events=len(result.events),
                nodes=len(result.mesh.nodes),
                status=result.status,
            )
        )
    best = min(rows, key=lambda row: row["total_s"])
    best["events_per_s"] = best["events"] / (best["squeeze_s"] + best["resistance_s"])
    print(f"resist_convex: {best['nodes']} nodes, {best['events']} events, status {best['status']}")
    print("| mesh + factorisation s | squeeze s | resistance s | total s | events/s |")
    print("|---:|---:|---:|---:|---:|")
    print(
        f"| {best['build_s']:.3f} | {best['squeeze_s']:.3f} | {best['resistance_s']:.3f} | {best['total_s']:.3f} "
        f"| {best['events_per_s']:.0f} |"
    )
    return best


def time_per_event(elements: int, repeat: int) -> dict:
    """Cost per event time of the Hertz press at `elements` per half-width, by quarter and tenth of the run.

    The run is deterministic, so each interval's cost is its least over `repeat` runs (the shared
    machine's load only ever adds to it).
    """
    block = indentation_block(elements)
    repeats = []
    for _ in range(repeat):
        start = time.perf_counter()
        stamps: list[float] = []
        run = press_until_half_width(block, elements, progress=lambda _: stamps.append(time.perf_counter()))
        repeats.append(interval_seconds(start, stamps))
    seconds = np.min(repeats, axis=0)
    return {
        "elements_per_half_width": elements,
        "nodes": block.mesh.n_nodes,
        "events": len(run.events),
        "event_times": len(stamps),
        "repeats": repeat,
        "press_s": float(seconds.sum()),
        "all_contact_nodes": len(run.state.nodes),
        "quarters_ms": [1e3 * float(q.mean()) for q in np.array_split(seconds, 4)],
        "tenths": by_part(seconds, contacts_per_interval(run.frames, len(seconds))),
    }


def print_costs(rows: list[dict]) -> None:
    print("Hertz press: ms per event time (interval), whole run and by quarter of the run")
    print("| elements per half-width | nodes | events | event times | ms per event time | quarter 1 | 2 | 3 | 4 |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        quarters = " | ".join(f"{q:.1f}" for q in r["quarters_ms"])
        print(
            f"| {r['elements_per_half_width']} | {r['nodes']} | {r['events']} | {r['event_times']} "
            f"| {1e3 * r['press_s'] / r['event_times']:.1f} | {quarters} |"
        )


def hertz_table() -> list[dict]:
    print("| elements per half-width | nodes | b error | p0 error |")
    print("|---:|---:|---:|---:|")
    rows = []
    for k in HERTZ_ELEMENTS:
        m = measure_hertz(k)
        rows.append(
            {
                "elements_per_half_width": k,
                "nodes": m.nodes,
                "half_width_error": m.half_width_error,
                "peak_pressure_error": m.peak_pressure_error,
            }
        )
        print(f"| {k} | {m.nodes} | {100 * m.half_width_error:+.2f} % | {100 * m.peak_pressure_error:+.2f} % |")
    return rows


def cattaneo_table(elements: list[int]) -> list[dict]:
    """The stick zones of `cattaneo_stick_zones` (μ = 0.5); the table shows those nearest 0.25, 0.5, 0.75 of μP."""
    print("| elements per b | target Q/μP | at Q/μP | c/b FE | c/b theory | difference (per b) | stick-zone offset (per b) | drop of P |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for k in elements:
        zones = cattaneo_stick_zones(elements=k, mu=0.5)
        for target in (0.25, 0.5, 0.75):
            z = min(zones, key=lambda z: abs(z.tangential_ratio - target))
            print(
                f"| {k} | {target} | {z.tangential_ratio:.3f} | {z.half_width:.3f} | {z.expected:.3f} | {z.half_width - z.expected:+.3f} "
                f"| {z.offset:+.3f} | {100 * (1 - z.normal_load_ratio):.2f} % |"
            )
        rows.append(
            {
                "elements_per_half_width": k,
                "zones": [
                    {
                        "tangential_ratio": z.tangential_ratio,
                        "stick_half_width": z.half_width,
                        "expected": z.expected,
                        "offset": z.offset,
                        "normal_load_ratio": z.normal_load_ratio,
                        "stick_nodes": len(z.stick_nodes),
                    }
                    for z in zones
                ],
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3, help="runs of the example and of each press; the fastest counts")
    parser.add_argument("--hertz", action="store_true", help="also print the Hertz convergence table")
    parser.add_argument(
        "--cattaneo", type=int, nargs="+", default=[], metavar="K", help="also the Cattaneo–Mindlin stick zones at K elements per b"
    )
    parser.add_argument("--json", type=Path, default=Path("bench/out/events.json"), help="where to write the raw numbers")
    args = parser.parse_args()
    results: dict = {"example": time_example(args.repeat)}
    results["cost_per_event"] = [time_per_event(k, args.repeat) for k in HERTZ_ELEMENTS]
    print_costs(results["cost_per_event"])
    if args.hertz:
        results["hertz"] = hertz_table()
    if args.cattaneo:
        results["cattaneo"] = cattaneo_table(args.cattaneo)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    results["machine"] = {"cpus": os.cpu_count(), "load_average_at_end": os.getloadavg()}
    args.json.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
