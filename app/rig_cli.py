"""``softgrasp rig check`` (the dry run) and ``softgrasp rig replay`` (a recorded device log).

``check`` connects, reads STATUS, pose and finger counts, validates the plan of a result (if
given) for this rig from the pose just read, prints the exact frames its execution would send,
and moves nothing. Exit 0: ready and valid; 1: not ready, invalid, or a device unreachable; 2: bad
arguments. ``replay`` feeds a log into fresh emulators and compares their answers byte for byte
(and, with a result, the log's frames with a dry run of its plan); exit 1 on any difference.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

from app.results import ResultError, parse_result
from hardware.backends import real_devices
from hardware.calibration import RigCalibration, load_calibration
from hardware.dryrun import DryRun, plan_problems, planned_frames, read_rig
from hardware.errors import (
    ConfigurationError,
    DeviceError,
    HardwareError,
    TrajectoryFormatError,
    TrajectoryValidationError,
)
from hardware.facts import DeviceFacts, load_facts
from hardware.plan import ExecutionPlan, compile_plan
from hardware.recorder import Recorder
from hardware.replay import (
    compare_command_frames,
    fresh_emulators,
    initial_state,
    load_log,
    replay,
)
from hardware.trajectory import Trajectory

log = logging.getLogger(__name__)

EXIT_OK, EXIT_NOT_READY, EXIT_BAD_ARGUMENTS = 0, 1, 2
DEFAULT_SPEED_MM_S = 10.0
QUIET_LOGGERS = ("hardware.adept.emulator", "hardware.barrett.emulator", "hardware.executor", "hardware.dryrun", "hardware.replay")


class BadArguments(Exception):
    """An argument names a file that cannot be read or holds what it should not."""


def _add_plan_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rig", type=Path, required=True, help="rig calibration TOML")
    parser.add_argument("--result", type=Path, help="solver result JSON whose plan to validate and dry-run")
    parser.add_argument(
        "--mode", choices=("per_interval", "straightened"), default="per_interval", help="trajectory mode (default per_interval)"
    )
    parser.add_argument(
        "--speed", type=float, default=DEFAULT_SPEED_MM_S, metavar="MM_S", help=f"fingertip speed in mm/s (default {DEFAULT_SPEED_MM_S:g})"
    )
    parser.add_argument(
        "--speed-scale",
        type=float,
        default=1.0,
        metavar="F",
        help="scale every planned speed by F in (0, 1], e.g. 0.1 for a first run (default 1)",
    )
    parser.add_argument("--replies", action="store_true", help="print the devices' replies too")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="softgrasp rig", description="Dry run and replay on the rig; nothing moves.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    commands = parser.add_subparsers(dest="command", required=True)
    check = commands.add_parser("check", help="read the rig, validate a plan from where it is, print its frames; moves nothing")
    _add_plan_arguments(check)
    target = check.add_mutually_exclusive_group(required=True)
    target.add_argument("--adept-host", help="Cobra V+ server host")
    target.add_argument("--emulate", action="store_true", help="start both emulators locally and check them (to try it out)")
    check.add_argument("--barrett-port", help="Barrett Hand serial port, e.g. /dev/ttyUSB0")
    check.add_argument("--adept-motion-port", type=int, help="Cobra MOTION port (default from the facts file)")
    check.add_argument("--adept-system-port", type=int, help="Cobra SYSTEM port (default from the facts file)")
    replay_parser = commands.add_parser("replay", help="replay a recorded device log into the emulators and compare")
    replay_parser.add_argument("log", type=Path, help="the Recorder's JSONL device log")
    _add_plan_arguments(replay_parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if not args.verbose:  # the dry run's emulators and executor report what this command prints itself
        for name in QUIET_LOGGERS:
            logging.getLogger(name).setLevel(logging.CRITICAL)
    if args.command == "check" and args.adept_host and not args.barrett_port:
        parser.error("--adept-host needs --barrett-port")
    if args.command == "check" and args.emulate and (args.barrett_port or args.adept_motion_port or args.adept_system_port):
        parser.error("--emulate starts its own emulators: give no host or ports")
    try:
        facts = load_facts()
        calibration = _load_rig(args.rig)
        plan = _plan(args, calibration, facts)
    except BadArguments as error:
        return _error(str(error), EXIT_BAD_ARGUMENTS)
    except TrajectoryValidationError as error:
        print(f"plan: INVALID for rig {calibration.name}")
        for violation in error.violations:
            print(f"  {violation.describe()}")
        return EXIT_NOT_READY
    try:
        return run_check(args, calibration, facts, plan) if args.command == "check" else run_replay(args, calibration, facts, plan)
    except HardwareError as error:
        return _error(str(error), EXIT_NOT_READY)


def _error(message: str, code: int) -> int:
    print(f"softgrasp rig: {message}", file=sys.stderr)
    return code


def _load_rig(path: Path) -> RigCalibration:
    try:
        return load_calibration(path)
    except OSError as error:
        raise BadArguments(f"cannot read the rig file {path}: {error.strerror or error}") from error
    except ConfigurationError as error:
        raise BadArguments(f"rig file {path}: {error}") from error


def _plan(args: argparse.Namespace, calibration: RigCalibration, facts: DeviceFacts) -> ExecutionPlan | None:
    """The plan for ``--result`` (``None`` without one); ``TrajectoryValidationError`` if invalid."""
    if args.result is None:
        return None
    if not args.speed > 0:
        raise BadArguments(f"--speed must be positive, not {args.speed}")
    if not 0 < args.speed_scale <= 1:
        raise BadArguments(f"--speed-scale must be in (0, 1], not {args.speed_scale}")
    try:
        result = parse_result(args.result.read_bytes())
        trajectory = Trajectory.from_paths(result.fingertip_paths(), args.mode, speed_m_s=args.speed / 1000.0)
    except OSError as error:
        raise BadArguments(f"cannot read the result {args.result}: {error.strerror or error}") from error
    except (ResultError, TrajectoryFormatError) as error:
        raise BadArguments(f"result {args.result}: {error}") from error
    return compile_plan(trajectory, calibration, facts, speed_scale=args.speed_scale)


@contextmanager
def _devices(args: argparse.Namespace, calibration: RigCalibration, facts: DeviceFacts, recorder: Recorder) -> Iterator[tuple]:
    with ExitStack() as stack:
        host, barrett_port = args.adept_host, args.barrett_port
        motion_port, system_port = args.adept_motion_port, args.adept_system_port
        if args.emulate:
            adept, barrett = stack.enter_context(
                fresh_emulators(
                    calibration,
                    facts,
                    arm_pose=calibration.home.arm_pose(facts),
                    finger_counts=calibration.home.finger_counts,
                    time_scale=1.0,
                )
            )
            host, barrett_port, motion_port, system_port = "127.0.0.1", barrett.slave_path, adept.motion_port, adept.system_port
        yield stack.enter_context(
            real_devices(
                calibration,
                facts,
                recorder,
                adept_host=host,
                barrett_port=barrett_port,
                motion_port=motion_port,
                system_port=system_port,
            )
        )


def run_check(args: argparse.Namespace, calibration: RigCalibration, facts: DeviceFacts, plan: ExecutionPlan | None) -> int:
    recorder = Recorder()
    try:
        with _devices(args, calibration, facts, recorder) as (arm, finger):
            reading = read_rig(arm, finger, calibration, facts, home_pose=plan.home_pose if plan else None)
    except DeviceError as error:
        return _error(f"cannot read the rig: {error}", EXIT_NOT_READY)
    print(f"rig {calibration.name}" + (" (emulated)" if args.emulate else f" (Cobra at {args.adept_host}, Barrett at {args.barrett_port})"))
    for line in reading.lines():
        print(f"  {line}")
    if plan is None:
        return EXIT_OK if reading.ready else EXIT_NOT_READY
    problems = plan_problems(plan, reading, calibration, facts)
    dry = planned_frames(plan, calibration, facts, arm_pose=reading.pose, finger_counts=reading.finger_counts)
    _print_plan(plan, dry, problems, replies=args.replies)
    ready = reading.ready and not problems and dry.failure is None
    print(
        "READY: the plan is valid for this rig and the rig is ready; nothing was moved"
        if ready
        else "NOT READY: see the problems above; nothing was moved"
    )
    return EXIT_OK if ready else EXIT_NOT_READY


def _print_plan(plan: ExecutionPlan, dry: DryRun, problems: list[str], *, replies: bool) -> None:
    print(f"plan {plan.sha256}: {len(plan.steps)} step(s), {len(plan.segments)} segment(s), {plan.duration_s:.3f} s, valid")
    for problem in problems:
        print(f"  problem: {problem}")
    print("frames the execution would send" + (" (and the replies of emulated devices)" if replies else "") + ":")
    for line in dry.render(replies=replies):
        print(f"  {line}")
    if dry.failure is not None:
        print(f"  problem: the execution would stop there: {dry.failure}")


def run_replay(args: argparse.Namespace, calibration: RigCalibration, facts: DeviceFacts, plan: ExecutionPlan | None) -> int:
    try:
        records = load_log(args.log)
    except OSError as error:
        return _error(f"cannot read the log {args.log}: {error.strerror or error}", EXIT_BAD_ARGUMENTS)
    except ConfigurationError as error:
        return _error(str(error), EXIT_BAD_ARGUMENTS)
    report = replay(records, calibration, facts)
    print(f"replayed {report.frames_sent} command frame(s) of {args.log} into fresh emulators")
    differences = list(report.differences)
    if report.error is not None:
        print(f"  replay stopped: {report.error}")
    for difference in report.differences:
        print(f"  differs from the log: {difference.describe(facts)}")
    if plan is not None:
        pose, counts = initial_state(records, calibration, facts)
        dry = planned_frames(plan, calibration, facts, arm_pose=pose, finger_counts=counts)
        against_plan = compare_command_frames(dry.records, records, facts=facts, directions=("tx",))
        print(f"compared the log's sent frames with a dry run of plan {plan.sha256}: {len(against_plan)} difference(s)")
        for difference in against_plan:
            print(f"  differs from the plan: {difference.describe(facts)}")
        differences += against_plan
    identical = not differences and report.error is None
    print("IDENTICAL: byte for byte" if identical else f"DIFFERENT: {len(differences)} difference(s)")
    return EXIT_OK if identical else EXIT_NOT_READY
