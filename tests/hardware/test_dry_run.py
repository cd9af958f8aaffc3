"""The dry run: reading the rig moves nothing; the planned frames are the execution's, byte for byte."""

from __future__ import annotations

import json
import struct
from contextlib import contextmanager

import pytest
from conftest import TEST_RIG, small_paths, small_result

from hardware.adept.simple_message import STOP_TRAJECTORY_SEQ, CobraPose, MsgType
from hardware.backends import real_devices
from hardware.dryrun import plan_problems, planned_frames, read_rig
from hardware.plan import compile_plan
from hardware.recorder import Recorder
from hardware.replay import compare_command_frames, fresh_emulators
from hardware.trajectory import Trajectory

READ_ONLY_LINE_SUFFIXES = ("FGET P", "FGET OT", "FGET CT", "T")


@contextmanager
def read_from(calibration, facts, *, arm_pose=None, finger_counts=None):
    """Emulators in the given state, the real drivers connected to them; yields (reading, adept, barrett)."""
    pose = arm_pose or calibration.home.arm_pose(facts)
    counts = calibration.home.finger_counts if finger_counts is None else finger_counts
    with fresh_emulators(calibration, facts, arm_pose=pose, finger_counts=counts, time_scale=1.0) as (adept, barrett):
        yield adept, barrett


def read(calibration, facts, adept, barrett):
    with real_devices(
        calibration,
        facts,
        Recorder(),
        adept_host="127.0.0.1",
        barrett_port=barrett.slave_path,
        motion_port=adept.motion_port,
        system_port=adept.system_port,
    ) as (arm, finger):
        return read_rig(arm, finger, calibration, facts)


def assert_only_read_only(facts, adept, barrett):
    """What the emulated devices received: queries and stops only, never a motion or a setting."""
    allowed = {MsgType.PING, MsgType.STATUS, facts.adept.cart_pose_msg_type}
    for received in adept.received:
        frame = received.frame
        if frame.msg_type == MsgType.JOINT_TRAJ_PT:
            assert struct.unpack("<i", frame.body[:4])[0] == STOP_TRAJECTORY_SEQ
        else:
            assert frame.msg_type in allowed, f"{received.connection} got msg_type {frame.msg_type}"
    assert not any(r.connection == "motion" for r in adept.received)
    motor = "2"
    lines = [text for _, text in barrett.received]
    assert lines and all(line in {motor + s for s in READ_ONLY_LINE_SUFFIXES} for line in lines), lines


def test_reading_the_rig_at_home_makes_read_only_exchanges(calibration, facts):
    with read_from(calibration, facts) as (adept, barrett):
        reading = read(calibration, facts, adept, barrett)
        assert_only_read_only(facts, adept, barrett)
        assert {r.frame.msg_type for r in adept.received} >= {MsgType.STATUS, facts.adept.cart_pose_msg_type}
        assert barrett.motors["2"].P == calibration.home.finger_counts
        assert adept.pose.as_tuple()[:3] == pytest.approx(calibration.home.flange_base_mm)
    assert reading.ready, reading.problems
    assert reading.status is not None and reading.status.drives_powered == 1 and reading.status.mode == 2
    assert reading.pose.as_tuple()[:3] == pytest.approx(calibration.home.flange_base_mm, abs=1e-3)
    assert (reading.finger_counts, reading.finger_open_counts, reading.finger_close_counts) == (
        calibration.home.finger_counts,
        0,
        facts.barrett.finger_counts_max,
    )
    assert any(line.startswith("arm status: drives powered yes, e-stop no") for line in reading.lines())
    assert not reading.brake_latched


def test_a_brake_latched_by_the_last_disconnect_does_not_bar_the_check(calibration, facts):
    with read_from(calibration, facts) as (adept, barrett):
        read(calibration, facts, adept, barrett)
        again = read(calibration, facts, adept, barrett)
        assert_only_read_only(facts, adept, barrett)
    assert again.status.motion_possible == 0 and again.brake_latched
    assert again.ready, again.problems
    assert any("BRAKE_RESET" in line for line in again.lines())


