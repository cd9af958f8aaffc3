"""``softgrasp emulate barrett|adept``: run an emulator in the foreground until interrupted."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from hardware.adept.emulator import AdeptEmulator, AdeptFault
from hardware.barrett.emulator import BarrettEmulator, BarrettFault
from hardware.facts import load_facts

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="softgrasp emulate", description="Protocol-faithful device emulators (loopback only).")
    parser.add_argument("--facts", type=Path, default=None, help="facts file (default: the packaged unconfirmed.toml)")
    parser.add_argument("--time-scale", type=float, default=1.0, help="run motions this many times faster than real time")
    parser.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds (default: until Ctrl-C)")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    devices = parser.add_subparsers(dest="device", required=True)

    barrett = devices.add_parser("barrett", help="BH8-262 supervisory mode on a pseudo-terminal")
    barrett.add_argument("--contact-counts", type=int, default=None, help="finger position where strain starts rising")
    barrett.add_argument("--initialized", action="store_true", help="start as if HI had been run")
    barrett.add_argument(
        "--echo-during-motion", action="store_true", help="echo bytes typed during a motion at once (default: after the motion ends)"
    )
    barrett.add_argument("--fault", choices=[f.value for f in BarrettFault], default=None)
    barrett.add_argument("--fault-after", type=int, default=0, help="commands received before the fault strikes")
    barrett.add_argument("--error-code", type=int, default=16, help="ERR code for --fault error")

    adept = devices.add_parser("adept", help="Cobra 600 V+ simple_message server on 127.0.0.1")
    adept.add_argument("--motion-port", type=int, default=None, help="default: motion_port of the facts file; 0 = any free port")
    adept.add_argument("--system-port", type=int, default=None, help="default: system_port of the facts file; 0 = any free port")
    adept.add_argument("--elbow", choices=["righty", "lefty"], default="righty")
    adept.add_argument("--fault", choices=[f.value for f in AdeptFault], default=None)
    adept.add_argument("--fault-after", type=int, default=0, help="CART_LINE requests before the fault strikes")
    adept.add_argument("--error-result", type=int, default=1, help="CART_LINE result code for --fault error")
    adept.add_argument("--fault-mm", type=float, default=2.0, help="drift of --fault deviate, shortfall of --fault short (mm)")
    adept.add_argument("--fault-duration-s", type=float, default=1.0, help="length of --fault system_stall (s)")
    adept.add_argument("--fault-at-once", action="store_true", help="system_stall or system_drop at start-up, not during a move")
    return parser


def _serve_until(duration_s: float | None, wait: object) -> None:
    if duration_s is None:
        wait()  # type: ignore[operator]
    else:
        time.sleep(duration_s)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    facts = load_facts(args.facts)
    try:
        if args.device == "barrett":
            emulator = BarrettEmulator(
                facts.barrett,
                time_scale=args.time_scale,
                contact_counts=args.contact_counts,
                initialized=args.initialized,
                echo_during_motion=args.echo_during_motion,
            )
            with emulator:
                if args.fault:
                    emulator.inject(BarrettFault(args.fault), after_commands=args.fault_after, code=args.error_code)
                sys.stdout.write(f"barrett emulator serial port: {emulator.slave_path}\n")
                sys.stdout.flush()
                _serve_until(args.duration_s, emulator.wait)
        else:
            motion = facts.adept.motion_port if args.motion_port is None else args.motion_port
            system = facts.adept.system_port if args.system_port is None else args.system_port
            adept = AdeptEmulator(
                facts.adept,
                facts.cobra,
                motion_port=motion,
                system_port=system,
                time_scale=args.time_scale,
                elbow=args.elbow,
            )
            with adept:
                if args.fault:
                    adept.inject(
                        AdeptFault(args.fault),
                        after_moves=args.fault_after,
                        result=args.error_result,
                        mm=args.fault_mm,
                        duration_s=args.fault_duration_s,
                        at_once=args.fault_at_once,
                    )
                sys.stdout.write(f"adept emulator on 127.0.0.1: motion port {adept.motion_port}, system port {adept.system_port}\n")
                sys.stdout.flush()
                _serve_until(args.duration_s, adept.wait)
    except KeyboardInterrupt:
        log.info("emulator interrupted")
    except OSError as exc:
        log.error("emulator failed to start: %s", exc)
        return 1
    except ValueError as exc:
        log.error("emulator options refused: %s", exc)
        return 2
    return 0
