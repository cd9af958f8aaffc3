"""The quality map of a plan (matplotlib, PNG): where on the boundary good grasps are, and how the simulated
candidates did against their screening.

Left: the object's boundary at rest, each candidate node coloured by the least W* of the best-class pairs it
takes part in (`app.plan.SCORE`: the "holding" pairs when there are any), A's node and translation in amber, and
the best simulated candidate's F1 (blue) and F2 (purple). Right: W* of the placeable resistible pairs against their
screening rank (the line), and the simulated candidates' resistance work W_F at their screening rank, coloured by
outcome.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.plan import CLASS_NAMES, CandidateOutcome, Screening, best_per_node

if TYPE_CHECKING:
    from app.plan_pickup import PickupOutcome, PickupScreening

BLUE, PURPLE, AMBER, GREEN, RED, GREY = "#1f77b4", "#9467bd", "#ff9f0e", "#2ca02c", "#d62728", "#7f7f7f"
STATUS_COLOURS = {"resisted": GREEN, "failed": RED, "error": GREY}


def node_scores(screening: Screening) -> tuple[np.ndarray, np.ndarray, str]:
    """(candidate node ids, the least W* of the best-class pairs each takes part in (NaN: none), that class's name)."""
    best_class = int(screening.score_class.min())
    chosen = (screening.score_class == best_class) & np.isfinite(screening.screen.work)
    nodes = screening.block.nodes[:-1]  # A's node is the block's last
    scores = best_per_node(screening.screen.pairs[chosen], screening.screen.work[chosen], len(nodes), higher_is_better=False)
    return nodes, scores, CLASS_NAMES[best_class]


def draw_quality_map(screening: Screening, ranked: Sequence[CandidateOutcome], path: Path) -> None:
    """Write the figure to `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from app.solve import build_mesh

    mesh = build_mesh(screening.scenario.object)
    loop = np.append(mesh.boundary, mesh.boundary[0])
    nodes, scores, class_name = node_scores(screening)
    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.1, 1]})
    left.plot(*mesh.nodes[loop].T, color=GREY, linewidth=0.8)
    has = np.isfinite(scores)
    points = left.scatter(*mesh.nodes[nodes[has]].T, c=scores[has], cmap="viridis_r", s=18, zorder=3)
    left.scatter(*mesh.nodes[nodes[~has]].T, color="#d9d9d9", s=8, zorder=2)
    figure.colorbar(points, ax=left, label=f"least W* of its {class_name} pairs (J)")
    adversary = mesh.nodes[screening.adversary_node]
    translation = np.asarray(screening.scenario.adversary.translation if screening.scenario.adversary else (0.0, 0.0))
    arrow = 0.25 * np.ptp(mesh.nodes, axis=0).max() * translation / max(np.linalg.norm(translation), 1e-300)
    left.scatter(*adversary, color=AMBER, s=60, marker="s", zorder=4, label="A")
    left.annotate("", xy=adversary + arrow, xytext=adversary, arrowprops={"arrowstyle": "->", "color": AMBER, "lw": 2})
    if ranked:
        best = ranked[0].candidate
        left.scatter(*mesh.nodes[best.F1], color=BLUE, s=70, zorder=5, label=f"F1 (node {best.F1})")
        left.scatter(*mesh.nodes[best.F2], color=PURPLE, s=70, zorder=5, label=f"F2 (node {best.F2})")
    left.set_aspect("equal")
    left.set_xlabel("x (m)")
    left.set_ylabel("y (m)")
    left.legend(loc="lower right", fontsize=8)
    left.set_title(f"{screening.scenario.name or 'scenario'}: quality map, best candidate")

    screen = screening.screen
    order = screening.order
    usable = (screening.score_class[order] < 4) & np.isfinite(screen.work[order])
    ranks = np.flatnonzero(usable) + 1
    right.plot(ranks, screen.work[order][usable], color=GREY, linewidth=1, label="screened W* (point contacts)")
    for status, colour in STATUS_COLOURS.items():
        mine = [o for o in ranked if o.status == status and o.resistance_work is not None]
        if mine:
            right.scatter(
                [o.candidate.screen_rank + 1 for o in mine],
                [o.resistance_work for o in mine],
                color=colour,
                s=24,
                zorder=3,
                label=f"simulated: {status}",
            )
    if len(ranks):
        right.set_xscale("log")
        simulated = [o.resistance_work for o in ranked if o.resistance_work is not None]
        # The last classes' W* grows by orders of magnitude: show the range of the simulated ones and of the screened top.
        screened_top = screen.work[order][usable][: max(10 * len(ranked), 100)]
        low, high = min([*simulated, *screened_top]), max([*simulated, *screened_top])
        right.set_ylim(low - 0.1 * (high - low), high + 0.1 * (high - low))
    right.set_xlabel("screening rank")
    right.set_ylabel("work (J)")
    right.set_title("work against rank")
    right.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def vertex_margins(screening: PickupScreening) -> np.ndarray:
    """(b,) each reachable vertex's best squeeze margin (rad: the smaller of its pair's two) over the pairs in
    force closure it takes part in (NaN: none)."""
    pickup = screening.screen
    chosen = pickup.force_closure
    margin = pickup.screen.squeeze_margin.min(axis=1)[chosen]
    return best_per_node(pickup.screen.pairs[chosen], margin, len(pickup.block.nodes), higher_is_better=True)


def draw_pickup_quality_map(screening: PickupScreening, ranked: Sequence[PickupOutcome], path: Path) -> None:
    """A pickup plan's figure (PNG) at `path`: the reachable surface vertices of the rested solid seen from the side
    (x–z) and from above (x–y), coloured by their best squeeze margin in force closure (grey: none), the best
    simulated pair drawn as the F1–F2 line; and the simulated candidates' lift depth against their screening rank."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    block = screening.screen.block
    margins = np.degrees(vertex_margins(screening))
    has = np.isfinite(margins)
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.8), gridspec_kw={"width_ratios": [1, 1, 1.1]})
    points = None
    for axis, (a, b), title in ((axes[0], (0, 2), "side (x–z)"), (axes[1], (0, 1), "from above (x–y)")):
        axis.scatter(block.positions[~has, a], block.positions[~has, b], color="#d9d9d9", s=6)
        points = axis.scatter(block.positions[has, a], block.positions[has, b], c=margins[has], cmap="viridis", s=14)
        if ranked:
            best = ranked[0].candidate
            ids = {int(node): k for k, node in enumerate(block.nodes.tolist())}
            ends = block.positions[[ids[best.F1], ids[best.F2]]]
            axis.plot(ends[:, a], ends[:, b], color=RED, linewidth=2, label=f"best: F1 {best.F1}, F2 {best.F2}")
            axis.legend(loc="lower right", fontsize=8)
        axis.set_aspect("equal")
        axis.set_xlabel("xyz"[a] + " (m)")
        axis.set_ylabel("xyz"[b] + " (m)")
        axis.set_title(f"{screening.scenario.name or 'pickup'}: {title}")
    if points is not None:
        figure.colorbar(points, ax=axes[1], label="best squeeze margin in force closure (°)")
    lifted = [o for o in ranked if o.lift_depth is not None]
    others = [o for o in ranked if o.lift_depth is None]
    axes[2].scatter([o.candidate.screen_rank + 1 for o in lifted], [1e3 * o.lift_depth for o in lifted], color=GREEN, label="lifted")
    if others:
        axes[2].scatter(
            [o.candidate.screen_rank + 1 for o in others], np.zeros(len(others)), color=GREY, marker="x", label="not lifted (at 0)"
        )
    axes[2].xaxis.get_major_locator().set_params(integer=True)
    axes[2].set_xlabel("screening rank")
    axes[2].set_ylabel("lift depth (mm)")
    axes[2].set_title("simulated candidates (Algorithm 2)")
    axes[2].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
