"""`softgrasp plan`: where to put the fingers on a 2D object against the scenario's adversary (issue 17).

Two stages:

1. **Screening** (`screen_scenario`): every pair of the candidate boundary nodes (those in the `--band`s, not A's
   node) from one boundary flexibility block (`solver.planning`): the stable and pure squeezes' energies, whether
   the squeeze's forces are inside both friction cones, the minimum-work resistance W* to the adversary (and to a
   fan of its directions), and the friction margins at the end of that resistance; plus whether the round tips,
   touching along the normals at rest, fit the object and keep clear of each other and of A's tip (`placeable`).
2. **Simulation** (`simulate_candidate`): the best K pairs by the score below, each with the full event engine on
   the scenario with F1 and F2 moved to the pair's nodes (`candidate_scenario`; the same `solve_frictional` as
   `softgrasp solve`), serially here or as independent tasks on Dask (`app.plan_dask`).

The score (`SCORE`), best first: placeable pairs whose squeeze is admissible, resistible and whose point-contact
resistance ends with both fingers inside their cones ("holding"); then admissible and resistible; then
resistible; then the rest; within a class by least W* (against the fan's worst direction when a fan is given),
then by the nodes. The simulated candidates are ranked by outcome (resisted, failed, error), then by the work of
F1 and F2 in the resistance, then by their screening rank (`rank_outcomes`): every key explicit, so a
distributed run ranks exactly as a serial one.

A candidate keeps the scenario's fingers, adversary and solver settings. A `given` pre-grasp squeeze (translations
made for the scenario's own placement) becomes the stable squeeze (3.14) of the same depth, ‖(δ1, δ2)‖; a stable or
pure squeeze is kept. The plan document (`write_plan`) is a JSON summary, with every screened pair's metrics in an
HDF5 store beside it of the result store's design (`app.store`), and the quality map figure (`app.plan_figure`).
"""

from __future__ import annotations

import copy
import hashlib
import json
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import h5py
import numpy as np
from pydantic import Field
from threadpoolctl import threadpool_limits

from app.frictional import solve_frictional
from app.results import Count, EventCounts, NodeId, Record, StoreReference
from app.scenario import AnyScenario, PickupScenario, Scenario, ScenarioError, Squeeze
from app.solve import Model, build_model, first_contacts
from app.store import file_sha256, store_path, write_text
from solver.factorization import cholmod_available
from solver.planning import (
    AdversaryPush,
    BoundaryBlock,
    PairScreen,
    Preload,
    boundary_block,
    fan_directions,
    fan_works,
    loop_normals,
    ordered_pairs,
    screen_pairs,
    tips_clear,
    unordered_pairs,
)

PLAN_SCHEMA_VERSION = 1
PLAN_STORE_FORMAT = "softgrasp-plan-store"
PLAN_STORE_VERSION = 1
DEFAULT_TOP = 16
MODEL_CACHE_SIZE = 2
"""Scenarios' models a process keeps (`pristine_model`): a worker serves one plan at a time."""
SCORE = (
    "placeable pairs first (tips fit the object and keep clear of each other and of A's); among them, by class: "
    "holding (squeeze inside both friction cones, resistible, both fingers inside their cones at the end of the "
    "point-contact resistance), admissible (squeeze inside both cones, resistible), resistible, the rest; within a "
    "class by least W* (the fan's worst when a fan is given), then by the nodes"
)
T = TypeVar("T")
CLASS_NAMES = ("holding", "admissible", "resistible", "not resistible", "not placeable")
STATUS_ORDER = {"resisted": 0, "failed": 1, "error": 2}


class PlanError(ValueError):
    """A plan that cannot be made: the message says which input is wrong and why."""


class SchedulerUnreachable(PlanError):
    """The Dask scheduler given by --scheduler or SOFTGRASP_DASK_SCHEDULER did not answer in time."""


@dataclass(frozen=True)
class Band:
    """Candidate nodes have their rest coordinate `axis` in [low, high] (m; a pickup's rested on the table)."""

    axis: Literal["x", "y", "z"]  # z: 3D pickups only
    low: float
    high: float


