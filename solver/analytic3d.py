"""Analytic 3D contact solutions and the finite-element set-ups of the 3D event engine that reproduce them.

- Hertz (a sphere of radius R and a flat body, one of them rigid, normal load P, frictionless):
  a = (3PR/(4E*))^(1/3), approach δ = a²/R, peak pressure p0 = 3P/(2πa²), p(r) = p0√(1 − r²/a²),
  with E* = E/(1 − ν²) for the elastic one; its surface deflection u(r) (Johnson, Contact Mechanics,
  eq. 3.41) gives the approach relative to the surface at a distance r.
- Cattaneo–Mindlin (then a tangential load Q < μP): stick radius c = a(1 − Q/(μP))^(1/3). Exact
  when the normal and tangential problems uncouple, i.e. Dundurs' β = 0; a rigid body on an
  elastic one has β = (1 − 2ν)/(2(1 − ν)) (0.091 at ν = 0.45).

Two set-ups, both driven by `solver.contact.solid.advance_solid` (the product's engine):

`hemisphere_on_plane`: an elastic hemisphere (the lower half of a sphere of radius R, refined at
its pole) between a frictionless rigid table (the Hertz contact) and a rigid platen bonded to its
flat face that pushes it down. A frictionless table alone leaves the horizontal translations and
the rotation about z free; the platen fixes them without touching the contact. The flat face is
the symmetry plane of a whole sphere squeezed between two tables, where the exact condition is
a frictionless one; bonding it changes the field near that face, 1/(a/R) contact radii away from
the contact, and by symmetry puts no tangential traction on the contact.

`indented_block`: a rigid spherical fingertip (radius R, frictionless for Hertz) pressing the top
face of an elastic block, locally refined under the tip, that stands bonded on the table (large
enough compared with a to stand for a half-space). With friction switched on afterwards and the
tip moved sideways it is the Cattaneo–Mindlin set-up (`cattaneo_stick_zones_3d`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import numpy.typing as npt

from solver.contact.engine import Body
from solver.contact.solid import advance_solid, initial_solid_state
from solver.contact.solid_state import SolidAdvance, SolidProblem, SolidState
from solver.fem import GRAVITY, gravity_loads, tetrahedral_stiffness
from solver.mesh3d import Mesh3D, graded_block_mesh, graded_hemisphere_mesh
from solver.reduced import ContactReduction
from solver.tips3d import ContactShape, HemisphericalTip, Platen, TablePlane

BONDED_MU = 100.0
"""Friction coefficient standing for a bonded support (its contact forces stay far inside the cone)."""


# --------------------------------------------------------------------------- formulas
def contact_modulus(E: float, nu: float) -> float:
    """E* = E/(1 − ν²), Pa: a rigid body against an elastic one of Young's modulus E and Poisson ratio ν."""
    return E / (1.0 - nu**2)


def dundurs_beta(nu: float) -> float:
    """Dundurs' β of a rigid body on an elastic one, (1 − 2ν)/(2(1 − ν)): 0 when incompressible."""
    return (1.0 - 2.0 * nu) / (2.0 * (1.0 - nu))


def hertz_contact_radius(load: float, radius: float, E_star: float) -> float:
    """a = (3PR/(4E*))^(1/3), m, for load P (N), sphere radius R (m), contact modulus E* (Pa)."""
    return float((3.0 * load * radius / (4.0 * E_star)) ** (1.0 / 3.0))


def hertz_load(contact_radius: float, radius: float, E_star: float) -> float:
    """P = 4E*a³/(3R), N: the load giving contact radius a."""
    return 4.0 * E_star * contact_radius**3 / (3.0 * radius)


def hertz_approach(load: float, radius: float, E_star: float) -> float:
    """δ = a²/R, m: the approach of distant points."""
    return hertz_contact_radius(load, radius, E_star) ** 2 / radius


def hertz_peak_pressure(load: float, radius: float, E_star: float) -> float:
    """p0 = 3P/(2πa²), Pa."""
    return 3.0 * load / (2.0 * np.pi * hertz_contact_radius(load, radius, E_star) ** 2)


def hertz_surface_deflection(r: npt.NDArray[np.float64], load: float, radius: float, E_star: float) -> npt.NDArray[np.float64]:
    """Normal surface deflection u(r) (m) of the elastic half-space under the Hertz pressure, at distances r (m).

    Johnson eq. 3.41: u = πp0(2a² − r²)/(4aE*) for r ≤ a, and
    u = p0[(2a² − r²) asin(a/r) + a√(r² − a²)]/(2aE*) outside; u(0) = δ.
    """
    r = np.abs(np.asarray(r, dtype=float))
    a = hertz_contact_radius(load, radius, E_star)
    p0 = hertz_peak_pressure(load, radius, E_star)
    outside = np.maximum(r, a)
    inner = np.pi * p0 * (2 * a**2 - r**2) / (4 * a * E_star)
    outer = p0 * ((2 * a**2 - outside**2) * np.arcsin(a / outside) + a * np.sqrt(outside**2 - a**2)) / (2 * a * E_star)
    deflection: npt.NDArray[np.float64] = np.where(r <= a, inner, outer)
    return deflection


