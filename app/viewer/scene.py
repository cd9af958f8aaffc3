"""The 3D scene: viser handles created once per scene model and assigned per frame.

`GraspScene` holds handles only. `load(model)` (re)creates the geometry handles; `show(frame)` writes the
frame's vertices, markers, arrows and tip poses inside one `server.atomic()` block, so a browser applies a
frame change as one batch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from app.viewer.fields import FieldSpec, FieldValues, colormap_rgb, field_range, vertex_coloured_glb
from app.viewer.scene_data import FrameView, SceneModel
from app.viewer.shapes import table_slab

OBJECT_RGB = (205, 200, 185)
EDGE_RGB = (60, 60, 60)
OUTLINE_RGB = (0, 110, 210)
STICK_RGB = (0, 160, 70)
SLIDE_RGB = (225, 30, 60)
FINGER_RGB = {"F1": (70, 120, 230), "F2": (150, 80, 210), "A": (240, 160, 30), "table": (120, 120, 120)}
ARROW_RGB = {"F1": (30, 60, 160), "F2": (90, 40, 140), "A": (170, 100, 0), "table": (60, 60, 60)}
TRAJECTORY_RGB = {"F1": (140, 180, 255), "F2": (205, 160, 245), "A": (255, 205, 120), "table": (190, 190, 190)}
"""Tip paths in light shades and force arrows in dark ones of the body's colour, so the two never look alike."""
TABLE_RGB = (235, 235, 235)
CENTER_OF_MASS_RGB = (20, 20, 20)
MESH_EDGE_RGB = (90, 90, 90)
TIP_OPACITY = 0.55  # tips and the table: translucent meshes (one shader), so markers and arrows behind them show

SurfaceClick = Callable[[viser.SceneNodePointerEvent], None]
GizmoDrag = Callable[[str, viser.TransformControlsEvent], None]


@dataclass(frozen=True)
class ViewOptions:
    """Display choices that do not change the data: force-arrow scale (× automatic), displacement
    magnification (tips and trajectories move with it), the undeformed outline, the placement gizmos,
    the field the object is coloured by (`fields.FIELDS` key) and the drawn surface's mesh edges."""

    force_scale: float = 1.0
    deformation_scale: float = 1.0
    show_outline: bool = False
    show_gizmos: bool = False
    field: str = "none"
    show_mesh_edges: bool = False


PLAN_FIELD = FieldSpec("plan", "plan quality", "", 1.0)
"""The open plan's quality map as a field: its values and unit come with the plan (`app.plan_view`)."""


@dataclass(frozen=True)
class ShownField:
    """The field the object is coloured by at the shown frame: its spec, the colour range (low, high) and
    the smallest and largest value drawn (None when the frame has none), in the field's display unit."""

    spec: FieldSpec
    low: float
    high: float
    smallest: float | None
    largest: float | None


def surface_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) the distinct edges of triangles (F, 3), as vertex index pairs."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0)


