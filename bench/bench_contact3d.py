"""Benchmark: the 3D contact benchmarks (Hertz, Cattaneo–Mindlin) under mesh refinement.

Hertz: the elastic hemisphere pressed on the frictionless table (`hemisphere_on_plane`) and the
frictionless fingertip pressed into the bonded block (`indented_block`), both E = 1 MPa, ν = 0.3,
R = 10 mm, a → 0.1R, k elements per a at the contact. Cattaneo–Mindlin: the block and tip with
ν = 0.45, μ = 0.5 (`cattaneo_stick_zones_3d`). Each case runs in a fresh process. Prints Markdown
tables and writes the raw numbers (every stick zone, the cost per event time by tenth of each press,
the least over `--repeat` presses) to `--json`, which `bench.figures` plots.

    .venv/bin/python -m bench.bench_contact3d [--hertz 2 3 4 6 8] [--block 3 4 6] [--cattaneo 3 4 6] [--repeat 1] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from bench.isolated import in_fresh_process


def hertz_case(kind: str, k: float, repeat: int, queue) -> None:
    """Build, press `repeat` times (each interval's cost: its least over the runs, which are identical), measure."""
    import numpy as np

    from bench.event_costs import by_part, contacts_per_interval, interval_seconds
    from solver.analytic3d import hemisphere_on_plane, indented_block, measure_hertz_3d, press

    start = time.perf_counter()
    model = (hemisphere_on_plane if kind == "sphere" else indented_block)(k)
    built = time.perf_counter()
    repeats = []
    for _ in range(repeat):
        pressing = time.perf_counter()
        stamps: list[float] = []
        run = press(model, progress=lambda _: stamps.append(time.perf_counter()))
        repeats.append(interval_seconds(pressing, stamps))
    m = measure_hertz_3d(model, run)
    seconds = np.min(repeats, axis=0)
    queue.put(
        {
            "setup": kind,
            "elements_per_a": k,
            "nodes": model.mesh.n_nodes,
            "tets": len(model.mesh.tets),
            "contact_nodes": int((run.state.body == model.body).sum()),
            "all_contact_nodes": len(run.state.nodes),
            "events_measured": m.events,
            "events": len(run.events),
            "event_times": len(stamps),
            "radius_error": m.radius_error,
            "radius_error_elements": m.radius_error_elements,
            "pressure_error": m.pressure_error,
            "approach_error": m.approach_error,
            "build_s": built - start,
            "repeats": repeat,
            "press_s": float(seconds.sum()),
            "tenths": by_part(seconds, contacts_per_interval(run.frames, len(seconds))),
        }
    )


def cattaneo_case(k: float, queue) -> None:
    from collections import Counter

    from solver.analytic3d import cattaneo_stick_zones_3d

    start = time.perf_counter()
    run = cattaneo_stick_zones_3d(k)
    elapsed = time.perf_counter() - start
    queue.put(
        {
            "elements_per_a": k,
            "nodes": run.model.mesh.n_nodes,
            "seconds": elapsed,
            "tangential_events": dict(sorted(Counter(event.type for event in run.tangential.events).items())),
            "zones": [
                {
                    "tangential_ratio": zone.tangential_ratio,
                    "stick_radius": zone.area_radius / zone.contact_radius,
                    "expected": zone.expected,
                    "contact_radius": zone.contact_radius,
                    "offset": zone.offset,
                    "normal_load_ratio": zone.normal_load_ratio,
                    "stick_nodes": len(zone.stick_nodes),
                }
                for zone in run.zones
            ],
        }
    )


def hertz_row(r: dict) -> str:
    return (
        f"| {r['setup']} | {r['elements_per_a']:g} | {r['nodes']} | {r['tets']} | {r['contact_nodes']} | {r['events_measured']} | "
        f"{100 * r['radius_error']:+.2f} % | {r['radius_error_elements']:.2f} | {100 * r['pressure_error']:+.2f} % | "
        f"{100 * r['approach_error']:+.2f} % | {r['build_s']:.1f} | {r['press_s']:.1f} |"
    )


def cattaneo_rows(r: dict) -> str:
    events = ", ".join(f"{kind} {count}" for kind, count in r["tangential_events"].items())
    rows = []
    for target in (0.25, 0.5, 0.75):
        zone = min(r["zones"], key=lambda z: abs(z["tangential_ratio"] - target))
        rows.append(
            f"| {r['elements_per_a']:g} | {r['nodes']} | {target} | {zone['tangential_ratio']:.3f} | {zone['stick_radius']:.3f} | "
            f"{zone['expected']:.3f} | {zone['stick_radius'] - zone['expected']:+.3f} | {zone['contact_radius']:.3f} | "
            f"{zone['offset']:+.3f} | {100 * (1 - zone['normal_load_ratio']):+.2f} % | {events} | {r['seconds']:.0f} |"
        )
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hertz", type=float, nargs="*", default=[2, 3, 4, 6, 8], help="elements per a, hemisphere on the plane")
    parser.add_argument("--block", type=float, nargs="*", default=[3, 4, 6], help="elements per a, tip into the block")
    parser.add_argument("--cattaneo", type=float, nargs="*", default=[3, 4, 6], help="elements per a")
    parser.add_argument("--repeat", type=int, default=1, help="presses per Hertz case; each interval's fastest counts")
    parser.add_argument("--json", type=Path, default=Path("bench/out/contact3d.json"), help="where to write the raw numbers")
    args = parser.parse_args()
    print(
        "| set-up | elements per a | nodes | tets | contact nodes | A events measured | a error (mean) | "
        "max abs(r − a) / h | p0 error | approach error (centre vs 2a–3a) | mesh + factor s | press s |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    hertz = []
    for kind, ks in (("sphere", args.hertz), ("block", args.block)):
        for k in ks:
            hertz.append(in_fresh_process(hertz_case, kind, k, args.repeat))
            print(hertz_row(hertz[-1]), flush=True)
    print()
    print(
        "| elements per a | nodes | target Q/μP | at Q/μP | c/a FE | (1 − Q/μP)^(1/3) | difference (per a) | "
        "a_FE / a_Hertz | stick-zone offset (per a) | drop of P | tangential events | s |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    cattaneo = []
    for k in args.cattaneo:
        cattaneo.append(in_fresh_process(cattaneo_case, k))
        print(cattaneo_rows(cattaneo[-1]), flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    machine = {"cpus": os.cpu_count(), "load_average_at_end": os.getloadavg()}
    args.json.write_text(json.dumps({"hertz": hertz, "cattaneo": cattaneo, "machine": machine}, indent=1) + "\n")


if __name__ == "__main__":
    main()
