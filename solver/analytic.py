"""Analytic 2D contact solutions and the finite-element set-ups that reproduce them.

- Hertz (rigid circular tip of radius R on an elastic half-plane, load P' per unit thickness):
  b = √(4P'R/(πE*)), p0 = 2P'/(πb), with E* = E for a rigid tip in plane stress.
- Cattaneo–Mindlin (then a tangential load Q < μP): stick zone half-width c = b√(1 − Q/(μP)).
- A block between flat platens: frictionless compression is uniform, F = E·ε·W·t.

`indentation_block` builds the FE model used for both Hertz and Cattaneo: a block many times
wider and deeper than b, bonded to a rigid base, meshed finely (uniform spacing b/k) under the
tip and graded away from it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from solver.contact.engine import Body
from solver.contact.planar import advance, initial_state
from solver.contact.planar_state import Advance, ContactProblem, ContactState
from solver.fem import plane_stress_stiffness
from solver.mesh import Mesh2D, polygon_mesh
from solver.reduced import ContactReduction
from solver.tips import CircularTip, FlatTip


def hertz_half_width(load_per_thickness: float, radius: float, E_star: float) -> float:
    """b (m) for load P' (N/m) of a cylinder of radius R (m) on a half-plane of modulus E* (Pa)."""
    return float(np.sqrt(4.0 * load_per_thickness * radius / (np.pi * E_star)))


def hertz_peak_pressure(load_per_thickness: float, radius: float, E_star: float) -> float:
    """p0 = 2P'/(πb), Pa."""
    return 2.0 * load_per_thickness / (np.pi * hertz_half_width(load_per_thickness, radius, E_star))


def cattaneo_stick_ratio(tangential_over_limit: float) -> float:
    """c/b = √(1 − Q/(μP)) for a 2D cylinder contact (Cattaneo–Mindlin)."""
    return float(np.sqrt(1.0 - tangential_over_limit))


@dataclass(frozen=True, eq=False)
class IndentationBlock:
    """A block (top surface y = 0) bonded to a rigid base at y = −depth, a rigid tip above x = 0.

    Finger 0 is the tip ("tip"), finger 1 the bonded base ("base"). `spacing` is the uniform node
    spacing of the top surface under the tip, metres.
    """

    mesh: Mesh2D
    problem: ContactProblem
    state: ContactState
    spacing: float
    radius: float
    E: float
    thickness: float


def indentation_block(
    elements_per_half_width: int,
    half_width: float = 1e-3,
    radius: float = 0.01,
    E: float = 1.0e6,
    nu: float = 0.3,
    thickness: float = 0.01,
    mu: float = 0.0,
    width_factor: float = 40.0,
    depth_factor: float = 20.0,
) -> IndentationBlock:
    """The Hertz/Cattaneo model with `elements_per_half_width` elements across the target b."""
    spacing = half_width / elements_per_half_width
    width, depth = width_factor * half_width, depth_factor * half_width
    fine = 2.5 * half_width
    count = int(round(fine / spacing))
    top = list(np.arange(-count, count + 1) * spacing)
    step, x = spacing, count * spacing
    coarse = width / 12.0
    while True:
        step = min(step * 1.25, coarse)
        x += step
        if x >= width / 2 - 0.5 * step:
            break
        top = [-x] + top + [x]
    top_right_to_left = np.array(top[::-1])
    vertices = np.vstack(
        [
            [[-width / 2, -depth], [width / 2, -depth], [width / 2, 0.0]],
            np.column_stack([top_right_to_left, np.zeros(len(top_right_to_left))]),
            [[-width / 2, 0.0]],
        ]
    )
    # A uniform grid of spacing b/k down to 2.5 b under the tip; Triangle grades away from it.
    grid_x = np.arange(-count, count + 1) * spacing
    grid_y = -np.arange(1, count + 1) * spacing
    refinement = np.array([(gx, gy) for gy in grid_y for gx in grid_x])
    mesh = polygon_mesh(vertices, edge_length=coarse, interior_points=refinement)
    K = plane_stress_stiffness(mesh.nodes, mesh.triangles, E, nu, thickness)
    red = ContactReduction(K, mesh.nodes)
    fingers = (Body("tip", CircularTip(radius), mu), Body("base", None))
    problem = ContactProblem(red, mesh.boundary, fingers)
    summit = int(np.argmin(np.linalg.norm(mesh.nodes, axis=1)))
    base = mesh.boundary[np.abs(mesh.nodes[mesh.boundary, 1] + depth) < 1e-12 * depth]
    state = initial_state(problem, np.array([[0.0, radius], [0.0, -depth]]), [[summit], base.tolist()])
    return IndentationBlock(mesh, problem, state, spacing, radius, E, thickness)


