"""Algorithm 2: two-finger pickup of a deformable solid from a table (thesis §5.4).

1. Force closure of p_i, p_j and the centre of the table triangle on the rigid shape
   (`solver.closure.pickup_force_closure`); otherwise status "no_force_closure".
2. Resting configuration (§5.4.1): the solid stands on the surface triangle under its centre of
   mass (the mesh is turned about the centre of mass so that this triangle is horizontal) and
   gravity is applied. The thesis iterates "solve with the contacts fixed, add the node that
   penetrates the plane deepest, let the plane contacts outside their cones slide by d_k (5.11)";
   here the same steps are taken exactly by the event engine with the load factor λ as the
   parameter (λ: 0 → 1): each node that reaches the plane is added when it reaches it (event A),
   each plane contact whose force leaves its cone (μ_P) slides along the fixed α̂_k of (5.11) with
   its force on the cone (event C), contacts that would pull are released (event B). It ends with
   every plane force compressive and in its cone and the weight carried.
3. Squeeze ρ(d̂₁, s·d̂₂) with hemispherical fingertips placed on the rested solid, event-driven
   (events A–D on both fingertips and the plane). By `placement`: "surface" (default), each tip
   touches the rested surface at its point nearest to the finger point, from outside along that
   triangle's normal, whatever the mesh (the nodes near it join as the squeeze reaches them); "node",
   the thesis' choice, each tip touches the surface node p_i, p_j nearest to the finger point along
   the vertex normal: the grasp then moves with the mesh, by up to half a surface spacing (on the
   §5.5 set-up that moves the lift depth by up to 18 %, docs/validation/lift-convergence.md).
4. Lift test (§5.4.3), by `lift_criterion`:
   - "trial" (default): lifting from the configuration succeeds (step 5 run from it ends
     "lifted"); trials every `trial_spacing` of squeeze, then bisection of the last spacing
     (`_pick_up_by_trial_lifts`). The physical test, and the only one whose decision converges
     under refinement on the §5.5 set-up (docs/validation/lift-convergence.md);
   - "area" and "count", the thesis' test after every configuration update: drop the plane
     contacts, recompute with the finger contacts held, add nodes penetrating a fingertip,
     release finger contacts that would pull; the finger contacts outside their cones are the
     sliding set P of the contacts C. It passes when the sliding fraction is below η: by contact
     area, Σ_P a_k / Σ_C a_k with a_k the tributary surface areas ("area", a measure of how much
     of the contact slips that does not weight nodes by the mesh), or by count |P|/|C| ("count",
     for reproducing §5.5). On the §5.5 set-up both fractions converge to about 0.24 on refined
     meshes, above the thesis' η = 0.2: its 328-vertex mesh passes at 0.14.
5. Lift: both fingertips translate upward; the plane contacts break one by one. Once the last
   breaks, the solid is carried to the full lift height (a node that brushes the table again on
   the way may touch and leave it). Statuses, exactly:
   - "lifted": released from the table, carried to the lift height, and at its end no table
     contact and neither finger with all its contacts sliding;
   - "slipped": during the lift or the carry, every contact on one finger slides (the solid slides
     out of the grasp), or the finger contacts stop fixing its rigid motions (underconstrained);
   - "not_released": the lift (or the carry) ends with the solid still on the table;
   - "too_deep": the squeeze limit is reached before a lift test passes;
   - "no_force_closure": step 1 fails.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Literal, TypedDict, cast

import numpy as np
import numpy.typing as npt

from solver.closure import ClosureResult, pickup_force_closure
from solver.contact.engine import Body, ContactInvariantError, NonConvergenceError
from solver.contact.held import HeldContacts
from solver.contact.solid import advance_solid, initial_solid_state
from solver.contact.solid_state import SolidAdvance, SolidProblem, SolidState
from solver.factorization import Backend
from solver.fem import gravity_loads, tetrahedral_stiffness
from solver.mesh3d import Mesh3D, closest_surface_point, distance_to_surface
from solver.reduced import ContactReduction
from solver.tips3d import ContactShape, HemisphericalTip, TablePlane

log = logging.getLogger(__name__)

F1, F2, TABLE = 0, 1, 2
BODY_NAMES = ("F1", "F2", "table")
DEFAULT_ETA = 0.2
CONE_TOLERANCE = 1e-9
"""Relative margin of the lift test's cone check: |f_t| > μ f_n (1 + CONE_TOLERANCE) is outside."""
Status = Literal["lifted", "slipped", "too_deep", "no_force_closure", "not_released"]
LiftCriterion = Literal["trial", "area", "count"]
Placement = Literal["surface", "node"]


