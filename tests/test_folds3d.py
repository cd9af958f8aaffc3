"""Where the rates alone cannot decide: event functions that start at zero, and folds of the sliding
path (issue 13: the trial lifts on fine spheres that the engine could not follow).

- An event function within TOLERANCES.arm_level of zero at an interval's start (a node that has just joined,
  a slider that has just started) is located where it falls TOLERANCES.arm_level below its start, not ignored
  until the frame check finds its node in tension, outside its cone or sliding backwards.
- At a fold of the sliding path (a slider that softens as it slides over a curved tip: the rate
  problem says slide, every step says the slip reverses) the engine takes one backward-Euler step
  with its stick/slip modes from an active set, and goes on event by event from its end.
"""

import logging
from types import SimpleNamespace

import numpy as np
import pytest

from solver.contact.engine import NonConvergenceError
from solver.contact.solid import advance_solid
from solver.contact.solid_events import _next_event, _NoContinuation
from solver.contact.tolerances import TOLERANCES
from solver.mesh3d import sphere_mesh
from solver.pickup import SECTION_5_5, grasp_problem, lift_off, place_fingers, resting_configuration, resting_solid, squeeze_state


class _Functions:
    """A stand-in interval whose event functions are given as functions of ρ (with their derivatives);
    its slip equations have no solution beyond `solvable` (one slider, pressed with 1 N)."""

    def __init__(self, functions, solvable=np.inf):
        self.functions = functions
        self.solvable = solvable
        self.state = SimpleNamespace(parameter=0.0)
        self.slide = np.array([0])  # sampled, as an interval with sliders
        self.force_scale = 1.0

    def snapshot(self, rho, base=None, guess=None):
        if rho > self.solvable:
            raise NonConvergenceError(f"no slip solution at {rho}")
        return SimpleNamespace(rho=rho, forces=np.array([[0.0, 0.0, 1.0]]), normals=np.array([[0.0, 0.0, 1.0]]))

    def along_path(self, snap, base):
        return snap

    def event_values(self, snap):
        return np.array([value(snap.rho) for value, _ in self.functions])

    def event_value(self, snap, index):
        value, rate = self.functions[index]
        return value(snap.rho), rate(snap.rho)

    def label(self, index):
        return ("C", index, 0)


def test_a_function_that_starts_at_zero_and_turns_negative_is_located():
    """g₁ = −ρ² starts at zero with a zero rate (consistent by its rates) and is negative at once:
    its event is where it reaches −TOLERANCES.arm_level, ρ = √TOLERANCES.arm_level, long before g₀ = 1 − ρ reaches zero."""
    interval = _Functions([(lambda r: 1.0 - r, lambda r: -1.0), (lambda r: -r * r, lambda r: -2.0 * r)])
    hit, at = _next_event(interval, interval.snapshot(0.0), 2.0, 0.02, 1e-12, 1e-15)
    assert hit == [("C", 1, 0)]
    assert at.rho == pytest.approx(np.sqrt(TOLERANCES.arm_level), rel=1e-9)


def test_a_function_slightly_below_zero_at_the_start_is_located_below_its_start():
    """A just-released node may start a little inside a body (within the release tolerance): its
    gap is located when it falls TOLERANCES.arm_level below where it started, not at the interval's start."""
    start = -5e-7
    interval = _Functions([(lambda r: 1.0 - r, lambda r: -1.0), (lambda r: start - 1e-6 * r, lambda r: -1e-6)])
    hit, at = _next_event(interval, interval.snapshot(0.0), 2.0, 0.02, 1e-12, 1e-15)
    assert hit == [("C", 1, 0)]
    assert at.rho == pytest.approx(TOLERANCES.arm_level / 1e-6, rel=1e-6)


def test_armed_functions_are_located_at_zero():
    interval = _Functions([(lambda r: 0.5 - r, lambda r: -1.0), (lambda r: 0.7 - r * r, lambda r: -2.0 * r)])
    hit, at = _next_event(interval, interval.snapshot(0.0), 2.0, 0.02, 1e-12, 1e-15)
    assert hit == [("C", 0, 0)] and at.rho == pytest.approx(0.5, abs=1e-12)


def test_a_path_that_stops_inside_an_interval_is_handed_over_where_it_stops():
    """The slip equations have no solution beyond ρ = 0.3 and no slider is at its cone's apex there:
    the interval ends at the last solvable parameter (to the location tolerance), for the engine to
    step through from, instead of an error that loses the run."""
    interval = _Functions([(lambda r: 1.0 - r, lambda r: -1.0)], solvable=0.3)
    with pytest.raises(_NoContinuation) as stall:
        _next_event(interval, interval.snapshot(0.0), 2.0, 0.02, 1e-12, 1e-12)
    assert stall.value.snapshot.rho == pytest.approx(0.3, abs=1e-11)
    assert isinstance(stall.value.error, NonConvergenceError)


@pytest.fixture(scope="module")
def fine_sphere():
    """The §5.5 set-up on a 1,000-vertex sphere, squeezed to 8.7 mm: a grasp whose trial lift passes a fold."""
    solid = resting_solid(sphere_mesh(0.05, 1000, interior_coarsening=1.0), 5e4, 0.03, 0.42)
    parameters = SECTION_5_5
    problem = grasp_problem(solid, parameters)
    surface = solid.mesh.surface_nodes
    fingers = tuple(
        int(surface[np.argmin(np.linalg.norm(solid.mesh.nodes[surface] - np.asarray(point), axis=1))]) for point in parameters.finger_points
    )
    rest = resting_configuration(solid, parameters.mu_table)
    start = squeeze_state(problem, rest.state, place_fingers(solid, rest.state, fingers, parameters.tip_radius), fingers)
    d1 = np.asarray(parameters.d1) / np.linalg.norm(parameters.d1)
    d2 = np.asarray(parameters.d2) / np.linalg.norm(parameters.d2)
    squeeze = advance_solid(problem, start, 0.0088, np.vstack([d1, d2, np.zeros(3)]))
    squeezed = min(squeeze.frames, key=lambda frame: abs(frame.parameter - 0.008707))
    return problem, parameters, squeezed


def test_a_fold_of_the_sliding_path_is_stepped_through(fine_sphere, caplog):
    """Before, this trial lift ended in NonConvergenceError (node 304 alternating stick and slip 9
    times at one instant), counted as 'not lifted' and biasing the bisection. Now it is followed to
    its physical end (every contact on F1 slides), through one implicit step, with every frame
    checked; after the step the contacts carry the weight."""
    problem, parameters, squeezed = fine_sphere
    with caplog.at_level(logging.DEBUG, logger="solver.contact"):
        trial = lift_off(problem, squeezed, parameters)
    assert trial.status == "slipped" and "every contact on F1 slides" in trial.reason
    steps = [record.getMessage() for record in caplog.records if "stepped through" in record.getMessage()]
    assert steps and "alternate without progress" in steps[0]
    fold = float(steps[0].split("parameter ")[1].split(" ")[0])
    lift = trial.phases["lift"]
    after = [state for state in lift.frames if state.parameter > fold]
    assert len(after) > 3
    weight = -problem.load.reshape(-1, 3).sum(axis=0)
    for state in after:  # the engine's frame check ran on each; the weight is carried by the contacts
        assert np.allclose(state.forces.sum(axis=0), weight, atol=1e-8 * np.abs(weight).max())
