"""Benchmark: Algorithm 2 end to end on the thesis' §5.5 sphere and on finer spheres of the same set-up.

Each case runs in a fresh process (peak memory is its own). Times per phase: meshing, stiffness
and factorisation (`resting_solid`), rest (gravity ramp), squeeze with a lift test after every
configuration update, lift (to release and carried to the lift height); events per phase and the
cost per event: per phase, and by tenth of the run (the wall time from one event time to the
next, including the lift test after it, averaged over consecutive tenths of all the events), to
show that it does not grow with the number of events. The spectral method (the thesis') is run on
the same mesh where its dense matrices fit in memory (`--max-spectral-gb`); otherwise the memory it
would need is printed. Prints Markdown tables and writes the raw numbers to `--json`, which
`bench.figures` plots.

    .venv/bin/python -m bench.bench_pickup                                  # §5.5 mesh, sparse and spectral
    .venv/bin/python -m bench.bench_pickup --nodes 20000                    # a sphere of about 20k nodes
    .venv/bin/python -m bench.bench_pickup --resolutions 328 1500 --method sparse
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import resource
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("bench_pickup")

THESIS_RESOLUTION = 328
"""The §5.5 mesh: 328 surface vertices, interior coarsened 2× (379 nodes); finer cases use a uniform interior."""


def resolution_for(nodes: int) -> int:
    """Surface vertices of a uniform sphere mesh with about `nodes` nodes (measured: n ≈ 0.057·r^1.5)."""
    return int(round((nodes / 0.057) ** (2 / 3), -2))


def run_case(resolution: int, method: str, queue) -> None:
    from solver.fem import gravity_loads, tetrahedral_stiffness
    from solver.mesh3d import sphere_mesh
    from solver.pickup import SECTION_5_5, SECTION_5_5_SPHERE, RestingSolid, pick_up, resting_solid
    from solver.reduced import ContactReduction

    start = time.perf_counter()
    coarsening = 2.0 if resolution == THESIS_RESOLUTION else 1.0
    mesh = sphere_mesh(SECTION_5_5_SPHERE["radius"], resolution, interior_coarsening=coarsening)
    meshed = time.perf_counter()
    solid = resting_solid(mesh, SECTION_5_5_SPHERE["E"], SECTION_5_5_SPHERE["nu"], SECTION_5_5_SPHERE["mass"])
    if method == "spectral":
        K = tetrahedral_stiffness(solid.mesh.nodes, solid.mesh.tets, SECTION_5_5_SPHERE["E"], SECTION_5_5_SPHERE["nu"])
        reduction = ContactReduction(K, solid.mesh.nodes, method="spectral")
        surface = solid.mesh.surface_nodes
        reduction.prioritize_rows((3 * surface[:, None] + np.arange(3)).ravel())
        solid = RestingSolid(
            solid.mesh,
            solid.rotation,
            solid.table_triangle,
            solid.table_height,
            reduction,
            gravity_loads(solid.mesh.nodes, solid.mesh.tets, SECTION_5_5_SPHERE["mass"]).ravel(),
            solid.mass,
            solid.surface_areas,
        )
    factored = time.perf_counter()
    stamps: list[tuple[str, float]] = []
    try:
        result = pick_up(solid, SECTION_5_5, progress=lambda phase, _: stamps.append((phase, time.perf_counter())))
    except Exception as error:  # report the failure in the table instead of losing the other cases
        queue.put({"resolution": resolution, "method": method, "nodes": mesh.n_nodes, "error": str(error)})
        return
    done = time.perf_counter()
    events = {phase: len(run.events) for phase, run in result.phases.items()}
    # One progress call per interval: the time between two is one event time's work (settle, frame,
    # lift test, next interval). Event times, not events: simultaneous events share one.
    phases = [phase for phase, _ in stamps[1:]]
    costs = np.diff([t for _, t in stamps]) if len(stamps) > 1 else np.zeros(0)
    per_phase = {}
    for phase in ("rest", "squeeze", "lift", "carry"):
        mine = costs[[p == phase for p in phases]] if len(costs) else np.zeros(0)
        per_phase[phase] = (1e3 * mine.mean() if len(mine) else 0.0, len(mine))
    tenths = [1e3 * part.mean() for part in np.array_split(costs, 10) if len(part)] if len(costs) >= 10 else []
    # Contact nodes at each event time (frames after the first of each phase), by the same tenths.
    sizes = [len(frame.nodes) for run in result.phases.values() for frame in run.frames[1:]]
    contact_tenths = (
        [float(np.mean(part)) for part in np.array_split(np.array(sizes[: len(costs)]), 10) if len(part)] if len(costs) >= 10 else []
    )
    queue.put(
        {
            "resolution": resolution,
            "method": method,
            "nodes": mesh.n_nodes,
            "status": result.status,
            "mesh_s": meshed - start,
            "factor_s": factored - meshed,
            "total_s": done - start,
            "solve_s": done - factored,
            "rest_s": result.timings.get("rest", 0.0),
            "squeeze_s": result.timings.get("squeeze", 0.0),
            "lift_s": result.timings.get("lift", 0.0),
            "lift_tests": len(result.lift_tests),
            "events": events,
            "per_phase": per_phase,
            "tenths": tenths,
            "contact_tenths": contact_tenths,
            "event_times": len(costs),
            "lift_depth": result.lift_depth,
            "release": result.release_height,
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
    )


def measure(resolution: int, method: str) -> dict:
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=run_case, args=(resolution, method, queue))
    process.start()
    row = queue.get()
    process.join()
    return row


def spectral_gigabytes(nodes: int) -> float:
    """Memory the dense spectral method needs for K and its eigenvectors: 2·(3n)²·8 bytes, GB."""
    return 2 * (3 * nodes) ** 2 * 8 / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolutions", type=int, nargs="*", default=None, help="surface vertices per case")
    parser.add_argument("--nodes", type=int, nargs="*", default=[], help="cases of about this many nodes (uniform mesh)")
    parser.add_argument("--method", choices=("sparse", "spectral", "both"), default="both")
    parser.add_argument("--max-spectral-gb", type=float, default=2.0, help="run the spectral method only below this dense memory")
    parser.add_argument("--json", type=Path, default=Path("bench/out/pickup.json"), help="where to write the raw numbers")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    resolutions = list(args.resolutions if args.resolutions is not None else ([] if args.nodes else [THESIS_RESOLUTION]))
    resolutions += [resolution_for(n) for n in args.nodes]
    methods = ("sparse", "spectral") if args.method == "both" else (args.method,)
    rows = []
    for resolution in resolutions:
        nodes = None
        for method in methods:
            if method == "spectral" and nodes is not None and spectral_gigabytes(nodes) > args.max_spectral_gb:
                rows.append(
                    {
                        "resolution": resolution,
                        "method": method,
                        "nodes": nodes,
                        "error": f"not run: dense K and its eigenvectors need {spectral_gigabytes(nodes):.0f} GB",
                    }
                )
                continue
            rows.append(measure(resolution, method))
            nodes = rows[-1]["nodes"]
            log.info("done %s", rows[-1])
    print(
        "| surface vertices | nodes | method | status | mesh s | factor s | rest s | squeeze s (lift tests) | lift s | events rest/squeeze/lift+carry | solve s | total s | peak MB |"
    )
    print("|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    sparse_solve = {}
    for row in rows:
        if "error" in row:
            print(f"| {row['resolution']} | {row['nodes']} | {row['method']} | {row['error']} |" + " |" * 9)
            continue
        ev = row["events"]
        if row["method"] == "sparse":
            sparse_solve[row["resolution"]] = row["solve_s"]
        print(
            f"| {row['resolution']} | {row['nodes']} | {row['method']} | {row['status']} | {row['mesh_s']:.2f} | {row['factor_s']:.3f} "
            f"| {row['rest_s']:.3f} | {row['squeeze_s']:.2f} ({row['lift_tests']}) | {row['lift_s']:.2f} "
            f"| {ev.get('rest', 0)}/{ev.get('squeeze', 0)}/{ev.get('lift', 0) + ev.get('carry', 0)} "
            f"| {row['solve_s']:.2f} | {row['total_s']:.2f} | {row['peak_mb']:.0f} |"
        )
    print()
    print(
        "| surface vertices | method | ms per event time: rest / squeeze / lift / carry (count) | by tenth of the run, ms (contact nodes) | spectral/sparse: solve, total |"
    )
    print("|---:|---|---|---|---:|")
    sparse_total = {row["resolution"]: row["total_s"] for row in rows if row["method"] == "sparse" and "error" not in row}
    for row in rows:
        if "error" in row:
            continue
        phases = " / ".join(f"{ms:.1f} ({n})" for ms, n in row["per_phase"].values())
        ratio = ""
        if row["method"] == "spectral" and row["resolution"] in sparse_solve:
            ratio = f"{row['solve_s'] / sparse_solve[row['resolution']]:.1f}×, {row['total_s'] / sparse_total[row['resolution']]:.1f}×"
        tenths = ", ".join(f"{t:.1f} ({c:.0f})" for t, c in zip(row["tenths"], row["contact_tenths"]))
        print(f"| {row['resolution']} | {row['method']} | {phases} | {tenths} | {ratio} |")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
