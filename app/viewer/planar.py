"""Scene models of 2D scenarios and their results: the planar mesh extruded to its thickness.

World frame: the object plane is z = 0 .. thickness, +z up; markers, arrows and trajectories lie on the top
face (z = thickness). `solid.py` fills the same `SceneModel` from a tetrahedral mesh.
"""

from __future__ import annotations

from collections.abc import Sequence

from dataclasses import replace

import numpy as np

from app.lazy_result import FrameHead, LazyResult
from app.results import FixedContactsResult, FrictionalFrame, FrictionalResult
from app.scenario import Scenario
from app.viewer.fields import FieldSource
from app.viewer.scene_data import FingerPose, FrameStep, FrameView, LazyFrames, ObjectGeometry, PlotSeries, SceneModel, TipShape, timeline
from app.viewer.shapes import extrude_planar_mesh, half_disc_prism, rotation_about_z_wxyz
from solver.grasp import touching_center
from solver.mesh import Mesh2D

FINGER_ORDER = ("F1", "F2", "A")


def planar_geometry(nodes_m: np.ndarray, triangles: np.ndarray, boundary: np.ndarray, thickness_m: float) -> ObjectGeometry:
    """The extruded sheet: vertex i / n + i is node i on the bottom / top face; markers on the top face."""
    nodes_m = np.asarray(nodes_m, dtype=float)
    boundary = np.asarray(boundary, dtype=np.int64)
    vertices, faces = extrude_planar_mesh(nodes_m, np.asarray(triangles), boundary, thickness_m)
    n = len(nodes_m)
    extent = np.ptp(vertices, axis=0)
    return ObjectGeometry(
        rest_vertices_m=vertices,
        faces=faces,
        vertex_node=np.concatenate([np.arange(n), np.arange(n)]),
        marker_nodes_m=vertices[n:].copy(),
        outward=np.tile(np.array([0.0, 0.0, 1.0], dtype=np.float32), (n, 1)),
        pickable_nodes=boundary,
        edge_nodes=np.stack([boundary, np.roll(boundary, -1)], axis=1),
        size_m=float(np.linalg.norm(extent)),
    )


def sheet_field_source(
    geometry: ObjectGeometry, nodes_m: np.ndarray, triangles: np.ndarray, boundary: np.ndarray, E: float, nu: float, thickness_m: float
) -> FieldSource:
    """What colouring a drawn sheet by a field needs: its triangles, boundary loop and plane-stress material."""
    return FieldSource(
        np.asarray(nodes_m, dtype=float),
        np.asarray(triangles, dtype=np.int64),
        np.asarray(boundary, dtype=np.int64),
        thickness_m,
        E,
        nu,
        geometry.vertex_node,
        geometry.faces,
    )


TIP_PROUD_FRACTION = 0.05
"""A 2D tip stands this fraction of the sheet's thickness proud of both faces: where a magnified sheet overlaps
a tip (Deformation ×), their top and bottom faces are then not coplanar and do not z-fight."""


def planar_tips(radii_m: dict[str, float], thickness_m: float) -> dict[str, TipShape]:
    """Half-disc fingertips of the given radii, as tall as the sheet and `TIP_PROUD_FRACTION` of it more above and below."""
    tips = {}
    proud = TIP_PROUD_FRACTION * thickness_m
    for name, radius in radii_m.items():
        vertices, faces = half_disc_prism(radius, thickness_m + 2 * proud)
        vertices[:, 2] -= proud
        tips[name] = TipShape(vertices_m=vertices, faces=faces, radius_m=radius)
    return tips


def aimed_pose(center_m: np.ndarray, target_m: np.ndarray) -> FingerPose:
    """A tip at `center_m` (2,) with its curved side turned towards `target_m` (2,)."""
    direction = np.asarray(target_m, dtype=float) - np.asarray(center_m, dtype=float)
    return FingerPose(
        position_m=np.array([center_m[0], center_m[1], 0.0]), wxyz=rotation_about_z_wxyz(float(np.arctan2(direction[1], direction[0])))
    )


