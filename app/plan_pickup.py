"""`softgrasp plan` for a 3D pickup (issue 17): where to put the two fingertips on a solid resting on the table.

1. **Screening** (`screen_pickup_scenario`): every pair of the rested solid's surface vertices a tip reaches above
   the table (and inside the `--band`s), from one block of K⁺ (`solver.planning.screen_pickup`): the stable and
   pure squeezes' energies, the squeeze force, whether it is inside both friction cones; then Algorithm 2's step-1
   force-closure test (both fingers and the table triangle) on the admissible pairs with the largest margin.
2. **Simulation** (`simulate_pickup_candidate`): the best K pairs, each Algorithm 2 on the scenario with F1 and F2
   at the pair's vertices squeezing towards each other (d̂1 from F1 to F2, d̂2 = −d̂1, s = 1; the scenario's tips,
   friction, depth, lift test and lift height), serially or as tasks on Dask (`app.plan_dask`).

The simulated candidates are ranked (`rank_pickup_outcomes`): lifted first, then the other statuses, then errors;
among them by the lift depth (a shallower squeeze lifts with less deformation), then the squeeze force on F1 at
the lift, then the screening rank: every key explicit, so a distributed run ranks exactly as a serial one.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field
from threadpoolctl import threadpool_limits

from app.pickup import build_solid_mesh, pickup_parameters
from app.plan import (
    Candidate,
    PlanError,
    PlanSettings,
    SimulationSummary,
    model_key,
    process_cached,
    band_mask,
    read_store_datasets,
    screen_ranks,
    write_datasets_store,
)
from app.store import store_path, write_text
from app.results import Count, NodeId, Record, StoreReference
from app.scenario import PickupScenario, ScenarioError
from solver.contact.engine import ContactInvariantError, NonConvergenceError
from solver.pickup import RestingSolid, pick_up, resting_solid
from solver.planning import PickupScreen, screen_pickup

PICKUP_PLAN_SCHEMA_VERSION = 1
CLOSURE_LIMIT = 200
"""Admissible pairs, best squeeze margin first, given Algorithm 2's force-closure LP (one small LP each)."""
PICKUP_STATUS_ORDER = {"lifted": 0, "not_released": 1, "slipped": 2, "too_deep": 3, "no_force_closure": 4, "error": 5}
PICKUP_SCORE = (
    "pairs a tip reaches above the table; force closure with the table triangle first (tested on the admissible "
    "pairs with the largest squeeze margin), then by the smaller of the two friction-cone margins of the squeeze "
    "(largest first: the friction left to lift with), then by the lower stable squeeze energy"
)


@dataclass(frozen=True)
class PickupOutcome:
    """A simulated pickup candidate: its status (a pickup status, or "error" when the engine refused or did not
    converge), the reason, the lift depth and release height (m, None if not reached), the squeeze force on F1
    at the lift (N, None if not lifted) and the solve's wall and CPU seconds."""

    candidate: Candidate
    status: str
    reason: str
    lift_depth: float | None
    release_height: float | None
    squeeze_force: float | None
    seconds: float
    cpu_seconds: float


@dataclass(frozen=True, eq=False)
class PickupScreening:
    """Every screened pair of a pickup scenario: `screen` (the solver's, local pairs into its block), `nodes`
    (P, 2) their vertex ids (F1, F2), and the time of each step (s)."""

    scenario: PickupScenario
    surface_vertices: int
    screen: PickupScreen
    nodes: np.ndarray
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def candidate_count(self) -> int:
        """Pairs that can be simulated: those that passed the force-closure test."""
        return int(np.count_nonzero(self.screen.force_closure))

    def candidates(self, top: int) -> list[Candidate]:
        """The best `top` pairs by `PICKUP_SCORE`."""
        return [
            Candidate(rank, int(self.nodes[row, 0]), int(self.nodes[row, 1])) for rank, row in enumerate(self.screen.order[:top].tolist())
        ]


_solids: dict[str, RestingSolid] = {}