def test_reading_names_an_arm_and_a_finger_away_from_home_and_an_e_stop(calibration, facts):
    away = CobraPose(400.0, 50.0, 300.0, 0.0, 180.0, 0.0)
    with read_from(calibration, facts, arm_pose=away, finger_counts=5000) as (adept, barrett):
        adept.e_stopped = True
        reading = read(calibration, facts, adept, barrett)
        assert_only_read_only(facts, adept, barrett)
        assert adept.pose == away and barrett.motors["2"].P == 5000
    text = "\n".join(reading.problems)
    assert "the arm is at (400.000, 50.000, 300.000) mm, 50.000 mm from the plan's home" in text
    assert "the finger is at 5000 counts, 4700 counts from its home 300" in text
    assert "e-stop" in text


def test_two_dry_runs_send_the_plans_frames_byte_for_byte(calibration, facts):
    plan = compile_plan(Trajectory.from_paths(small_paths(), speed_m_s=0.01), calibration, facts)
    home = calibration.home.arm_pose(facts)
    runs = [planned_frames(plan, calibration, facts, arm_pose=home, finger_counts=calibration.home.finger_counts) for _ in range(2)]
    assert all(run.failure is None for run in runs)
    assert compare_command_frames(runs[0].records, runs[1].records, facts=facts) == []
    streams = {(f.device, f.direction) for f in runs[0].command_frames()}
    assert streams == {(d, x) for d in ("adept.motion", "adept.system", "barrett") for x in ("tx", "rx")}
    lines = [struct.unpack("<i6fffi", f.data[16:]) for f in runs[0].sent() if f.device == "adept.motion"]
    planned = [s.cobra for s in plan.steps if s.cobra is not None]
    assert [line[0] for line in lines] == list(range(len(planned)))
    assert [v for line in lines for v in line[1:4]] == pytest.approx([v for m in planned for v in m.target.as_tuple()[:3]], abs=1e-3)
    assert [line[7] for line in lines] == pytest.approx([m.speed_mm_s for m in planned], abs=1e-4)
    sent = [f.data for f in runs[0].sent() if f.device == "barrett"]
    assert b"2M 10950\r" in sent and b"2FSET HSG 180\r" in sent
    rendered = runs[0].render()
    assert any("CART_LINE seq" in line and "-> (404.000, 0.000, 200.000) mm at 10.000 mm/s" in line for line in rendered)
    assert not any("PING" in line or "STATUS" in line for line in rendered)


def test_plan_problems_check_the_approach_from_the_actual_pose(calibration, facts):
    plan = compile_plan(Trajectory.from_paths(small_paths(), speed_m_s=0.01), calibration, facts)
    outside = CobraPose(650.0, 0.0, 300.0, 0.0, 180.0, 0.0)  # beyond the 600 mm reach
    with read_from(calibration, facts, arm_pose=outside) as (adept, barrett):
        reading = read(calibration, facts, adept, barrett)
        assert_only_read_only(facts, adept, barrett)
    problems = plan_problems(plan, reading, calibration, facts)
    assert any(p.startswith("approach") and "from the actual pose (650.000, 0.000, 300.000) mm: reach" in p for p in problems), problems


def test_rig_check_emulated_prints_the_reading_and_frames(tmp_path, capsys):
    from app.cli import main

    result = tmp_path / "result.json"
    result.write_text(json.dumps(small_result()))
    code = main(["rig", "check", "--rig", str(TEST_RIG), "--emulate", "--result", str(result), "--speed", "10"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "arm status: drives powered yes" in out and "finger: 300 counts, OT 0, CT 17800" in out
    assert "-> (404.000, 0.000, 200.000) mm at 10.000 mm/s" in out and "'2M 10950\\r'" in out
    assert "READY" in out and "NOT READY" not in out


def test_rig_check_exit_codes_for_invalid_plans_and_bad_arguments(tmp_path, capsys):
    from app.cli import main

    result = tmp_path / "result.json"
    result.write_text(json.dumps(small_result()))
    too_fast = main(["rig", "check", "--rig", str(TEST_RIG), "--emulate", "--result", str(result), "--speed", "500"])
    assert too_fast == 1 and "speed cap" in capsys.readouterr().out
    assert main(["rig", "check", "--rig", str(tmp_path / "missing.toml"), "--emulate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing.toml" in err and "Traceback" not in err
    (tmp_path / "bad.json").write_text("{")
    assert main(["rig", "check", "--rig", str(TEST_RIG), "--emulate", "--result", str(tmp_path / "bad.json")]) == 2
    with pytest.raises(SystemExit) as info:
        main(["rig", "check", "--rig", str(TEST_RIG), "--adept-host", "127.0.0.1"])
    assert info.value.code == 2
