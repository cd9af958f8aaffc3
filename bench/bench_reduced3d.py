"""Benchmark: 3D factor-once ContactReduction (CHOLMOD and SuperLU) against the thesis' spectral method.

Sphere meshes (radius 0.05, the §5.5 material) from the thesis' size up to about 60k DOF. Each case
runs in a fresh process, so the peak memory is its own. Times: meshing (Gmsh), stiffness and
gravity assembly, the factorisation (sparse: grounded Cholesky/LU; spectral: dense
eigendecomposition), the gravity deflection D = K⁺G (one solve), and `reduced_stiffness` for
contact sets of 3 and 40 surface nodes (fresh DOFs: one solve each plus the dense reduction).
Prints a Markdown table.

    .venv/bin/python -m bench.bench_reduced3d [--resolutions 328 1500 4000 7000]
"""

from __future__ import annotations

import argparse
import logging
import resource
import time

import numpy as np

from bench.isolated import in_fresh_process

log = logging.getLogger("bench_reduced3d")


def run_case(resolution: int, method: str, factorization: str, queue) -> None:
    from solver.fem import gravity_loads, tetrahedral_stiffness
    from solver.mesh3d import THESIS_SPHERE_RESOLUTION, sphere_mesh
    from solver.reduced import ContactReduction

    start = time.perf_counter()
    coarsening = 2.0 if resolution == THESIS_SPHERE_RESOLUTION else 1.0
    mesh = sphere_mesh(0.05, resolution, interior_coarsening=coarsening)
    meshed = time.perf_counter()
    K = tetrahedral_stiffness(mesh.nodes, mesh.tets, E=5e4, nu=0.03)
    G = gravity_loads(mesh.nodes, mesh.tets, 0.42)
    assembled = time.perf_counter()
    red = ContactReduction(K, mesh.nodes, method=method, factorization=factorization)
    factored = time.perf_counter()
    red.load_deflection(G)
    gravity = time.perf_counter()
    surface = mesh.surface_nodes
    three = surface[[0, len(surface) // 3, 2 * len(surface) // 3]]
    red.reduced_stiffness(three)
    three_done = time.perf_counter()
    forty = np.setdiff1d(surface[np.linspace(0, len(surface), 40, endpoint=False).astype(int)], three)
    red.reduced_stiffness(forty)
    forty_done = time.perf_counter()
    queue.put(
        dict(
            nodes=mesh.n_nodes,
            dofs=3 * mesh.n_nodes,
            tets=len(mesh.tets),
            method=f"{method}/{factorization}" if method == "sparse" else method,
            mesh=meshed - start,
            assembly=assembled - meshed,
            factor=factored - assembled,
            gravity=gravity - factored,
            c3=three_done - gravity,
            c40=forty_done - three_done,
            peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        )
    )


def measure(resolution: int, method: str, factorization: str = "auto") -> dict:
    return in_fresh_process(run_case, resolution, method, factorization)


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolutions", type=int, nargs="+", default=[328, 1500, 4000, 7000], help="surface vertices of each sphere mesh")
    parser.add_argument("--max-spectral-dofs", type=int, default=4000)
    parser.add_argument("--max-superlu-dofs", type=int, default=70000)
    args = parser.parse_args()
    rows = []
    for resolution in args.resolutions:
        cholmod = measure(resolution, "sparse", "cholmod")
        log.info("resolution %d: %d DOF, CHOLMOD factor %.2f s", resolution, cholmod["dofs"], cholmod["factor"])
        rows.append(cholmod)
        if cholmod["dofs"] <= args.max_superlu_dofs:
            rows.append(measure(resolution, "sparse", "superlu"))
        if cholmod["dofs"] <= args.max_spectral_dofs:
            spectral = measure(resolution, "spectral")
            sparse_total = cholmod["factor"] + cholmod["gravity"] + cholmod["c40"]
            spectral["ratio"] = (spectral["factor"] + spectral["gravity"] + spectral["c40"]) / sparse_total
            rows.append(spectral)
    print(
        "| nodes | DOF | tets | method | mesh s | assembly s | factorisation s | D = K⁺G s | C, 3 nodes s | C, 40 nodes s | spectral/CHOLMOD | peak MB |"
    )
    print("|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        ratio = f"{row['ratio']:.0f}×" if "ratio" in row else ""
        print(
            f"| {row['nodes']} | {row['dofs']} | {row['tets']} | {row['method']} | {row['mesh']:.2f} | {row['assembly']:.3f} "
            f"| {row['factor']:.3f} | {row['gravity']:.4f} | {row['c3']:.4f} | {row['c40']:.3f} | {ratio} | {row['peak_mb']:.0f} |"
        )


if __name__ == "__main__":
    main()