def pristine_solid(scenario: PickupScenario) -> RestingSolid:
    """The scenario's solid turned onto the table with its factored reduction, built once per process (a Dask
    worker keeps it) and never changed: each simulation works on a copy (`simulate_pickup_candidate`)."""
    material = scenario.material
    return process_cached(
        _solids, model_key(scenario), lambda: resting_solid(build_solid_mesh(scenario), material.E, material.nu, material.mass)
    )


def screen_pickup_scenario(scenario: PickupScenario, settings: PlanSettings) -> PickupScreening:
    """Screen every candidate pair of `scenario` (see the module docstring); PlanError for an empty band, a fan
    (the pickup has no adversary), or a `top` below 1 or above the pairs that passed the force-closure test."""
    if settings.top < 1:
        raise PlanError(f"--top {settings.top}: simulate at least one candidate")
    if settings.fan_half_angle_deg > 0:
        raise PlanError("--fan: a pickup has no adversary whose directions to fan")
    started = time.perf_counter()
    # On a copy: the screen's K⁺ columns, solved in one block, must not reach the simulations, whose columns are
    # then solved as in a worker that never screened (the same bits whichever process simulates).
    solid = copy.deepcopy(pristine_solid(scenario))
    built = time.perf_counter()
    surface = solid.mesh.surface_nodes
    allowed = band_mask(solid.mesh.nodes[surface], settings.bands, "xyz", "the rested surface")
    try:
        with threadpool_limits(limits=1):
            screen = screen_pickup(
                solid, scenario.fingers.tip_radius, scenario.fingers.mu, scenario.pickup.table_mu, CLOSURE_LIMIT, allowed
            )
    except ValueError as error:
        raise PlanError(str(error)) from None
    screened = time.perf_counter()
    screening = PickupScreening(
        scenario=scenario,
        surface_vertices=len(surface),
        screen=screen,
        nodes=screen.block.nodes[screen.screen.pairs],
        seconds={"model": built - started, "pairs_and_closure": screened - built},
    )
    if settings.top > screening.candidate_count:
        raise PlanError(
            f"--top {settings.top} is larger than the {screening.candidate_count} candidate pairs in force closure "
            f"(of {len(screening.nodes):,} screened pairs of {len(screen.block.nodes)} reachable vertices)"
        )
    return screening


def candidate_pickup_scenario(scenario: PickupScenario, nodes: np.ndarray, F1: int, F2: int) -> PickupScenario:
    """The scenario with F1 at vertex `F1` and F2 at `F2` of the rested solid (`nodes` (n, 3) its positions), squeezing
    towards each other along the line through them."""
    axis = nodes[F2] - nodes[F1]
    axis = axis / np.linalg.norm(axis)
    fingers = scenario.fingers
    moved = fingers.model_copy(
        update={
            "F1": fingers.F1.model_copy(update={"node": int(F1), "point": None}),
            "F2": fingers.F2.model_copy(update={"node": int(F2), "point": None}),
        }
    )
    plan = scenario.pickup.model_copy(update={"d1": tuple(axis.tolist()), "d2": tuple((-axis).tolist()), "s": 1.0})
    return scenario.model_copy(update={"fingers": moved, "pickup": plan})


def simulate_pickup_candidate(scenario: PickupScenario, candidate: Candidate) -> PickupOutcome:
    """Algorithm 2 with the fingertips at the candidate's vertices, on a copy of the process's rested solid (one
    BLAS thread). An engine that refuses or does not converge is an outcome ("error"), not an exception."""
    solid = pristine_solid(scenario)
    moved = candidate_pickup_scenario(scenario, solid.mesh.nodes, candidate.F1, candidate.F2)
    started, cpu_started = time.perf_counter(), time.thread_time()
    try:
        with threadpool_limits(limits=1):
            run = pick_up(copy.deepcopy(solid), pickup_parameters(moved, solid.mesh.nodes))
    except (ScenarioError, ValueError, ArithmeticError, NonConvergenceError, ContactInvariantError) as error:
        seconds, cpu_seconds = time.perf_counter() - started, time.thread_time() - cpu_started
        return PickupOutcome(candidate, "error", " ".join(str(error).split()), None, None, None, seconds, cpu_seconds)
    seconds, cpu_seconds = time.perf_counter() - started, time.thread_time() - cpu_started
    force = None
    if run.lift_depth is not None and "squeeze" in run.phases:
        force = float(np.linalg.norm(run.phases["squeeze"].state.body_force(0)))
    return PickupOutcome(candidate, run.status, run.reason, run.lift_depth, run.release_height, force, seconds, cpu_seconds)