@dataclass(frozen=True)
class PlanSettings:
    """What to plan: the `top` K pairs to simulate, the `bands` (all must hold) and an optional fan of the
    adversary's directions, `fan_count` translations within ±`fan_half_angle_deg` of the scenario's (0: no fan)."""

    top: int = DEFAULT_TOP
    bands: tuple[Band, ...] = ()
    fan_half_angle_deg: float = 0.0
    fan_count: int = 9


@dataclass(frozen=True)
class Candidate:
    """A pair to simulate: F1 at node `F1`, F2 at node `F2`, and its 0-based `screen_rank` by the score."""

    screen_rank: int
    F1: int
    F2: int


@dataclass(frozen=True)
class CandidateOutcome:
    """A simulated candidate: `status` resisted, failed or error (the engine refused or did not converge), the
    reason, the resistance phase's work per finger (J; None without it), its event counts, and the solve's wall
    and CPU seconds (of the thread that ran it: on a loaded machine the wall time also counts the waits for a core)."""

    candidate: Candidate
    status: str
    reason: str
    work: dict[str, float] | None
    counts: tuple[int, int, int, int] | None
    seconds: float
    cpu_seconds: float

    @property
    def resistance_work(self) -> float | None:
        """W_F: the work of F1 and F2 in the resistance, J."""
        return None if self.work is None else self.work["F1"] + self.work["F2"]


Progress = Callable[[int, int, CandidateOutcome], None]
"""progress(done, total, outcome) after each simulated candidate."""


@dataclass(frozen=True, eq=False)
class Screening:
    """Every screened pair of a scenario.

    scenario: the base scenario; preload: the candidates' pre-grasp squeeze; adversary_node: A's node id;
    boundary_nodes: the object's count; ordered: whether the pairs are ordered (F1 and F2 differ) or not;
    block: the flexibility block of the candidate nodes and, last, A's node;
    screen: the pairs' metrics (local pairs into the block); nodes: (P, 2) their node ids (F1, F2);
    placeable: (P,) tips fit and clear; score_class: (P,) 0-4 (`CLASS_NAMES`); fan: (P, F) W* against each
    fan direction (F = 0 without a fan); order: (P,) pair indices, best first; seconds: time per step.
    """

    scenario: Scenario
    preload: Preload
    adversary_node: int
    boundary_nodes: int
    ordered: bool
    block: BoundaryBlock
    screen: PairScreen
    nodes: np.ndarray
    placeable: np.ndarray
    score_class: np.ndarray
    fan: np.ndarray
    order: np.ndarray
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def candidate_count(self) -> int:
        """Pairs that can be simulated: the placeable ones."""
        return int(np.count_nonzero(self.placeable))

    def candidates(self, top: int) -> list[Candidate]:
        """The best `top` pairs by the score."""
        return [Candidate(rank, int(self.nodes[row, 0]), int(self.nodes[row, 1])) for rank, row in enumerate(self.order[:top].tolist())]


# --------------------------------------------------------------------------- the scenario and its model


def plan_scenario(scenario: AnyScenario) -> Scenario:
    """The scenario if it can be planned (2D, frictional, with an adversary resisted stable or pure); else PlanError."""
    if isinstance(scenario, PickupScenario):
        raise PlanError("analysis 'pickup': planned by app.plan_pickup, not as a 2D scenario")
    if scenario.analysis != "frictional" or scenario.adversary is None or scenario.fingers.A is None:
        raise PlanError("planning needs a frictional scenario with an adversary (analysis 'frictional', fingers.A, adversary)")
    if scenario.adversary.kind == "arbitrary":
        raise PlanError("adversary.kind 'arbitrary' fixes F2's direction for the scenario's own placement: plan with 'stable' or 'pure'")
    return scenario


def candidate_squeeze(scenario: Scenario) -> Squeeze | None:
    """The candidates' pre-grasp: the scenario's stable or pure squeeze, or a `given` one as the stable squeeze of its depth."""
    squeeze = scenario.squeeze
    if squeeze is None or squeeze.kind != "given":
        return squeeze
    depth = float(np.linalg.norm(np.concatenate([np.asarray(squeeze.F1, float), np.asarray(squeeze.F2, float)])))
    return Squeeze(kind="stable", depth=depth)


