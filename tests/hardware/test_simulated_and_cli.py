from __future__ import annotations

import ast
import threading
import time
from pathlib import Path

import pytest

from conftest import small_paths
from hardware.backends import simulated_devices
from hardware.adept.driver import AdeptCobra
from hardware.barrett.driver import BarrettHand
from hardware.emulate import main
from hardware.errors import BarrettHandError, ExecutionAborted
from hardware.executor import Executor, ExecutorSettings
from hardware.recorder import Recorder
from hardware.simulated import SimulatedRig
from hardware.trajectory import Trajectory

HARDWARE = Path(__file__).resolve().parents[2] / "hardware"


def test_simulated_run_ends_where_planned_and_records_commands(calibration, facts):
    recorder = Recorder()
    progress = []
    with simulated_devices(calibration, facts, recorder, time_scale=20.0) as (arm, finger):
        report = Executor(arm, finger, calibration, facts, recorder, ExecutorSettings(time_scale=20.0), on_progress=progress.append).run(
            Trajectory.from_paths(small_paths(), speed_m_s=0.01)
        )
    squeezed = [p for p in progress if p.phase == "segment"][-1]
    assert squeezed.flange_pose.x_mm == pytest.approx(404.0) and squeezed.finger_counts == 10950
    assert report.final_pose.as_tuple()[:3] == pytest.approx(calibration.home.flange_base_mm)
    assert report.final_counts == calibration.home.finger_counts
    sent = [r.data for r in recorder.records(device="barrett", direction="tx")]
    assert sent[:5] == [b"\r", b"2FGET P\r", b"2FGET OT\r", b"2FGET CT\r", b"2FSET HSG 180\r"] and b"2M 10950\r" in sent
    assert b"2HI\r" not in sent and b"RESET\r" not in sent  # the hand's HI is the operator's, once per power-up


def test_simulated_stop_during_move(calibration, facts):
    recorder = Recorder()
    with (
        SimulatedRig(calibration, facts, hand_initialized=True) as rig,
        simulated_devices(calibration, facts, recorder, rig=rig) as (arm, finger),
    ):
        executor = Executor(arm, finger, calibration, facts, recorder)
        aborted_at: list[float] = []

        def abort_while_descending() -> None:
            deadline = time.monotonic() + 10.0
            while rig.arm.pose.z_mm > 290.0 and time.monotonic() < deadline:
                time.sleep(0.002)
            aborted_at.append(time.monotonic())
            executor.abort()

        aborter = threading.Thread(target=abort_while_descending)
        aborter.start()
        with pytest.raises(ExecutionAborted):
            executor.run(Trajectory.from_paths(small_paths(), speed_m_s=0.01))
        aborter.join()
        assert time.monotonic() - aborted_at[0] < 0.5
        assert 200.0 < rig.arm.pose.z_mm < 290.0  # braked during the approach's descent
        assert rig.arm.brake_latched  # until the next execution resets it
        stops = rig.arm.stops_received(after_s=aborted_at[0])
        assert stops and stops[0].time_monotonic_s - aborted_at[0] < 0.5, "the controller got STOP_TRAJECTORY at once"
        assert "2T" in rig.hand.received_after(aborted_at[0]), "and the hand its stop"


def test_simulated_strain_limit_ends_the_squeeze(calibration, facts):
    recorder = Recorder()
    with (
        SimulatedRig(calibration, facts, hand_initialized=True, time_scale=20.0, contact_counts=6000) as rig,
        simulated_devices(calibration, facts, recorder, rig=rig) as (arm, finger),
    ):
        with pytest.raises(ExecutionAborted, match="strain limit"):
            Executor(arm, finger, calibration, facts, recorder, ExecutorSettings(time_scale=20.0)).run(
                Trajectory.from_paths(small_paths(), speed_m_s=0.01)
            )
        short = [m for m in rig.hand.motions if m.command.startswith("2M ") and m.end_counts["2"] < int(m.command.split()[1])]
        # HSG 180 at 0.05 strain per count trips 3,600 counts past the contact: the emulated finger stopped there.
        assert [m.end_counts["2"] for m in short] == [6000 + 3600]


def test_the_simulated_rig_is_the_drivers_on_emulators_that_outlive_each_session(calibration, facts):
    """The default backend runs the driver code: the emulated devices refuse, remember and latch as the real ones do."""
    with SimulatedRig(calibration, facts, hand_initialized=False, time_scale=20.0) as rig:
        with simulated_devices(calibration, facts, Recorder(), rig=rig) as (arm, finger):
            assert isinstance(arm, AdeptCobra) and isinstance(finger, BarrettHand)
            finger.read_limits()
            with pytest.raises(BarrettHandError) as refused:
                finger.move_to(1000)
            assert refused.value.code == 4 and "2M 1000" in [text for _, text in rig.hand.received]  # ERR 4: HI first
            assert rig.hand.motions == [] and rig.finger_counts == 0
            Executor(arm, finger, calibration, facts, Recorder(), ExecutorSettings(time_scale=20.0)).initialize_hand()
        assert rig.hand_initialized and rig.finger_counts == calibration.home.finger_counts
        assert rig.arm.brake_latched, "closing the session stopped the arm and dropped SYSTEM: the controller latched"
        between = time.monotonic()
        recorder = Recorder()
        with simulated_devices(calibration, facts, recorder, rig=rig) as (arm, finger):
            report = Executor(arm, finger, calibration, facts, recorder, ExecutorSettings(time_scale=20.0)).run(
                Trajectory.from_paths(small_paths(), speed_m_s=0.01)
            )
        assert report.segments_completed == 2 and rig.hand.hi_count["2"] == 1  # the next session kept the initialisation
        first_move = rig.arm.frames_received("motion", facts.adept.cart_line_msg_type, after_s=between)[0]
        reset = rig.arm.frames_received("system", facts.adept.brake_reset_msg_type, after_s=between)
        assert reset and reset[0].time_monotonic_s < first_move.time_monotonic_s, "BRAKE_RESET before the first move"
        assert rig.arm.system_clients_accepted == 2  # one SYSTEM client per session, on the same controller


def test_emulate_cli_runs_each_emulator(capsys):
    assert main(["--duration-s", "0.2", "adept", "--motion-port", "0", "--system-port", "0"]) == 0
    assert "adept emulator on 127.0.0.1: motion port" in capsys.readouterr().out
    assert main(["--duration-s", "0.2", "--time-scale", "10", "barrett", "--initialized", "--fault", "stall"]) == 0
    assert "barrett emulator serial port: /dev/pts/" in capsys.readouterr().out


def test_every_driver_has_an_emulator_and_is_a_safe_context_manager():
    """Contract: each device package ships driver.py and emulator.py; drivers stop on exit."""
    from hardware.adept.driver import AdeptCobra
    from hardware.barrett.driver import BarrettHand

    for package in ("adept", "barrett"):
        assert (HARDWARE / package / "driver.py").is_file() and (HARDWARE / package / "emulator.py").is_file()
    for driver in (AdeptCobra, BarrettHand):
        assert hasattr(driver, "__enter__") and hasattr(driver, "stop")
        assert "stop" in ast.unparse(ast.parse(Path(__import__(driver.__module__, fromlist=["x"]).__file__).read_text()))


def test_library_code_never_prints():
    for path in HARDWARE.rglob("*.py"):
        tree = ast.parse(path.read_text())
        calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "print"]
        assert not calls, f"print() in {path}"