def rank_pickup_outcomes(outcomes: Sequence[PickupOutcome]) -> list[PickupOutcome]:
    """Best first (`PICKUP_STATUS_ORDER`), then the lift depth, the squeeze force, the screening rank."""

    def key(outcome: PickupOutcome) -> tuple[int, float, float, int]:
        depth = np.inf if outcome.lift_depth is None else outcome.lift_depth
        force = np.inf if outcome.squeeze_force is None else outcome.squeeze_force
        return (PICKUP_STATUS_ORDER.get(outcome.status, len(PICKUP_STATUS_ORDER)), depth, force, outcome.candidate.screen_rank)

    return sorted(outcomes, key=key)


class PickupScreenedMetrics(Record):
    stable_energy_per_rho2: float = Field(description="U/ρ² of the unit stable squeeze (3.16), J/m²")
    pure_energy_per_rho2: float = Field(description="U/ρ² of the unit pure squeeze (3.17), J/m²")
    squeeze_force_per_rho: float = Field(description="the stable squeeze's force on each finger per unit ρ, N/m")
    squeeze_margin: tuple[float, float] = Field(description="atan μ − the squeeze force's angle to each inward normal, rad")


class PlannedPickup(Record):
    """A simulated candidate: its rank by outcome, its screening rank, the fingers' vertices, the screening's metrics
    and Algorithm 2's outcome (lift depth and release height, m; squeeze force on F1 at the lift, N)."""

    rank: Count
    screen_rank: Count
    fingers: dict[Literal["F1", "F2"], NodeId]
    screened: PickupScreenedMetrics
    status: str
    reason: str
    lift_depth: float | None
    release_height: float | None
    squeeze_force: float | None
    seconds: float


class PickupScreeningSummary(Record):
    surface_vertices: Count
    reachable_vertices: Count
    pairs: Count
    admissible: Count
    closure_tested: Count
    force_closure: Count
    seconds: dict[str, float]


class PickupPlanDocument(Record):
    """A pickup plan (JSON): the base scenario, what was screened and how, the simulated candidates best first."""

    format: Literal["softgrasp-plan"] = "softgrasp-plan"
    schema_: Literal[1] = Field(default=PICKUP_PLAN_SCHEMA_VERSION, alias="schema")
    analysis: Literal["pickup"] = "pickup"
    name: str
    scenario: dict
    score: str
    screening: PickupScreeningSummary
    simulation: SimulationSummary
    candidates: list[PlannedPickup]
    store: StoreReference | None = Field(default=None, description="every screened pair's metrics (HDF5) beside the summary")
    figure: str | None = None


def pickup_plan_document(screening: PickupScreening, ranked: Sequence[PickupOutcome], simulation: SimulationSummary) -> PickupPlanDocument:
    """The summary of a pickup plan: `ranked` outcomes best first."""
    screen = screening.screen.screen
    row_of = {(int(a), int(b)): row for row, (a, b) in enumerate(screening.nodes.tolist())}
    candidates = []
    for rank, outcome in enumerate(ranked):
        row = row_of[(outcome.candidate.F1, outcome.candidate.F2)]
        candidates.append(
            PlannedPickup(
                rank=rank,
                screen_rank=outcome.candidate.screen_rank,
                fingers={"F1": outcome.candidate.F1, "F2": outcome.candidate.F2},
                screened=PickupScreenedMetrics(
                    stable_energy_per_rho2=float(screen.stable_energy[row]),
                    pure_energy_per_rho2=float(screen.pure_energy[row]),
                    squeeze_force_per_rho=float(screen.squeeze_force[row]),
                    squeeze_margin=tuple(screen.squeeze_margin[row].tolist()),
                ),
                status=outcome.status,
                reason=outcome.reason,
                lift_depth=outcome.lift_depth,
                release_height=outcome.release_height,
                squeeze_force=outcome.squeeze_force,
                seconds=outcome.seconds,
            )
        )
    return PickupPlanDocument(
        name=screening.scenario.name,
        scenario=screening.scenario.model_dump(mode="json", by_alias=True),
        score=PICKUP_SCORE,
        screening=PickupScreeningSummary(
            surface_vertices=screening.surface_vertices,
            reachable_vertices=len(screening.screen.block.nodes),
            pairs=len(screening.nodes),
            admissible=int(np.count_nonzero(screen.admissible)),
            closure_tested=int(np.count_nonzero(screening.screen.closure_tested)),
            force_closure=screening.candidate_count,
            seconds=screening.seconds,
        ),
        simulation=simulation,
        candidates=candidates,
    )