def candidate_scenario(scenario: Scenario, F1: int, F2: int) -> Scenario:
    """The scenario with F1 first touching node `F1` and F2 node `F2`, and the candidates' squeeze: what is simulated."""
    fingers = scenario.fingers
    moved = fingers.model_copy(
        update={
            "F1": fingers.F1.model_copy(update={"node": int(F1), "point": None}),
            "F2": fingers.F2.model_copy(update={"node": int(F2), "point": None}),
        }
    )
    return scenario.model_copy(update={"fingers": moved, "squeeze": candidate_squeeze(scenario)})


def model_key(scenario: AnyScenario) -> str:
    """What a model depends on, hashed: the object and the material (of a 2D scenario or a pickup)."""
    text = json.dumps(
        {"object": scenario.object.model_dump(mode="json"), "material": scenario.material.model_dump(mode="json")}, sort_keys=True
    )
    return hashlib.sha256(text.encode()).hexdigest()


_models: dict[str, Model] = {}


def load_blas_libraries() -> None:
    """Load the sparse Cholesky's own BLAS (CHOLMOD links the system's OpenBLAS, not NumPy's) before BLAS threads are
    limited: threadpoolctl limits only the libraries loaded when it is entered, and a factorisation on two threads in
    one process and one in another differs in the last bits."""
    if cholmod_available():
        import sksparse.cholmod  # noqa: F401


def process_cached(cache: dict[str, T], key: str, build: Callable[[], T]) -> T:
    """`cache[key]`, built by `build()` on one BLAS thread (after `load_blas_libraries`) the first time, keeping
    the `MODEL_CACHE_SIZE` most recently used: a process's models, one per scenario's object and material."""
    value = cache.pop(key, None)
    if value is None:
        load_blas_libraries()
        with threadpool_limits(limits=1):
            value = build()
        while len(cache) >= MODEL_CACHE_SIZE:
            cache.pop(next(iter(cache)))
    cache[key] = value
    return value


def pristine_model(scenario: Scenario) -> Model:
    """The scenario's mesh and factored reduction with the K⁺ columns of every boundary DOF, built once per
    process (a Dask worker keeps it for all its tasks) and never changed: each simulation works on a copy
    (`simulate_candidate`), so a result does not depend on which candidates the process simulated before."""

    def build() -> Model:
        model = build_model(scenario)
        boundary = model.mesh.boundary
        model.reduction.cache_columns((2 * boundary[:, None] + np.arange(2)).ravel())
        return model

    return process_cached(_models, model_key(scenario), build)


# --------------------------------------------------------------------------- screening