def model_from_frictional_result(result: FrictionalResult | LazyResult) -> SceneModel:
    """The scene model of a 2D frictional result (`app.frictional.frictional_result`), typed or read frame by
    frame (`app.lazy_result`): the timeline from the frames' heads, each whole frame read when it is shown."""
    source = result if isinstance(result, LazyResult) else LazyResult.of(result)
    head, heads = source.head, source.heads
    assert isinstance(head, FrictionalResult)
    thickness = head.material.thickness
    nodes = np.asarray(head.mesh.nodes, dtype=float)
    geometry = planar_geometry(nodes, np.asarray(head.mesh.triangles), np.asarray(head.mesh.boundary), thickness)
    tips = planar_tips({name: spec.tip_radius for name, spec in head.fingers.items()}, thickness)
    aims = {}
    for name, spec in head.fingers.items():
        first = next((f for f in heads if name in f.bodies), None)
        if first is not None:
            aims[name] = aimed_pose(first.bodies[name].position, nodes[spec.node]).wxyz
    labels, events = timeline(head.events, [(frame.phase, frame.events) for frame in heads])
    trajectories = {
        name: np.column_stack([np.asarray(points, dtype=float).reshape(-1, 2), np.full(len(points), thickness)]).astype(np.float32)
        for name, points in source.trajectories.items()
    }
    steps = tuple(frame_step(frame, aims, label) for frame, label in zip(heads, labels))
    triangles, boundary = np.asarray(head.mesh.triangles, dtype=np.int64), np.asarray(head.mesh.boundary, dtype=np.int64)
    return SceneModel(
        field_source=sheet_field_source(geometry, nodes, triangles, boundary, head.material.E, head.material.nu, thickness),
        geometry=geometry,
        tips=tips,
        frames=LazyFrames(len(steps), lambda k: frame_view(steps[k], source.frame(k), source.fields(k).displacements)),
        events=events,
        trajectories_m=trajectories,
        plots=frictional_plots(head, heads),
        status=head.status,
        reason=head.reason,
        steps=steps,
        largest_force_n=source.largest_contact_force(),
    )


def frame_step(frame: FrameHead, aims: dict[str, np.ndarray], label: str) -> FrameStep:
    """A frame on the timeline: the tips at their centres, turned by `aims` (wxyz)."""
    return FrameStep(
        label=label,
        phase=frame.phase,
        parameter=frame.parameter,
        fingers={name: FingerPose(position_m=np.array([*body.position, 0.0]), wxyz=aims[name]) for name, body in frame.bodies.items()},
        events=tuple(frame.events),
    )


def frame_view(step: FrameStep, frame: FrictionalFrame, displacements_m: np.ndarray) -> FrameView:
    """One whole frame: its step, its displacements (n, 2) and the contacts of all fingers with their forces."""
    contacts = [(name, c) for name, body in frame.bodies.items() for c in body.contacts]
    forces = np.zeros((len(contacts), 3))
    if contacts:
        forces[:, :2] = [c.force for _, c in contacts]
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


def frictional_plots(result: FrictionalResult, frames: Sequence[FrameHead]) -> PlotSeries:
    """Force along each finger's phase translation and accumulated work (the engine's eq. 4.12 work of
    each frame, carried over from phase to phase), against the parameter accumulated over phases; `frames`
    are the result's frames (their heads suffice)."""
    names = list(result.fingers)
    offsets, offset = {}, 0.0
    for phase, summary in result.phases.items():
        offsets[phase] = offset
        offset += summary.parameter_range[1]
    x = np.array([offsets[f.phase] + f.parameter for f in frames])
    along = {name: np.zeros(len(frames)) for name in names}
    work = {name: np.zeros(len(frames)) for name in names}
    carried = {name: 0.0 for name in names}  # work of the finished phases
    for k, frame in enumerate(frames):
        if k > 0 and frames[k - 1].phase != frame.phase:
            carried = {name: work[name][k - 1] for name in names}
        translations = result.phases[frame.phase].translations
        for name in names:
            work[name][k] = carried[name] + frame.work.get(name, 0.0)
            body = frame.bodies.get(name)
            if body is None:
                continue
            translation = np.asarray(translations.get(name, (0.0, 0.0)))
            distance = np.linalg.norm(translation)
            along[name][k] = float(np.asarray(body.force) @ translation / distance) if distance > 0 else 0.0
    return PlotSeries(x=x, force_along_translation_n=along, work_j=work)


