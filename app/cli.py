"""The `softgrasp` command line."""

from __future__ import annotations

import argparse
import gc
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    from app.results import FixedContactsResult, FrictionalPhase, FrictionalResult, PickupPhase, PickupResult, Result

log = logging.getLogger("softgrasp")


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # the program itself (the console script, python -m app.cli): the process exits on return
        code = main(sys.argv[1:])
        # Out of the exit's last collection, which would visit every object the imports and the solve left:
        # 0.2-0.4 s of `softgrasp solve` (bench/bench_store.py).
        gc.freeze()
        return code
    if argv[:1] == ["emulate"]:  # the emulators own their whole argument list
        from hardware.emulate import main as emulate_main

        return emulate_main(argv[1:])
    if argv[:1] == ["rig"]:  # so does the dry run
        from app.rig_cli import main as rig_main

        return rig_main(argv[1:])
    parser = argparse.ArgumentParser(prog="softgrasp", description="Optimal two-finger grasps of soft objects.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    commands = parser.add_subparsers(dest="command", required=True)
    solve = commands.add_parser("solve", help="solve a scenario headlessly and print or save the result JSON")
    solve.add_argument("scenario", type=Path)
    solve.add_argument(
        "-o",
        "--output",
        type=Path,
        help="write the result here (JSON summary, frames' fields in the .h5 store beside it) and print a summary",
    )
    export = commands.add_parser("export", help="write a result's mesh and frames as a ParaView time series (XDMF, or PVD and VTU)")
    export.add_argument("result", type=Path, help="a result document (softgrasp solve -o)")
    export.add_argument(
        "--format", choices=("xdmf", "vtu"), required=True, help="xdmf: XDMF with HDF5 heavy data; vtu: PVD and one VTU per frame"
    )
    export.add_argument("-o", "--output", type=Path, help="the .xdmf or .pvd file to write (default: RESULT with that suffix)")
    plan = commands.add_parser(
        "plan",
        help="screen every finger placement (2D against the adversary, or a 3D pickup), simulate the best K, rank them",
        description="Screen every pair of boundary nodes for F1 and F2 (squeeze energies, friction cones, minimum-work "
        "resistance W* to the scenario's adversary), or of a 3D pickup's reachable surface vertices (squeeze energies, "
        "friction cones, force closure with the table), simulate the best K with the event engine on Dask, print them ranked.",
    )
    plan.add_argument("scenario", type=Path, help="a 2D frictional scenario with an adversary, or a 3D pickup")
    plan.add_argument(
        "-o",
        "--output",
        type=Path,
        help="write the plan here (JSON summary; the pairs' metrics in the .h5 beside it; the .png quality map)",
    )
    plan.add_argument("--top", type=int, default=16, metavar="K", help="candidates to simulate (default 16)")
    plan.add_argument(
        "--band",
        nargs=3,
        action="append",
        metavar=("AXIS", "MIN", "MAX"),
        help="only boundary nodes with rest coordinate AXIS (x or y; a pickup's rested surface: x, y or z) in [MIN, MAX] m; repeat to intersect",
    )
    plan.add_argument(
        "--fan", type=float, default=0.0, metavar="DEGREES", help="also screen W* against adversary directions within ±DEGREES"
    )
    plan.add_argument("--fan-count", type=int, default=9, metavar="N", help="directions in the fan (default 9); the score uses the worst")
    where = plan.add_mutually_exclusive_group()
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler, tcp://HOST:8786 (default: $SOFTGRASP_DASK_SCHEDULER, else a local cluster)",
    )
    where.add_argument("--workers", type=int, metavar="N", help="local cluster of N worker processes (default: one per core)")
    where.add_argument("--serial", action="store_true", help="simulate in this process, without Dask")
    plan.add_argument("--no-figure", action="store_true", help="with -o, do not draw the quality map")
    commands.add_parser("emulate", help="run a protocol-faithful device emulator: softgrasp emulate -h")
    commands.add_parser("rig", help="dry run on the rig (check) or replay of a device log (replay): softgrasp rig -h")
    view = commands.add_parser("view", help="serve the interactive viewer (edit scenarios, step through contact events)")
    view.add_argument("scenario", type=Path, nargs="?", help="scenario to open (default: the first bundled example)")
    view.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    view.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 = any free port; a busy port moves up)")
    view.add_argument("--saved-dir", type=Path, help="directory of saved scenarios (default $XDG_DATA_HOME/softgrasp/scenarios)")
    view.add_argument("--run", action="store_true", help="solve the scenario once the viewer is up")
    view.add_argument("--plan", type=Path, help="open a plan written by softgrasp plan -o: its candidates and quality map")
    serve = commands.add_parser("serve", help="serve the operator console (API, web console, viewer) on 127.0.0.1")
    user = commands.add_parser("user", help="manage console users: softgrasp user add NAME --role ROLE")
    user_commands = user.add_subparsers(dest="user_command", required=True)
    user_add = user_commands.add_parser("add", help="create a user (the first admin, for instance)")
    user_add.add_argument("username")
    user_add.add_argument("--role", choices=("viewer", "planner", "operator", "admin"), required=True)
    user_add.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    command = next((word for word in argv if not word.startswith("-")), None)
    # The server's module declares them; importing it (SQLAlchemy, FastAPI) costs 0.2-0.5 s. The bare `softgrasp`
    # (an error) declares them too: the documentation walks the parser `main([])` builds (docs/hooks.py).
    if command in ("serve", "user") or not argv:
        from app.server.cli import add_database_arguments, add_serve_arguments

        add_serve_arguments(serve)
        add_database_arguments(user_add)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.command == "solve":
        return run_solve(args.scenario, args.output)
    if args.command == "export":
        return run_export(args.result, args.format, args.output)
    if args.command == "plan":
        return run_plan(args)
    if args.command == "view":
        return run_view(args)
    if args.command == "serve":
        from app.server.cli import run_serve

        return run_serve(args)
    if args.command == "user":
        from app.server.cli import run_user_add

        return run_user_add(args)
    return 2


