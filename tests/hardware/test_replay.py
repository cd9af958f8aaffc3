"""Replay of a recorded device log into fresh emulators, and its byte-for-byte comparisons."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from conftest import TEST_RIG, small_paths, small_result

from hardware.backends import real_devices, simulated_devices
from hardware.dryrun import planned_frames
from hardware.executor import Executor, ExecutorSettings
from hardware.plan import compile_plan
from hardware.recorder import ExchangeRecord, Recorder
from hardware.replay import (
    command_frames,
    compare_command_frames,
    fresh_emulators,
    load_log,
    replay,
)
from hardware.trajectory import Trajectory

EXECUTION_TIME_SCALE = 20.0  # the dry runs run at 200: command frames must not depend on it


def finger_start(plan, calibration) -> int:
    """Where the plan expects the finger before it moves (the executor refuses it anywhere else)."""
    return next((s.barrett.start_counts for s in plan.steps if s.barrett), calibration.home.finger_counts)


@pytest.fixture
def plan(calibration, facts):
    return compile_plan(Trajectory.from_paths(small_paths(), speed_m_s=0.01), calibration, facts)


@pytest.fixture
def execution_log(tmp_path, calibration, facts, plan) -> Path:
    """An execution of the plan on the emulators (arm and finger at home), recorded to JSONL."""
    path = tmp_path / "execution.jsonl"
    home = calibration.home.arm_pose(facts)
    with (
        fresh_emulators(
            calibration, facts, arm_pose=home, finger_counts=finger_start(plan, calibration), time_scale=EXECUTION_TIME_SCALE
        ) as (adept, barrett),
        Recorder(path) as recorder,
    ):
        with real_devices(
            calibration,
            facts,
            recorder,
            adept_host="127.0.0.1",
            barrett_port=barrett.slave_path,
            motion_port=adept.motion_port,
            system_port=adept.system_port,
        ) as (arm, finger):
            Executor(arm, finger, calibration, facts, recorder, ExecutorSettings(time_scale=EXECUTION_TIME_SCALE)).run(plan)
        assert (adept.pose.x_mm, adept.pose.z_mm) == pytest.approx((400.0, 300.0), abs=0.01)
    return path


def cart_line_target(frame: bytes) -> tuple[float, float, float]:
    return struct.unpack("<3f", frame[20:32])


def altered(records, device: str, select, change) -> tuple[tuple[ExchangeRecord, ...], int]:
    """The log with the first tx record of ``device`` that ``select`` picks changed by ``change``;
    and that frame's index among the device's tx command frames."""
    out, index, count = [], None, 0
    for record in records:
        if record.device == device and record.direction == "tx":
            if index is None and select(record.data):
                index = count
                record = ExchangeRecord(record.time_unix_s, record.time_monotonic_s, record.device, record.direction, change(record.data))
            count += 1
        out.append(record)
    assert index is not None
    return tuple(out), index


def test_load_log_reads_back_what_the_recorder_wrote(execution_log):
    records = load_log(execution_log)
    lines = execution_log.read_text().splitlines()
    assert len(records) == len(lines) > 0
    assert [r.to_json() for r in records] == lines


def test_recorded_execution_replays_identically_and_matches_a_dry_run(execution_log, calibration, facts, plan):
    records = load_log(execution_log)
    report = replay(records, calibration, facts)
    assert report.error is None and report.differences == ()
    sent = [f.data for f in command_frames(records, facts) if f.direction == "tx" and f.device == "adept.motion"]
    received = [data for connection, data in report.arm_received if connection == "motion"]
    assert received == sent and len(sent) >= 3  # the emulator got the log's CART_LINEs, byte for byte
    barrett_lines = [f.data.decode().strip() for f in command_frames(records, facts) if f.device == "barrett" and f.direction == "tx"]
    assert list(report.finger_received) == [line for line in barrett_lines if line]
    home = calibration.home.arm_pose(facts)
    dry = planned_frames(plan, calibration, facts, arm_pose=home, finger_counts=finger_start(plan, calibration))
    assert dry.failure is None
    assert compare_command_frames(dry.records, records, facts=facts) == []


def test_an_altered_cart_line_target_is_reported_at_that_frame(execution_log, calibration, facts):
    records = load_log(execution_log)
    target = (404.0, 0.0, 200.0)

    def is_squeeze_end(data: bytes) -> bool:
        return len(data) == 56 and cart_line_target(data) == pytest.approx(target, abs=1e-3)

    def moved(data: bytes) -> bytes:
        return data[:20] + struct.pack("<f", 403.5) + data[24:]

    tampered, index = altered(records, "adept.motion", is_squeeze_end, moved)
    report = replay(tampered, calibration, facts)
    first = report.differences[0]
    assert (first.device, first.direction, first.index) == ("adept.motion", "rx", index)
    assert struct.unpack("<f", first.expected[24:28])[0] == pytest.approx(404.0, abs=1e-3)
    assert struct.unpack("<f", first.actual[24:28])[0] == pytest.approx(403.5, abs=1e-3)  # where the emulator went
    motion = [data for connection, data in report.arm_received if connection == "motion"]
    assert cart_line_target(motion[index])[0] == pytest.approx(403.5, abs=1e-3)
    assert [(d.device, d.direction) for d in report.differences] == [("adept.motion", "rx")]
    against_original = compare_command_frames(records, tampered, facts=facts, directions=("tx",))
    assert [(d.device, d.index) for d in against_original] == [("adept.motion", index)]


def test_an_altered_finger_move_is_reported_at_that_frame(execution_log, calibration, facts):
    records = load_log(execution_log)
    tampered, index = altered(records, "barrett", lambda data: data == b"2M 10950\r", lambda data: b"2M 10000\r")
    report = replay(tampered, calibration, facts)
    first = report.differences[0]
    assert (first.device, first.direction, first.index) == ("barrett", "rx", index)
    assert first.expected.startswith(b"2M 10950") and first.actual.startswith(b"2M 10000")
    assert "2M 10000" in report.finger_received and "2M 10950" not in report.finger_received
    # The position read after the move is where the emulated finger stopped.
    position = report.differences[1]
    assert position.expected == b"2FGET P\n\r10950\n\r=> " and position.actual == b"2FGET P\n\r10000\n\r=> "
    assert all(d.device == "barrett" for d in report.differences)


def test_a_simulated_run_records_the_frames_of_the_real_devices(calibration, facts, plan):
    recorder = Recorder()
    with simulated_devices(calibration, facts, recorder, time_scale=50.0) as (arm, finger):
        Executor(arm, finger, calibration, facts, recorder, ExecutorSettings(time_scale=50.0)).run(plan)
    records = recorder.records()
    report = replay(records, calibration, facts)
    assert report.error is None and report.differences == () and report.frames_sent > 20
    assert any(connection == "motion" for connection, _ in report.arm_received)
    home = calibration.home.arm_pose(facts)
    dry = planned_frames(plan, calibration, facts, arm_pose=home, finger_counts=finger_start(plan, calibration))
    assert compare_command_frames(dry.records, records, facts=facts) == []


def test_rig_replay_cli_exit_codes(execution_log, tmp_path, capsys, calibration, facts):
    from app.cli import main

    result = tmp_path / "result.json"
    result.write_text(json.dumps(small_result()))
    assert main(["rig", "replay", str(execution_log), "--rig", str(TEST_RIG), "--result", str(result), "--speed", "10"]) == 0
    assert "IDENTICAL" in capsys.readouterr().out
    tampered, _ = altered(load_log(execution_log), "barrett", lambda data: data == b"2M 10950\r", lambda data: b"2M 10000\r")
    bad = tmp_path / "tampered.jsonl"
    bad.write_text("".join(r.to_json() + "\n" for r in tampered))
    assert main(["rig", "replay", str(bad), "--rig", str(TEST_RIG)]) == 1
    out = capsys.readouterr().out
    assert "DIFFERENT" in out and "barrett rx frame" in out and "2M 10000" in out
    (tmp_path / "broken.jsonl").write_text("{not json\n")
    assert main(["rig", "replay", str(tmp_path / "broken.jsonl"), "--rig", str(TEST_RIG)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "line 1" in err and "Traceback" not in err