def mindlin_stick_ratio(tangential_over_limit: float) -> float:
    """c/a = (1 − Q/(μP))^(1/3) for a 3D Hertz contact (Cattaneo–Mindlin)."""
    return float((1.0 - tangential_over_limit) ** (1.0 / 3.0))


def mindlin_full_slip_displacement(load: float, mu: float, radius: float, E: float, nu: float) -> float:
    """Tangential displacement (m) of a rigid sphere on an elastic half-space at full sliding, 3(2 − ν)μP/(16Ga)."""
    shear = E / (2.0 * (1.0 + nu))
    return 3.0 * (2.0 - nu) * mu * load / (16.0 * shear * hertz_contact_radius(load, radius, contact_modulus(E, nu)))


# --------------------------------------------------------------------------- set-ups
@dataclass(frozen=True, eq=False)
class HertzModel:
    """A 3D Hertz set-up for the event engine.

    mesh, problem, state: the elastic body, its contact problem and the unloaded start (parameter 0)
    velocities: (b, 3) body velocities per unit parameter, metres, that press the contact
    body: index of the body whose contact is measured; center_node: the node at the first contact
    normal: (3,) unit normal of that body at the contact, pointing into the elastic body
    radius: Hertz's R, m; E, nu: the elastic body; spacing: element size at the contact, m
    target_radius: the contact radius the set-up is meant for, m
    """

    mesh: Mesh3D
    problem: SolidProblem
    state: SolidState
    velocities: npt.NDArray[np.float64]
    body: int
    center_node: int
    normal: npt.NDArray[np.float64]
    radius: float
    E: float
    nu: float
    spacing: float
    target_radius: float

    @property
    def E_star(self) -> float:
        return contact_modulus(self.E, self.nu)

    def load(self, state: SolidState) -> float:
        """The normal load P (N) the measured body exerts on the elastic body."""
        return float(state.body_force(self.body) @ self.normal)


def hemisphere_on_plane(
    contact_elements: float,
    radius: float = 0.01,
    contact_ratio: float = 0.1,
    E: float = 1.0e6,
    nu: float = 0.3,
) -> HertzModel:
    """Elastic hemisphere of `radius` (m) pressed on the frictionless table by a rigid platen bonded to its flat face.

    The mesh is refined to `contact_elements` elements across the target contact radius
    a = contact_ratio·R, within 1.5a of the pole (`graded_hemisphere_mesh`). Body 0 is the table
    (μ = 0, at z = −R), body 1 the platen (normal −z, `BONDED_MU`), moving down one metre per unit parameter.
    """
    target, spacing = _target(contact_elements, contact_ratio, radius)
    mesh = graded_hemisphere_mesh(radius, spacing, 1.5 * target)
    nodes = mesh.nodes
    pole = int(np.argmin(np.linalg.norm(nodes - [0.0, 0.0, -radius], axis=1)))
    surface = mesh.surface_nodes
    flat = surface[np.abs(nodes[surface, 2]) <= 1e-9 * radius]
    near = surface[np.linalg.norm(nodes[surface] - nodes[pole], axis=1) <= 2.0 * target]
    bodies = (Body("table", TablePlane(), 0.0), Body("platen", Platen((0.0, 0.0, -1.0)), BONDED_MU))
    problem = _problem(mesh, E, nu, np.union1d(near, flat), bodies)
    state = initial_solid_state(problem, np.array([[0.0, 0.0, -radius], [0.0, 0.0, 0.0]]), [[pole], flat.tolist()])
    velocities = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    return HertzModel(mesh, problem, state, velocities, 0, pole, np.array([0.0, 0.0, 1.0]), radius, E, nu, spacing, target)


