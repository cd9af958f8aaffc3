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

from dataclasses import dataclass

import numpy as np

from solver.events import ContactProblem, ContactState, FingerModel, initial_state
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
    fingers = (FingerModel("tip", CircularTip(radius), mu), FingerModel("base", None))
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
        FingerModel("top", top_tip, 0.0 if mu is None else mu),
        FingerModel("bottom", bottom_tip, 0.0 if mu is None else mu),
        FingerModel("pin", None),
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
