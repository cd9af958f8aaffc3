"""The `softgrasp` command line."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from app.scenario import ScenarioError, load_scenario
from app.solve import solve_scenario

log = logging.getLogger("softgrasp")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["emulate"]:  # the emulators own their whole argument list
        from hardware.emulate import main as emulate_main

        return emulate_main(argv[1:])
    parser = argparse.ArgumentParser(prog="softgrasp", description="Optimal two-finger grasps of soft objects.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    commands = parser.add_subparsers(dest="command", required=True)
    solve = commands.add_parser("solve", help="solve a scenario headlessly and print or save the result JSON")
    solve.add_argument("scenario", type=Path)
    solve.add_argument("-o", "--output", type=Path, help="write the result here instead of standard output")
    commands.add_parser("emulate", help="run a protocol-faithful device emulator: softgrasp emulate -h")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.command == "solve":
        return run_solve(args.scenario, args.output)
    return 2


def run_solve(scenario_path: Path, output: Path | None) -> int:
    try:
        result = solve_scenario(load_scenario(scenario_path))
    except ScenarioError as error:
        print(f"softgrasp: invalid scenario {scenario_path}: {error}", file=sys.stderr)
        return 2
    text = json.dumps(result, indent=2, allow_nan=False)
    if output is None:
        print(text)
    else:
        output.write_text(text + "\n")
        log.info("result written to %s", output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