@dataclass(frozen=True)
class PickupParameters:
    """Inputs of Algorithm 2 besides the solid.

    finger_points: (2, 3) points (m, object frame) where the fingertips touch the rested solid
    placement: "surface" (at the surface point nearest to each finger point, default) or "node" (at
        the nearest surface node, the thesis' p_i, p_j); the nearest nodes are p_i, p_j of the
        force-closure test either way
    tip_radius: fingertip radius, m; mu_finger, mu_table: μ_F and μ_P
    d1, d2: squeeze directions (normalised); s: F2's speed relative to F1 (ρ(d̂₁, s·d̂₂))
    max_depth: the squeeze limit on ρ, m; eta: the lift-test threshold η on the sliding fraction
    lift_criterion: "trial" (a trial lift from the configuration succeeds, default), "area" (sliding
        fraction of the contact area below η) or "count" (|P|/|C| below η, the thesis')
    lift_height: how far the fingers rise, m
    trial_spacing: with lift_criterion "trial", the squeeze depth between two trial lifts, m
        (default max_depth / 25); the configurations in the last spacing are then bisected
    """

    finger_points: tuple[tuple[float, float, float], tuple[float, float, float]]
    tip_radius: float
    mu_finger: float
    mu_table: float
    d1: tuple[float, float, float]
    d2: tuple[float, float, float]
    s: float = 1.0
    max_depth: float = 0.02
    eta: float = DEFAULT_ETA
    lift_criterion: LiftCriterion = "trial"
    lift_height: float = 0.02
    trial_spacing: float | None = None
    step_fraction: float = 0.02
    max_events: int = 5000
    placement: Placement = "surface"

    def __post_init__(self) -> None:
        if self.placement not in ("surface", "node"):
            raise ValueError(f"placement must be 'surface' or 'node', got {self.placement!r}")
        if self.trial_spacing is not None and not (np.isfinite(self.trial_spacing) and self.trial_spacing > 0):
            raise ValueError(f"trial_spacing (m) must be positive and finite, got {self.trial_spacing}")
        for name in ("tip_radius", "max_depth", "lift_height"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} (m) must be positive and finite, got {value}")
        if not (np.isfinite(self.mu_finger) and self.mu_finger > 0):
            raise ValueError(f"mu_finger must be positive and finite, got {self.mu_finger}")
        if not (np.isfinite(self.mu_table) and self.mu_table >= 0):
            raise ValueError(f"mu_table must be finite and >= 0, got {self.mu_table}")
        if not (np.isfinite(self.s) and self.s >= 0):
            raise ValueError(f"s must be finite and >= 0, got {self.s}")
        if not (0 < self.eta <= 1):
            raise ValueError(f"eta must be in (0, 1], got {self.eta}")
        if self.lift_criterion not in ("trial", "area", "count"):
            raise ValueError(f"lift_criterion must be 'trial', 'area' or 'count', got {self.lift_criterion!r}")
        for name in ("d1", "d2"):
            vector = np.asarray(getattr(self, name), dtype=float)
            if vector.shape != (3,) or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) == 0:
                raise ValueError(f"{name} must be a finite non-zero 3-vector, got {getattr(self, name)}")
        points = np.asarray(self.finger_points, dtype=float)
        if points.shape != (2, 3) or not np.all(np.isfinite(points)):
            raise ValueError(f"finger_points must be two finite 3D points, got {self.finger_points}")


class _EngineOptions(TypedDict):
    """The event engine's settings from `PickupParameters` that every phase is run with."""

    step_fraction: float
    max_events: int


SECTION_5_5 = PickupParameters(
    finger_points=((-0.00756, -0.0416, 0.0135), (-0.0110, 0.0529, 0.0141)),
    tip_radius=0.02,
    mu_finger=0.8,
    mu_table=0.8,
    d1=(-0.0505, 0.9570, -0.2856),
    d2=(-0.0196, -0.9331, -0.3590),
    max_depth=0.025,
    lift_height=0.02,
    placement="node",
)
"""The thesis' §5.5 pickup (examples/pickup_sphere.json): the fingers' points and squeeze directions, the
tips, friction and limits, with the thesis' node placement; the benchmarks and tests start from it."""
SECTION_5_5_SPHERE = {"radius": 0.05, "E": 5e4, "nu": 0.03, "mass": 0.42}
"""Its sphere: radius m, Young's modulus Pa, Poisson's ratio, mass kg."""