@dataclass(frozen=True, eq=False)
class PlatenBlock:
    """A W×H block between a moving top platen (finger 0) and a fixed bottom platen (finger 1).

    The bottom-centre node is pinned (finger 2, bonded) to remove the free sliding of a
    frictionless block; by symmetry it carries no load.
    """

    problem: ContactProblem
    state: ContactState
    width: float
    height: float


def platen_block(
    mu: float | None,
    width: float = 0.02,
    height: float = 0.01,
    edge_length: float = 0.001,
    E: float = 1.0e5,
    nu: float = 0.3,
    thickness: float = 0.01,
) -> PlatenBlock:
    """Block compressed between rough platens of friction μ; μ=None glues it to both (bonded)."""
    mesh = polygon_mesh(
        np.array([[-width / 2, -height / 2], [width / 2, -height / 2], [width / 2, height / 2], [-width / 2, height / 2]]),
        edge_length,
    )
    K = plane_stress_stiffness(mesh.nodes, mesh.triangles, E, nu, thickness)
    red = ContactReduction(K, mesh.nodes)
    top_tip = None if mu is None else FlatTip((0.0, -1.0))
    bottom_tip = None if mu is None else FlatTip((0.0, 1.0))
    fingers = (
        Body("top", top_tip, 0.0 if mu is None else mu),
        Body("bottom", bottom_tip, 0.0 if mu is None else mu),
        Body("pin", None),
    )
    problem = ContactProblem(red, mesh.boundary, fingers)
    y = mesh.nodes[mesh.boundary, 1]
    top = mesh.boundary[np.abs(y - height / 2) < 1e-12]
    bottom = mesh.boundary[np.abs(y + height / 2) < 1e-12]
    pin = int(bottom[np.argmin(np.abs(mesh.nodes[bottom, 0]))])
    bottom = bottom[bottom != pin]
    centers = np.array([[0.0, height / 2], [0.0, -height / 2], mesh.nodes[pin]])
    state = initial_state(problem, centers, [top.tolist(), bottom.tolist(), [pin]])
    return PlatenBlock(problem, state, width, height)


def press_until_half_width(
    block: IndentationBlock, elements: int, depth_limit: float | None = None, progress: Callable[[float], None] | None = None
) -> Advance:
    """Push the tip straight down until contact nodes at ±(elements·spacing) have joined; the run.

    depth_limit (m) bounds the travel (default 20 b²/R, far beyond what Hertz needs).
    """
    x = block.mesh.nodes[:, 0]
    edge = (elements + 0.5) * block.spacing
    half_width = elements * block.spacing

    def reached(state: ContactState) -> str | None:
        touching = x[state.nodes[state.body == 0]]
        return "half-width reached" if touching.max() > edge and touching.min() < -edge else None

    limit = depth_limit if depth_limit is not None else 20.0 * half_width**2 / block.radius
    return advance(block.problem, block.state, limit, np.array([[0.0, -1.0], [0.0, 0.0]]), stop=reached, progress=progress)


@dataclass(frozen=True)
class HertzMeasurement:
    """FE against Hertz at the instants the nodes at x = ±k·spacing join the contact.

    Errors are relative, (FE − Hertz)/Hertz at the FE load, averaged over the two sides.
    """

    elements_per_half_width: int
    nodes: int
    half_width_error: float
    peak_pressure_error: float


