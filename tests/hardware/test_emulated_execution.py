"""Whole executions against both emulators, through the real drivers, with injected faults.

Every assertion on a fault is on what the emulated devices received and did (the frames and
lines they were sent, the arm's pose, the finger's position), never on what the host recorded
as sent. The in-flight cases run both emulators at real device speed.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from dataclasses import replace

import pytest

from conftest import TIME_SCALE, small_paths
from hardware.adept.emulator import AdeptFault
from hardware.backends import real_devices
from hardware.barrett.emulator import BarrettEmulator, BarrettFault
from hardware.errors import (
    AdeptFailure,
    BarrettHandError,
    EmergencyStop,
    ExecutionAborted,
    GoalMissed,
    LinkError,
    NotReady,
    ProtocolError,
    TrajectoryValidationError,
)
from hardware.executor import Executor, ExecutorSettings
from hardware.calibration import KeepOutBox
from hardware.facts import load_facts
from hardware.plan import compile_plan, compile_retract
from hardware.recorder import Recorder
from hardware.trajectory import FingertipPaths, Trajectory


@pytest.fixture
def facts():
    """The shipped facts with short driver timeouts, so stalls end fast."""
    shipped = load_facts()
    return replace(
        shipped,
        barrett=replace(shipped.barrett, read_timeout_s=0.5, stop_reply_timeout_s=0.3),
        adept=replace(shipped.adept, reply_timeout_s=0.3),
    )


FAST = ExecutorSettings(time_scale=TIME_SCALE, reply_margin_s=0.5, stop_join_timeout_s=3.0)
REAL_TIME = ExecutorSettings(time_scale=1.0, reply_margin_s=1.0, stop_join_timeout_s=3.0)


@contextmanager
def devices(calibration, facts, adept_emulator, barrett_emulator, recorder):
    """Both drivers on the emulators, the hand initialised (HI, then home) as an operator would."""
    with real_devices(
        calibration,
        facts,
        recorder,
        adept_host="127.0.0.1",
        barrett_port=barrett_emulator.slave_path,
        motion_port=adept_emulator.motion_port,
        system_port=adept_emulator.system_port,
    ) as (arm, hand):
        Executor(arm, hand, calibration, facts, recorder, FAST).initialize_hand()
        yield arm, hand


def motion_lines(emulator: BarrettEmulator, after_s: float = 0.0) -> list[str]:
    """Command lines the hand received after ``after_s`` that move it (M, HI, C, O, IC, IO)."""
    return [text for at, text in emulator.received if at >= after_s and text[1:].split(" ")[0] in ("M", "HI", "C", "O", "IC", "IO")]


def abort_time(recorder: Recorder) -> float:
    return next(r.time_monotonic_s for r in recorder.records(direction="event") if r.data.startswith(b"abort"))


def in_sync_paths() -> FingertipPaths:
    """Segment 1 moves both fingers for 1.17 s, F2 14 mm at 12 mm/s and F1 10 mm: long enough to
    stop in, and fast enough for the finger (19 counts/sample) to keep time with the arm."""
    return small_paths(f1=[[0.0, 0.0], [0.002, 0.0], [0.012, 0.0]], f2=[[0.05, 0.0], [0.047, 0.0], [0.033, 0.0]])


@pytest.fixture
def near_home(calibration, adept_emulator, barrett_emulator):
    """The bench with its home 5 mm above the trajectory's start, so that a whole execution runs
    at real device speed in a few seconds; both emulators run in real time."""
    home = replace(calibration.home, flange_base_mm=(400.0, 0.0, 205.0))
    rig = replace(calibration, home=home, workcell=replace(calibration.workcell, safe_z_base_mm=205.0))
    adept_emulator.pose = replace(adept_emulator.pose, z_mm=205.0)
    return rig


def at_real_speed(adept_emulator, barrett_emulator) -> None:
    adept_emulator.time_scale = barrett_emulator.time_scale = 1.0


def test_full_trajectory_ends_where_planned(calibration, facts, adept_emulator, barrett_emulator):
    recorder = Recorder()
    progress = []
    traj = Trajectory.from_paths(small_paths(), speed_m_s=0.01)
    with devices(calibration, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        report = Executor(arm, hand, calibration, facts, recorder, FAST, on_progress=progress.append).run(traj)
    segments = [p for p in progress if p.phase == "segment"]
    assert [(p.segment_index, p.segments_completed) for p in segments] == [(0, 1), (1, 2)]
    phases = [p.phase for p in progress]
    assert phases[0] == "approach" and phases[-1] == "return" and "release" in phases
    squeezed = segments[-1]
    assert squeezed.flange_pose.x_mm == pytest.approx(404.0, abs=0.01) and squeezed.flange_pose.z_mm == pytest.approx(200.0, abs=0.01)
    assert abs(squeezed.finger_counts - 10950) <= calibration.limits.position_tolerance_counts
    assert report.segments_completed == 2
    # What the devices did: the arm is home, the finger at its home counts, HI only once (the operator's).
    assert (adept_emulator.pose.x_mm, adept_emulator.pose.y_mm, adept_emulator.pose.z_mm) == pytest.approx((400.0, 0.0, 300.0), abs=0.01)
    assert barrett_emulator.motors["2"].P == calibration.home.finger_counts
    assert [text for _, text in barrett_emulator.received if text.endswith("HI")] == ["2HI"]
    assert not any(text == "RESET" for _, text in barrett_emulator.received)
    assert not adept_emulator.brake_latched or adept_emulator.stops_received()  # latched only by the close's stop


@pytest.mark.parametrize(
    ("device", "fault", "cause"),
    [
        ("adept", AdeptFault.DROP, LinkError),
        ("adept", AdeptFault.STALL, LinkError),
        ("adept", AdeptFault.GARBAGE, ProtocolError),
        ("adept", AdeptFault.ERROR, AdeptFailure),
        ("adept", AdeptFault.ESTOP, EmergencyStop),
        ("barrett", BarrettFault.DROP, LinkError),
        ("barrett", BarrettFault.STALL, LinkError),
        ("barrett", BarrettFault.GARBAGE, ProtocolError),
        ("barrett", BarrettFault.ERROR, BarrettHandError),
    ],
)
def test_injected_fault_aborts_and_stops_both(calibration, facts, adept_emulator, barrett_emulator, device, fault, cause):
    recorder = Recorder()
    traj = Trajectory.from_paths(small_paths(), speed_m_s=0.01)
    with devices(calibration, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        if device == "adept":
            adept_emulator.inject(fault, after_moves=2)
        else:
            barrett_emulator.inject(fault, after_commands=8)
        with pytest.raises(ExecutionAborted) as info:
            Executor(arm, hand, calibration, facts, recorder, FAST).run(traj)
    assert isinstance(info.value.cause, cause), info.value
    if fault is AdeptFault.ERROR:
        assert info.value.cause.result == 1
    if fault is BarrettFault.ERROR:
        assert info.value.cause.code == 16
    aborted = abort_time(recorder)
    assert adept_emulator.stops_received(after_s=aborted), "the arm was not sent STOP_TRAJECTORY"
    if fault not in (BarrettFault.DROP, BarrettFault.STALL):  # a dead or deaf hand cannot take a stop
        assert any(at >= aborted and text == "2T" for at, text in barrett_emulator.received), "the hand was not sent 2T"
    assert adept_emulator.moves_received(after_s=aborted) == []
    assert motion_lines(barrett_emulator, after_s=aborted) == []


@pytest.mark.parametrize("echo_during_motion", [False, True])
def test_operator_abort_stops_both_devices_in_flight_at_real_speed(near_home, facts, adept_emulator, barrett_emulator, echo_during_motion):
    """At real device speed, the abort lands in the segment in which both devices move: the arm
    stops short on its line, the finger strictly between its ends, and nothing moves after."""
    recorder = Recorder()
    barrett_emulator.echo_during_motion = echo_during_motion
    plan = compile_plan(Trajectory.from_paths(in_sync_paths(), speed_m_s=0.012), near_home, facts)
    segment = plan.segments[1]
    with devices(near_home, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        at_real_speed(adept_emulator, barrett_emulator)
        executor = Executor(arm, hand, near_home, facts, recorder, REAL_TIME)
        aborted_at: list[float] = []

        def abort_in_segment_1() -> None:
            deadline = time.monotonic() + 10.0
            while adept_emulator.pose.x_mm < segment.cobra.start.x_mm + 1.5 and time.monotonic() < deadline:
                time.sleep(0.002)
            aborted_at.append(time.monotonic())
            executor.abort()

        aborter = threading.Thread(target=abort_in_segment_1)
        aborter.start()
        with pytest.raises(ExecutionAborted, match="stop"):
            executor.run(plan)
        stopped = time.monotonic()
        aborter.join()
    assert stopped - aborted_at[0] < 0.5
    assert segment.cobra.start.x_mm + 1.5 <= adept_emulator.pose.x_mm < segment.cobra.target.x_mm - 0.5
    low, high = sorted((segment.barrett.start_counts, segment.barrett.counts))
    assert low < barrett_emulator.motors["2"].P < high
    assert adept_emulator.stops_received(after_s=aborted_at[0])
    assert any(at >= aborted_at[0] and text == "2T" for at, text in barrett_emulator.received)
    assert adept_emulator.moves_received(after_s=aborted_at[0] + 0.01) == []
    assert motion_lines(barrett_emulator, after_s=aborted_at[0]) == []


@pytest.mark.parametrize(
    ("state", "reason"),
    [("drives_powered", "drives"), ("e_stopped", "e-stop"), ("mode", "MANUAL"), ("error_code", "error")],
)
def test_controller_not_ready_refuses_before_any_motion(calibration, facts, adept_emulator, barrett_emulator, state, reason):
    recorder = Recorder()
    traj = Trajectory.from_paths(small_paths(), speed_m_s=0.01)
    with devices(calibration, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        began = time.monotonic()
        value = {"drives_powered": False, "e_stopped": True, "mode": 1, "error_code": -1021}[state]
        setattr(adept_emulator, state, value)
        with pytest.raises(ExecutionAborted) as info:
            Executor(arm, hand, calibration, facts, recorder, FAST).run(traj)
    assert isinstance(info.value.cause, NotReady) and reason in str(info.value.cause)
    assert adept_emulator.moves_received(after_s=began) == []
    assert adept_emulator.frames_received("system", facts.adept.brake_reset_msg_type, after_s=began) == []
    assert motion_lines(barrett_emulator, after_s=began) == []
    assert not any(at >= began and "FSET" in text for at, text in barrett_emulator.received)


def test_heartbeat_loss_during_a_move_brakes_and_the_arm_stays_braked(near_home, facts, adept_emulator, barrett_emulator):
    recorder = Recorder()
    plan = compile_plan(Trajectory.from_paths(in_sync_paths(), speed_m_s=0.012), near_home, facts)
    segment = plan.segments[1]
    with devices(near_home, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        at_real_speed(adept_emulator, barrett_emulator)
        moves_before_segment_1 = sum(1 for step in plan.steps[: plan.steps.index(segment)] if step.cobra)
        adept_emulator.inject(AdeptFault.SYSTEM_STALL, after_moves=moves_before_segment_1, duration_s=1.5)
        with pytest.raises(ExecutionAborted) as info:
            Executor(arm, hand, near_home, facts, recorder, REAL_TIME).run(plan)
        assert isinstance(info.value.cause, LinkError), info.value  # HeartbeatLost, or the reply it cut off
        aborted = abort_time(recorder)
        assert adept_emulator.watchdog_brakes >= 1 and adept_emulator.brake_latched
        braked_at = adept_emulator.pose
        assert segment.cobra.start.x_mm < braked_at.x_mm < segment.cobra.target.x_mm - 0.5
        time.sleep(1.6)  # the stall is over and SYSTEM answers again: the brake must still hold
        assert adept_emulator.brake_latched and adept_emulator.pose == braked_at
    assert adept_emulator.moves_received(after_s=aborted) == []


def test_goal_missed_aborts_with_a_stop(calibration, facts, adept_emulator, barrett_emulator):
    recorder = Recorder()
    traj = Trajectory.from_paths(small_paths(), speed_m_s=0.01)
    with devices(calibration, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        adept_emulator.inject(AdeptFault.SHORT, after_moves=2, mm=2.0)
        with pytest.raises(ExecutionAborted) as info:
            Executor(arm, hand, calibration, facts, recorder, FAST).run(traj)
    assert isinstance(info.value.cause, GoalMissed), info.value
    aborted = abort_time(recorder)
    assert adept_emulator.stops_received(after_s=aborted)
    assert adept_emulator.moves_received(after_s=aborted) == []


@pytest.mark.parametrize("limit", ["keep-out", "F1/F2 synchrony"])
def test_a_plan_refused_at_validation_sends_nothing(calibration, facts, adept_emulator, barrett_emulator, limit):
    paths = small_paths()
    if limit == "keep-out":  # a fixture stands where F1's tip passes in segment 0
        fixture = KeepOutBox("fixture", (401.0, -10.0, 95.0), (403.0, 10.0, 150.0))
        calibration = replace(calibration, workcell=replace(calibration.workcell, keep_out=(fixture,)))
    else:  # F1 travels 10 mm while F2 creeps 1 mm: the finger's slowest velocity is far too fast
        paths = small_paths(f1=[[0.0, 0.0], [0.005, 0.0], [0.01, 0.0]], f2=[[0.03, 0.0], [0.0295, 0.0], [0.029, 0.0]])
    traj = Trajectory.from_paths(paths, speed_m_s=0.01)
    with pytest.raises(TrajectoryValidationError) as refused:
        compile_plan(traj, calibration, facts)
    assert any(limit in v.limit for v in refused.value.violations), refused.value
    recorder = Recorder()
    with devices(calibration, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        began = time.monotonic()
        with pytest.raises(TrajectoryValidationError):  # refused before a byte: nothing to stop
            Executor(arm, hand, calibration, facts, recorder, FAST).run(traj)
    assert adept_emulator.moves_received(after_s=began) == []
    assert motion_lines(barrett_emulator, after_s=began) == []


def test_retract_after_an_abort_releases_the_finger_then_takes_the_arm_home(calibration, facts, adept_emulator, barrett_emulator):
    recorder = Recorder()
    traj = Trajectory.from_paths(in_sync_paths(), speed_m_s=0.012)
    plan = compile_plan(traj, calibration, facts)
    with devices(calibration, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        moves_before_last = sum(1 for step in plan.steps[: plan.steps.index(plan.segments[-1])] if step.cobra)
        adept_emulator.inject(AdeptFault.ERROR, after_moves=moves_before_last, result=1)
        with pytest.raises(ExecutionAborted):
            Executor(arm, hand, calibration, facts, recorder, FAST).run(plan)
        pressed_counts = barrett_emulator.motors["2"].P
        assert pressed_counts > calibration.home.finger_counts  # still pressed on the object
        retract = compile_retract(arm.pose(), hand.position_counts(), calibration, facts)
        began = time.monotonic()
        Executor(arm, hand, calibration, facts, recorder, FAST).run(retract)
    assert barrett_emulator.motors["2"].P == calibration.home.finger_counts
    assert (adept_emulator.pose.x_mm, adept_emulator.pose.y_mm, adept_emulator.pose.z_mm) == pytest.approx((400.0, 0.0, 300.0), abs=0.01)
    first_arm_move = adept_emulator.frames_received("motion", facts.adept.cart_line_msg_type, after_s=began)[0].time_monotonic_s
    release = [at for at, text in barrett_emulator.received if at >= began and text.startswith("2M ")]
    assert release and release[0] < first_arm_move, "the finger must open before the arm moves"


def test_a_staged_finger_move_keeps_the_arms_time_at_real_speed(near_home, facts, adept_emulator, barrett_emulator):
    """F2 creeps 0.5 mm while F1 travels 10 mm in about 1 s: slower than the hand's slowest velocity,
    so the finger moves in stages. On the emulated hand each stage starts on its schedule, and the
    finger is never ahead of its planned position by more than one stage, nor behind it."""
    paths = small_paths(f1=[[0.0, 0.0], [0.005, 0.0], [0.015, 0.0]], f2=[[0.03, 0.0], [0.03, 0.0], [0.0295, 0.0]])
    plan = compile_plan(Trajectory.from_paths(paths, speed_m_s=0.01), near_home, facts)
    segment = plan.segments[1]
    move = segment.barrett
    assert move.stages > 1
    recorder = Recorder()
    with devices(near_home, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        at_real_speed(adept_emulator, barrett_emulator)
        Executor(arm, hand, near_home, facts, recorder, REAL_TIME).run(plan)
    (arm_line,) = [
        m
        for m in adept_emulator.moves_received()
        if m.pose.x_mm == pytest.approx(segment.cobra.target.x_mm, abs=1e-3)
        and m.speed_mm_s == pytest.approx(segment.cobra.speed_mm_s, rel=1e-6)
    ]
    arm_started = next(
        r.time_monotonic_s
        for r in adept_emulator.frames_received("motion", facts.adept.cart_line_msg_type)
        if adept_emulator.codec.parse_cart_line_request(r.frame.body).seq == arm_line.seq
    )
    stages = [
        m
        for m in barrett_emulator.motions
        if m.command.startswith("2M ") and int(m.command.split()[1]) in move.stage_targets() and m.start_s >= arm_started - 0.05
    ]
    assert [int(m.command.split()[1]) for m in stages] == list(move.stage_targets())
    allowed = near_home.limits.sync_tolerance_for(segment.cobra.duration_s)
    for k, stage in enumerate(stages):
        scheduled = arm_started + k * move.stage_period_s
        assert -0.05 <= stage.start_s - scheduled <= allowed, (k, stage.start_s - scheduled)