def run_solve(scenario_path: Path, output: Path | None) -> int:
    """Solve a scenario file; 0 on success, 2 with one line on stderr for an invalid scenario or a solver failure."""
    from app.scenario import ScenarioError, load_scenario
    from app.solve import solve_result  # the solver's imports are `softgrasp solve`'s, not every command's

    try:
        result = solve_result(load_scenario(scenario_path))
    except ScenarioError as error:
        problem = "cannot solve" if str(error).startswith("solver:") else "invalid scenario"
        print(f"softgrasp: {problem} {scenario_path}: {_one_line(error)}", file=sys.stderr)
        return 2
    except (
        ValueError,
        RuntimeError,
        ArithmeticError,
    ) as error:  # the solver's typed failures (NonConvergenceError, ContactInvariantError, ...)
        print(f"softgrasp: cannot solve {scenario_path}: {type(error).__name__}: {_one_line(error)}", file=sys.stderr)
        return 2
    if output is None:
        print(json.dumps(result.model_dump(mode="json"), indent=1, allow_nan=False))
        return 0
    from app.store import write_result

    try:
        written = write_result(result, output)
    except OSError as error:
        print(f"softgrasp: cannot write {output}: {_one_line(error.strerror or error)}", file=sys.stderr)
        return 2
    print(summarize(result))
    print(f"result written to {output}")
    if written.store is not None:
        print(f"frames' fields written to {written.store}")
    return 0