def measure_hertz(elements: int, **block_options: float) -> HertzMeasurement:
    """Half-width b (the joining node's |x|) and peak pressure (summit force / spacing / thickness)."""
    block = indentation_block(elements, **block_options)
    run = press_until_half_width(block, elements)
    summit = int(block.state.nodes[0])
    x = block.mesh.nodes[:, 0]
    half_width_errors, pressure_errors = [], []
    for frame, indices in zip(run.frames, run.frame_events):
        for index in indices:
            event = run.events[index]
            if event.type != "A" or event.body != "tip" or abs(abs(x[event.node]) - elements * block.spacing) > 1e-9 * block.spacing:
                continue
            load = -frame.body_force(0)[1] / block.thickness
            b = hertz_half_width(load, block.radius, block.E)
            summit_force = -frame.forces[list(frame.nodes).index(summit)][1]
            pressure = summit_force / (block.spacing * block.thickness)
            half_width_errors.append(abs(x[event.node]) / b - 1.0)
            pressure_errors.append(pressure / hertz_peak_pressure(load, block.radius, block.E) - 1.0)
    if len(half_width_errors) != 2:
        raise RuntimeError(f"expected both contact edges to reach ±{elements} spacings, saw {len(half_width_errors)}")
    return HertzMeasurement(elements, block.mesh.n_nodes, float(np.mean(half_width_errors)), float(np.mean(pressure_errors)))


@dataclass(frozen=True)
class StickZone:
    """The stick zone at a stick→slip event of the tangential phase, lengths per Hertz b."""

    tangential_ratio: float  # Q/(μP)
    half_width: float  # c/b, FE
    expected: float  # √(1 − Q/(μP))
    offset: float  # centre of the stick zone relative to the tip axis, per b
    normal_load_ratio: float  # P/P0: the drop of P under displacement control
    stick_nodes: frozenset[int]  # the contiguous sticking run under the tip


def cattaneo_stick_zones(elements: int = 16, mu: float = 0.5, final_ratio: float = 0.85, **block_options: float) -> list[StickZone]:
    """Normal load (frictionless, as Cattaneo–Mindlin assume), then the tip moves sideways with μ.

    Returns the stick zone at every frame of the tangential phase with a C event. At such a frame
    the event's side of the stick zone is exactly the event node; the other side lies between its
    outermost sticking node and the next sliding one, taken at the midpoint (error ≤ spacing/2).
    """
    block = indentation_block(elements, mu=0.0, **block_options)
    normal = press_until_half_width(block, elements).state
    fingers = (Body("tip", block.problem.bodies[0].shape, mu), block.problem.bodies[1])
    problem = ContactProblem(block.problem.reduction, block.problem.boundary, fingers)
    start = replace(normal, sliding=np.zeros(len(normal.nodes), bool), slip_sign=np.zeros(len(normal.nodes)))
    initial_load = -start.body_force(0)[1]

    def nearly_sliding(state: ContactState) -> str | None:
        force = state.body_force(0)
        return "Q reached" if force[0] >= final_ratio * mu * -force[1] else None

    run = advance(problem, start, 0.5 * block.spacing * elements, np.array([[1.0, 0.0], [0.0, 0.0]]), stop=nearly_sliding)
    x = block.mesh.nodes[:, 0]
    zones = []
    for frame, indices in zip(run.frames, run.frame_events):
        slips = [run.events[i] for i in indices if run.events[i].type == "C"]
        if not slips:
            continue
        tip = frame.body == 0
        nodes, sliding = frame.nodes[tip], frame.sliding[tip]
        order = np.argsort(x[nodes])
        nodes, sliding, positions = nodes[order], sliding[order], x[nodes[order]]
        axis = frame.centers[0, 0]
        core = int(np.argmin(np.where(sliding, np.inf, np.abs(positions - axis))))
        low = high = core
        while low > 0 and not sliding[low - 1]:
            low -= 1
        while high < len(nodes) - 1 and not sliding[high + 1]:
            high += 1
        left = 0.5 * (positions[low] + positions[low - 1]) if low > 0 else positions[low]
        right = 0.5 * (positions[high] + positions[high + 1]) if high < len(nodes) - 1 else positions[high]
        for event in slips:
            if event.node in (nodes[low - 1] if low > 0 else -1, nodes[high + 1] if high < len(nodes) - 1 else -1):
                if x[event.node] < axis:
                    left = x[event.node]
                else:
                    right = x[event.node]
        force = frame.body_force(0)
        load = -force[1]
        ratio = force[0] / (mu * load)
        b = hertz_half_width(load / block.thickness, block.radius, block.E)
        zones.append(
            StickZone(
                tangential_ratio=float(ratio),
                half_width=float((right - left) / (2 * b)),
                expected=cattaneo_stick_ratio(min(max(ratio, 0.0), 1.0)),
                offset=float(((right + left) / 2 - axis) / b),
                normal_load_ratio=float(load / initial_load),
                stick_nodes=frozenset(nodes[low : high + 1].tolist()),
            )
        )
    return zones
