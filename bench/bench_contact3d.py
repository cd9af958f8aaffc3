"""Benchmark: the 3D contact benchmarks (Hertz, Cattaneo–Mindlin) under mesh refinement, for the README table.

Hertz: the elastic hemisphere pressed on the frictionless table (`hemisphere_on_plane`) and the
frictionless fingertip pressed into the bonded block (`indented_block`), both E = 1 MPa, ν = 0.3,
R = 10 mm, a → 0.1R, k elements per a at the contact. Cattaneo–Mindlin: the block and tip with
ν = 0.45, μ = 0.5 (`cattaneo_stick_zones_3d`). Each case runs in a fresh process. Prints Markdown tables.

    PYTHONPATH=. .venv/bin/python bench/bench_contact3d.py [--hertz 2 3 4 6 8] [--block 3 4 6] [--cattaneo 3 4 6]
"""

from __future__ import annotations

import argparse
import time

from bench.isolated import in_fresh_process


def hertz_case(kind: str, k: float, queue) -> None:
    from solver.analytic3d import hemisphere_on_plane, indented_block, measure_hertz_3d, press

    start = time.perf_counter()
    model = (hemisphere_on_plane if kind == "sphere" else indented_block)(k)
    built = time.perf_counter()
    run = press(model)
    pressed = time.perf_counter()
    m = measure_hertz_3d(model, run)
    contacts = int((run.state.body == model.body).sum())
    row = (
        f"| {kind} | {k:g} | {model.mesh.n_nodes} | {len(model.mesh.tets)} | {contacts} | {m.events} | "
        f"{100 * m.radius_error:+.2f} % | {m.radius_error_elements:.2f} | {100 * m.pressure_error:+.2f} % | "
        f"{100 * m.approach_error:+.2f} % | {built - start:.1f} | {pressed - built:.1f} |"
    )
    queue.put({"row": row})


def cattaneo_case(k: float, queue) -> None:
    from collections import Counter

    from solver.analytic3d import cattaneo_stick_zones_3d

    start = time.perf_counter()
    run = cattaneo_stick_zones_3d(k)
    elapsed = time.perf_counter() - start
    counts = Counter(event.type for event in run.tangential.events)
    rows = []
    for target in (0.25, 0.5, 0.75):
        zone = min(run.zones, key=lambda z: abs(z.tangential_ratio - target))
        measured = zone.area_radius / zone.contact_radius
        rows.append(
            f"| {k:g} | {run.model.mesh.n_nodes} | {target} | {zone.tangential_ratio:.3f} | {measured:.3f} | "
            f"{zone.expected:.3f} | {measured - zone.expected:+.3f} | {zone.contact_radius:.3f} | {zone.offset:+.3f} | "
            f"{100 * (1 - zone.normal_load_ratio):+.2f} % | C {counts['C']}, D {counts['D']} | {elapsed:.0f} |"
        )
    queue.put({"row": "\n".join(rows)})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hertz", type=float, nargs="*", default=[2, 3, 4, 6, 8], help="elements per a, hemisphere on the plane")
    parser.add_argument("--block", type=float, nargs="*", default=[3, 4, 6], help="elements per a, tip into the block")
    parser.add_argument("--cattaneo", type=float, nargs="*", default=[3, 4, 6], help="elements per a")
    args = parser.parse_args()
    print(
        "| set-up | elements per a | nodes | tets | contact nodes | A events measured | a error (mean) | "
        "max abs(r − a) / h | p0 error | approach error (centre vs 2a–3a) | mesh + factor s | press s |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for k in args.hertz:
        print(in_fresh_process(hertz_case, "sphere", k)["row"], flush=True)
    for k in args.block:
        print(in_fresh_process(hertz_case, "block", k)["row"], flush=True)
    print()
    print(
        "| elements per a | nodes | target Q/μP | at Q/μP | c/a FE | (1 − Q/μP)^(1/3) | difference (per a) | "
        "a_FE / a_Hertz | stick-zone offset (per a) | drop of P | tangential events | s |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    for k in args.cattaneo:
        print(in_fresh_process(cattaneo_case, k)["row"], flush=True)


if __name__ == "__main__":
    main()