@dataclass(frozen=True, eq=False)
class RestingSolid:
    """The solid turned to stand on a surface triangle, with its stiffness reduction and weight.

    mesh: the turned mesh (object frame rotated about the centre of mass by `rotation`)
    rotation: (3, 3) R with turned = c + R(original − c); table_triangle: (3,) node ids
    table_height: z of the plane 𝒫, m; load: (3n,) gravity G (5.4), N; mass: kg
    surface_areas: (n,) tributary surface area of each node, m² (0 inside)
    """

    mesh: Mesh3D
    rotation: npt.NDArray[np.float64]
    table_triangle: npt.NDArray[np.int64]
    table_height: float
    reduction: ContactReduction
    load: npt.NDArray[np.float64]
    mass: float
    surface_areas: npt.NDArray[np.float64]


@dataclass(frozen=True)
class LiftTest:
    """One lift test (§5.4.3) at squeeze depth `parameter`: |P| sliding of |C| finger contacts,
    of contact areas (tributary, m²) `sliding_area` of `contact_area`; `ratio` is the sliding
    fraction by `criterion`."""

    parameter: float
    contacts: int
    sliding: int
    passed: bool
    reason: str
    nodes: tuple[int, ...] = ()
    contact_area: float = 0.0
    sliding_area: float = 0.0
    criterion: LiftCriterion = "area"

    @property
    def ratio(self) -> float:
        if self.criterion == "area":
            return self.sliding_area / self.contact_area if self.contact_area > 0 else 1.0
        return self.sliding / self.contacts if self.contacts else 1.0


@dataclass(frozen=True, eq=False)
class PickupResult:
    """Algorithm 2's outcome; phases maps "rest", "squeeze", "lift" (as reached) to their runs."""

    status: Status
    reason: str
    solid: RestingSolid
    finger_nodes: tuple[int, int]
    closure: ClosureResult
    bodies: tuple[Body[ContactShape], Body[ContactShape], Body[ContactShape]]
    phases: dict[str, SolidAdvance] = field(default_factory=dict)
    lift_tests: tuple[LiftTest, ...] = ()
    lift_depth: float | None = None
    release_height: float | None = None
    timings: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------- the resting solid


def resting_solid(mesh: Mesh3D, E: float, nu: float, mass: float, factorization: Backend = "auto") -> RestingSolid:
    """Turn `mesh` onto the surface triangle under its centre of mass (`resting_pose`) and factor its
    stiffness with gravity."""
    if not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"mass (kg) must be positive and finite, got {mass}")
    solid_mesh, rotation, triangle, height = resting_pose(mesh)
    K = tetrahedral_stiffness(solid_mesh.nodes, solid_mesh.tets, E, nu)
    reduction = ContactReduction(K, solid_mesh.nodes, factorization=factorization)
    surface = solid_mesh.surface_nodes
    reduction.prioritize_rows((3 * surface[:, None] + np.arange(3)).ravel())  # the contact candidates' rows
    load = gravity_loads(solid_mesh.nodes, solid_mesh.tets, mass).ravel()
    return RestingSolid(solid_mesh, rotation, triangle, height, reduction, load, float(mass), solid_mesh.surface_vertex_areas())


def resting_pose(mesh: Mesh3D) -> tuple[Mesh3D, npt.NDArray[np.float64], npt.NDArray[np.int64], float]:
    """The mesh turned to stand on the table: (turned mesh, rotation R, table triangle (3,), table height).

    Candidates are the surface triangles facing down whose vertical projection contains the centre
    of mass's; the lowest is chosen and the mesh rotated about the centre of mass so that its
    outward normal is −z. The projection must still fall inside the turned triangle (§5.4).
    """
    center = mesh.center_of_mass()
    normals = mesh.surface_normals()
    corners = mesh.nodes[mesh.surface]
    order = np.argsort(corners[:, :, 2].mean(axis=1))
    for face in order:
        if normals[face, 2] >= 0:
            continue
        rotation = _rotation_onto(normals[face], np.array([0.0, 0.0, -1.0]))
        turned = (mesh.nodes - center) @ rotation.T + center
        triangle = mesh.surface[face]
        if _barycentric_min(turned[triangle, :2], center[:2]) < -1e-9:
            continue
        height = float(turned[triangle, 2].mean())
        log.info("resting triangle %s, turned by %.3g°", triangle.tolist(), np.degrees(np.arccos(-normals[face, 2])))
        return Mesh3D(turned, mesh.tets, mesh.surface), rotation, triangle.copy(), height
    raise ValueError("object: no surface triangle under the centre of mass can stand flat on the table")


