"""A written plan (`softgrasp plan -o`) as the viewer shows it (issue 17, item 3): its base scenario, its simulated
candidates best first, each loadable as a scenario, and a quality map over the candidate nodes.

The quality map is the plan figure's (`app.plan_figure`): for a 2D plan each candidate node's least W* over the
best-class pairs it takes part in (mJ), for a pickup each reachable vertex's best squeeze margin over its pairs in
force closure (degrees); NaN at nodes without such a pair. Pure data: no viser.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from app.plan import PlanError, best_per_node, candidate_scenario, load_plan, read_pair_metrics
from app.pickup import rested_mesh
from app.plan_pickup import candidate_pickup_scenario, load_pickup_plan, read_pickup_pair_metrics
from app.scenario import AnyScenario, PickupScenario, ScenarioError, parse_scenario


@dataclass(frozen=True)
class PlannedRow:
    """A simulated candidate as the viewer lists it: its rank (0 best), the fingers' nodes and a one-line caption."""

    rank: int
    F1: int
    F2: int
    caption: str


@dataclass(frozen=True, eq=False)
class PlanView:
    """A plan: `analysis` of its scenario, the base `scenario`, the `candidates` best first, and the quality map:
    `node_scores` (n_nodes,) in `score_unit` (NaN off the candidates), named `score_label`, higher better if
    `higher_is_better`."""

    path: Path
    analysis: Literal["frictional", "pickup"]
    scenario: AnyScenario
    candidates: tuple[PlannedRow, ...]
    node_scores: np.ndarray
    score_label: str
    score_unit: str
    higher_is_better: bool

    def candidate_scenario(self, rank: int) -> AnyScenario:
        """The scenario of candidate `rank` (its fingers moved as the plan simulated it); PlanError if there is none."""
        if not 0 <= rank < len(self.candidates):
            raise PlanError(f"candidate {rank + 1}: the plan has candidates 1 to {len(self.candidates)}")
        row = self.candidates[rank]
        if isinstance(self.scenario, PickupScenario):
            # The rested node positions only (the turned mesh the plan screened): no stiffness to factor here.
            moved: AnyScenario = candidate_pickup_scenario(self.scenario, rested_mesh(self.scenario)[0].nodes, row.F1, row.F2)
        else:
            moved = candidate_scenario(self.scenario, row.F1, row.F2)
        return moved.model_copy(update={"name": f"{self.scenario.name or 'plan'} candidate {rank + 1}"})


def planned_row(rank: int, fingers: Mapping[str, int], status: str, outcome: str | None) -> PlannedRow:
    """A candidate's row: "2 · F1 15, F2 72 · resisted, W_F 10.1 mJ"."""
    caption = f"{rank + 1} · F1 {fingers['F1']}, F2 {fingers['F2']} · {status}" + ("" if outcome is None else f", {outcome}")
    return PlannedRow(rank, fingers["F1"], fingers["F2"], caption)


def load_plan_view(path: Path) -> PlanView:
    """The plan at `path` with its pairs' store; PlanError (naming the file) if it is not a plan, its store is not
    its own or its scenario does not validate. The quality map runs to the largest candidate node id."""
    try:
        analysis = json.loads(path.read_text()).get("analysis", "frictional")
    except (OSError, ValueError) as error:
        raise PlanError(f"{path}: not a readable plan ({' '.join(str(error).split())})") from None
    try:
        if analysis == "pickup":
            document = load_pickup_plan(path)
            scenario = parse_scenario(document.scenario)
            metrics = read_pickup_pair_metrics(path)
            chosen = metrics["pairs/force_closure"].astype(bool)
            values = np.degrees(metrics["pairs/squeeze_margin"].min(axis=1))
            rows = tuple(
                planned_row(c.rank, c.fingers, c.status, None if c.lift_depth is None else f"lift depth {1e3 * c.lift_depth:.3g} mm")
                for c in document.candidates
            )
            label, unit, higher = "plan: best squeeze margin in force closure", "°", True
        else:
            document2 = load_plan(path)
            scenario = parse_scenario(document2.scenario)
            metrics = read_pair_metrics(path)
            best_class = int(metrics["pairs/score_class"].min())
            chosen = (metrics["pairs/score_class"] == best_class) & np.isfinite(metrics["pairs/work"])
            values = 1e3 * metrics["pairs/work"]
            rows = tuple(
                planned_row(c.rank, c.fingers, c.status, None if c.resistance_work is None else f"W_F {1e3 * c.resistance_work:.3g} mJ")
                for c in document2.candidates
            )
            label, unit, higher = "plan: least W* of its best pairs", "mJ", False
    except ScenarioError as error:
        raise PlanError(f"{path}: its scenario does not validate ({' '.join(str(error).split())})") from None
    scores = best_per_node(metrics["pairs/nodes"][chosen], values[chosen], int(metrics["nodes/ids"].max()) + 1, higher)
    kind: Literal["frictional", "pickup"] = "pickup" if isinstance(scenario, PickupScenario) else "frictional"
    return PlanView(path, kind, scenario, rows, scores, label, unit, higher)
