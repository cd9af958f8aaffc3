"""The pickup analysis of a 3D scenario (thesis Chapter 5, Algorithm 2) and its result (`app.results.PickupResult`)."""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np

from app.results import (
    ContactSize,
    EventCounts,
    ForceClosure,
    LiftTest,
    PickupEvent,
    PickupFrame,
    PickupPhase,
    PickupResult,
    PickupSummary,
    PlacedFinger,
    SolidBody,
    SolidContact,
    SolidMesh,
    SolidMeshCounts,
    Table,
)
from app.scenario import BoxSolid, EllipsoidSolid, PickupScenario, ScenarioError, SphereSolid, check_placement
from solver.contact.engine import NonConvergenceError
from solver.contact.solid_state import SolidAdvance, SolidState
from solver.fem import lumped_mass_fractions
from solver.mesh3d import Mesh3D, box_mesh, distance_to_surface, ellipsoid_mesh, mesh_from_surface, sphere_mesh
from solver.pickup import BODY_NAMES, PickupParameters, pick_up, resting_pose, resting_solid
from solver.pickup import PickupResult as PickupRun

log = logging.getLogger(__name__)

Progress = Callable[[str, float], None]
EVENT_TYPES = "ABCD"


def build_solid_mesh(scenario: PickupScenario) -> Mesh3D:
    spec = scenario.object
    try:
        if isinstance(spec, SphereSolid):
            return sphere_mesh(spec.radius, spec.resolution, spec.center)
        if isinstance(spec, BoxSolid):
            return box_mesh(spec.size, spec.edge_length, spec.center)
        if isinstance(spec, EllipsoidSolid):
            return ellipsoid_mesh(spec.semi_axes, spec.edge_length, spec.center)
        path = Path(spec.path)
        if not path.is_absolute() and scenario.base_dir is not None:
            path = Path(scenario.base_dir) / path
        if not path.is_file():
            raise ScenarioError(f"object.path: no such file {path}")
        return mesh_from_surface(path, edge_length=spec.edge_length, scale=spec.scale)
    except ValueError as error:
        if isinstance(error, ScenarioError):
            raise
        raise ScenarioError(f"object: {error}") from None


def rested_mesh(scenario: PickupScenario) -> tuple[Mesh3D, float]:
    """The object's mesh turned to stand on the table, as the solve turns it, and the table height (no
    stiffness is assembled: a cheap preview)."""
    try:
        turned, _, _, height = resting_pose(build_solid_mesh(scenario))
    except ValueError as error:
        if isinstance(error, ScenarioError):
            raise
        raise ScenarioError(str(error) if str(error).startswith("object") else f"object: {error}") from None
    return turned, height


def first_contact_nodes(scenario: PickupScenario, mesh: Mesh3D) -> dict[str, int]:
    """F1's and F2's first-contact nodes on the turned mesh: the given node, or the surface node nearest the
    given point (as the solve snaps it). Raises ScenarioError for a node off the surface or a shared node."""
    surface = mesh.surface_nodes
    nodes = {}
    for name in ("F1", "F2"):
        tip = getattr(scenario.fingers, name)
        if tip.node is not None:
            if tip.node >= mesh.n_nodes or tip.node not in set(surface.tolist()):
                raise ScenarioError(f"fingers.{name}.node: node {tip.node} is not on the object's surface")
            nodes[name] = int(tip.node)
        else:
            nodes[name] = int(surface[np.argmin(np.linalg.norm(mesh.nodes[surface] - np.asarray(tip.point), axis=1))])
    if nodes["F1"] == nodes["F2"]:
        raise ScenarioError(f"fingers: F1 and F2 touch the same surface node {nodes['F1']}")
    return nodes


