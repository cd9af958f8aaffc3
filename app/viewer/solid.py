"""Scene models of 3D pickup scenarios and their results: the surface of a tetrahedral mesh,
hemispherical fingertips and the table plane.

World frame: the solver's (metres, +z up, the table at `table.height`). Table contacts are named "table".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from app.lazy_result import FrameHead, LazyResult
from app.results import PickupFrame, PickupResult
from app.scenario import PickupScenario
from app.viewer.fields import FieldSource
from app.viewer.scene_data import FingerPose, FrameStep, FrameView, LazyFrames, ObjectGeometry, PlotSeries, SceneModel, TipShape, timeline
from app.viewer.shapes import tetrahedra_surface, vertex_normals
from solver.fem import lumped_mass_fractions
from solver.mesh3d import Mesh3D

FEATURE_ANGLE_DEG = 30.0


def solid_geometry(nodes_m: np.ndarray, tetrahedra: np.ndarray) -> ObjectGeometry:
    """The drawn surface of a tetrahedral mesh: one vertex per surface node, feature edges as lines.

    Args:
        nodes_m: (n, 3) node positions, world frame.
        tetrahedra: (t, 4) node indices.
    """
    nodes_m = np.asarray(nodes_m, dtype=float)
    faces_by_node = tetrahedra_surface(tetrahedra, nodes_m)
    surface_nodes, faces = np.unique(faces_by_node, return_inverse=True)
    return ObjectGeometry(
        rest_vertices_m=nodes_m[surface_nodes].astype(np.float32),
        faces=faces.reshape(-1, 3).astype(np.int32),
        vertex_node=surface_nodes,
        marker_nodes_m=nodes_m.astype(np.float32),
        outward=vertex_normals(faces_by_node, nodes_m).astype(np.float32),
        pickable_nodes=surface_nodes,
        edge_nodes=feature_edges(faces_by_node, nodes_m, FEATURE_ANGLE_DEG),
        size_m=float(np.linalg.norm(np.ptp(nodes_m, axis=0))),
    )


def feature_edges(faces: np.ndarray, nodes_m: np.ndarray, angle_deg: float) -> np.ndarray:
    """(m, 2) node pairs of surface edges whose two faces' normals differ by more than angle_deg."""
    a, b, c = nodes_m[faces[:, 0]], nodes_m[faces[:, 1]], nodes_m[faces[:, 2]]
    normals = np.cross(b - a, c - a)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(len(faces)), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    edges, owner = edges[order], owner[order]
    pair = np.flatnonzero(np.all(edges[1:] == edges[:-1], axis=1))
    cosine = np.einsum("ij,ij->i", normals[owner[pair]], normals[owner[pair + 1]])
    return edges[pair[cosine < np.cos(np.radians(angle_deg))]]


def hemisphere_tip(radius_m: float, rings: int = 8, segments: int = 24) -> TipShape:
    """A closed hemisphere z <= 0 of radius_m about the origin (contact side towards local -z), flat cap at z = 0."""
    polar = np.linspace(0.0, np.pi / 2, rings + 1)[1:]
    azimuth = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring_points = np.stack(
        [np.outer(np.sin(polar), np.cos(azimuth)), np.outer(np.sin(polar), np.sin(azimuth)), -np.outer(np.cos(polar), np.ones(segments))],
        axis=-1,
    ).reshape(-1, 3)
    vertices = radius_m * np.vstack([[0.0, 0.0, -1.0], ring_points, [0.0, 0.0, 0.0]])
    pole, centre = 0, len(vertices) - 1

    def ring(r: int, k: int) -> int:
        return 1 + r * segments + k % segments

    faces = [(pole, ring(0, k + 1), ring(0, k)) for k in range(segments)]
    for r in range(rings - 1):
        for k in range(segments):
            faces += [(ring(r, k), ring(r, k + 1), ring(r + 1, k + 1)), (ring(r, k), ring(r + 1, k + 1), ring(r + 1, k))]
    faces += [(centre, ring(rings - 1, k), ring(rings - 1, k + 1)) for k in range(segments)]
    return TipShape(vertices_m=vertices.astype(np.float32), faces=np.array(faces, dtype=np.int32), radius_m=radius_m)