def _rotation_onto(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The smallest rotation (3, 3) taking unit vector a onto unit vector b (Rodrigues)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    sine, cosine = np.linalg.norm(axis), float(a @ b)
    if sine < 1e-15:
        if cosine > 0:
            return np.eye(3)
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = np.cross(a, helper)
        sine = np.linalg.norm(axis)
    k = axis / sine
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    angle = np.arctan2(sine, cosine)
    rotation: npt.NDArray[np.float64] = np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross
    return rotation


def _barycentric_min(triangle: npt.NDArray[np.float64], point: npt.NDArray[np.float64]) -> float:
    """Smallest barycentric coordinate of `point` (2,) in the planar triangle (3, 2)."""
    T = np.column_stack([triangle[1] - triangle[0], triangle[2] - triangle[0]])
    if abs(np.linalg.det(T)) < 1e-300:
        return -np.inf
    l1, l2 = np.linalg.solve(T, point - triangle[0])
    return float(min(1 - l1 - l2, l1, l2))


# --------------------------------------------------------------------------- phases


def table_body(mu_table: float) -> Body[TablePlane]:
    return Body("table", TablePlane(), mu_table)


def resting_configuration(
    solid: RestingSolid,
    mu_table: float,
    step_fraction: float = 0.02,
    max_events: int = 5000,
    progress: Callable[[float], None] | None = None,
) -> SolidAdvance:
    """§5.4.1: the solid on the plane under its own weight, by the event-driven gravity ramp λ: 0 → 1."""
    problem = SolidProblem(solid.reduction, solid.mesh.surface_nodes, (table_body(mu_table),), solid.load)
    centers = np.array([[0.0, 0.0, solid.table_height]])
    start = initial_solid_state(problem, centers, [solid.table_triangle.tolist()], load_factor=0.0)
    run = advance_solid(
        problem,
        start,
        1.0,
        np.zeros((1, 3)),
        load_rate=1.0,
        step_fraction=step_fraction,
        max_events=max_events,
        progress=progress,
    )
    if run.stopped is not None or abs(run.state.load_factor - 1.0) > 1e-9:
        raise ValueError(f"object: the resting configuration could not be completed ({run.stopped})")
    return run


def surface_vertex_normals(nodes: npt.NDArray[np.float64], surface: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Area-weighted outward unit normals (n, 3) at the surface vertices of the (deformed) surface."""
    corners = nodes[surface]
    area_normals = 0.5 * np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros_like(nodes)
    for k in range(3):
        np.add.at(normals, surface[:, k], area_normals)
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    unit_normals: npt.NDArray[np.float64] = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    return unit_normals


def place_fingers(
    solid: RestingSolid,
    rest: SolidState,
    finger_nodes: tuple[int, int],
    radius: float,
    points: npt.NDArray[np.float64] | None = None,
) -> npt.NDArray[np.float64]:
    """Tip centres (2, 3) on the rested solid, touching it from outside: at its surface points
    nearest to `points` (2, 3), m, along the surface normal there (`_touching_center`), or without
    `points` at the `finger_nodes` along the vertex normals."""
    deformed = solid.mesh.nodes + rest.displacements
    normals = surface_vertex_normals(deformed, solid.mesh.surface)
    if points is None:
        centers = np.array([deformed[node] + radius * normals[node] for node in finger_nodes])
    else:
        centers = np.array([_touching_center(deformed, solid.mesh.surface, normals, point, radius) for point in points])
    surface = solid.mesh.surface_nodes
    size = float(np.ptp(solid.mesh.nodes, axis=0).max())
    for name, node, center in zip(BODY_NAMES, finger_nodes, centers):
        gaps = np.linalg.norm(deformed[surface] - center, axis=1) - radius
        inside = surface[(gaps < -1e-9 * size) & (surface != node)]
        if len(inside):
            raise ValueError(
                f"fingers.{name}: a tip of radius {radius} m at node {node} would overlap surface node {int(inside[0])}; "
                "use a smaller tip_radius"
            )
    return centers


def _touching_center(
    nodes: npt.NDArray[np.float64],
    surface: npt.NDArray[np.int64],
    normals: npt.NDArray[np.float64],
    point: npt.NDArray[np.float64],
    radius: float,
) -> npt.NDArray[np.float64]:
    """The centre (3,) of a sphere of `radius` that touches the triangulated surface (nodes (n, 3),
    triangles (f, 3), vertex normals (n, 3)) without overlapping it, on the line through the surface
    point q nearest to `point` along the surface normal there (the vertex normals interpolated at q:
    the smooth surface's normal to second order in the spacing, where a triangle's own normal is off
    by up to a spacing over the radius of curvature)."""
    q, triangle = closest_surface_point(nodes, surface, point)
    corners = surface[triangle]
    ab, ac, aq = nodes[corners[1]] - nodes[corners[0]], nodes[corners[2]] - nodes[corners[0]], q - nodes[corners[0]]
    gram = np.array([[ab @ ab, ab @ ac], [ab @ ac, ac @ ac]])
    v, w = np.linalg.solve(gram, [aq @ ab, aq @ ac])  # barycentric coordinates of q
    normal = (1 - v - w) * normals[corners[0]] + v * normals[corners[1]] + w * normals[corners[2]]
    normal /= np.linalg.norm(normal)
    # Out along the normal until the sphere no longer overlaps the faceted surface (its distance to it is the radius).
    low, high = radius, 2.0 * radius
    for _ in range(60):
        middle = 0.5 * (low + high)
        if distance_to_surface(nodes, surface, q + middle * normal) < radius:
            low = middle
        else:
            high = middle
    center: npt.NDArray[np.float64] = q + high * normal
    return center


def grasp_problem(solid: RestingSolid, parameters: PickupParameters) -> SolidProblem:
    bodies = (
        Body("F1", HemisphericalTip(parameters.tip_radius), parameters.mu_finger),
        Body("F2", HemisphericalTip(parameters.tip_radius), parameters.mu_finger),
        table_body(parameters.mu_table),
    )
    return SolidProblem(solid.reduction, solid.mesh.surface_nodes, bodies, solid.load)


def lift_test(
    problem: SolidProblem,
    state: SolidState,
    eta: float,
    areas: npt.NDArray[np.float64],
    criterion: LiftCriterion = "area",
    max_rounds: int | None = None,
) -> LiftTest:
    """§5.4.3: remove the plane, hold the finger contacts where they are, and count sliding finger contacts.

    problem: the grasp problem (bodies F1, F2, table); state: a configuration of it. Finger
    contacts that would pull are released one at a time, the most tensile first, until every one
    pushes (each release updates the held solution, `HeldContacts.release`); then the free nodes
    that penetrate a fingertip are added on its surface, and both steps repeat until neither
    changes anything. The contacts whose force is inward but outside the cone (μ_F) are then the
    sliding set P; the test passes when the sliding fraction (by `criterion`: of the contact
    area, with `areas` (n,) the nodes' tributary areas, m²; or of the count, |P|/|C|) is < η.
    A force is outside its cone when |f_t| > μ f_n (1 + CONE_TOLERANCE): a contact on the cone
    to round-off (as a node the engine slides) is not counted as sliding by one ULP.
    """
    fingers = SolidProblem(problem.reduction, problem.candidates, problem.bodies[:2], problem.load)
    keep = state.body != TABLE
    current = replace(
        state,
        centers=state.centers[:2],
        nodes=state.nodes[keep],
        body=state.body[keep],
        slip_dofs=np.zeros(int(keep.sum()), dtype=np.int64),
        slip_basis=np.zeros((int(keep.sum()), 2, 3)),
        relative=state.relative[keep],
        forces=state.forces[keep],
        load_factor=1.0,
    )
    size = float(np.ptp(problem.rest, axis=0).max())
    rounds = max_rounds or 4 * len(problem.candidates)
    held = None
    for _ in range(rounds):
        try:
            if held is None:
                if len(current.nodes) < 3:
                    return LiftTest(
                        state.parameter,
                        len(current.nodes),
                        0,
                        False,
                        "fewer than three finger contacts",
                        tuple(current.nodes.tolist()),
                        criterion=criterion,
                    )
                held = HeldContacts(fingers, current)
            normal_forces = np.einsum("ij,ij->i", held.forces, held.normals)
            if np.min(normal_forces) < 0:
                drop = int(np.argmin(normal_forces))
                if len(held.nodes) <= 3:
                    left = tuple(np.delete(held.nodes, drop).tolist())
                    return LiftTest(state.parameter, len(left), 0, False, "fewer than three finger contacts", left, criterion=criterion)
                held.release(int(held.nodes[drop]))
                continue
            free_nodes, free_points = held.free_points()
        except ValueError as error:
            holding = current.nodes if held is None else held.nodes
            return LiftTest(
                state.parameter, len(holding), 0, False, f"underconstrained: {error}", tuple(holding.tolist()), criterion=criterion
            )
        added = []
        for k, body in enumerate(fingers.bodies):
            gaps = body.shape.gap(free_points - current.centers[k])
            for q in np.flatnonzero(gaps < -1e-9 * size):
                added.append((float(gaps[q]), int(free_nodes[q]), k, free_points[q]))
        if added:
            seen = set()
            nodes, body_ids, relative = list(held.nodes), list(current.body[held.active]), list(held.relative)
            for _, node, k, point in sorted(added):
                if node in seen:
                    continue
                seen.add(node)
                nodes.append(node)
                body_ids.append(k)
                relative.append(fingers.bodies[k].shape.project(point - current.centers[k]))
            current = replace(
                current,
                nodes=np.array(nodes, dtype=np.int64),
                body=np.array(body_ids, dtype=np.int64),
                slip_dofs=np.zeros(len(nodes), dtype=np.int64),
                slip_basis=np.zeros((len(nodes), 2, 3)),
                relative=np.array(relative),
                forces=np.zeros((len(nodes), 3)),
            )
            held = None
            continue
        tangential = np.linalg.norm(held.forces - normal_forces[:, None] * held.normals, axis=1)
        mu = np.array([fingers.bodies[k].mu for k in current.body[held.active]])
        outside = tangential > mu * normal_forces * (1 + CONE_TOLERANCE)
        node_areas = areas[held.nodes]
        test = LiftTest(
            state.parameter,
            len(held.nodes),
            int(outside.sum()),
            False,
            "",
            tuple(held.nodes.tolist()),
            float(node_areas.sum()),
            float(node_areas[outside].sum()),
            criterion,
        )
        passed = test.ratio < eta
        measure = "of the contact area" if criterion == "area" else "of the contacts"
        reason = (
            f"{test.sliding} of {test.contacts} finger contacts outside their cones, {test.ratio:.3g} {measure} "
            f"({'<' if passed else '>='} η = {eta})"
        )
        return replace(test, passed=passed, reason=reason)
    return LiftTest(
        state.parameter, len(current.nodes), 0, False, "finger contacts do not settle", tuple(current.nodes.tolist()), criterion=criterion
    )


def squeeze_state(
    problem: SolidProblem, rest: SolidState, centers: npt.NDArray[np.float64], finger_nodes: tuple[int, int], placement: Placement = "node"
) -> SolidState:
    """The rested solid with both fingertips touching it (all contacts sticking), parameter 0: at
    `finger_nodes` ("node" placement), or between nodes ("surface": no finger contact yet)."""
    table_nodes = rest.nodes.tolist()
    for name, node in zip(BODY_NAMES, finger_nodes):
        if node in table_nodes:
            raise ValueError(f"fingers.{name}: node {node} already touches the table")
    all_centers = np.vstack([centers, rest.centers[:1]])
    tips = [[finger_nodes[0]], [finger_nodes[1]]] if placement == "node" else [[], []]
    return initial_solid_state(problem, all_centers, [*tips, table_nodes], rest.displacements, load_factor=1.0)


def pick_up(
    solid: RestingSolid,
    parameters: PickupParameters,
    progress: Callable[[str, float], None] | None = None,
) -> PickupResult:
    """Algorithm 2 on a rested solid (see the module docstring)."""
    timings: dict[str, float] = {}
    mesh = solid.mesh
    surface = mesh.surface_nodes
    finger_nodes = cast(
        "tuple[int, int]",
        tuple(
            int(surface[np.argmin(np.linalg.norm(mesh.nodes[surface] - np.asarray(point), axis=1))]) for point in parameters.finger_points
        ),
    )
    if finger_nodes[0] == finger_nodes[1]:
        raise ValueError(f"fingers: F1 and F2 snap to the same surface node {finger_nodes[0]}")
    problem = grasp_problem(solid, parameters)
    tic = time.perf_counter()
    closure = pickup_force_closure(mesh, finger_nodes, tuple(solid.table_triangle.tolist()), parameters.mu_finger, parameters.mu_table)
    timings["force_closure"] = time.perf_counter() - tic
    bodies = cast("tuple[Body[ContactShape], Body[ContactShape], Body[ContactShape]]", problem.bodies)  # grasp_problem's F1, F2, table
    result = PickupResult("no_force_closure", "", solid, finger_nodes, closure, bodies, timings=timings)
    if not closure.force_closure:
        return replace(result, reason="p_i, p_j and the table triangle are not force closure on the rigid shape")
    engine: _EngineOptions = dict(step_fraction=parameters.step_fraction, max_events=parameters.max_events)

    tic = time.perf_counter()
    rest = resting_configuration(
        solid, parameters.mu_table, **engine, progress=None if progress is None else (lambda fraction: progress("rest", fraction))
    )
    timings["rest"] = time.perf_counter() - tic
    phases = {"rest": rest}

    tic = time.perf_counter()
    points = None if parameters.placement == "node" else np.asarray(parameters.finger_points, dtype=float)
    centers = place_fingers(solid, rest.state, finger_nodes, parameters.tip_radius, points)
    start = squeeze_state(problem, rest.state, centers, finger_nodes, parameters.placement)
    d1 = np.asarray(parameters.d1, float) / np.linalg.norm(parameters.d1)
    d2 = np.asarray(parameters.d2, float) / np.linalg.norm(parameters.d2)
    velocities = np.vstack([d1, parameters.s * d2, np.zeros(3)])
    if parameters.lift_criterion == "trial":
        return _pick_up_by_trial_lifts(solid, problem, start, velocities, parameters, result, phases, timings, tic, progress)
    tests: list[LiftTest] = []

    def test_after_update(state: SolidState) -> str | None:
        test = lift_test(problem, state, parameters.eta, solid.surface_areas, parameters.lift_criterion)
        tests.append(test)
        log.debug("lift test at ρ = %.6g: %s", state.parameter, test.reason)
        return "lift test passed" if test.passed else None

    if test_after_update(start) is not None:
        squeeze = SolidAdvance(start, (), (start,), ((),), "lift test passed")
    else:
        squeeze = advance_solid(
            problem,
            start,
            parameters.max_depth,
            velocities,
            stop=test_after_update,
            progress=None if progress is None else (lambda fraction: progress("squeeze", fraction)),
            **engine,
        )
    timings["squeeze"] = time.perf_counter() - tic
    phases["squeeze"] = squeeze
    result = replace(result, phases=phases, lift_tests=tuple(tests))
    if squeeze.stopped != "lift test passed":
        reason = squeeze.stopped or f"no lift test passed up to the squeeze limit ρ = {parameters.max_depth} m"
        return replace(result, status="too_deep", reason=reason)
    lift_depth = squeeze.state.parameter

    tic = time.perf_counter()
    lifted = lift_off(problem, squeeze.state, parameters, progress)
    timings["lift"] = time.perf_counter() - tic
    return replace(
        result,
        status=lifted.status,
        reason=lifted.reason,
        phases={**phases, **lifted.phases},
        lift_depth=lift_depth,
        release_height=lifted.release_height,
    )


def _pick_up_by_trial_lifts(
    solid: RestingSolid,
    problem: SolidProblem,
    start: SolidState,
    velocities: npt.NDArray[np.float64],
    parameters: PickupParameters,
    result: PickupResult,
    phases: dict[str, SolidAdvance],
    timings: dict[str, float],
    tic: float,
    progress: Callable[[str, float], None] | None,
) -> PickupResult:
    """Steps 3–5 with the physical lift test ("trial"): a configuration passes when lifting from it
    succeeds (`lift_off` ends "lifted").

    A trial is made at the first configuration update (an event time with at least three finger
    contacts, one on each finger) at least `trial_spacing` deeper than the last trial; the squeeze
    stops at the first that lifts, and the configurations between the last failed trial and it are
    bisected for the first that lifts (taking that once the grasp holds it holds deeper too: more
    squeeze, more friction). Each trial is recorded as a lift test (with the held contacts' area
    measure for reference); the pickup is the squeeze to the first lifting configuration and its lift.
    """
    tests: list[LiftTest] = []
    trials: dict[float, LiftOff] = {}
    spacing = parameters.trial_spacing if parameters.trial_spacing is not None else parameters.max_depth / 25
    last_trial = [-np.inf]

    def holds(frame: SolidState) -> bool:
        return bool(np.sum(frame.body != TABLE) >= 3 and np.any(frame.body == F1) and np.any(frame.body == F2))

    def lifts(frame: SolidState) -> bool:
        try:
            trial = lift_off(problem, frame, parameters)
        except (NonConvergenceError, ContactInvariantError) as error:  # undecided: counted as not lifting, and said so
            trial = LiftOff("slipped", f"the engine could not follow this lift ({error})", {}, None)
        trials[frame.parameter] = trial
        held = lift_test(problem, frame, parameters.eta, solid.surface_areas, "area")
        tests.append(replace(held, passed=trial.status == "lifted", reason=f"trial lift: {trial.reason}", criterion="trial"))
        log.debug("trial lift at ρ = %.6g: %s", frame.parameter, trial.reason)
        return trial.status == "lifted"

    def stop(state: SolidState) -> str | None:
        if not holds(state) or state.parameter < last_trial[0] + spacing:
            return None
        failed_at = last_trial[0]
        last_trial[0] = state.parameter
        if lifts(state):
            last_trial[0] = failed_at
            return "lift test passed"
        return None

    squeeze = advance_solid(
        problem,
        start,
        parameters.max_depth,
        velocities,
        stop=stop,
        step_fraction=parameters.step_fraction,
        max_events=parameters.max_events,
        progress=None if progress is None else (lambda fraction: progress("squeeze", fraction)),
    )
    timings["squeeze"] = time.perf_counter() - tic
    if squeeze.stopped != "lift test passed":
        tests.sort(key=lambda test: test.parameter)
        phases["squeeze"] = squeeze
        reason = squeeze.stopped or f"no trial lift succeeds up to the squeeze limit ρ = {parameters.max_depth} m"
        return replace(result, status="too_deep", reason=reason, phases=phases, lift_tests=tuple(tests))
    frames = squeeze.frames
    between = [k for k, frame in enumerate(frames) if holds(frame) and last_trial[0] < frame.parameter <= squeeze.state.parameter]
    low, high = 0, len(between) - 1  # frames[between[high]] lifts
    while low < high:
        middle = (low + high) // 2
        if lifts(frames[between[middle]]):
            high = middle
        else:
            low = middle + 1
    first = between[high]
    tests.sort(key=lambda test: test.parameter)
    last_event = max((i for indices in squeeze.frame_events[: first + 1] for i in indices), default=-1)
    phases["squeeze"] = SolidAdvance(
        frames[first], squeeze.events[: last_event + 1], frames[: first + 1], squeeze.frame_events[: first + 1], "lift test passed"
    )
    lifted = trials[frames[first].parameter]
    return replace(
        result,
        status=lifted.status,
        reason=lifted.reason,
        phases={**phases, **lifted.phases},
        lift_tests=tuple(tests),
        lift_depth=frames[first].parameter,
        release_height=lifted.release_height,
    )


@dataclass(frozen=True, eq=False)
class LiftOff:
    """Steps 5 of Algorithm 2 from a squeezed state: status ("lifted", "slipped" or "not_released"),
    reason, the phases "lift" (to release) and "carry" (to the lift height) as reached, and the
    lift height at release (m, None if not released)."""

    status: Status
    reason: str
    phases: dict[str, SolidAdvance]
    release_height: float | None


def lift_off(
    problem: SolidProblem,
    squeezed: SolidState,
    parameters: PickupParameters,
    progress: Callable[[str, float], None] | None = None,
) -> LiftOff:
    """Both fingertips translate upward from `squeezed` (parameter: the lift height, from 0); the
    statuses are those of the module docstring."""
    engine: _EngineOptions = dict(step_fraction=parameters.step_fraction, max_events=parameters.max_events)
    up = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])

    def slipped(state: SolidState) -> str | None:
        for body in (F1, F2):
            if state.all_sliding(body):
                return f"slipped: every contact on {BODY_NAMES[body]} slides"
        return None

    def lift_stop(state: SolidState) -> str | None:
        return slipped(state) or (None if np.any(state.body == TABLE) else "released")

    lift = advance_solid(
        problem,
        replace(squeezed, parameter=0.0),
        parameters.lift_height,
        up,
        stop=lift_stop,
        progress=None if progress is None else (lambda fraction: progress("lift", fraction)),
        **engine,
    )
    phases = {"lift": lift}
    if lift.stopped is not None and lift.stopped != "released":
        return LiftOff("slipped", lift.stopped, phases, None)
    if lift.stopped is None:
        return LiftOff("not_released", f"still on the table at lift height {parameters.lift_height} m", phases, None)
    release = lift.state.parameter
    carry = advance_solid(
        problem,
        lift.state,
        parameters.lift_height - release,
        up,
        stop=slipped,
        progress=None if progress is None else (lambda fraction: progress("carry", fraction)),
        **engine,
    )
    phases["carry"] = carry
    if carry.stopped is not None:
        return LiftOff("slipped", f"after release at lift height {release:.6g} m: {carry.stopped}", phases, release)
    if np.any(carry.state.body == TABLE):
        return LiftOff(
            "not_released", f"released at lift height {release:.6g} m, back on the table at {parameters.lift_height} m", phases, release
        )
    return LiftOff("lifted", f"released from the table at lift height {release:.6g} m", phases, release)