def pickup_parameters(scenario: PickupScenario, mesh_nodes: np.ndarray) -> PickupParameters:
    """Algorithm 2's inputs; fingertips given by node are placed at that node's (turned) position."""
    fingers, plan = scenario.fingers, scenario.pickup
    points = []
    for name in ("F1", "F2"):
        tip = getattr(fingers, name)
        if tip.node is not None:
            if tip.node >= len(mesh_nodes):
                raise ScenarioError(f"fingers.{name}.node: node {tip.node} is out of range [0, {len(mesh_nodes) - 1}]")
            points.append(tuple(mesh_nodes[tip.node].tolist()))
        else:
            points.append(tip.point)
    return PickupParameters(
        finger_points=(points[0], points[1]),
        tip_radius=fingers.tip_radius,
        mu_finger=fingers.mu,
        mu_table=plan.table_mu,
        d1=plan.d1,
        d2=plan.d2,
        s=plan.s,
        max_depth=plan.max_depth,
        eta=plan.eta,
        lift_criterion=plan.lift_criterion,
        lift_height=plan.lift_height,
        step_fraction=scenario.solver.step_fraction,
        max_events=scenario.solver.max_events,
        placement=fingers.placement,
    )


def solve_pickup(scenario: PickupScenario, progress: Progress | None = None) -> PickupResult:
    """Mesh, rest, squeeze with lift tests, lift; returns the result (docs/reference/scenario-format.md)."""
    mesh = build_solid_mesh(scenario)
    material = scenario.material
    try:
        solid = resting_solid(mesh, material.E, material.nu, material.mass)
        parameters = pickup_parameters(scenario, solid.mesh.nodes)
        for name in ("F1", "F2"):
            point = getattr(scenario.fingers, name).point
            if point is not None:
                distance = distance_to_surface(solid.mesh.nodes, solid.mesh.surface, point)
                check_placement(name, distance, scenario.fingers.tip_radius, "surface at rest")
        if any(getattr(scenario.fingers, name).node is not None for name in ("F1", "F2")):
            surface = set(solid.mesh.surface_nodes.tolist())
            for name in ("F1", "F2"):
                node = getattr(scenario.fingers, name).node
                if node is not None and node not in surface:
                    raise ScenarioError(f"fingers.{name}.node: node {node} is not on the object's surface")
        run = pick_up(solid, parameters, progress)
    except NonConvergenceError as error:
        raise ScenarioError(f"solver: {error}") from None
    except ValueError as error:
        if isinstance(error, ScenarioError):
            raise
        raise ScenarioError(str(error) if str(error).startswith(("object", "fingers")) else f"pickup: {error}") from None
    return pickup_result(scenario, run)


def contact_triangles(surface: np.ndarray, nodes: np.ndarray) -> int:
    """Surface triangles (f, 3) whose three vertices are all in `nodes`: the contact region's size."""
    if len(nodes) < 3:
        return 0
    return int(np.all(np.isin(surface, nodes), axis=1).sum())


def pickup_frame(
    state: SolidState, surface: np.ndarray, phase: str, event_indices: list[int], mass_centre: tuple[np.ndarray, np.ndarray] | None = None
) -> PickupFrame:
    """One frame: each body present (F1, F2 and the table; the table alone at rest) with its contacts, their
    modes and forces and its contact triangles among the (f, 3) `surface`, the (n, 3) displacements and,
    given `mass_centre` (the undeformed centre of mass (3,) m and each node's mass fraction (n,)), the
    deformed object's centre of mass."""
    bodies = {}
    for k in range(len(state.centers)):
        name = BODY_NAMES[k] if len(state.centers) == 3 else "table"
        mine = np.flatnonzero(state.body == k)
        bodies[name] = SolidBody(
            position=state.centers[k].tolist(),
            contacts=[
                SolidContact(node=int(state.nodes[t]), mode="slide" if state.slip_dofs[t] else "stick", force=state.forces[t].tolist())
                for t in mine
            ],
            force=state.body_force(k).tolist(),
            contact_triangles=contact_triangles(surface, state.nodes[mine]),
        )
    return PickupFrame(
        phase=phase,
        parameter=state.parameter,
        load_factor=state.load_factor,
        events=event_indices,
        bodies=bodies,
        displacements=state.displacements.tolist(),
        center_of_mass=None if mass_centre is None else (mass_centre[0] + mass_centre[1] @ state.displacements).tolist(),
    )


def _state_at(run: SolidAdvance, parameter: float) -> SolidState:
    """The last frame of a run at or before `parameter` (the configuration holding there)."""
    frames = [frame for frame in run.frames if frame.parameter <= parameter + 1e-15]
    return frames[-1] if frames else run.frames[0]


