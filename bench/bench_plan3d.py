"""Benchmark: screening every pair of a solid's surface vertices for the pickup (issue 17, 3D; not a timed test).

For §5.5 spheres of increasing surface resolution: the K⁺ columns of every surface vertex (`surface_block`,
one solve with 3·b right-hand sides on the factorisation of `resting_solid`), the pairs' algebra for all b(b−1)/2
unordered pairs (`screen_surface_pairs`) and the pickup screen (`screen_pickup`: the reachable vertices, the
admissible pairs, Algorithm 2's force-closure LP on the best 200). Goal (issue 17): all 53k pairs of the
thesis' 328-vertex sphere in under 5 s. Each resolution runs in this process, one after the other.

    .venv/bin/python -m bench.bench_plan3d [--resolutions 328 1000 2000]
"""

from __future__ import annotations

import argparse
import os
import time


def case(resolution: int) -> str:
    from solver.mesh3d import sphere_mesh
    from solver.pickup import SECTION_5_5, SECTION_5_5_SPHERE, resting_solid, surface_vertex_normals
    from solver.planning import screen_pickup, screen_surface_pairs, surface_block, unordered_pairs

    tic = time.perf_counter()
    mesh = sphere_mesh(SECTION_5_5_SPHERE["radius"], resolution, interior_coarsening=2.0 if resolution == 328 else 1.0)
    solid = resting_solid(mesh, SECTION_5_5_SPHERE["E"], SECTION_5_5_SPHERE["nu"], SECTION_5_5_SPHERE["mass"])
    model_s = time.perf_counter() - tic
    surface = mesh.surface_nodes
    tic = time.perf_counter()
    block = surface_block(solid.reduction, surface, surface_vertex_normals(mesh.nodes, mesh.surface)[surface])
    solves_s = time.perf_counter() - tic
    pairs = unordered_pairs(len(surface))
    tic = time.perf_counter()
    screen = screen_surface_pairs(block, pairs, SECTION_5_5.mu_finger)
    algebra_s = time.perf_counter() - tic
    tic = time.perf_counter()
    pickup = screen_pickup(solid, SECTION_5_5.tip_radius, SECTION_5_5.mu_finger, SECTION_5_5.mu_table)
    pickup_s = time.perf_counter() - tic
    return (
        f"| {len(surface):,} | {mesh.n_nodes:,} | {len(pairs):,} | {model_s:.2f} | {solves_s:.3f} | {algebra_s:.3f} | "
        f"**{solves_s + algebra_s:.3f}** | {len(pairs) / algebra_s:,.0f} | {int(screen.admissible.sum()):,} | "
        f"{len(pickup.screen.pairs):,} | {int(pickup.closure_tested.sum())} | {pickup_s:.2f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolutions", type=int, nargs="+", default=[328, 1000, 2000])
    args = parser.parse_args()
    print(
        "| surface vertices | nodes | pairs | mesh + factor s | surface solves s | pairs' algebra s | screening s | pairs/s (algebra) "
        "| admissible pairs | reachable pairs | force-closure LPs | screen_pickup s (cached columns) |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for resolution in args.resolutions:
        print(case(resolution), flush=True)
    print(f"\nload average at the end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
