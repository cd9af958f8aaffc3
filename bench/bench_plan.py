"""Benchmark: grasp planning (`softgrasp plan`, app.plan, solver.planning) on the §4.4 set-up.

1. Screening every pair of the §4.4 mesh's boundary (examples/resist_convex.json: 2,040 nodes, 144 on the
   boundary, 10,153 pairs without A's node): the model (mesh, stiffness, factorisation), the boundary solves
   (the K⁺ columns of every boundary DOF, one solve with several right-hand sides) and the pairs' algebra
   (`screen_pairs`, the tips' placement, the score), each from a fresh model, median of `--repeat`.
2. Pairs per second against the boundary size: the same object meshed finer (`--edges`).
3. Simulation of the best `--candidates` (32) serially in this process, then on a LocalCluster of 1 and of 2
   worker processes: the wall time of the simulation stage, the candidates' solve times added up, the
   scheduling overhead (wall − Σ solve / workers: it includes each worker building its model once) and the
   speed-up of 2 workers over 1; the three rankings must be identical.
4. With `--random N` (default 100; 0 skips it): N random placeable placements simulated on the 2 workers; the
   share of them that the planner's best candidate beats (resists where they do not, or with less work; and
   with ties counted), and the same for its best candidate whose adversary completed its translation.

Prints Markdown tables and writes the raw numbers to `--json`.

    .venv/bin/python -m bench.bench_plan [--repeat 5] [--edges 0.0026 0.0018 0.0013 0.001] [--candidates 32]
        [--random 100] [--json bench/out/plan.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from app.plan import Candidate, PlanSettings, rank_outcomes, screen_scenario, simulate_serially
from app.plan_dask import dask_client, simulate_distributed
from app.scenario import parse_scenario
from app.solve import build_model, first_contacts
from solver.planning import AdversaryPush, Preload, boundary_block, screen_pairs, tips_clear, unordered_pairs

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "resist_convex.json"


def scenario_with_edge(edge: float):
    document = json.loads(EXAMPLE.read_text())
    document["object"]["edge_length"] = edge
    return parse_scenario(document)


def screening_times(edge: float, repeat: int) -> dict:
    """Model, boundary solves and pairs' algebra of all pairs of the boundary, each from a fresh model."""
    scenario = scenario_with_edge(edge)
    runs = []
    for _ in range(repeat):
        started = time.perf_counter()
        model = build_model(scenario)
        built = time.perf_counter()
        loop = model.mesh.boundary
        block = boundary_block(model.reduction, loop, loop)
        solved = time.perf_counter()
        adversary = int(np.flatnonzero(loop == first_contacts(scenario, model.mesh)["A"])[0])
        pairs = unordered_pairs(len(loop), (adversary,))
        screen = screen_pairs(
            block, pairs, (0.4, 0.4), AdversaryPush(adversary, scenario.adversary.translation), Preload("stable", 0.00845)
        )
        tips_clear(block, pairs, (0.02, 0.02), adversary, 0.02)
        np.lexsort((pairs[:, 1], pairs[:, 0], screen.work))
        screened = time.perf_counter()
        runs.append((built - started, solved - built, screened - solved))
    model_s, solves_s, pairs_s = (statistics.median(column) for column in zip(*runs))
    return {
        "edge_length": edge,
        "nodes": model.mesh.n_nodes,
        "boundary_nodes": len(loop),
        "pairs": len(pairs),
        "model_s": model_s,
        "boundary_solves_s": solves_s,
        "pairs_s": pairs_s,
        "screening_s": solves_s + pairs_s,
        "pairs_per_s": len(pairs) / pairs_s,
        "pairs_per_s_with_solves": len(pairs) / (solves_s + pairs_s),
    }


def cpu_of(outcomes) -> float:
    return sum(o.cpu_seconds for o in outcomes)


def outcome_keys(outcomes) -> list:
    return [(o.candidate, o.status, o.reason, o.work) for o in outcomes]


def simulation_times(candidates_count: int) -> dict:
    scenario = scenario_with_edge(0.0026)
    screening = screen_scenario(scenario, PlanSettings(top=candidates_count))
    candidates = screening.candidates(candidates_count)
    started = time.perf_counter()
    serial = simulate_serially(screening.scenario, candidates)
    serial_s = time.perf_counter() - started
    runs = {
        "serial": {"workers": 1, "wall_s": serial_s, "task_s": sum(o.seconds for o in serial), "cpu_s": cpu_of(serial), "startup_s": 0.0}
    }
    ranking = [o.candidate for o in rank_outcomes(serial)]
    for workers in (1, 2):
        started = time.perf_counter()
        with dask_client(workers=workers) as client:
            up = time.perf_counter()
            outcomes = simulate_distributed(client, screening.scenario, candidates)
            done = time.perf_counter()
        assert outcome_keys(outcomes) == outcome_keys(serial), "a distributed run differs from the serial one"
        assert [o.candidate for o in rank_outcomes(outcomes)] == ranking
        task_s = sum(o.seconds for o in outcomes)
        runs[f"{workers} worker{'s' if workers > 1 else ''}"] = {
            "workers": workers,
            "startup_s": up - started,
            "wall_s": done - up,
            "task_s": task_s,
            "cpu_s": cpu_of(outcomes),
            "overhead_s": (done - up) - task_s / workers,
            "load_average": os.getloadavg()[0],
        }
    statuses = {status: sum(o.status == status for o in serial) for status in ("resisted", "failed", "error")}
    return {
        "candidates": candidates_count,
        "runs": runs,
        "speedup_2_over_1": runs["1 worker"]["wall_s"] / runs["2 workers"]["wall_s"],
        "statuses": statuses,
        "ranked": [
            {"F1": o.candidate.F1, "F2": o.candidate.F2, "status": o.status, "reason": o.reason, "work": o.resistance_work}
            for o in rank_outcomes(serial)
        ],
        "best": rank_outcomes(serial)[0],
        "screening": screening,
    }