def pickup_ranked_table(document: PickupPlanDocument) -> str:
    """The simulated candidates, best first, as aligned text: what `softgrasp plan` prints for a pickup."""
    lines = [f"{'rank':>4}  {'F1':>5}  {'F2':>5}  {'status':<13}  {'lift depth mm':>13}  {'force N':>8}  {'screen':>6}  reason"]
    for c in document.candidates:
        depth = "—" if c.lift_depth is None else f"{1e3 * c.lift_depth:.4g}"
        force = "—" if c.squeeze_force is None else f"{c.squeeze_force:.4g}"
        lines.append(
            f"{c.rank + 1:>4}  {c.fingers['F1']:>5}  {c.fingers['F2']:>5}  {c.status:<13}  {depth:>13}  {force:>8}  {c.screen_rank + 1:>6}  {c.reason}"
        )
    return "\n".join(lines)


def write_pickup_plan(
    screening: PickupScreening, ranked: Sequence[PickupOutcome], simulation: SimulationSummary, path: Path, figure: bool = True
) -> PickupPlanDocument:
    """The pickup plan's summary at `path`, every screened pair's metrics in the `.h5` beside it and the quality
    map (`.png`, `app.plan_figure.draw_pickup_quality_map`); OSError if one cannot be written."""
    pickup, screen = screening.screen, screening.screen.screen
    reference = write_datasets_store(
        {
            "pairs/nodes": screening.nodes.astype(np.int64),
            "pairs/screen_rank": screen_ranks(pickup.order),
            "pairs/admissible": screen.admissible,
            "pairs/closure_tested": pickup.closure_tested,
            "pairs/force_closure": pickup.force_closure,
            "pairs/stable_energy": screen.stable_energy,
            "pairs/pure_energy": screen.pure_energy,
            "pairs/squeeze_force": screen.squeeze_force,
            "pairs/squeeze_margin": screen.squeeze_margin,
            "nodes/ids": pickup.block.nodes,
            "nodes/positions": pickup.block.positions,
            "nodes/normals": pickup.block.normals,
        },
        store_path(path),
    )
    document = pickup_plan_document(screening, ranked, simulation).model_copy(update={"store": reference})
    if figure:
        from app.plan_figure import draw_pickup_quality_map  # matplotlib: only when a figure is written

        picture = path.with_suffix(".png") if path.suffix != ".png" else path.with_name(path.name + ".png")
        draw_pickup_quality_map(screening, ranked, picture)
        document = document.model_copy(update={"figure": picture.name})
    write_text(path, document.model_dump_json(by_alias=True, indent=1))
    return document


def load_pickup_plan(path: Path) -> PickupPlanDocument:
    """A pickup plan summary; PlanError if it is not one."""
    try:
        return PickupPlanDocument.model_validate_json(path.read_text())
    except ValueError as error:
        raise PlanError(f"{path}: not a pickup plan ({' '.join(str(error).split())[:200]})") from None


def read_pickup_pair_metrics(path: Path) -> dict[str, np.ndarray]:
    """Every dataset of the pickup plan's pairs store (checked by size, id and SHA-256), by name."""
    return read_store_datasets(path, load_pickup_plan(path).store)