def indented_block(
    contact_elements: float,
    tip_radius: float = 0.01,
    contact_ratio: float = 0.1,
    E: float = 1.0e6,
    nu: float = 0.3,
    mu: float = 0.0,
    width_factor: float = 30.0,
    depth_factor: float = 15.0,
    preload: float = 0.0,
) -> HertzModel:
    """Rigid fingertip of `tip_radius` (m, friction μ) over the centre of the top face of a bonded elastic block.

    Target contact radius a = contact_ratio·R; the block is width_factor·a square and
    depth_factor·a deep, refined to `contact_elements` elements across a within 1.5a of the top
    centre and graded to 5a (`graded_block_mesh`). Body 0 is the tip (moving down one metre per
    unit parameter), body 1 the table under the block (`BONDED_MU`).

    preload: the block's own weight (a uniform body force, applied in full from the start, the tip
    then touching the settled summit) in units of the target Hertz load. It keeps every base
    contact in compression when a tangential load tips the block (the table cannot pull); near the
    top face the weight's stress vanishes and its surface displacement is uniform, so it does not
    change the contact.
    """
    target, spacing = _target(contact_elements, contact_ratio, tip_radius)
    width, depth = width_factor * target, depth_factor * target
    mesh = graded_block_mesh((width, width, depth), spacing, 1.5 * target, 5.0 * target)
    nodes = mesh.nodes
    summit = int(np.argmin(np.linalg.norm(nodes, axis=1)))
    surface = mesh.surface_nodes
    base = surface[np.abs(nodes[surface, 2] + depth) <= 1e-9 * depth]
    near = surface[np.linalg.norm(nodes[surface], axis=1) <= 2.0 * target]
    bodies = (Body("tip", HemisphericalTip(tip_radius), mu), Body("table", TablePlane(), BONDED_MU))
    weight = preload * hertz_load(target, tip_radius, contact_modulus(E, nu))
    load = gravity_loads(nodes, mesh.tets, weight / GRAVITY).ravel() if weight > 0 else None
    problem = _problem(mesh, E, nu, np.union1d(near, base), bodies, load)
    centers = np.array([[0.0, 0.0, tip_radius], [0.0, 0.0, -depth]])
    settled = initial_solid_state(problem, centers, [[], base.tolist()], load_factor=1.0).displacements
    centers[0] += settled[summit]
    state = initial_solid_state(problem, centers, [[summit], base.tolist()], settled, load_factor=1.0)
    velocities = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]])
    return HertzModel(mesh, problem, state, velocities, 0, summit, np.array([0.0, 0.0, -1.0]), tip_radius, E, nu, spacing, target)


def _target(contact_elements: float, contact_ratio: float, radius: float) -> tuple[float, float]:
    """The target contact radius a and the element size a/k at the contact, metres."""
    if not (np.isfinite(contact_elements) and contact_elements > 0):
        raise ValueError(f"contact_elements must be positive and finite, got {contact_elements}")
    if not (np.isfinite(contact_ratio) and 0 < contact_ratio <= 0.5):
        raise ValueError(f"contact_ratio (a/R) must be in (0, 0.5], got {contact_ratio}")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius (m) must be positive and finite, got {radius}")
    target = contact_ratio * radius
    return target, target / contact_elements


def _problem(
    mesh: Mesh3D,
    E: float,
    nu: float,
    candidates: npt.NDArray[np.int64],
    bodies: tuple[Body[ContactShape], ...],
    load: npt.NDArray[np.float64] | None = None,
) -> SolidProblem:
    reduction = ContactReduction(tetrahedral_stiffness(mesh.nodes, mesh.tets, E, nu), mesh.nodes)
    return SolidProblem(reduction, candidates, bodies, np.zeros(mesh.nodes.size) if load is None else load)


def press(model: HertzModel, contact_radius: float | None = None, progress: Callable[[float], None] | None = None) -> SolidAdvance:
    """Press until the load reaches Hertz's load for `contact_radius` (default the target); the run."""
    final = hertz_load(contact_radius or model.target_radius, model.radius, model.E_star)

    def loaded(state: SolidState) -> str | None:
        return "load reached" if model.load(state) >= final else None

    length = 3.0 * hertz_approach(final, model.radius, model.E_star)
    run = advance_solid(model.problem, model.state, length, model.velocities, stop=loaded, progress=progress)
    if run.stopped != "load reached":
        raise RuntimeError(f"the load {final:.4g} N was not reached ({run.stopped or 'travel exhausted'})")
    return run


# --------------------------------------------------------------------------- measurements
def contact_center(model: HertzModel, state: SolidState) -> npt.NDArray[np.float64]:
    """The centre of pressure (3,) of the measured contact, deformed positions, metres."""
    mine = state.body == model.body
    positions = model.mesh.nodes[state.nodes[mine]] + state.displacements[state.nodes[mine]]
    weights = state.forces[mine] @ model.normal
    center: npt.NDArray[np.float64] = weights @ positions / weights.sum()
    return center


