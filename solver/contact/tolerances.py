"""The contact engine's tolerances, each with the reason for its value.

Every threshold the engine takes a decision on (is a force zero, is a node touching, are two
events one, has Newton converged) is a field of `EngineTolerances`, relative to a stated scale:
F, the interval's force scale (N: the larger of its largest contact force and the force the motion
makes over the whole phase, |C|·|v|·length), L, the object's size (m: its rest nodes' largest
extent), and the phase's length in ρ. The frame checks' bounds are `InvariantTolerances`, one record
per engine. Decisions near a threshold are taken on these values only, so that the outcome does
not depend on round-off (the BLAS thread count, the platform): see docs/explanation/decisions.md.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EngineTolerances:
    """Thresholds of the event engines (planar and solid), each relative to the scale it names.

    located: events are located to this fraction of the phase's length (Brent's xtol, Newton's
        stopping width): far below any physical parameter, above round-off in ρ.
    tie: events closer than this fraction of the phase's length are one event time (the default
        `tie_fraction`): simultaneous events of a symmetric set-up (two mirror nodes joining) are
        found up to round-off apart and must be made together, in the fixed order (type, body, node).
    at_limit: a value within this fraction of its scale is at its limit: f_n ≤ at_limit·F is zero
        (a contact that may release), μ f_n − |f_t| ≤ at_limit·F is on the cone, a gap ≤ at_limit·L
        touches. It is the located events' own error: a node found at its event within `located`
        of the range carries a force of that order.
    direction: a tangential force below this fraction of F has no direction of its own (a contact
        that has just started): its rate decides which way it slips.
    scale_floor: scales are floored here (N, m, m per unit ρ) so that a problem without forces or
        motion divides safely; it is the smallest positive scale, not a tolerance.
    planar_slip_residual: the planar slip equations f·(t̂ + sμn̂) = 0 are solved to this fraction of F.
    planar_slip_accept: where the planar Newton stagnates (steps below 1e-15 in λ), its iterate is
        accepted up to this residual (per F): the cone of a tip curving fast relative to the
        contact's size; the frame check's `cone` bound is set by it.
    slip_residual: the solid's slip equations are solved to this residual: forces per F (the cone to
        1e-13 of it), displacements per L.
    slip_accept: where the solid's Newton stalls short of `slip_residual` (the system is
        ill-conditioned next to the cone's apex, a slider whose force vanishes), the best iterate is
        accepted if its residual is below this.
    max_slip_step: a Newton step of the solid's slip equations larger than this (slip coordinates
        in metres, γ per L, direction components, which change by up to 2 when a direction reverses)
        has left the solution's neighbourhood: the iteration stops there.
    rate: a rate decides a transition at an instant (release, slip reversal, a node reaching a
        body, a node leaving its cone) only when its change over the whole phase exceeds this
        fraction of its scale (F, L): rates that are zero but for round-off decide nothing, so that
        the outcome does not depend on the BLAS thread count.
    apex: a frictional slider with μ f_n at most this fraction of F is at the cone's apex.
    apex_step: the step (fraction of the phase's length) whose difference gives the rates when a
        slider is at the apex.
    apex_break: where the solid's slip system has no solution beyond a parameter, a slider whose
        f_n is at most this fraction of F there has reached the cone's apex: its contact breaks
        (event B at the domain's boundary). Looser than `at_limit`: the boundary is approached by
        bisection, to `located` in ρ, where f_n still decreases at a finite rate.
    arm_level: an event function (per its scale) above this at an interval's start is located
        where it reaches zero. One within it (a node that has just joined a body, a slider that has
        just started: zero but for round-off) was found consistent by its rates at the start; it is
        located where it falls this far below its start value (or below zero), which the frame
        check's bounds cover: a function at zero with a zero rate can still turn negative at
        second order.
    watch_margin: free candidates within this fraction of L of a body are watched for event A inside
        an interval; all are checked at every event time, and an interval that missed one is redone.
    watch_all: up to this many candidates every one is watched (evaluating them all is cheap).
    max_repeats: times one transition (type, node) may recur in a zero-length cascade before
        NonConvergenceError (a stick ↔ slip cycle with no quasi-static continuation).
    implicit_step: the first backward-Euler step (fraction of the phase's length) that steps
        through a fold of the sliding path; it is grown ×4 up to the sampling step.
    prefetch_nodes: K⁺ columns of up to this many nearest free candidates are fetched with a
        joining node's (one multi-right-hand-side solve instead of one per later event).
    rigid_rank: a contact set fixes the rigid motions when the smallest singular value of its
        rigid-mode rows is above this fraction of the largest (Theorem 5.3.1).
    null_rank: a slider's local slip equations have full rank when the smallest diagonal entry of
        their QR factor is above this fraction of the largest (the condensed slip solve).
    """

    located: float = 1e-12
    tie: float = 1e-9
    at_limit: float = 1e-9
    direction: float = 1e-12
    scale_floor: float = 1e-300
    planar_slip_residual: float = 1e-11
    planar_slip_accept: float = 1e-8
    slip_residual: float = 1e-13
    slip_accept: float = 1e-9
    max_slip_step: float = 10.0
    rate: float = 1e-9
    apex: float = 1e-9
    apex_step: float = 1e-4
    apex_break: float = 1e-7
    arm_level: float = 1e-9
    watch_margin: float = 0.02
    watch_all: int = 500
    max_repeats: int = 8
    implicit_step: float = 1e-4
    prefetch_nodes: int = 15
    rigid_rank: float = 1e-10
    null_rank: float = 1e-12


TOLERANCES = EngineTolerances()


@dataclass(frozen=True)
class InvariantTolerances:
    """Bounds of the per-frame invariant check, each relative to a scale of the frame; the values
    below are the planar engine's (`PLANAR_INVARIANTS`), `SOLID_INVARIANTS` says where the solid's differ.

    F is the frame's force scale (N): its largest contact-force magnitude or, when the engine
    records the frame, the larger of that and the interval's force scale |C|·|v|·length (the forces
    the motion over the whole range would make), so that the round-off forces of a contact that has
    just started are not judged against themselves. L is the object's size (largest extent of its
    rest nodes, m), V the fastest body's speed (m per unit ρ).

    force: normal forces f_n ≥ −force·F and sticking forces |f_t| ≤ μ f_n + force·F. Events are
        located to 1e-12 of the range, but events within the tie tolerance of `advance` (1e-9 of
        the range) are made together at the earliest: a node that joins up to that much early is
        pulled onto its tip from a gap of that order and starts with a tension of order 1e-9 of
        the force scale (measured: 5.8e-9 on the 32-elements-per-b Hertz run, where two symmetric
        nodes join together). 1e-7 leaves a margin and still catches any physical tension (a tip
        overlapping a 90° V-notch, snapped into contact, made the apex carry −1.0 F).
    cone: sliding forces on their cone, |f_t + s μ f_n| ≤ cone·F, with s the recorded slip sense
        (the friction opposes the slip). The slip Newton accepts residuals up to 1e-8 of its force
        scale when it stagnates at round-off, hence the looser bound.
    slip: a sliding node's slip speed in its recorded sense, s·|∂x/∂λ|·dλ/dρ ≥ −slip·V (event D is
        taken as soon as it would reverse, so it is ≥ 0 in a settled frame).
    penetration: every boundary node not in contact with a tip has gap ≥ −penetration·L to it: the
        engine's own touching tolerance (a node within 1e-9·L of a tip is taken as touching it).
    equilibrium: |Σ f| ≤ equilibrium·F and |Σ (x − x̄) × f| ≤ equilibrium·F·L over all contact
        forces (rest positions x, linear elasticity): the reduced stiffness balances to round-off,
        summed over up to hundreds of contacts.
    """

    force: float = 1e-7
    cone: float = 1e-8
    slip: float = 1e-9
    penetration: float = 1e-9
    equilibrium: float = 1e-8


PLANAR_INVARIANTS = InvariantTolerances()
SOLID_INVARIANTS = InvariantTolerances(cone=1e-7, penetration=1e-6)
"""The solid engine's frame check (`solver.contact.solid_frames.check_frame`). F as above (the
larger of the frame's largest contact force and the interval's force scale); equilibrium is judged
with the load: |Σf + λΣL| and |Σ X×(f + λL)| against Σ|f| + Σ|L| (times L for moments); slip is
dγ/dρ·length of each frictional slider per L. cone: sliders on the circular cone,
|f⊥ + μ f_n ŝ| ≤ cone·F, and frictionless sliders' tangential forces ≤ cone·F: the slip direction ŝ
is one of the solid's unknowns, solved to `EngineTolerances.slip_accept` where Newton stalls next to
the apex, hence 1e-7 rather than the planar 1e-8. penetration: no free candidate deeper than 1e-6·L
inside a body: the depth at which a node just released (which sits where its last,
tolerance-sized force left it) is brought back."""