def screen_scenario(scenario: Scenario, settings: PlanSettings) -> Screening:
    """Screen every candidate pair of `scenario` (see the module docstring); PlanError for an empty band, or
    a `top` below 1 or above the placeable pairs' count."""
    scenario = plan_scenario(scenario)
    if settings.top < 1:
        raise PlanError(f"--top {settings.top}: simulate at least one candidate")
    if not (0 <= settings.fan_half_angle_deg <= 180 and settings.fan_count >= 1):
        raise PlanError(
            f"--fan {settings.fan_half_angle_deg:g} --fan-count {settings.fan_count}: a half angle in [0, 180] degrees, at least 1 direction"
        )
    started = time.perf_counter()
    model = pristine_model(scenario)
    built = time.perf_counter()
    mesh, loop = model.mesh, model.mesh.boundary
    adversary_node = first_contacts(scenario, mesh)["A"]
    in_band = band_nodes(mesh.nodes, loop, settings.bands)
    candidates = in_band[in_band != adversary_node]
    if len(candidates) < 2:
        raise PlanError(f"the band holds {len(candidates)} boundary node(s) the fingers may touch (A's node excluded): a pair needs 2")
    block_nodes = np.append(candidates, adversary_node)
    block = boundary_block(model.reduction, loop, block_nodes)
    blocked = time.perf_counter()
    adversary_index = len(block_nodes) - 1
    fingers, adversary = scenario.fingers, scenario.adversary
    assert fingers.A is not None and adversary is not None  # plan_scenario
    identical = (fingers.F1.tip_radius, fingers.F1.mu) == (fingers.F2.tip_radius, fingers.F2.mu)
    pairs = unordered_pairs(len(candidates)) if identical else ordered_pairs(len(candidates))
    squeeze = candidate_squeeze(scenario)
    preload = Preload() if squeeze is None else Preload(squeeze.kind, float(squeeze.depth or 0.0))
    push = AdversaryPush(adversary_index, adversary.translation, adversary.kind)
    screen = screen_pairs(block, pairs, (fingers.F1.mu, fingers.F2.mu), push, preload)
    fits = fitting_nodes(mesh.nodes, loop, block_nodes, (fingers.F1.tip_radius, fingers.F2.tip_radius))
    placeable = tips_clear(block, pairs, (fingers.F1.tip_radius, fingers.F2.tip_radius), adversary_index, fingers.A.tip_radius)
    placeable &= fits[pairs[:, 0], 0] & fits[pairs[:, 1], 1]
    fan = np.zeros((len(pairs), 0))
    if settings.fan_half_angle_deg > 0:
        fan = fan_works(screen, fan_directions(adversary.translation, settings.fan_half_angle_deg, settings.fan_count))
    score_class, order = score_order(screen, placeable, fan, block.nodes[pairs])
    screened = time.perf_counter()
    screening = Screening(
        scenario=scenario,
        preload=preload,
        adversary_node=int(adversary_node),
        boundary_nodes=len(loop),
        ordered=not identical,
        block=block,
        screen=screen,
        nodes=block.nodes[pairs],
        placeable=placeable,
        score_class=score_class,
        fan=fan,
        order=order,
        # The model's build (on first use in this process) includes the K⁺ columns of the whole boundary.
        seconds={"model_and_boundary_solves": built - started, "block": blocked - built, "pairs": screened - blocked},
    )
    if settings.top > screening.candidate_count:
        raise PlanError(
            f"--top {settings.top} is larger than the {screening.candidate_count} placeable candidate pairs "
            f"(of {len(pairs)} screened pairs of {len(candidates)} nodes)"
        )
    return screening


def band_nodes(nodes: np.ndarray, loop: np.ndarray, bands: Sequence[Band]) -> np.ndarray:
    """The boundary nodes (loop order) inside every band; PlanError naming the band that leaves none."""
    return loop[band_mask(nodes[loop], bands, "xy", "the boundary")]


def band_mask(positions: np.ndarray, bands: Sequence[Band], axes: str, what: str) -> np.ndarray:
    """(k,) whether each of the positions (k, d) is inside every band, a band's axis one of `axes` ("xy" or "xyz");
    PlanError naming a band that is malformed or leaves none of `what` (the boundary, the rested surface)."""
    keep = np.ones(len(positions), dtype=bool)
    named = ", ".join(axes[:-1]) + " or " + axes[-1]
    for band in bands:
        if band.axis not in axes or not band.low <= band.high:
            raise PlanError(f"--band {band.axis} {band.low:g} {band.high:g}: the axis is {named}, and MIN <= MAX")
        coordinate = positions[:, axes.index(band.axis)]
        inside = (coordinate >= band.low) & (coordinate <= band.high)
        if not np.any(keep & inside):
            raise PlanError(
                f"--band {band.axis} {band.low:g} {band.high:g} is empty: {what} spans {band.axis} in "
                f"[{coordinate.min():.6g}, {coordinate.max():.6g}] m" + (" (with the other bands)" if np.any(inside) else "")
            )
        keep &= inside
    return keep


