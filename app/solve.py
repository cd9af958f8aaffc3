"""Run a validated scenario through the solver: its typed result (`app.results`), or that result's JSON document."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from app.frictional import Progress, solve_frictional
from app.results import FixedContact, FixedContactsResult, FixedResistance, PlanarMeshCounts, Result, UnitSqueeze
from app.scenario import (
    AnyScenario,
    EllipseObject,
    Finger,
    MeshObject,
    PickupScenario,
    PolygonObject,
    Scenario,
    ScenarioError,
    check_placement,
)
from solver.fem import plane_stress_stiffness
from solver.mesh import Mesh2D, boundary_loop, distance_to_boundary, ellipse_mesh, polygon_mesh
from solver.reduced import ContactReduction
from solver.resistance import optimal_resistance
from solver.squeeze import pure_squeeze, stable_squeeze

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Model:
    """The discretised object of a scenario: its mesh and factored contact reduction."""

    mesh: Mesh2D
    reduction: ContactReduction


def build_mesh(spec: EllipseObject | PolygonObject | MeshObject) -> Mesh2D:
    try:
        if isinstance(spec, EllipseObject):
            return ellipse_mesh(spec.semi_axes, spec.edge_length, spec.center, np.radians(spec.rotation_deg))
        if isinstance(spec, PolygonObject):
            return polygon_mesh(np.array(spec.vertices), spec.edge_length)
        triangles = np.array(spec.triangles)
        return Mesh2D(np.array(spec.nodes), triangles, boundary_loop(triangles))
    except ValueError as error:
        raise ScenarioError(f"object: {error}") from None


def build_model(scenario: Scenario) -> Model:
    mesh = build_mesh(scenario.object)
    material = scenario.material
    K = plane_stress_stiffness(mesh.nodes, mesh.triangles, material.E, material.nu, material.thickness)
    log.info("mesh: %d nodes, %d triangles", mesh.n_nodes, len(mesh.triangles))
    reduction = ContactReduction(K, mesh.nodes)
    reduction.prefetch_near(mesh.boundary)  # contacts grow into their neighbours: solve their columns together
    return Model(mesh=mesh, reduction=reduction)


def contact_node(mesh: Mesh2D, finger: Finger, name: str) -> int:
    """The boundary node where `finger` first touches: its `node`, or the boundary node nearest its `point`.

    A `point` farther than the finger's tip_radius from the object's boundary is refused.
    """
    if finger.node is not None:
        if finger.node not in set(mesh.boundary.tolist()):
            raise ScenarioError(f"fingers.{name}.node: node {finger.node} is not on the object's boundary")
        return finger.node
    check_placement(name, distance_to_boundary(mesh, finger.point), finger.tip_radius)
    loop = mesh.boundary
    return int(loop[np.argmin(np.linalg.norm(mesh.nodes[loop] - np.array(finger.point), axis=1))])


def first_contacts(scenario: Scenario, mesh: Mesh2D) -> dict[str, int]:
    """Boundary node of each finger's first contact, checked distinct."""
    nodes = {}
    for name in ("F1", "F2", "A"):
        finger = getattr(scenario.fingers, name)
        if finger is None:
            continue
        nodes[name] = contact_node(mesh, finger, name)
        for other, node in nodes.items():
            if other != name and node == nodes[name]:
                raise ScenarioError(f"fingers.{name}: touches the same boundary node ({node}) as {other}")
    return nodes


def solve_result(scenario: AnyScenario, progress: Progress | None = None) -> Result:
    """Solve a validated scenario; returns its result (`FrictionalResult`, `PickupResult` or `FixedContactsResult`).

    progress(phase, fraction in [0, 1]) is called during the event-driven phases; it may raise
    to cancel the solve (the exception propagates).
    """
    if isinstance(scenario, PickupScenario):
        from app.pickup import solve_pickup  # the 3D mesher and solver: imports a 2D solve does not need

        return solve_pickup(scenario, progress)
    model = build_model(scenario)
    nodes = first_contacts(scenario, model.mesh)
    if scenario.analysis == "frictional":
        return solve_frictional(scenario, model.mesh, model.reduction, nodes, progress)
    return solve_fixed_contacts(scenario, model.mesh, model.reduction, nodes)


def solve_scenario(scenario: AnyScenario, progress: Progress | None = None) -> dict:
    """The result document of `solve_result` as a JSON-ready dict (`model_dump(mode="json")`,
    docs/reference/scenario-format.md): what the console stores and scripts read."""
    return solve_result(scenario, progress).model_dump(mode="json")


def solve_fixed_contacts(scenario: Scenario, mesh: Mesh2D, red: ContactReduction, nodes: dict[str, int]) -> FixedContactsResult:
    """Fixed point contacts (thesis §3.3–3.4, §4.1): squeezes of F1–F2 and the optimal resistance to A."""
    i, j = nodes["F1"], nodes["F2"]
    squeezes = {
        squeeze.kind: UnitSqueeze(
            direction=squeeze.direction.tolist(),
            energy_per_rho2=squeeze.energy_per_rho2,
            contact_forces_per_rho={"F1": squeeze.contact_forces[0].tolist(), "F2": squeeze.contact_forces[1].tolist()},
        )
        for squeeze in (stable_squeeze(red, i, j), pure_squeeze(red, i, j))
    }
    placed = ("F1", "F2", "A") if scenario.adversary is not None else ("F1", "F2")
    contacts = {name: FixedContact(node=nodes[name], position=mesh.nodes[nodes[name]].tolist()) for name in placed}
    status, resistance = "completed", None
    if scenario.adversary is not None:
        translation = scenario.adversary.translation
        optimal = optimal_resistance(red, [i], [j], [nodes["A"]], np.array(translation), scenario.adversary.kind)
        status = "resisted" if optimal.resistible else "not_resistible"
        if optimal.resistible:
            resistance = FixedResistance(
                kind=optimal.kind,
                d1=optimal.d1.tolist(),
                d2=optimal.d2.tolist(),
                a=translation,
                work=optimal.work,
                work_per_finger={"F1": optimal.work_per_finger[0], "F2": optimal.work_per_finger[1]},
                forces={name: force.tolist() for name, force in zip(("F1", "F2", "A"), optimal.forces)},
            )
    return FixedContactsResult(
        analysis="fixed_contacts",
        name=scenario.name,
        mesh=PlanarMeshCounts(nodes=mesh.n_nodes, triangles=len(mesh.triangles), boundary_nodes=len(mesh.boundary)),
        contacts=contacts,
        squeeze=squeezes,
        status=status,
        resistance=resistance,
    )