def random_placements(simulation: dict, count: int, seed: int = 0) -> dict:
    """N random placeable pairs simulated on 2 workers; the share the planner's best beats."""
    screening = simulation["screening"]
    rows = np.random.default_rng(seed).choice(np.flatnonzero(screening.placeable), size=count, replace=False)
    where = np.empty(len(screening.order), dtype=np.int64)
    where[screening.order] = np.arange(len(screening.order))
    candidates = [Candidate(int(where[row]), int(screening.nodes[row, 0]), int(screening.nodes[row, 1])) for row in rows]
    started = time.perf_counter()
    with dask_client(workers=2) as client:
        outcomes = simulate_distributed(client, screening.scenario, candidates)
    wall = time.perf_counter() - started
    best = simulation["best"]
    completed = [o for o in simulation["ranked"] if o["reason"] == "A completed its translation"]

    def beaten_by(work: float | None, outcome, ties: bool = False) -> bool:
        if outcome.status != "resisted":
            return True
        return (
            work is not None
            and outcome.resistance_work is not None
            and (work <= outcome.resistance_work if ties else work < outcome.resistance_work)
        )

    statuses = {status: sum(o.status == status for o in outcomes) for status in ("resisted", "failed", "error")}
    return {
        "placements": count,
        "wall_s": wall,
        "statuses": statuses,
        "a_slips": sum(o.reason == "A slips" for o in outcomes),
        "best": {"F1": best.candidate.F1, "F2": best.candidate.F2, "reason": best.reason, "work": best.resistance_work},
        "beaten_by_best": sum(beaten_by(best.resistance_work, o) for o in outcomes) / count,
        "beaten_or_tied_by_best": sum(beaten_by(best.resistance_work, o, ties=True) for o in outcomes) / count,
        "best_completed": completed[0] if completed else None,
        "beaten_by_best_completed": sum(beaten_by(completed[0]["work"], o) for o in outcomes) / count if completed else None,
        "works": sorted(o.resistance_work for o in outcomes if o.status == "resisted"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--edges", type=float, nargs="+", default=[0.0026, 0.0018, 0.0013, 0.001])
    parser.add_argument("--candidates", type=int, default=32)
    parser.add_argument("--random", type=int, default=100)
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "out" / "plan.json")
    args = parser.parse_args()

    sizes = [screening_times(edge, args.repeat if k == 0 else max(1, args.repeat // 2)) for k, edge in enumerate(args.edges)]
    print("## Screening every pair of the boundary\n")
    print(
        "| edge (mm) | nodes | boundary nodes | pairs | model s | boundary solves s | pairs' algebra s | screening s | pairs/s (algebra) | pairs/s (with solves) |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for size in sizes:
        print(
            f"| {1e3 * size['edge_length']:.2g} | {size['nodes']:,} | {size['boundary_nodes']:,} | {size['pairs']:,} | {size['model_s']:.3f} | "
            f"{size['boundary_solves_s']:.3f} | {size['pairs_s']:.3f} | **{size['screening_s']:.3f}** | {size['pairs_per_s']:,.0f} | "
            f"{size['pairs_per_s_with_solves']:,.0f} |"
        )
    simulation = simulation_times(args.candidates)
    print(f"\n## Simulating the best {args.candidates}\n")
    print("| executor | workers | start-up s | simulation wall s | Σ solve s | Σ solve CPU s | overhead s | overhead % of wall |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, run in simulation["runs"].items():
        overhead = run.get("overhead_s")
        cells = "— | —" if overhead is None else f"{overhead:.2f} | {100 * overhead / run['wall_s']:.1f}"
        print(
            f"| {name} | {run['workers']} | {run['startup_s']:.2f} | {run['wall_s']:.2f} | {run['task_s']:.2f} | {run['cpu_s']:.2f} | {cells} |"
        )
    print(f"\nspeed-up of 2 workers over 1: **{simulation['speedup_2_over_1']:.2f}×**; outcomes {simulation['statuses']}")
    record = {"screening": sizes, "simulation": {key: value for key, value in simulation.items() if key not in ("best", "screening")}}
    if args.random:
        placements = random_placements(simulation, args.random)
        print(f"\n## The best candidate against {args.random} random placements\n")
        print(json.dumps({key: value for key, value in placements.items() if key != "works"}, indent=1))
        record["random"] = placements
    load = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else []
    record["load_average"] = load
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(record, indent=1) + "\n")
    print(f"\nload average at the end: {' '.join(load)}; raw numbers in {args.json}")


if __name__ == "__main__":
    main()