def best_per_node(pairs: np.ndarray, values: np.ndarray, size: int, higher_is_better: bool) -> np.ndarray:
    """(size,) each node's best value over the `pairs` (P, 2) of nodes (indices below `size`) it takes part in,
    `values` (P,) one per pair; NaN for a node in none: the quality maps of the plan figure and the viewer."""
    best = np.full(size, -np.inf if higher_is_better else np.inf)
    reduce = np.maximum if higher_is_better else np.minimum
    for column in (0, 1):
        reduce.at(best, pairs[:, column], values)
    scores: np.ndarray = np.where(np.isfinite(best), best, np.nan)
    return scores


def fitting_nodes(nodes: np.ndarray, loop: np.ndarray, candidates: np.ndarray, radii: tuple[float, float]) -> np.ndarray:
    """(c, 2) whether F1's and F2's tips touching each candidate node along its normal have no boundary node inside."""
    positions = nodes[loop]
    normals = loop_normals(positions)
    where = {int(node): k for k, node in enumerate(loop.tolist())}
    at = np.array([where[int(node)] for node in candidates], dtype=np.int64)
    offsets = positions[None, :, :] - positions[at][:, None, :]
    along = np.einsum("cbi,ci->cb", offsets, normals[at])
    with np.errstate(divide="ignore", invalid="ignore"):
        limits = np.where(along > 0, np.einsum("cbi,cbi->cb", offsets, offsets) / (2.0 * along), np.inf)
    largest = limits.min(axis=1)
    return largest[:, None] >= np.asarray(radii)[None, :]


