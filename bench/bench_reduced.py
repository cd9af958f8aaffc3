"""Benchmark: factor-once sparse ContactReduction against the thesis' spectral construction.

For 2D ellipse meshes from about 200 to 50k nodes, times (each case in a fresh process, so peak
memory is its own): mesh + stiffness assembly, the factorisation (sparse: grounded Cholesky;
spectral: dense eigendecomposition), and `reduced_stiffness` for contact sets of 2 and 40 nodes.
Prints a Markdown table; `--max-spectral-nodes` bounds the dense method (memory 8·(2n)² bytes).
`--growing` times instead a contact that grows: 30 contact sets on a disk, each the last plus its next
boundary node (as event A adds them), with and without `ContactReduction.prefetch_near` (the boundary as
candidates), fastest of `--repeat` runs each.

    .venv/bin/python -m bench.bench_reduced [--sizes 200 800 3000 12000 50000] [--growing 8500 --repeat 5]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from bench.isolated import in_fresh_process

AXES = (0.06, 0.04)


def edge_length_for(nodes: int) -> float:
    # Empirically, ellipse_mesh gives about 1.8·area/h² nodes (interior edges average 0.83 h) for these semi-axes.
    area = np.pi * AXES[0] * AXES[1]
    return float(np.sqrt(1.8 * area / nodes))


def run_case(target_nodes: int, method: str, factorization: str, queue) -> None:
    from solver.fem import plane_stress_stiffness
    from solver.mesh import ellipse_mesh
    from solver.reduced import ContactReduction

    start = time.perf_counter()
    mesh = ellipse_mesh(AXES, edge_length_for(target_nodes))
    K = plane_stress_stiffness(mesh.nodes, mesh.triangles, E=2e5, nu=0.3, thickness=0.01)
    assembled = time.perf_counter()
    red = ContactReduction(K, mesh.nodes, method=method, factorization=factorization)
    factored = time.perf_counter()
    loop = mesh.boundary
    two = loop[[0, len(loop) // 2]]
    red.reduced_stiffness(two)
    two_done = time.perf_counter()
    forty = loop[np.linspace(0, len(loop), 40, endpoint=False).astype(int)]
    red.reduced_stiffness(np.setdiff1d(forty, two))  # fresh DOFs: 2·38 new solves plus the dense reduction
    forty_done = time.perf_counter()
    queue.put(
        dict(
            nodes=mesh.n_nodes,
            method=f"{method}/{factorization}" if method == "sparse" else method,
            assembly=assembled - start,
            factor=factored - assembled,
            c2=two_done - factored,
            c40=forty_done - two_done,
            peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        )
    )


def growing_case(target_nodes: int, repeat: int, queue) -> None:
    from solver.fem import plane_stress_stiffness
    from solver.mesh import ellipse_mesh
    from solver.reduced import PREFETCH_NODES, ContactReduction

    radius = 0.05
    mesh = ellipse_mesh((radius, radius), float(np.sqrt(1.8 * np.pi * radius**2 / target_nodes)))
    K = plane_stress_stiffness(mesh.nodes, mesh.triangles, E=2e5, nu=0.3, thickness=0.01)
    sets = [mesh.boundary[: 2 + k] for k in range(30)]
    row = dict(nodes=mesh.n_nodes)
    for label, count in (("plain", 0), ("prefetch", PREFETCH_NODES)):
        times, factor_times = [], []
        for _ in range(repeat):
            start = time.perf_counter()
            red = ContactReduction(K, mesh.nodes)
            factored = time.perf_counter()
            red.prefetch_near(mesh.boundary, count)
            for contacts in sets:
                red.reduced_stiffness(contacts)
            times.append(time.perf_counter() - factored)
            factor_times.append(factored - start)
        row[label] = min(times)
        row[f"{label}_columns"] = red._n_columns
        row["factor"] = min(factor_times)
    queue.put(row)


def measure(target_nodes: int, method: str, factorization: str = "auto") -> dict:
    return in_fresh_process(run_case, target_nodes, method, factorization)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[200, 800, 3000, 12000, 50000])
    parser.add_argument("--max-spectral-nodes", type=int, default=3000)
    parser.add_argument("--superlu", action="store_true", help="also time the SuperLU fallback")
    parser.add_argument("--growing", type=int, nargs="*", help="nodes of the disks for the growing-contact case (e.g. 8500)")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    if args.growing:
        print("| nodes | factorisation s | 30 growing sets s | with prefetch s | columns solved (plain / prefetch) |")
        print("|---:|---:|---:|---:|---:|")
        for size in args.growing:
            row = in_fresh_process(growing_case, size, args.repeat)
            print(
                f"| {row['nodes']} | {row['factor']:.3f} | {row['plain']:.3f} | {row['prefetch']:.3f} "
                f"| {row['plain_columns']} / {row['prefetch_columns']} |"
            )
        return
    rows = []
    for size in args.sizes:
        cases = [("sparse", "cholmod")] + ([("sparse", "superlu")] if args.superlu else [])
        if size <= args.max_spectral_nodes:
            cases.append(("spectral", "auto"))
        results = {f"{m}/{f}" if m == "sparse" else m: measure(size, m, f) for m, f in cases}
        for result in results.values():
            rows.append(result)
        if "spectral" in results:
            sparse, spectral = results["sparse/cholmod"], results["spectral"]
            ratio = (spectral["factor"] + spectral["c40"]) / (sparse["factor"] + sparse["c40"])
            rows[-1]["ratio"] = ratio
    print("| nodes | method | assembly s | factorisation s | C, 2 nodes s | C, 40 nodes s | factor + 40 s | spectral/sparse | peak MB |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        total = row["factor"] + row["c40"]
        ratio = f"{row['ratio']:.0f}×" if "ratio" in row else ""
        print(
            f"| {row['nodes']} | {row['method']} | {row['assembly']:.3f} | {row['factor']:.4f} | {row['c2']:.4f} "
            f"| {row['c40']:.4f} | {total:.3f} | {ratio} | {row['peak_mb']:.0f} |"
        )


if __name__ == "__main__":
    main()