def run_export(result_path: Path, export_format: Literal["xdmf", "vtu"], output: Path | None) -> int:
    """Export a result document to ParaView (`app.export`); 0 on success, 2 with one line on stderr for a
    result that cannot be read, whose store is missing or not its own, or an export that cannot be written."""
    from app.export import ExportError, default_export_path, export_result
    from app.results import ResultError
    from app.store import open_store

    target = output or default_export_path(result_path, export_format)
    try:
        with open_store(result_path) as store:
            written = export_result(store, export_format, target)
            frames = store.n_frames
    except (ResultError, ExportError) as error:
        print(f"softgrasp: cannot export: {_one_line(error)}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"softgrasp: cannot write {target}: {_one_line(error.strerror or error)}", file=sys.stderr)
        return 2
    print(f"{frames} frames of {result_path} exported to {written[0]} ({written[1]})")
    return 0


def run_plan(args: argparse.Namespace) -> int:
    """Plan a scenario file (`app.plan`); 0 on success, 2 with one line on stderr for an invalid scenario, a
    plan that cannot be made (an empty band, K above the candidates, an unreachable scheduler) or a file that
    cannot be written."""
    from app.plan import Band, PlanError, PlanSettings
    from app.scenario import ScenarioError, load_scenario

    try:
        bands = tuple(Band(axis, float(low), float(high)) for axis, low, high in args.band or ())
    except ValueError:
        print(f"softgrasp: invalid --band {' '.join(args.band[-1])}: give AXIS MIN MAX with numbers in metres", file=sys.stderr)
        return 2
    settings = PlanSettings(top=args.top, bands=bands, fan_half_angle_deg=args.fan, fan_count=args.fan_count)
    try:
        scenario = load_scenario(args.scenario)
        return _plan(scenario, settings, args)
    except ScenarioError as error:
        print(f"softgrasp: invalid scenario {args.scenario}: {_one_line(error)}", file=sys.stderr)
    except PlanError as error:
        print(f"softgrasp: cannot plan {args.scenario}: {_one_line(error)}", file=sys.stderr)
    except OSError as error:
        print(f"softgrasp: cannot write {args.output}: {_one_line(error.strerror or error)}", file=sys.stderr)
    return 2


def _simulation_client(stack: Any, args: argparse.Namespace) -> tuple[Any, str, int]:
    """(Dask client or None, executor, workers) for --serial, --scheduler or a local cluster: connected first, so
    that an unreachable scheduler is refused before any work."""
    if args.serial:
        return None, "serial", 1
    from app.plan_dask import dask_client, scheduler_address

    address = scheduler_address(args.scheduler)
    client = stack.enter_context(dask_client(address, args.workers))
    return client, address or "local cluster", len(client.scheduler_info(n_workers=-1)["workers"])


def _simulate(where: tuple[Any, str, int], scenario: Any, candidates: list[Any], progress: Any, simulate: Any) -> tuple[list[Any], Any]:
    """The candidates' outcomes, by `simulate` in this process or as tasks on the cluster of `where` (client or None,
    executor, workers: `_simulation_client`), and the simulation's summary (`app.plan.SimulationSummary`)."""
    import time

    from app.plan import SimulationSummary, simulate_serially

    client, executor, workers = where
    started = time.perf_counter()
    if client is None:
        outcomes = simulate_serially(scenario, candidates, progress, simulate)
    else:
        from app.plan_dask import simulate_distributed

        outcomes = simulate_distributed(client, scenario, candidates, progress)
    summary = SimulationSummary(
        executor=executor,
        workers=workers,
        seconds=time.perf_counter() - started,
        task_seconds=sum(o.seconds for o in outcomes),
        task_cpu_seconds=sum(o.cpu_seconds for o in outcomes),
    )
    return outcomes, summary


def _plan_progress(success: str) -> Any:
    """progress(done, total, outcome) printing "plan: simulated d/t candidates, n <success>" to stderr."""
    interactive = sys.stderr.isatty()
    counted = [0]

    def progress(done: int, total: int, outcome: Any) -> None:
        counted[0] += outcome.status == success
        if interactive or done == total or done % max(1, total // 10) == 0:
            last = done == total or not interactive
            print(
                f"\rplan: simulated {done}/{total} candidates, {counted[0]} {success}",
                end="\n" if last else "",
                file=sys.stderr,
                flush=True,
            )

    return progress


def _plan_pickup(scenario: Any, settings: Any, args: argparse.Namespace) -> int:
    import contextlib

    from app.plan_pickup import (
        pickup_plan_document,
        pickup_ranked_table,
        rank_pickup_outcomes,
        screen_pickup_scenario,
        simulate_pickup_candidate,
        write_pickup_plan,
    )

    with contextlib.ExitStack() as stack:
        where = _simulation_client(stack, args)
        _, executor, workers = where
        screening = screen_pickup_scenario(scenario, settings)
        print(
            f"plan: screened {len(screening.nodes):,} pairs of {len(screening.screen.block.nodes)} reachable surface vertices in "
            f"{sum(screening.seconds.values()):.3g} s, {screening.candidate_count} in force closure; simulating the best {settings.top} "
            f"({executor}, {workers} worker{'s' if workers > 1 else ''})",
            file=sys.stderr,
            flush=True,
        )
        outcomes, simulation = _simulate(
            where, scenario, screening.candidates(settings.top), _plan_progress("lifted"), simulate_pickup_candidate
        )
    ranked = rank_pickup_outcomes(outcomes)
    if args.output is None:
        print(pickup_ranked_table(pickup_plan_document(screening, ranked, simulation)))
        return 0
    document = write_pickup_plan(screening, ranked, simulation, args.output, figure=not args.no_figure)
    print(pickup_ranked_table(document))
    figure = f", quality map in {args.output.parent / document.figure}" if document.figure else ""
    assert document.store is not None
    print(f"plan written to {args.output} (every pair's metrics in {args.output.parent / document.store.file}{figure})")
    return 0


def _plan(scenario: Any, settings: Any, args: argparse.Namespace) -> int:
    import contextlib

    from app.scenario import PickupScenario

    if isinstance(scenario, PickupScenario):
        return _plan_pickup(scenario, settings, args)
    from app.plan import (
        load_plan,
        plan_document,
        rank_outcomes,
        ranked_table,
        screen_scenario,
        simulate_candidate,
        write_plan,
    )

    progress = _plan_progress("resisted")
    with contextlib.ExitStack() as stack:
        where = _simulation_client(stack, args)
        _, executor, workers = where
        screening = screen_scenario(scenario, settings)
        print(
            f"plan: screened {len(screening.nodes):,} pairs of {len(screening.block.nodes) - 1} candidate nodes in "
            f"{sum(screening.seconds.values()):.3g} s, {screening.candidate_count:,} placeable; simulating the best {settings.top} "
            f"({executor}, {workers} worker{'s' if workers > 1 else ''})",
            file=sys.stderr,
            flush=True,
        )
        outcomes, simulation = _simulate(where, screening.scenario, screening.candidates(settings.top), progress, simulate_candidate)
    ranked = rank_outcomes(outcomes)
    if args.output is None:
        print(ranked_table(plan_document(screening, ranked, simulation, None, settings)))
        return 0
    written = write_plan(screening, ranked, simulation, settings, args.output, figure=not args.no_figure)
    print(ranked_table(load_plan(written.document)))
    figure = f", quality map in {written.figure}" if written.figure else ""
    print(f"plan written to {written.document} (every pair's metrics in {written.store}{figure})")
    return 0


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split())


def summarize(result: Result) -> str:
    """A few human-readable lines for any analysis: status and reason first, then per phase the
    parameter range and event counts, and what the analysis measures (work and forces along the
    translations, Table 4.1 style, for the frictional one; lift depth, release height and the final
    finger forces for the pickup; the optimal resistance for fixed contacts)."""
    from app.results import FixedContactsResult, PickupResult

    reason = "" if isinstance(result, FixedContactsResult) else result.reason
    lines = [f"{result.name or 'scenario'} ({result.analysis}): {result.status}" + (f" — {reason}" if reason else "")]
    if isinstance(result, FixedContactsResult):
        lines.extend(_fixed_contacts_lines(result))
    elif isinstance(result, PickupResult):
        lines.extend(_pickup_lines(result))
    else:
        lines.extend(_frictional_lines(result))
    return "\n".join(lines)


def _fixed_contacts_lines(result: FixedContactsResult) -> list[str]:
    resistance = result.resistance
    if resistance is None:
        return []
    return [f"  d1 = {_vector(resistance.d1)} m, d2 = {_vector(resistance.d2)} m, work W_F = {resistance.work:.6g} J"]


def _phase_line(phase: str, summary: FrictionalPhase | PickupPhase) -> str:
    from app.results import PickupPhase

    start, end = summary.parameter_range
    counts = ", ".join(f"{kind} {count}" for kind, count in summary.counts)
    stopped = f"; stopped: {summary.stopped}" if isinstance(summary, PickupPhase) and summary.stopped else ""
    return f"  {phase}: parameter {start:.6g} → {end:.6g}; events {counts}{stopped}"


def _frictional_lines(result: FrictionalResult) -> list[str]:
    lines = []
    for phase, summary in result.phases.items():
        lines.append(_phase_line(phase, summary))
        for finger, work in summary.work.items():
            force = summary.force_along_translation.get(finger)
            along = f", force along translation {force.start:.4g} → {force.end:.4g} N" if force else ""
            translation = summary.translations.get(finger)
            moved = f"translation {_vector(translation)} m, " if translation is not None else ""
            lines.append(f"    {finger}: {moved}work {work:.4g} J{along}")
    return lines


def _pickup_lines(result: PickupResult) -> list[str]:
    lines = [f"  lift depth {_length(result.lift_depth)}, release height {_length(result.release_height)}"]
    closure = result.force_closure
    lines.append(f"  force closure: {'yes' if closure.force_closure else 'no'} (margin {closure.margin:.3g})")
    tests = result.lift_tests
    if tests:
        passed = sum(1 for test in tests if test.passed)
        lines.append(f"  lift tests: {len(tests)} ({passed} passed); last: {tests[-1].reason}")
    for phase, summary in result.phases.items():
        lines.append(_phase_line(phase, summary))
    bodies = result.frames[-1].bodies if result.frames else {}
    for name in ("F1", "F2"):
        if name in bodies:
            body = bodies[name]
            lines.append(f"    {name} at the end: force {_vector(body.force)} N on {len(body.contacts)} contact nodes")
    return lines


def _length(value: float | None) -> str:
    return "—" if value is None else f"{value:.6g} m"


def _vector(values: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{value:.4g}" for value in values) + ")"


def run_view(args: argparse.Namespace) -> int:
    from app.scenario import ScenarioError
    from app.viewer.server import ViewerApp, ViewerConfig

    config = ViewerConfig(host=args.host, port=args.port, scenario=args.scenario, run_on_start=args.run, plan=args.plan)
    if args.saved_dir is not None:
        config = replace(config, saved_dir=args.saved_dir)
    try:
        app = ViewerApp(config)
    except ScenarioError as error:
        print(f"softgrasp: invalid scenario {args.scenario}: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"softgrasp: cannot serve the viewer on {args.host}:{args.port}: {error.strerror or error}", file=sys.stderr)
        return 2
    print(f"softgrasp viewer: {app.url}", flush=True)
    app.serve_forever()
    return 0


if __name__ == "__main__":
    sys.exit(main())
