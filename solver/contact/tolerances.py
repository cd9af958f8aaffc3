"""The solid engine's tolerances, each with the reason for its value."""

from __future__ import annotations

SLIP_TOLERANCE = 1e-13
"""The slip equations are solved to this residual: forces per the interval's force scale (the cone
to 1e-13 of it), displacements per the solid's size."""


MAX_SLIP_STEP = 10.0
"""A Newton step of the slip equations larger than this (slip coordinates in metres, γ per solid size,
direction components, which change by up to 2 when a direction reverses) has left the solution's
neighbourhood: the iteration stops there."""


SLIP_ACCEPT = 1e-9
"""Where Newton stalls short of SLIP_TOLERANCE (the system is ill-conditioned next to the cone's apex,
a slider whose force vanishes), the best iterate is accepted if its residual is below this."""


RATE_TOLERANCE = 1e-9
"""A rate decides a transition at an instant (release, slip reversal, a node reaching a body, a
node leaving its cone) only when its change over the whole phase exceeds this fraction of its scale
(the force scale, the solid's size): rates that are zero but for round-off decide nothing, so
that the outcome does not depend on the BLAS thread count."""


APEX_FRACTION = 1e-9
"""A frictional slider with μ f_n at most this fraction of the force scale is at the cone's apex."""


APEX_STEP = 1e-4
"""The step (fraction of the phase's length) whose difference gives the rates when a slider is at the apex."""


WATCH_MARGIN = 0.02
"""Free candidates within this fraction of the solid's size of a body are watched for event A inside
an interval; all are checked at every event time, and an interval that missed one is redone."""


WATCH_ALL = 500
"""Up to this many candidates every one is watched (evaluating them all at each sample is cheap)."""


ARM_LEVEL = 1e-9
"""An event function (per its scale) above this at an interval's start is located where it reaches
zero. One within it (a node that has just joined a body, a slider that has just started: zero but
for round-off) was found consistent by its rates at the start (`_immediate`); it is located where it
falls this far below its start value (or below zero), which the frame check's tolerances cover: a
function at zero with a zero rate can still turn negative at second order."""


MAX_REPEATS = 8
"""Times one transition (type, node) may recur in a zero-length cascade before NonConvergenceError."""


FRAME_FORCE_TOLERANCE = 1e-7
"""Per-frame check (`check_frame`), relative to the frame's force scale F (the larger of its largest
contact force and the interval's force scale): normal forces ≥ −tol·F, sticking |f_t| ≤ μ f_n + tol·F,
sliding ones on the cone and opposite their slip, |f⊥ + μ f_n ŝ| ≤ tol·F. Events within the tie
tolerance (1e-9 of the range) are made together at the earliest, so a node that joins that early
starts with a force of that order against the interval's scale; 1e-7 leaves a margin of 100."""


FRAME_GAP_TOLERANCE = 1e-6
"""No free candidate node deeper than this fraction of the solid's size inside a body: the depth at
which a node just released (which sits where its last, tolerance-sized force left it) is brought back."""


FRAME_EQUILIBRIUM_TOLERANCE = 1e-8
"""Σf + λΣL and Σ X×(f + λL) (rest positions about the centroid) within this fraction of Σ|f| + Σ|L|
(times the solid's size for moments; L the full load): what the frame's forces and the load leave unbalanced."""


IMPLICIT_STEP = 1e-4
"""The first step (fraction of the phase's length) `_step_through` takes past an instant with no
quasi-static continuation; it grows fourfold while the step does not solve, up to the sampling step."""


PREFETCH_NODES = 15
"""Nodes expected next in contact whose K⁺ columns are solved for with those of a new contact not cached yet."""