class GraspScene:
    """Owns every scene handle under fixed names (/object, /contacts, /forces, /fingers, /trajectories,
    /placements, /table, /lift); never holds solver state beyond the model it draws."""

    def __init__(self, server: viser.ViserServer, on_surface_click: SurfaceClick, on_gizmo_drag: GizmoDrag) -> None:
        self.server = server
        self._on_surface_click = on_surface_click
        self._on_gizmo_drag = on_gizmo_drag
        self.model: SceneModel | None = None
        self.frame_index = 0
        self.surface: viser.MeshHandle | None = None
        self.edge: viser.LineSegmentsHandle | None = None
        self.reference_positions_m: dict[str, np.ndarray] = {}
        self._trajectory_scale = 1.0
        self.outline: viser.LineSegmentsHandle | None = None
        self.stick: viser.PointCloudHandle | None = None
        self.slide: viser.PointCloudHandle | None = None
        self.forces: viser.ArrowsHandle | None = None
        self.tips: dict[str, viser.MeshHandle] = {}
        self.trajectories: dict[str, viser.LineSegmentsHandle] = {}
        self.table: viser.MeshHandle | None = None
        self.center_of_mass: viser.LineSegmentsHandle | None = None
        self.field_surface: viser.GlbHandle | None = None
        self.mesh_edges: viser.LineSegmentsHandle | None = None
        self._surface_edges = np.zeros((0, 2), dtype=np.int64)
        self.shown_field: ShownField | None = None
        self.plan_scores: FieldValues | None = None  # the open plan's quality map, per node: the field "plan"
        self.plan_markers: viser.PointCloudHandle | None = None
        self.placement_markers: dict[str, viser.PointCloudHandle] = {}
        self.gizmos: dict[str, viser.TransformControlsHandle] = {}

    def load(self, model: SceneModel, options: ViewOptions) -> None:
        """Replace the drawn model (new mesh, tips, trajectories) and show its first frame. A model on the same
        geometry and tips (the live preview of a drag) keeps the object's handles: only the trajectories are
        redrawn."""
        if self.model is not None and model.geometry is self.model.geometry and model.tips.keys() == self.model.tips.keys():
            self._redraw_trajectories(model, options)
            self.model = model
            self.show(0, options)
            return
        scene = self.server.scene
        geometry = model.geometry
        marker_size = max(0.02 * geometry.size_m, 0.6 * geometry.node_spacing_m())
        with self.server.atomic():
            handles = [*self.tips.values(), *self.trajectories.values(), *self.gizmos.values(), *self.placement_markers.values()]
            for handle in [*handles, self.table, self.center_of_mass, self.field_surface]:
                if handle is not None:
                    handle.remove()
            self.tips, self.trajectories, self.gizmos, self.table, self.placement_markers = {}, {}, {}, None, {}
            self.center_of_mass, self.field_surface, self.shown_field = None, None, None
            self.surface = scene.add_mesh_simple(
                "/object/surface",
                geometry.rest_vertices_m,
                geometry.faces,
                color=OBJECT_RGB,
                cast_shadow=False,
                receive_shadow=False,
            )
            self.surface.on_click(self._on_surface_click)
            self.edge = scene.add_line_segments(
                "/object/edge",
                geometry.edge_segments_m(np.zeros((len(geometry.marker_nodes_m), 3))),
                colors=EDGE_RGB,
                thickness=1.5,
                thickness_units="screen",
            )
            self._surface_edges = surface_edges(geometry.faces)
            self.mesh_edges = scene.add_line_segments(
                "/object/mesh_edges",
                geometry.rest_vertices_m[self._surface_edges],
                colors=MESH_EDGE_RGB,
                thickness=1.0,
                thickness_units="screen",
                visible=options.show_mesh_edges,
            )
            self.outline = scene.add_line_segments(
                "/object/outline",
                geometry.edge_segments_m(np.zeros((len(geometry.marker_nodes_m), 3))),
                colors=OUTLINE_RGB,
                thickness=2.0,
                thickness_units="screen",
                visible=options.show_outline,
            )
            empty = np.zeros((0, 3), dtype=np.float32)
            self.stick = scene.add_point_cloud(
                "/contacts/stick", empty, colors=STICK_RGB, point_size=marker_size, point_shape="circle", precision="float32"
            )
            self.plan_markers = scene.add_point_cloud(
                "/plan/quality",
                empty,
                colors=(0, 0, 0),
                point_size=0.8 * marker_size,
                point_shape="square",
                precision="float32",
                visible=False,
            )
            self.slide = scene.add_point_cloud(
                "/contacts/slide", empty, colors=SLIDE_RGB, point_size=marker_size, point_shape="diamond", precision="float32"
            )
            shaft = 0.004 * geometry.size_m
            self.forces = scene.add_arrows(
                "/forces",
                np.zeros((0, 2, 3), dtype=np.float32),
                colors=(0, 0, 0),
                shaft_radius=shaft,
                head_radius=2.5 * shaft,
                head_length=6 * shaft,
            )
            self.tips = {
                name: scene.add_mesh_simple(
                    f"/fingers/{name}",
                    tip.vertices_m,
                    tip.faces,
                    color=FINGER_RGB.get(name, FINGER_RGB["table"]),
                    opacity=TIP_OPACITY,
                    cast_shadow=False,
                    receive_shadow=False,
                    visible=False,
                )
                for name, tip in model.tips.items()
            }
            self._redraw_trajectories(model, options)
            if model.table_height_m is not None:
                vertices, faces = table_slab(geometry.rest_vertices_m, model.table_height_m, 3 * geometry.size_m)
                self.table = scene.add_mesh_simple(
                    "/table",
                    vertices,
                    faces,
                    color=TABLE_RGB,
                    opacity=TIP_OPACITY,
                    cast_shadow=False,
                    receive_shadow=False,
                )
            if model.center_of_mass_m is not None and len(model.center_of_mass_m) >= 2:
                path = model.center_of_mass_m.astype(np.float32)
                self.center_of_mass = scene.add_line_segments(
                    "/lift/center_of_mass",
                    np.stack([path[:-1], path[1:]], axis=1),
                    colors=CENTER_OF_MASS_RGB,
                    thickness=2.0,
                    thickness_units="screen",
                )
            self.model = model
            self.show(0, options)
        self.server.flush()

    def show(self, index: int, options: ViewOptions) -> FrameView:
        """Display frame `index` of the loaded model (reading it, for a result: `SceneModel.frames`): every
        handle written inside one atomic block."""
        assert self.model is not None and self.surface is not None
        model = self.model
        frame = model.frames[index]
        geometry = model.geometry
        magnification = options.deformation_scale
        displacements = frame.displacements_m * magnification
        with self.server.atomic():
            vertices = geometry.surface_vertices_m(displacements)
            self.surface.vertices = vertices
            self.edge.points = geometry.edge_segments_m(displacements)
            self.mesh_edges.visible = options.show_mesh_edges
            if options.show_mesh_edges:
                self.mesh_edges.points = vertices[self._surface_edges]
            self._show_field(frame, vertices, displacements, options.field)
            points = (
                geometry.marker_positions_m(frame.contact_nodes, displacements)
                + geometry.standoff_m() * geometry.outward[frame.contact_nodes]
            )
            self.stick.points = points[~frame.contact_sliding]
            self.slide.points = points[frame.contact_sliding]
            scale = model.force_scale_m_per_n * options.force_scale
            loaded = np.linalg.norm(frame.contact_forces_n, axis=1) > 0
            forces = frame.contact_forces_n[loaded].astype(np.float32)
            self.forces.points = np.stack([points[loaded] - scale * forces, points[loaded]], axis=1)
            self.forces.colors = np.array(
                [ARROW_RGB.get(name, (0, 0, 0)) for name, on in zip(frame.contact_finger, loaded) if on],
                dtype=np.uint8,
            ).reshape(-1, 3)
            self.outline.visible = options.show_outline
            for name, tip in self.tips.items():
                pose = frame.fingers.get(name)
                tip.visible = pose is not None
                if pose is not None:
                    reference = self.reference_positions_m[name]
                    tip.position = reference + magnification * (pose.position_m - reference)
                    tip.wxyz = pose.wxyz
            if magnification != self._trajectory_scale:
                for name, handle in self.trajectories.items():
                    handle.points = self._trajectory_segments(name, model.trajectories_m[name], magnification)
                self._trajectory_scale = magnification
            for gizmo in self.gizmos.values():
                gizmo.visible = options.show_gizmos
        self.frame_index = index
        return frame

    def _redraw_trajectories(self, model: SceneModel, options: ViewOptions) -> None:
        """The tip-centre paths of `model` (replacing those drawn), about each tip's first pose."""
        for handle in self.trajectories.values():
            handle.remove()
        self.trajectories = {}
        self.reference_positions_m = {}
        for step in model.steps:
            for name, pose in step.fingers.items():
                self.reference_positions_m.setdefault(name, pose.position_m)
        self._trajectory_scale = options.deformation_scale
        for name, path in model.trajectories_m.items():
            if len(path) >= 2:
                self.trajectories[name] = self.server.scene.add_line_segments(
                    f"/trajectories/{name}",
                    self._trajectory_segments(name, path, options.deformation_scale),
                    colors=TRAJECTORY_RGB.get(name, (0, 0, 0)),
                    thickness=2.0,
                    thickness_units="screen",
                )

    def _show_field(self, frame: FrameView, vertices_m: np.ndarray, shown_displacements_m: np.ndarray, key: str) -> None:
        """Colour the object by field `key` at `frame` (the plain surface when "none" or the model has no
        field source): its values from the frame's true displacements and forces, drawn on the surface as
        shown (`vertices_m`, (V, 3), and `shown_displacements_m`, (n, 2|3): magnified); the range is the
        frame's own (`shown_field`)."""
        assert self.model is not None and self.surface is not None
        source = self.model.field_source
        if key == PLAN_FIELD.key and (self.plan_scores is None or len(self.plan_scores.values) != len(self.model.geometry.marker_nodes_m)):
            key = "none"  # no plan open, or one of another object
        coloured = key != "none" and source is not None
        self.surface.visible = not coloured
        if self.plan_markers is not None:
            self.plan_markers.visible = False
        if not coloured:
            if self.field_surface is not None:
                self.field_surface.visible = False
            self.shown_field = None
            return
        assert source is not None
        if key == PLAN_FIELD.key:
            assert self.plan_scores is not None
            values = self.plan_scores
        else:
            values = source.model.evaluate(key, frame.displacements_m, frame.contact_nodes, frame.contact_forces_n)
        layout = source.surface.layout(values)
        low, high = field_range(layout.values)
        glb = vertex_coloured_glb(
            vertices_m[layout.vertex_index], layout.faces, colormap_rgb(layout.values, low, high, no_value_rgb=OBJECT_RGB)
        )
        if self.field_surface is None:
            self.field_surface = self.server.scene.add_glb("/object/field", glb, cast_shadow=False, receive_shadow=False)
            self.field_surface.on_click(self._on_surface_click)
        else:
            self.field_surface.glb_data = glb
            self.field_surface.visible = True
        if key == PLAN_FIELD.key and self.plan_markers is not None:
            # The quality map lives on the boundary (the candidate nodes): squares in its colours stand off the object
            # there, where the surface's interpolation would fade it into the uncoloured interior.
            rated = np.flatnonzero(np.isfinite(values.values))
            geometry = self.model.geometry
            standing = geometry.marker_positions_m(rated, shown_displacements_m) + 2 * geometry.standoff_m() * geometry.outward[rated]
            self.plan_markers.points = standing.astype(np.float32)
            self.plan_markers.colors = colormap_rgb(values.values[rated], low, high, no_value_rgb=OBJECT_RGB)
            self.plan_markers.visible = True
        finite = layout.values[np.isfinite(layout.values)]
        self.shown_field = ShownField(
            values.spec, low, high, float(finite.min()) if len(finite) else None, float(finite.max()) if len(finite) else None
        )

    def _trajectory_segments(self, name: str, path_m: np.ndarray, magnification: float) -> np.ndarray:
        reference = self.reference_positions_m.get(name, path_m[0])
        scaled = reference + magnification * (path_m - reference)
        scaled[:, 2] = path_m[:, 2]
        return np.stack([scaled[:-1], scaled[1:]], axis=1).astype(np.float32)

    def set_placements(self, positions_m: dict[str, np.ndarray], show_gizmos: bool) -> None:
        """Markers and drag gizmos at the scenario's placement nodes (what editing changes). A marker is a
        one-point cloud of the finger's colour: uniform-colour point clouds share one shader with the contacts."""
        scene = self.server.scene
        size = self.model.geometry.size_m if self.model is not None else 0.1
        with self.server.atomic():
            for name, position in positions_m.items():
                point = np.asarray(position, dtype=np.float32).reshape(1, 3)
                if name in self.placement_markers:
                    self.placement_markers[name].points = point
                else:
                    self.placement_markers[name] = scene.add_point_cloud(
                        f"/placements/{name}",
                        point,
                        colors=FINGER_RGB.get(name, (0, 0, 0)),
                        point_size=0.035 * size,
                        point_shape="circle",
                        precision="float32",
                    )
            for name in set(self.placement_markers) - set(positions_m):
                self.placement_markers.pop(name).remove()
            for name in list(self.gizmos):
                if name not in positions_m:
                    self.gizmos.pop(name).remove()
            for name, position in positions_m.items():
                if name not in self.gizmos:
                    gizmo = scene.add_transform_controls(
                        f"/gizmos/{name}",
                        scale=0.04 * size,
                        disable_rotations=True,
                        active_axes=(True, True, False),
                        position=position,
                        visible=show_gizmos,
                    )
                    gizmo.on_update(lambda event, name=name: self._on_gizmo_drag(name, event))
                    self.gizmos[name] = gizmo
                self.gizmos[name].position = position

    def placement_m(self, name: str) -> np.ndarray:
        """(3,) where the placement marker of finger `name` is drawn."""
        return np.asarray(self.placement_markers[name].points[0])
