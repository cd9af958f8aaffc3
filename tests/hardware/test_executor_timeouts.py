"""Each device's wait is sized from its own move (a late-binding bug once gave the arm the finger's)."""

from pathlib import Path


from app.scenario import load_scenario
from app.solve import solve_result
from hardware.backends import simulated_devices
from hardware.calibration import load_calibration
from hardware.executor import Executor, ExecutorSettings
from hardware.facts import load_facts
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "resist_convex.json"


def test_bundled_example_runs_on_the_simulated_rig_with_tight_reply_margins():
    result = solve_result(load_scenario(EXAMPLE))
    trajectory = Trajectory.from_paths(result.fingertip_paths(), mode="per_interval", speed_m_s=0.01)
    calibration, facts = load_calibration(), load_facts()
    recorder = Recorder()
    scale = 40.0
    with simulated_devices(calibration, facts, recorder, time_scale=scale) as (arm, finger):
        executor = Executor(
            arm, finger, calibration, facts, recorder, ExecutorSettings(time_scale=scale, reply_fraction=0.0, reply_margin_s=0.05)
        )
        report = executor.run(trajectory)
    assert report.segments_completed == trajectory.segment_count