def pickup_result(scenario: PickupScenario, run: PickupRun) -> PickupResult:
    """The result of Algorithm 2's `run` of `scenario` (docs/reference/scenario-format.md)."""
    mesh = run.solid.mesh
    surface = mesh.surface
    fractions = lumped_mass_fractions(mesh.nodes, mesh.tets)
    mass_centre = (fractions @ mesh.nodes, fractions)
    events: list[PickupEvent] = []
    frames: list[PickupFrame] = []
    phases: dict[str, PickupPhase] = {}
    for phase, advance in run.phases.items():
        offset = len(events)
        events += [PickupEvent(type=e.type, body=e.body, node=e.node, parameter=e.parameter, phase=phase) for e in advance.events]
        frames += [
            pickup_frame(frame, surface, phase, [offset + k for k in indices], mass_centre)
            for frame, indices in zip(advance.frames, advance.frame_events)
        ]
        counts = Counter(e.type for e in advance.events)
        phases[phase] = PickupPhase(
            parameter_range=(advance.frames[0].parameter, advance.frames[-1].parameter),
            counts=EventCounts(**{kind: counts.get(kind, 0) for kind in EVENT_TYPES}),
            stopped=advance.stopped,
        )
    closure, plan = run.closure, scenario.pickup
    return PickupResult(
        analysis="pickup",
        name=scenario.name,
        status=run.status,
        reason=run.reason,
        mesh=SolidMesh(
            nodes=mesh.nodes.tolist(),
            tets=mesh.tets.tolist(),
            surface=surface.tolist(),
            counts=SolidMeshCounts(nodes=mesh.n_nodes, surface_nodes=len(mesh.surface_nodes), tets=len(mesh.tets), faces=len(surface)),
        ),
        rotation=run.solid.rotation.tolist(),
        table=Table(height=run.solid.table_height, triangle=run.solid.table_triangle.tolist(), mu=plan.table_mu),
        material=scenario.material,
        fingers={
            name: PlacedFinger(node=node, tip_radius=scenario.fingers.tip_radius, mu=scenario.fingers.mu)
            for name, node in zip(("F1", "F2"), run.finger_nodes)
        },
        force_closure=ForceClosure(force_closure=closure.force_closure, rank=closure.rank, margin=closure.margin),
        eta=plan.eta,
        lift_criterion=plan.lift_criterion,
        lift_tests=[
            LiftTest(
                parameter=t.parameter,
                contacts=t.contacts,
                sliding=t.sliding,
                contact_area=t.contact_area,
                sliding_area=t.sliding_area,
                criterion=t.criterion,
                ratio=t.ratio,
                passed=t.passed,
                reason=t.reason,
            )
            for t in run.lift_tests
        ],
        lift_depth=run.lift_depth,
        release_height=run.release_height,
        events=events,
        frames=frames,
        trajectories={name: [f.bodies[name].position for f in frames if name in f.bodies] for name in ("F1", "F2")},
        phases=phases,
        summary=contact_summary(run),
        timings_s=run.timings,
    )


def contact_summary(run: PickupRun) -> PickupSummary:
    """Contact sizes at rest and, of each body, at squeeze depth 0.013 m (§5.5) and at the squeeze's end."""
    surface = run.solid.mesh.surface
    rest = squeeze = None
    if "rest" in run.phases:
        state = run.phases["rest"].state
        rest = ContactSize(contact_nodes=len(state.nodes), contact_triangles=contact_triangles(surface, state.nodes))
    if "squeeze" in run.phases:
        advance = run.phases["squeeze"]
        squeeze = {}
        for depth in (0.013, advance.state.parameter):
            state = _state_at(advance, depth)
            squeeze[f"rho={depth:.6g}"] = {
                name: ContactSize(
                    contact_nodes=int(np.sum(state.body == k)),
                    contact_triangles=contact_triangles(surface, state.nodes[state.body == k]),
                )
                for k, name in enumerate(BODY_NAMES)
            }
    return PickupSummary(rest=rest, squeeze=squeeze)