def _in_plane_distance(model: HertzModel, points: npt.NDArray[np.float64], center: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    offset = points - center
    distances: npt.NDArray[np.float64] = np.linalg.norm(offset - np.outer(offset @ model.normal, model.normal), axis=1)
    return distances


@dataclass(frozen=True)
class HertzMeasurement3D:
    """FE against Hertz at the FE load.

    radius_error: mean of r/a − 1 over the A events of the measured body with a ≥ a_final/2, r
        the joining node's distance from the centre of pressure (it is the contact edge then) and
        a Hertz's radius at that instant's load; radius_error_elements: the largest |r − a| / spacing
    pressure_error: p0 fitted to the nodal pressures f_n/(tributary area) within 0.6a at the end, over Hertz's
    approach_error: approach of the centre over the surface at 2a–3a from it, over Hertz's (u(0) − u(r))
    """

    contact_elements: float
    nodes: int
    spacing: float
    contact_ratio: float
    events: int
    radius_error: float
    radius_error_elements: float
    pressure_error: float
    approach_error: float


def measure_hertz_3d(model: HertzModel, run: SolidAdvance) -> HertzMeasurement3D:
    """Contact radius, peak pressure and approach of a `press` run against Hertz."""
    rest = model.mesh.nodes
    final_load = model.load(run.state)
    final_radius = hertz_contact_radius(final_load, model.radius, model.E_star)
    errors: list[float] = []
    element_errors: list[float] = []
    for frame, indices in zip(run.frames, run.frame_events):
        joined = [
            run.events[i].node for i in indices if run.events[i].type == "A" and run.events[i].body == model.problem.bodies[model.body].name
        ]
        load = model.load(frame)
        a = hertz_contact_radius(load, model.radius, model.E_star) if load > 0 else 0.0
        if not joined or a < 0.5 * final_radius:
            continue
        r = _in_plane_distance(model, rest[joined] + frame.displacements[joined], contact_center(model, frame))
        errors.extend(r / a - 1.0)
        element_errors.extend(np.abs(r - a) / model.spacing)
    if not errors:
        raise RuntimeError("no contact node joined the measured contact beyond half the final radius")
    state = run.state
    mine = state.body == model.body
    contact_nodes = state.nodes[mine]
    center = contact_center(model, state)
    r = _in_plane_distance(model, rest[contact_nodes] + state.displacements[contact_nodes], center)
    inner = r <= 0.6 * final_radius
    shape = np.sqrt(1.0 - (r[inner] / final_radius) ** 2)
    areas = model.mesh.surface_vertex_areas()[contact_nodes[inner]]
    normal_forces = state.forces[mine][inner] @ model.normal
    basis = areas * shape  # least squares of f_n = p0·A·√(1 − r²/a²)
    p0 = (normal_forces @ basis) / (basis @ basis)
    surface = np.setdiff1d(model.mesh.surface_nodes, state.nodes)
    r_surface = _in_plane_distance(model, rest[surface] + state.displacements[surface], center)
    ring = surface[(r_surface >= 2.0 * final_radius) & (r_surface <= 3.0 * final_radius)]
    r_ring = r_surface[(r_surface >= 2.0 * final_radius) & (r_surface <= 3.0 * final_radius)]
    relative = (state.displacements[model.center_node] - state.displacements[ring]) @ model.normal
    expected = hertz_approach(final_load, model.radius, model.E_star) - hertz_surface_deflection(
        r_ring, final_load, model.radius, model.E_star
    )
    return HertzMeasurement3D(
        contact_elements=float(model.target_radius / model.spacing),
        nodes=model.mesh.n_nodes,
        spacing=model.spacing,
        contact_ratio=final_radius / model.radius,
        events=len(errors),
        radius_error=float(np.mean(errors)),
        radius_error_elements=float(np.max(element_errors)),
        pressure_error=float(p0 / hertz_peak_pressure(final_load, model.radius, model.E_star) - 1.0),
        approach_error=float(relative.mean() / expected.mean() - 1.0),
    )


@dataclass(frozen=True)
class StickZone3D:
    """The stick zone at a stick→slip event of the tangential phase, lengths per Hertz's a at the current P.

    The zone is the set of sticking tip contacts connected (by surface edges) to the one nearest
    the centre of pressure. area_radius: √(A/π) with A the tributary surface area of the zone's
    nodes (its boundary then lies halfway between sticking and sliding neighbours);
    contact_radius: the same measure of the whole contact, so that area_radius/contact_radius is
    c/a with both measured alike; offset: the zone's centroid from the centre of pressure along
    the tip's motion.
    """

    tangential_ratio: float  # Q/(μP)
    area_radius: float  # c/a, FE
    contact_radius: float  # a_FE/a
    expected: float  # (1 − Q/(μP))^(1/3)
    offset: float
    normal_load_ratio: float  # P/P0: the change of P under displacement control
    stick_nodes: frozenset[int]


@dataclass(frozen=True, eq=False)
class CattaneoRun:
    """The normal (frictionless) and tangential (friction μ, `tangential_problem`) runs of
    `cattaneo_stick_zones_3d` and the zones found."""

    model: HertzModel
    normal: SolidAdvance
    tangential_problem: SolidProblem
    tangential: SolidAdvance
    mu: float
    zones: tuple[StickZone3D, ...]


def cattaneo_stick_zones_3d(
    contact_elements: float,
    mu: float = 0.5,
    nu: float = 0.45,
    final_ratio: float = 0.85,
    preload: float = 3.0,
    **block_options: float,
) -> CattaneoRun:
    """Normal load with a frictionless tip (as Cattaneo and Mindlin assume), then friction μ and the tip moves along +x.

    The normal load is pressed to the target contact radius and 2 % further (so that it does not
    end on a node that has just joined with zero force); the tip is then held at its depth
    (displacement control) and moved sideways until Q ≥ final_ratio·μP. Returns the stick zone at
    every frame of the tangential phase with a C event. `preload` and `block_options`: see `indented_block`.
    """
    model = indented_block(contact_elements, nu=nu, mu=0.0, preload=preload, **block_options)
    pressed = press(model).state
    normal = advance_solid(model.problem, pressed, 0.02 * pressed.parameter, model.velocities)
    bodies = tuple(replace(body, mu=mu) if k == model.body else body for k, body in enumerate(model.problem.bodies))
    problem = replace(model.problem, bodies=bodies)
    m = len(normal.state.nodes)
    # The frictionless contact has no tangential force, so every node may start sticking.
    start = replace(normal.state, parameter=0.0, slip_dofs=np.zeros(m, dtype=np.int64), slip_basis=np.zeros((m, 2, 3)))
    initial_load = model.load(start)
    sideways = np.zeros_like(model.velocities)
    sideways[model.body] = [1.0, 0.0, 0.0]

    def nearly_sliding(state: SolidState) -> str | None:
        return "Q reached" if state.body_force(model.body)[0] >= final_ratio * mu * model.load(state) else None

    length = 2.0 * mindlin_full_slip_displacement(initial_load, mu, model.radius, model.E, model.nu)
    tangential = advance_solid(problem, start, length, sideways, stop=nearly_sliding)
    areas = model.mesh.surface_vertex_areas()
    neighbours = _surface_neighbours(model.mesh)
    zones = []
    for frame, indices in zip(tangential.frames, tangential.frame_events):
        slipped = {tangential.events[i].node for i in indices if tangential.events[i].type == "C"}
        mine = np.flatnonzero(frame.body == model.body)
        sticking = set(frame.nodes[mine[frame.slip_dofs[mine] == 0]].tolist())
        if not slipped or not sticking:
            continue
        center = contact_center(model, frame)
        positions = model.mesh.nodes + frame.displacements
        seed = min(sticking, key=lambda node: np.linalg.norm(positions[node] - center))
        zone, todo = {seed}, [seed]
        while todo:
            for other in neighbours[todo.pop()]:
                if other in sticking and other not in zone:
                    zone.add(other)
                    todo.append(other)
        if not any(neighbours[node] & zone for node in slipped):
            continue  # a slip away from the stick zone's edge
        members = np.array(sorted(zone))
        load = model.load(frame)
        a = hertz_contact_radius(load, model.radius, model.E_star)
        ratio = frame.body_force(model.body)[0] / (mu * load)
        zones.append(
            StickZone3D(
                tangential_ratio=float(ratio),
                area_radius=float(np.sqrt(areas[members].sum() / np.pi) / a),
                contact_radius=float(np.sqrt(areas[frame.nodes[mine]].sum() / np.pi) / a),
                expected=mindlin_stick_ratio(min(max(ratio, 0.0), 1.0)),
                offset=float((areas[members] @ positions[members] / areas[members].sum() - center)[0] / a),
                normal_load_ratio=float(load / initial_load),
                stick_nodes=frozenset(members.tolist()),
            )
        )
    return CattaneoRun(model, normal, problem, tangential, mu, tuple(zones))


def _surface_neighbours(mesh: Mesh3D) -> dict[int, set[int]]:
    neighbours: dict[int, set[int]] = {}
    for a, b in np.concatenate([mesh.surface[:, [0, 1]], mesh.surface[:, [1, 2]], mesh.surface[:, [2, 0]]]).tolist():
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    return neighbours
