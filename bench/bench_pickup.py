"""Benchmark: Algorithm 2 end to end on the thesis' §5.5 sphere (and optionally finer spheres).

Each case runs in a fresh process (peak memory is its own). Times per phase: meshing, stiffness
and factorisation (`resting_solid`), force closure, rest (gravity ramp), squeeze with a lift test
after every configuration update, lift (to release and carried to the lift height); events per
phase and the cost per event. Prints a Markdown table.

    PYTHONPATH=. .venv/bin/python bench/bench_pickup.py [--resolutions 328 1000] [--method sparse]
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing
import resource
import time

log = logging.getLogger("bench_pickup")


def run_case(resolution: int, method: str, queue) -> None:
    from solver.fem import gravity_loads, tetrahedral_stiffness
    from solver.mesh3d import sphere_mesh
    from solver.pickup import PickupParameters, RestingSolid, pick_up, resting_solid
    from solver.reduced import ContactReduction

    start = time.perf_counter()
    mesh = sphere_mesh(0.05, resolution)
    meshed = time.perf_counter()
    solid = resting_solid(mesh, 5e4, 0.03, 0.42)
    if method == "spectral":
        K = tetrahedral_stiffness(solid.mesh.nodes, solid.mesh.tets, 5e4, 0.03)
        solid = RestingSolid(
            solid.mesh, solid.rotation, solid.table_triangle, solid.table_height,
            ContactReduction(K, solid.mesh.nodes, method="spectral"),
            gravity_loads(solid.mesh.nodes, solid.mesh.tets, 0.42).ravel(), solid.mass,
        )
    factored = time.perf_counter()
    parameters = PickupParameters(
        finger_points=((-0.00756, -0.0416, 0.0135), (-0.0110, 0.0529, 0.0141)), tip_radius=0.02,
        mu_finger=0.8, mu_table=0.8, d1=(-0.0505, 0.9570, -0.2856), d2=(-0.0196, -0.9331, -0.3590),
        s=1.0, max_depth=0.025, eta=0.2, lift_height=0.02,
    )
    try:
        result = pick_up(solid, parameters)
    except Exception as error:  # report the failure in the table instead of losing the other cases
        queue.put({"resolution": resolution, "method": method, "nodes": mesh.n_nodes, "error": str(error)})
        return
    done = time.perf_counter()
    events = {phase: len(run.events) for phase, run in result.phases.items()}
    lift_events = events.get("lift", 0) + events.get("carry", 0)
    queue.put({
        "resolution": resolution, "method": method, "nodes": mesh.n_nodes, "status": result.status,
        "mesh_s": meshed - start, "factor_s": factored - meshed, "total_s": done - start,
        "solve_s": done - factored,
        "rest_s": result.timings.get("rest", 0.0), "squeeze_s": result.timings.get("squeeze", 0.0),
        "lift_s": result.timings.get("lift", 0.0), "lift_tests": len(result.lift_tests),
        "events_rest": events.get("rest", 0), "events_squeeze": events.get("squeeze", 0), "events_lift": lift_events,
        "ms_per_event": 1e3 * (done - factored) / max(sum(events.values()), 1),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    })


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolutions", type=int, nargs="+", default=[328])
    parser.add_argument("--method", choices=("sparse", "spectral", "both"), default="both")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    methods = ("sparse", "spectral") if args.method == "both" else (args.method,)
    context = multiprocessing.get_context("spawn")
    print("| surface vertices | nodes | method | status | mesh s | factor s | rest s | squeeze s (lift tests) | lift s | events rest/squeeze/lift | ms/event | solve s | total s | peak MB |")
    print("|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for resolution in args.resolutions:
        for method in methods:
            queue = context.Queue()
            process = context.Process(target=run_case, args=(resolution, method, queue))
            process.start()
            row = queue.get()
            process.join()
            if "error" in row:
                print(f"| {resolution} | {row['nodes']} | {method} | error: {row['error']} |" + " |" * 10)
                continue
            print(
                f"| {resolution} | {row['nodes']} | {method} | {row['status']} | {row['mesh_s']:.2f} | {row['factor_s']:.3f} "
                f"| {row['rest_s']:.3f} | {row['squeeze_s']:.2f} ({row['lift_tests']}) | {row['lift_s']:.2f} "
                f"| {row['events_rest']}/{row['events_squeeze']}/{row['events_lift']} | {row['ms_per_event']:.1f} "
                f"| {row['solve_s']:.2f} | {row['total_s']:.2f} | {row['peak_mb']:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