def rotation_z_to_wxyz(direction: np.ndarray) -> np.ndarray:
    """(4,) wxyz quaternion of the shortest rotation taking local +z onto `direction` (3,)."""
    n = np.asarray(direction, dtype=float)
    n = n / np.linalg.norm(n)
    cosine = float(np.clip(n[2], -1.0, 1.0))
    axis = np.cross([0.0, 0.0, 1.0], n)
    if np.linalg.norm(axis) < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0]) if cosine > 0 else np.array([0.0, 1.0, 0.0, 0.0])
    axis /= np.linalg.norm(axis)
    half = 0.5 * np.arccos(cosine)
    return np.array([np.cos(half), *(np.sin(half) * axis)])


def tip_facing(center_m: np.ndarray, target_m: np.ndarray) -> FingerPose:
    """A hemispherical tip centred at `center_m` with its contact side (local -z) turned towards `target_m`."""
    center = np.asarray(center_m, dtype=float)
    away = center - np.asarray(target_m, dtype=float)
    wxyz = rotation_z_to_wxyz(away) if np.linalg.norm(away) > 0 else np.array([1.0, 0.0, 0.0, 0.0])
    return FingerPose(position_m=center, wxyz=wxyz)


def pickup_frame_step(frame: FrameHead, aims: dict[str, np.ndarray], label: str) -> FrameStep:
    """A pickup frame on the timeline: tips are the bodies other than the table, turned by `aims` (wxyz)."""
    return FrameStep(
        label=label,
        phase=frame.phase,
        parameter=frame.parameter,
        fingers={
            name: FingerPose(position_m=np.asarray(body.position, dtype=float), wxyz=aims[name])
            for name, body in frame.bodies.items()
            if name in aims
        },
        events=tuple(frame.events),
    )


def pickup_frame_view(step: FrameStep, frame: PickupFrame, displacements_m: np.ndarray) -> FrameView:
    """One whole pickup frame: its step, its displacements (n, 3) and the contacts of all bodies with their forces."""
    contacts = [(name, c) for name, body in frame.bodies.items() for c in body.contacts]
    forces = np.array([c.force for _, c in contacts], dtype=float).reshape(-1, 3)
    return FrameView(
        label=step.label,
        phase=step.phase,
        parameter=step.parameter,
        displacements_m=displacements_m,
        fingers=step.fingers,
        contact_nodes=np.array([c.node for _, c in contacts], dtype=np.int64),
        contact_finger=tuple(name for name, _ in contacts),
        contact_sliding=np.array([c.mode == "slide" for _, c in contacts], dtype=bool),
        contact_forces_n=forces,
        events=step.events,
    )


def model_from_pickup_result(result: PickupResult | LazyResult) -> SceneModel:
    """The scene model of a 3D pickup result (`app.pickup.pickup_result`), typed or read frame by frame
    (`app.lazy_result`): the turned mesh deformed per frame, hemispherical tips (each facing its finger
    node), the table, contacts of F1, F2 and the table, their 3D forces, the tip trajectories and the
    events; the timeline from the frames' heads, each whole frame read when it is shown."""
    source = result if isinstance(result, LazyResult) else LazyResult.of(result)
    head, heads = source.head, source.heads
    assert isinstance(head, PickupResult)
    nodes = np.asarray(head.mesh.nodes, dtype=float)
    geometry = solid_geometry(nodes, np.asarray(head.mesh.tets, dtype=np.int64))
    tips = {name: hemisphere_tip(spec.tip_radius) for name, spec in head.fingers.items()}
    aims = {}
    for name, spec in head.fingers.items():
        first = next((f for f in heads if name in f.bodies), None)
        if first is not None:
            aims[name] = tip_facing(first.bodies[name].position, nodes[spec.node]).wxyz
    labels, events = timeline(head.events, [(frame.phase, frame.events) for frame in heads])
    steps = tuple(pickup_frame_step(frame, aims, label) for frame, label in zip(heads, labels))
    centres = [getattr(frame, "center_of_mass", None) for frame in heads]
    tets = np.asarray(head.mesh.tets, dtype=np.int64)
    return SceneModel(
        field_source=FieldSource(nodes, tets, None, None, head.material.E, head.material.nu, geometry.vertex_node, geometry.faces),
        geometry=geometry,
        tips=tips,
        frames=LazyFrames(len(steps), lambda k: pickup_frame_view(steps[k], source.frame(k), source.fields(k).displacements)),
        events=events,
        trajectories_m={name: np.asarray(points, dtype=np.float32).reshape(-1, 3) for name, points in source.trajectories.items()},
        plots=pickup_plots(head, heads),
        status=head.status,
        reason=head.reason,
        table_height_m=head.table.height,
        steps=steps,
        largest_force_n=source.largest_contact_force(),
        node_mass_fractions=lumped_mass_fractions(nodes, tets),
        center_of_mass_m=None if any(c is None for c in centres) else np.asarray(centres, dtype=float),
    )