def model_from_scenario(scenario: Scenario, mesh: Mesh2D, placements: dict[str, int]) -> SceneModel:
    """A one-frame preview before solving: the undeformed sheet, each tip touching its placement node."""
    thickness = scenario.material.thickness
    geometry = planar_geometry(mesh.nodes, mesh.triangles, mesh.boundary, thickness)
    radii = {name: getattr(scenario.fingers, name).tip_radius for name in FINGER_ORDER if name in placements}
    fingers = {
        name: aimed_pose(touching_center(mesh.nodes, mesh.boundary, node, radii[name]), mesh.nodes[node])
        for name, node in placements.items()
    }
    frame = FrameView.unsolved(mesh.nodes, fingers, placements)
    material = scenario.material
    return SceneModel(
        field_source=sheet_field_source(geometry, mesh.nodes, mesh.triangles, mesh.boundary, material.E, material.nu, thickness),
        geometry=geometry,
        tips=planar_tips(radii, thickness),
        frames=(frame,),
        events=(),
        trajectories_m={},
        plots=None,
        status="not solved",
        reason="press Run",
    )


def live_preview(preview: SceneModel, result: FixedContactsResult) -> SceneModel:
    """The scene of a finger being dragged: `preview` (the scenario's one-frame model at the dragged
    placements; its geometry and tips are kept, so the scene redraws only the frame) with the fixed-contact
    solution there: the optimal resistance's contact forces if A is resisted, else the stable squeeze's
    contact forces per mm of squeeze; each finger's stable (solid line) squeeze direction drawn from its tip
    centre, a fifth of the object's size long."""
    frame = preview.frames[0]
    stable, pure = result.squeeze["stable"], result.squeeze["pure"]
    if result.resistance is not None:
        forces, what = result.resistance.forces, f"resistance to A: work {result.resistance.work:.3g} J"
    else:
        forces = {name: [1e-3 * f for f in force] for name, force in stable.contact_forces_per_rho.items()}
        what = "stable squeeze: contact forces per mm" + ("; A is not resistible" if result.status == "not_resistible" else "")
    vectors = np.zeros((len(frame.contact_finger), 3))
    for k, name in enumerate(frame.contact_finger):
        if name in forces:
            vectors[k, :2] = forces[name]
    length = 0.2 * preview.geometry.size_m
    paths = {}
    for k, name in enumerate(("F1", "F2")):
        pose = frame.fingers.get(name)
        if pose is not None:
            direction = np.array([*stable.direction[2 * k : 2 * k + 2], 0.0])
            paths[name] = np.array([pose.position_m, pose.position_m + length * direction], dtype=np.float32)
    shown = replace(frame, label="live preview (fixed contacts)", phase="preview", contact_forces_n=vectors)
    reason = (
        f"{what}; squeeze energy U/ρ² stable {stable.energy_per_rho2:.4g}, pure {pure.energy_per_rho2:.4g} J/m² (lines: stable directions)"
    )
    return replace(preview, frames=(shown,), steps=(), trajectories_m=paths, status="live preview", reason=reason, largest_force_n=None)


def model_from_fixed_contacts(result: FixedContactsResult, scenario: Scenario, mesh: Mesh2D, placements: dict[str, int]) -> SceneModel:
    """Fixed point contacts: the undeformed sheet with the optimal resistance forces (if resisted) at the contacts."""
    preview = model_from_scenario(scenario, mesh, placements)
    forces = result.resistance.forces if result.resistance is not None else {}
    frame = preview.frames[0]
    vectors = np.zeros((len(frame.contact_finger), 3))
    for k, name in enumerate(frame.contact_finger):
        if name in forces:
            vectors[k, :2] = forces[name]
    shown = FrameView(
        label="0 · fixed point contacts",
        phase="fixed_contacts",
        parameter=0.0,
        displacements_m=frame.displacements_m,
        fingers=frame.fingers,
        contact_nodes=frame.contact_nodes,
        contact_finger=frame.contact_finger,
        contact_sliding=frame.contact_sliding,
        contact_forces_n=vectors,
    )
    reason = f"work {result.resistance.work:.3g} J" if result.resistance is not None else ""
    return SceneModel(
        field_source=preview.field_source,
        geometry=preview.geometry,
        tips=preview.tips,
        frames=(shown,),
        events=(),
        trajectories_m={},
        plots=None,
        status=result.status,
        reason=reason,
    )