def score_order(screen: PairScreen, placeable: np.ndarray, fan: np.ndarray, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(class per pair, pair indices best first) by `SCORE`; ties broken by F1's then F2's node id."""
    holding = screen.admissible & screen.resistible & np.all(screen.resistance_margin >= 0.0, axis=1)
    score_class = np.select(
        [~placeable, holding, screen.admissible & screen.resistible, screen.resistible], [4, 0, 1, 2], default=3
    ).astype(np.int64)
    work = fan.max(axis=1) if fan.shape[1] else screen.work
    work = np.where(np.isfinite(work), work, np.inf)
    order = np.lexsort((nodes[:, 1], nodes[:, 0], work, score_class))
    return score_class, order


# --------------------------------------------------------------------------- simulation


def simulate_candidate(scenario: Scenario, candidate: Candidate) -> CandidateOutcome:
    """Squeeze and Algorithm 1 with the fingers at the candidate's nodes, on a copy of the process's model (one
    BLAS thread: the same arithmetic in every process). An engine that refuses or does not converge is an
    outcome ("error"), not an exception."""
    model = pristine_model(scenario)
    moved = candidate_scenario(scenario, candidate.F1, candidate.F2)
    started, cpu_started = time.perf_counter(), time.thread_time()
    try:
        with threadpool_limits(limits=1):
            result = solve_frictional(moved, model.mesh, copy.deepcopy(model.reduction), first_contacts(moved, model.mesh))
    except (ScenarioError, ValueError, ArithmeticError, RuntimeError) as error:
        result = None
        status, reason = "error", " ".join(str(error).split())
    seconds, cpu_seconds = time.perf_counter() - started, time.thread_time() - cpu_started
    if result is None:
        return CandidateOutcome(candidate, status, reason, None, None, seconds, cpu_seconds)
    phase = result.phases.get("resistance")
    if phase is None:
        status = "failed" if result.status == "failed" else "error"
        return CandidateOutcome(candidate, status, result.reason, None, None, seconds, cpu_seconds)
    counts = (phase.counts.A, phase.counts.B, phase.counts.C, phase.counts.D)
    return CandidateOutcome(candidate, result.status, result.reason, dict(phase.work), counts, seconds, cpu_seconds)


def simulate_serially(
    scenario: Any,
    candidates: Sequence[Candidate],
    progress: Progress | None = None,
    simulate: Callable[[Any, Candidate], Any] | None = None,
) -> list[Any]:
    """Every candidate in this process, in order, by `simulate` (default `simulate_candidate`; a pickup's:
    `app.plan_pickup.simulate_pickup_candidate`); `progress(done, total, outcome)` after each."""
    outcomes = []
    for candidate in candidates:
        outcomes.append((simulate or simulate_candidate)(scenario, candidate))
        if progress is not None:
            progress(len(outcomes), len(candidates), outcomes[-1])
    return outcomes


def rank_outcomes(outcomes: Sequence[CandidateOutcome]) -> list[CandidateOutcome]:
    """Best first: resisted, failed, error; then least W_F (the resistance work of F1 and F2); then screening rank."""

    def key(outcome: CandidateOutcome) -> tuple[int, float, int]:
        work = outcome.resistance_work
        return (STATUS_ORDER[outcome.status], np.inf if work is None else work, outcome.candidate.screen_rank)

    return sorted(outcomes, key=key)


# --------------------------------------------------------------------------- the plan document


class PlanSqueeze(Record):
    kind: Literal["stable", "pure"]
    depth: float = Field(ge=0.0, description="‖(δ1, δ2)‖, m; 0: the fingers just touch")


class PlanAdversary(Record):
    node: NodeId
    translation: tuple[float, float]
    kind: Literal["stable", "pure"]
    fan_half_angle_deg: float = 0.0
    fan_count: Count = 0


class ScreeningSummary(Record):
    """How many pairs were screened, how many fall in each score class, and the time of each step (s)."""

    boundary_nodes: Count
    candidate_nodes: Count
    pairs: Count
    ordered: bool = Field(description="ordered pairs (F1 and F2 differ) or unordered")
    classes: dict[str, Count]
    seconds: dict[str, float]


class ScreenedMetrics(Record):
    """A pair's screening metrics (None where they do not exist: no resistance, no fan)."""

    score_class: str
    stable_energy_per_rho2: float
    pure_energy_per_rho2: float
    squeeze_margin: tuple[float, float]
    work: float | None
    work_per_finger: tuple[float, float] | None
    resistance_margin: tuple[float, float] | None
    fan_worst: float | None = None
    fan_mean: float | None = None


class PlannedCandidate(Record):
    """A simulated candidate: its rank by outcome, its screening rank, where the fingers go, the screening's
    metrics and the simulation's outcome (work per finger of the resistance phase, J; event counts)."""

    rank: Count
    screen_rank: Count
    fingers: dict[str, NodeId]
    screened: ScreenedMetrics
    status: Literal["resisted", "failed", "error"]
    reason: str
    resistance_work: float | None
    work: dict[str, float] | None
    counts: EventCounts | None
    seconds: float


class SimulationSummary(Record):
    executor: str = Field(description="'serial', or the Dask scheduler's address")
    workers: Count
    seconds: float = Field(description="wall time of the simulation stage")
    task_seconds: float = Field(description="the candidates' solve times added up")
    task_cpu_seconds: float = Field(default=0.0, description="their CPU times added up")


class PlanDocument(Record):
    """The plan summary (JSON): the base scenario, what was screened and how, the simulated candidates best
    first, and the store of every screened pair's metrics beside it."""

    format: Literal["softgrasp-plan"] = "softgrasp-plan"
    schema_: Literal[1] = Field(default=PLAN_SCHEMA_VERSION, alias="schema")
    name: str
    scenario: dict
    squeeze: PlanSqueeze
    adversary: PlanAdversary
    score: str
    screening: ScreeningSummary
    simulation: SimulationSummary
    candidates: list[PlannedCandidate]
    store: StoreReference | None = Field(default=None, description="the pairs' metrics (HDF5) beside the summary")
    figure: str | None = None


@dataclass(frozen=True)
class WrittenPlan:
    document: Path
    store: Path
    figure: Path | None


def screened_metrics(screening: Screening, row: int) -> ScreenedMetrics:
    s = screening.screen
    resistible = bool(s.resistible[row])
    fan = screening.fan[row] if screening.fan.shape[1] else None
    return ScreenedMetrics(
        score_class=CLASS_NAMES[int(screening.score_class[row])],
        stable_energy_per_rho2=float(s.stable_energy[row]),
        pure_energy_per_rho2=float(s.pure_energy[row]),
        squeeze_margin=tuple(s.squeeze_margin[row].tolist()),
        work=float(s.work[row]) if resistible else None,
        work_per_finger=tuple(s.work_per_finger[row].tolist()) if resistible else None,
        resistance_margin=tuple(s.resistance_margin[row].tolist()) if resistible else None,
        fan_worst=float(fan.max()) if fan is not None and np.all(np.isfinite(fan)) else None,
        fan_mean=float(fan.mean()) if fan is not None and np.all(np.isfinite(fan)) else None,
    )


def plan_document(
    screening: Screening,
    ranked: Sequence[CandidateOutcome],
    simulation: SimulationSummary,
    store: StoreReference | None,
    settings: PlanSettings,
) -> PlanDocument:
    """The summary of a plan: `ranked` outcomes best first."""
    scenario, adversary = screening.scenario, screening.scenario.adversary
    assert adversary is not None
    classes = np.bincount(screening.score_class, minlength=len(CLASS_NAMES))
    candidates = []
    for rank, outcome in enumerate(ranked):
        row = int(screening.order[outcome.candidate.screen_rank])
        counts = None if outcome.counts is None else EventCounts(**dict(zip("ABCD", outcome.counts)))
        candidates.append(
            PlannedCandidate(
                rank=rank,
                screen_rank=outcome.candidate.screen_rank,
                fingers={"F1": outcome.candidate.F1, "F2": outcome.candidate.F2},
                screened=screened_metrics(screening, row),
                status=outcome.status,
                reason=outcome.reason,
                resistance_work=outcome.resistance_work,
                work=outcome.work,
                counts=counts,
                seconds=outcome.seconds,
            )
        )
    return PlanDocument(
        name=scenario.name,
        scenario=scenario.model_dump(mode="json", by_alias=True),
        squeeze=PlanSqueeze(kind=screening.preload.kind, depth=screening.preload.depth),
        adversary=PlanAdversary(
            node=screening.adversary_node,
            translation=adversary.translation,
            kind=adversary.kind,
            fan_half_angle_deg=settings.fan_half_angle_deg if screening.fan.shape[1] else 0.0,
            fan_count=screening.fan.shape[1],
        ),
        score=SCORE,
        screening=ScreeningSummary(
            boundary_nodes=screening.boundary_nodes,
            candidate_nodes=len(screening.block.nodes) - 1,
            pairs=len(screening.nodes),
            ordered=screening.ordered,
            classes={name: int(count) for name, count in zip(CLASS_NAMES, classes)},
            seconds=screening.seconds,
        ),
        simulation=simulation,
        candidates=candidates,
        store=store,
    )


def screen_ranks(order: np.ndarray) -> np.ndarray:
    """(P,) each pair's 0-based rank by the score, from `order` (P,) the pairs best first."""
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    return rank


def write_plan_store(screening: Screening, path: Path) -> StoreReference:
    """Every screened pair's metrics into the HDF5 file `path` (docs/how-to/plan.md lists the datasets)."""
    s = screening.screen
    rank = screen_ranks(screening.order)
    return write_datasets_store(
        {
            "pairs/nodes": screening.nodes.astype(np.int64),
            "pairs/screen_rank": rank,
            "pairs/score_class": screening.score_class.astype(np.int8),
            "pairs/placeable": screening.placeable,
            "pairs/admissible": s.admissible,
            "pairs/resistible": s.resistible,
            "pairs/stable_energy": s.stable_energy,
            "pairs/pure_energy": s.pure_energy,
            "pairs/squeeze_margin": s.squeeze_margin,
            "pairs/work": s.work,
            "pairs/work_per_finger": s.work_per_finger,
            "pairs/translations": s.translations,
            "pairs/work_form": s.work_form,
            "pairs/resistance_margin": s.resistance_margin,
            "pairs/fan_work": screening.fan,
            "nodes/ids": screening.block.nodes,
            "nodes/positions": screening.block.positions,
            "nodes/normals": screening.block.normals,
        },
        path,
    )


def write_datasets_store(datasets: dict[str, np.ndarray], path: Path) -> StoreReference:
    """`datasets` (name: array) into the HDF5 plan store `path`, written whole beside it and then moved in place."""
    identifier = uuid.uuid4().hex
    partial = path.with_name(f".{path.name}.partial")
    try:
        with h5py.File(partial, "w") as file:
            file.attrs.update({"format": PLAN_STORE_FORMAT, "version": PLAN_STORE_VERSION, "id": identifier})
            for name, values in datasets.items():
                file.create_dataset(name, data=values, track_times=False, compression="gzip", compression_opts=1, shuffle=True)
        partial.replace(path)
    finally:
        partial.unlink(missing_ok=True)
    return StoreReference(file=path.name, size=path.stat().st_size, sha256=file_sha256(path), id=identifier)


def write_plan(
    screening: Screening,
    ranked: Sequence[CandidateOutcome],
    simulation: SimulationSummary,
    settings: PlanSettings,
    path: Path,
    figure: bool = True,
) -> WrittenPlan:
    """The plan summary at `path`, the pairs' store beside it (`.h5`) and the quality map (`.png`); OSError if one cannot be written."""
    store = store_path(path)
    reference = write_plan_store(screening, store)
    document = plan_document(screening, ranked, simulation, reference, settings)
    picture = None
    if figure:
        from app.plan_figure import draw_quality_map  # matplotlib: only when a figure is written

        picture = path.with_suffix(".png") if path.suffix != ".png" else path.with_name(path.name + ".png")
        draw_quality_map(screening, ranked, picture)
        document = document.model_copy(update={"figure": picture.name})
    write_text(path, document.model_dump_json(indent=1))
    return WrittenPlan(path, store, picture)


def load_plan(path: Path) -> PlanDocument:
    """The plan summary at `path`; PlanError naming the file if it cannot be read or is not a plan."""
    try:
        return PlanDocument.model_validate_json(path.read_bytes())
    except OSError as error:
        raise PlanError(f"{path}: {error.strerror or error}") from None
    except ValueError as error:
        raise PlanError(f"{path}: not a softgrasp plan: {' '.join(str(error).split())[:300]}") from None


def read_pair_metrics(path: Path) -> dict[str, np.ndarray]:
    """Every dataset of the plan store beside the plan summary at `path` (checked by size, id and SHA-256), by name."""
    return read_store_datasets(path, load_plan(path).store)


def read_store_datasets(path: Path, reference: StoreReference | None) -> dict[str, np.ndarray]:
    """Every dataset of the plan store `reference` names, beside the summary at `path`; PlanError if it is missing or not that store."""
    if reference is None:
        raise PlanError(f"{path}: the plan names no store")
    store = path.parent / reference.file
    if not store.is_file() or store.stat().st_size != reference.size or file_sha256(store) != reference.sha256:
        raise PlanError(f"{store}: missing, or not the store {path} names")
    with h5py.File(store, "r") as file:
        if file.attrs.get("format") != PLAN_STORE_FORMAT or file.attrs.get("id") != reference.id:
            raise PlanError(f"{store}: not the plan store {path} names")
        arrays: dict[str, np.ndarray] = {}
        file.visititems(lambda name, item: arrays.__setitem__(name, item[()]) if isinstance(item, h5py.Dataset) else None)
    return arrays


def ranked_table(document: PlanDocument) -> str:
    """The simulated candidates, best first, as aligned text: what `softgrasp plan` prints."""
    header = f"{'rank':>4}  {'F1':>5}  {'F2':>5}  {'status':<8}  {'W_F (J)':>10}  {'W* (J)':>10}  {'screen':>6}  reason"
    lines = [header]
    for candidate in document.candidates:
        simulated = "—" if candidate.resistance_work is None else f"{candidate.resistance_work:.4g}"
        screened = "—" if candidate.screened.work is None else f"{candidate.screened.work:.4g}"
        lines.append(
            f"{candidate.rank + 1:>4}  {candidate.fingers['F1']:>5}  {candidate.fingers['F2']:>5}  {candidate.status:<8}  "
            f"{simulated:>10}  {screened:>10}  {candidate.screen_rank + 1:>6}  {candidate.reason}"
        )
    return "\n".join(lines)