def pickup_plots(result: PickupResult, frames: Sequence[FrameHead]) -> PlotSeries:
    """Per finger: its force on the object along the tip's translation over the frame's phase (N), and the
    work it has done on the object so far (J, trapezoidal sum of force · tip-centre step over the frames the
    finger is present in); against the finger travel accumulated over phases (m). The rest phase's parameter
    is a load factor, not a travel: its frames sit at 0. `frames` are the result's frames (their heads suffice)."""
    names = list(result.fingers)
    offsets, offset = {}, 0.0
    for phase, summary in result.phases.items():
        if phase == "rest":
            continue
        start, end = summary.parameter_range
        offsets[phase] = offset - start
        offset += end - start
    x = np.array([offsets[f.phase] + f.parameter if f.phase in offsets else 0.0 for f in frames])
    along = {name: np.zeros(len(frames)) for name in names}
    work = {name: np.zeros(len(frames)) for name in names}
    for name in names:
        ends: dict[str, list[np.ndarray]] = {}
        for frame in frames:
            if name in frame.bodies:
                ends.setdefault(frame.phase, []).append(np.asarray(frame.bodies[name].position, dtype=float))
        directions = {}
        for phase, positions in ends.items():
            travel = positions[-1] - positions[0]
            distance = np.linalg.norm(travel)
            directions[phase] = travel / distance if distance > 0 else np.zeros(3)
        done, previous = 0.0, None
        for k, frame in enumerate(frames):
            body = frame.bodies.get(name)
            if body is not None:
                force, position = np.asarray(body.force, dtype=float), np.asarray(body.position, dtype=float)
                along[name][k] = float(force @ directions[frame.phase])
                if previous is not None:
                    done += 0.5 * float((force + previous[0]) @ (position - previous[1]))
                previous = (force, position)
            work[name][k] = done
    return PlotSeries(x=x, force_along_translation_n=along, work_j=work)


def model_from_pickup_scenario(scenario: PickupScenario, mesh: Mesh3D, table_height_m: float, placements: dict[str, int]) -> SceneModel:
    """A one-frame preview before solving: the object turned onto the table (`mesh`, as the solve turns it),
    the table, each tip touching its first-contact node from outside (along the node's surface normal), and as
    trajectories the planned squeeze: each tip centre moved by max_depth along d̂1 (F1) and s·d̂2 (F2)."""
    geometry = solid_geometry(mesh.nodes, mesh.tets)
    radius = scenario.fingers.tip_radius
    plan = scenario.pickup
    velocities = {"F1": np.asarray(plan.d1) / np.linalg.norm(plan.d1), "F2": plan.s * np.asarray(plan.d2) / np.linalg.norm(plan.d2)}
    fingers, planned = {}, {}
    for name, node in placements.items():
        fingers[name] = tip_facing(mesh.nodes[node] + radius * geometry.outward[node], mesh.nodes[node])
        start = fingers[name].position_m
        planned[name] = np.array([start, start + plan.max_depth * velocities[name]], dtype=np.float32)
    frame = FrameView.unsolved(mesh.nodes, fingers, placements)
    material = scenario.material
    return SceneModel(
        field_source=FieldSource(mesh.nodes, mesh.tets, None, None, material.E, material.nu, geometry.vertex_node, geometry.faces),
        geometry=geometry,
        tips={name: hemisphere_tip(radius) for name in fingers},
        frames=(frame,),
        events=(),
        trajectories_m=planned,
        plots=None,
        status="not solved",
        reason="press Run",
        table_height_m=table_height_m,
        node_mass_fractions=lumped_mass_fractions(mesh.nodes, mesh.tets),
    )
