"""Fields the viewer colours the object by, and their colour map (pure NumPy, no viser).

A field is evaluated per frame from the solver's mesh, material, displacements and contact forces
(`FieldModel.evaluate`), in its display unit (`FieldSpec`): per node, or per element for "von_mises".
`DrawnSurface` carries the values onto the drawn surface's vertices (`ObjectGeometry`), `colormap_rgb` turns
them into colours (viridis; NaN, "no value", in a given colour) and `vertex_coloured_glb` packs the surface
with its colours as a GLB for viser's `add_glb`: viser's `add_mesh_simple` takes one colour per mesh.

Per-element values are drawn with un-shared vertices (every drawn triangle owns its three corners and its
element's colour): on shared vertices the GPU would blend neighbouring elements' colours into a nodal
average, which is what "von_mises_nodal" shows explicitly. Nodal values keep the drawn surface's shared
vertices, so the shading stays smooth.

Contact fields hold NaN at nodes without contact, drawn in the "no value" colour (the plain object colour):
a zero would be drawn as the colour map's low end, like a contact that carries no force.

Units: metres, newtons, pascals in; each field's display unit out (mm, kPa, N).
"""

from __future__ import annotations

import html
import json
import struct
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

from app.viewer.shapes import signed_area, tetrahedra_surface, vertex_normals
from solver.fem import (
    check_material,
    isotropic_elasticity,
    plane_stress_elasticity,
    tetrahedral_strain_operators,
    triangle_strain_operators,
)

Location = Literal["node", "element"]


@dataclass(frozen=True)
class FieldSpec:
    """A field the object can be coloured by.

    Attributes:
        key: its identifier, e.g. "von_mises".
        label: its name for people, e.g. "von Mises stress (per element)".
        unit: the display unit, e.g. "kPa" ("" for "none").
        scale: display units per SI unit (1000 for metres shown in mm, 0.001 for Pa shown in kPa).
        location: "node" (one value per solver node) or "element" (one per triangle or tetrahedron).
    """

    key: str
    label: str
    unit: str
    scale: float
    location: Location = "node"


FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("none", "none", "", 1.0),
    FieldSpec("displacement", "displacement |u|", "mm", 1e3),
    FieldSpec("von_mises", "von Mises stress (per element)", "kPa", 1e-3, "element"),
    FieldSpec("von_mises_nodal", "von Mises stress (nodal average)", "kPa", 1e-3),
    FieldSpec("contact_normal_force", "contact normal force", "N", 1.0),
    FieldSpec("contact_pressure", "contact pressure", "kPa", 1e-3),
)
"""The fields, in the order a menu lists them."""


def field_spec(key: str) -> FieldSpec:
    """The `FIELDS` entry with `key`; ValueError naming the known keys otherwise."""
    for spec in FIELDS:
        if spec.key == key:
            return spec
    raise ValueError(f"unknown field {key!r}: expected one of {', '.join(spec.key for spec in FIELDS)}")


@dataclass(frozen=True, eq=False)
class FieldValues:
    """A field evaluated on one frame: `values` (n_nodes,) or (n_elements,) as `spec.location` says, in
    `spec.unit`; NaN where the field has no value."""

    spec: FieldSpec
    values: np.ndarray


# --------------------------------------------------------------------------- pure field functions
def displacement_magnitude(displacements_m: np.ndarray) -> np.ndarray:
    """(n,) |u| in metres of node displacements (n, 2) or (n, 3)."""
    return np.linalg.norm(np.asarray(displacements_m, dtype=float), axis=1)


def von_mises_plane_stress(stresses_pa: np.ndarray) -> np.ndarray:
    """(t,) von Mises stress, Pa, of plane stresses (t, 3) = (σx, σy, τxy): √(σx² − σxσy + σy² + 3τxy²)."""
    sx, sy, txy = np.asarray(stresses_pa, dtype=float).T
    return np.sqrt(sx**2 - sx * sy + sy**2 + 3.0 * txy**2)


def von_mises_3d(stresses_pa: np.ndarray) -> np.ndarray:
    """(t,) von Mises stress, Pa, of stresses (t, 6) = (σx, σy, σz, τxy, τxz, τyz):
    √(½[(σx − σy)² + (σy − σz)² + (σz − σx)²] + 3(τxy² + τxz² + τyz²))."""
    sx, sy, sz, txy, txz, tyz = np.asarray(stresses_pa, dtype=float).T
    normal = 0.5 * ((sx - sy) ** 2 + (sy - sz) ** 2 + (sz - sx) ** 2)
    return np.sqrt(normal + 3.0 * (txy**2 + txz**2 + tyz**2))


def nodal_average(element_values: np.ndarray, elements: np.ndarray, measures: np.ndarray, n_nodes: int) -> np.ndarray:
    """(n_nodes,) measure-weighted mean of `element_values` (t,) over the elements (t, k) sharing each node;
    `measures` (t,) are the elements' areas or volumes. NaN at nodes in no element."""
    elements = np.asarray(elements, dtype=np.int64)
    weights = np.abs(np.asarray(measures, dtype=float))
    corners = elements.shape[1]
    weighted = np.bincount(elements.ravel(), weights=np.repeat(weights * element_values, corners), minlength=n_nodes)
    total = np.bincount(elements.ravel(), weights=np.repeat(weights, corners), minlength=n_nodes)
    return np.divide(weighted, total, out=np.full(n_nodes, np.nan), where=total > 0)


def triangle_areas(points_m: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(t,) unsigned areas, m², of triangles (t, 3) over points (n, 2) or (n, 3)."""
    points = np.asarray(points_m, dtype=float)
    if points.shape[1] == 2:
        points = np.pad(points, ((0, 0), (0, 1)))
    a, b, c = (points[np.asarray(triangles, dtype=np.int64)[:, k]] for k in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def boundary_tributary_lengths(nodes_m: np.ndarray, boundary: np.ndarray) -> np.ndarray:
    """(n,) metres: half of each boundary edge goes to each of its two nodes (the closed loop `boundary`
    (b,) over nodes (n, 2)); 0 at interior nodes. Sums to the perimeter."""
    loop = np.asarray(boundary, dtype=np.int64)
    lengths = np.linalg.norm(nodes_m[np.roll(loop, -1)] - nodes_m[loop], axis=1)
    return np.bincount(np.concatenate([loop, np.roll(loop, -1)]), weights=np.tile(0.5 * lengths, 2), minlength=len(nodes_m))


def surface_tributary_areas(nodes_m: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """(n,) m²: a third of each surface triangle (f, 3) goes to each of its vertices; 0 at interior nodes.
    Sums to the surface area."""
    surface = np.asarray(surface, dtype=np.int64)
    thirds = triangle_areas(nodes_m, surface) / 3.0
    return np.bincount(surface.ravel(), weights=np.repeat(thirds, 3), minlength=len(nodes_m))


def boundary_outward_normals(nodes_m: np.ndarray, boundary: np.ndarray) -> np.ndarray:
    """(n, 3) unit in-plane outward normals (z = 0) at the nodes of the boundary loop (b,) of a planar
    mesh (n, 2), either direction: the sum of the two adjacent edges' outward normals, each as long as
    its edge; zero rows inside."""
    loop = np.asarray(boundary, dtype=np.int64)
    if signed_area(nodes_m[loop]) < 0:
        loop = loop[::-1]
    edges = nodes_m[np.roll(loop, -1)] - nodes_m[loop]
    edge_normals = np.column_stack([edges[:, 1], -edges[:, 0], np.zeros(len(loop))])  # right of a counter-clockwise loop
    normals = np.zeros((len(nodes_m), 3))
    np.add.at(normals, loop, edge_normals)
    np.add.at(normals, np.roll(loop, -1), edge_normals)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def contact_normal_forces(n_nodes: int, contact_nodes: np.ndarray, contact_forces_n: np.ndarray, contact_normals: np.ndarray) -> np.ndarray:
    """(n_nodes,) newtons: the compressive normal force −f·n̂ at each contact node (positive when the force
    on the object `contact_forces_n` (N, 2|3) pushes against the outward unit normal `contact_normals`
    (N, 2|3)), summed over the contacts at a node; NaN at nodes without contact."""
    nodes = np.asarray(contact_nodes, dtype=np.int64)
    forces, normals = (_as_3d(np.asarray(v, dtype=float)) for v in (contact_forces_n, contact_normals))
    result = np.full(n_nodes, np.nan)
    result[nodes] = 0.0
    np.add.at(result, nodes, -np.einsum("ij,ij->i", forces, normals))
    return result


def contact_pressures(normal_forces_n: np.ndarray, tributary_areas_m2: np.ndarray) -> np.ndarray:
    """(n,) Pa: the nodal normal force (n,) N over the node's tributary area (n,) m²; NaN where either
    has none (no contact, or a node off the surface)."""
    areas = np.asarray(tributary_areas_m2, dtype=float)
    forces = np.asarray(normal_forces_n, dtype=float)
    return np.divide(forces, areas, out=np.full(len(areas), np.nan), where=areas > 0)


def _as_3d(vectors: np.ndarray) -> np.ndarray:
    return np.pad(vectors, ((0, 0), (0, 3 - vectors.shape[1])))


# --------------------------------------------------------------------------- the object, per timeline
@dataclass(frozen=True, eq=False)
class FieldModel:
    """What the fields need of the object, fixed over a timeline: built once per mesh (`planar`, `solid`).

    Attributes:
        nodes_m: (n, 2) or (n, 3) undeformed node positions, metres.
        elements: (t, 3) triangles or (t, 4) positively oriented tetrahedra.
        stress_operators: (t, 3, 6) or (t, 6, 12) D·B, Hooke's law times the strain-displacement matrix
            (`solver.fem`): element stresses, Pa, from the element's node-major displacements, m. Built once:
            `solver.fem.tetrahedral_stresses` rebuilds B per call, ten times the cost of applying it.
        element_measures: (t,) triangle areas (m²) or tetrahedron volumes (m³), the nodal average's weights.
        tributary_areas_m2: (n,) contact area behind each node: tributary boundary length × thickness of a
            sheet, a third of the adjacent surface triangles of a solid; 0 inside.
        outward_normals: (n, 3) unit outward surface normals of the undeformed object (in-plane, z = 0, for
            a sheet's boundary); zero inside. The contact fields' default normals (small deformations).
    """

    nodes_m: np.ndarray
    elements: np.ndarray
    stress_operators: np.ndarray
    element_measures: np.ndarray
    tributary_areas_m2: np.ndarray
    outward_normals: np.ndarray

    @classmethod
    def planar(
        cls,
        nodes_m: np.ndarray,
        triangles: np.ndarray,
        boundary: np.ndarray,
        thickness_m: float,
        youngs_modulus_pa: float,
        poisson_ratio: float,
    ) -> FieldModel:
        """A sheet: nodes (n, 2), counter-clockwise triangles (t, 3), the boundary loop (b,), its thickness (m)."""
        check_material(youngs_modulus_pa, poisson_ratio, thickness_m)
        nodes = np.asarray(nodes_m, dtype=float)
        triangles = np.asarray(triangles, dtype=np.int64)
        strain_operators, _ = triangle_strain_operators(nodes, triangles)
        return cls(
            nodes_m=nodes,
            elements=triangles,
            stress_operators=np.einsum("kl,elj->ekj", plane_stress_elasticity(youngs_modulus_pa, poisson_ratio), strain_operators),
            element_measures=triangle_areas(nodes, triangles),
            tributary_areas_m2=thickness_m * boundary_tributary_lengths(nodes, boundary),
            outward_normals=boundary_outward_normals(nodes, boundary),
        )

    @classmethod
    def solid(cls, nodes_m: np.ndarray, tets: np.ndarray, youngs_modulus_pa: float, poisson_ratio: float) -> FieldModel:
        """A solid: nodes (n, 3), positively oriented tetrahedra (t, 4); its surface their boundary faces."""
        nodes = np.asarray(nodes_m, dtype=float)
        tets = np.asarray(tets, dtype=np.int64)
        surface = tetrahedra_surface(tets, nodes)
        strain_operators, volumes = tetrahedral_strain_operators(nodes, tets)
        return cls(
            nodes_m=nodes,
            elements=tets,
            stress_operators=np.einsum("kl,elj->ekj", isotropic_elasticity(youngs_modulus_pa, poisson_ratio), strain_operators),
            element_measures=np.abs(volumes),
            tributary_areas_m2=surface_tributary_areas(nodes, surface),
            outward_normals=vertex_normals(surface, nodes),
        )

    @property
    def dimension(self) -> int:
        return int(self.nodes_m.shape[1])

    @property
    def n_nodes(self) -> int:
        return len(self.nodes_m)

    def stresses_pa(self, displacements_m: np.ndarray) -> np.ndarray:
        """(t, 3) plane stresses (σx, σy, τxy) or (t, 6) stresses (σx, σy, σz, τxy, τxz, τyz) of each element,
        Pa, under node displacements (n, 2|3) m."""
        element_displacements = np.asarray(displacements_m, dtype=float)[self.elements].reshape(len(self.elements), -1)
        return np.einsum("eij,ej->ei", self.stress_operators, element_displacements)

    def von_mises_pa(self, displacements_m: np.ndarray) -> np.ndarray:
        """(t,) von Mises stress of each element, Pa, under node displacements (n, 2|3) m."""
        stresses = self.stresses_pa(displacements_m)
        return von_mises_plane_stress(stresses) if self.dimension == 2 else von_mises_3d(stresses)

    def evaluate(
        self,
        key: str,
        displacements_m: np.ndarray,
        contact_nodes: np.ndarray,
        contact_forces_n: np.ndarray,
        contact_normals: np.ndarray | None = None,
    ) -> FieldValues:
        """Field `key` on one frame, in its display unit.

        Args:
            key: a `FIELDS` key.
            displacements_m: (n, 2|3) node displacements, m.
            contact_nodes: (N,) node ids in contact (a node may appear more than once: its forces add).
            contact_forces_n: (N, 3) force on the object at each contact, N.
            contact_normals: (N, 3) outward unit normals there; default `outward_normals[contact_nodes]`.

        Returns:
            per node (n,), or per element (t,) for "von_mises"; NaN where there is no value ("none":
            everywhere; contact fields: off the contacts).
        """
        spec = field_spec(key)
        nodes = np.asarray(contact_nodes, dtype=np.int64)
        normals = self.outward_normals[nodes] if contact_normals is None else contact_normals
        if key == "none":
            values = np.full(self.n_nodes, np.nan)
        elif key == "displacement":
            values = displacement_magnitude(displacements_m)
        elif key == "von_mises":
            values = self.von_mises_pa(displacements_m)
        elif key == "von_mises_nodal":
            values = nodal_average(self.von_mises_pa(displacements_m), self.elements, self.element_measures, self.n_nodes)
        elif key == "contact_normal_force":
            values = contact_normal_forces(self.n_nodes, nodes, contact_forces_n, normals)
        else:
            values = contact_pressures(contact_normal_forces(self.n_nodes, nodes, contact_forces_n, normals), self.tributary_areas_m2)
        return FieldValues(spec, spec.scale * values)


@dataclass(frozen=True, eq=False)
class FieldSource:
    """What colouring a scene by a field needs of its object: the solver's mesh and material. The
    `FieldModel` and the `DrawnSurface` are built the first time a field is asked for (not when a scene
    loads: a 20k-node solid's stress operators take a fraction of a second and tens of MB).

    Attributes:
        nodes_m: (n, 2|3) undeformed solver nodes; elements: (t, 3) triangles or (t, 4) tetrahedra.
        boundary: (b,) a sheet's boundary loop (None for a solid); thickness_m: a sheet's thickness (None for a solid).
        youngs_modulus_pa, poisson_ratio: the material.
        vertex_node, faces: the drawn surface (`ObjectGeometry.vertex_node`, `.faces`).
    """

    nodes_m: np.ndarray
    elements: np.ndarray
    boundary: np.ndarray | None
    thickness_m: float | None
    youngs_modulus_pa: float
    poisson_ratio: float
    vertex_node: np.ndarray
    faces: np.ndarray

    @cached_property
    def model(self) -> FieldModel:
        if self.boundary is not None and self.thickness_m is not None:
            return FieldModel.planar(
                self.nodes_m, self.elements, self.boundary, self.thickness_m, self.youngs_modulus_pa, self.poisson_ratio
            )
        return FieldModel.solid(self.nodes_m, self.elements, self.youngs_modulus_pa, self.poisson_ratio)

    @cached_property
    def surface(self) -> DrawnSurface:
        return DrawnSurface.of(self.vertex_node, self.faces, self.elements)


# --------------------------------------------------------------------------- onto the drawn surface
@dataclass(frozen=True, eq=False)
class VertexLayout:
    """A drawn surface laid out for per-vertex colours: vertex k is drawn vertex `vertex_index[k]`
    (index into `ObjectGeometry.surface_vertices_m(...)`), `faces` (F, 3) index these vertices, `values`
    (k,) the field at each, in its display unit."""

    vertex_index: np.ndarray
    faces: np.ndarray
    values: np.ndarray


@dataclass(frozen=True, eq=False)
class DrawnSurface:
    """The drawn surface (`ObjectGeometry.vertex_node`, `.faces`) and the solver element behind each face.

    Attributes:
        vertex_node: (V,) solver node of each drawn vertex.
        faces: (F, 3) drawn triangles over the V vertices.
        face_element: (F,) element each drawn triangle lies on: a sheet's top and bottom triangles are its
            triangles, a side wall its boundary edge's triangle; a solid's surface triangle is a tetrahedron's face.
    """

    vertex_node: np.ndarray
    faces: np.ndarray
    face_element: np.ndarray

    @classmethod
    def of(cls, vertex_node: np.ndarray, faces: np.ndarray, elements: np.ndarray) -> DrawnSurface:
        """The drawn surface `faces` (F, 3) over vertices of nodes `vertex_node` (V,), on `elements` (t, 3|4)."""
        vertex_node = np.asarray(vertex_node, dtype=np.int64)
        faces = np.asarray(faces, dtype=np.int64)
        return cls(vertex_node, faces, face_elements(vertex_node[faces], np.asarray(elements, dtype=np.int64)))

    def layout(self, field: FieldValues) -> VertexLayout:
        """Nodal values on the shared drawn vertices; element values on un-shared corners (3 per face), so
        that each drawn triangle shows its element's value unblended."""
        if field.spec.location == "node":
            return VertexLayout(np.arange(len(self.vertex_node)), self.faces, field.values[self.vertex_node])
        corners = self.faces.ravel()
        return VertexLayout(corners, np.arange(len(corners)).reshape(-1, 3), np.repeat(field.values[self.face_element], 3))


def face_elements(face_nodes: np.ndarray, elements: np.ndarray) -> np.ndarray:
    """(F,) the element (t, 3|4) holding all distinct nodes of each drawn face (F, 3): a triangle of the
    elements' faces, or an edge of them when the face spans two nodes (a sheet's side wall). ValueError when
    a face lies on no element."""
    n = int(max(face_nodes.max(initial=0), elements.max(initial=0))) + 1
    corners = elements.shape[1]
    subsets = [(0, 1), (1, 2), (0, 2), (0, 1, 2)] if corners == 3 else [(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)]
    element_keys = np.concatenate([_simplex_keys(elements[:, list(s)], n) for s in subsets])
    owners = np.tile(np.arange(len(elements)), len(subsets))
    order = np.argsort(element_keys, kind="stable")
    element_keys, owners = element_keys[order], owners[order]
    keys = _simplex_keys(face_nodes, n)
    found = np.minimum(np.searchsorted(element_keys, keys), len(element_keys) - 1)
    missing = element_keys[found] != keys
    if np.any(missing):
        raise ValueError(f"faces: face {int(np.flatnonzero(missing)[0])} lies on no element")
    return owners[found]


def _simplex_keys(simplices: np.ndarray, n: int) -> np.ndarray:
    """(m,) one int64 per set of distinct nodes of each row of simplices (m, 2|3): an edge (a, b) keys like (a, b, b)."""
    if n >= 2**21:
        raise ValueError(f"{n} nodes: keys of node triples need fewer than 2**21")
    s = np.sort(simplices, axis=1)
    low, middle, high = s[:, 0], s[:, s.shape[1] // 2], s[:, -1]
    middle = np.where(middle == low, high, middle)
    return (low << 42) | (middle << 21) | high


# --------------------------------------------------------------------------- colour map
VIRIDIS_RGB = np.array(
    [
        (0.267004, 0.004874, 0.329415),
        (0.277226, 0.051694, 0.376952),
        (0.282476, 0.097322, 0.419512),
        (0.282707, 0.139311, 0.456198),
        (0.278091, 0.179895, 0.486378),
        (0.269135, 0.219428, 0.509891),
        (0.256727, 0.257753, 0.527184),
        (0.242024, 0.294643, 0.539209),
        (0.226238, 0.329990, 0.547163),
        (0.210442, 0.363857, 0.552221),
        (0.195406, 0.396437, 0.555351),
        (0.181469, 0.428018, 0.557198),
        (0.168567, 0.458906, 0.558067),
        (0.156364, 0.489386, 0.557941),
        (0.144531, 0.519687, 0.556527),
        (0.133240, 0.549960, 0.553339),
        (0.123824, 0.580261, 0.547771),
        (0.119437, 0.610548, 0.539181),
        (0.124880, 0.640696, 0.526955),
        (0.144265, 0.670502, 0.510553),
        (0.178260, 0.699707, 0.489565),
        (0.224778, 0.728016, 0.463676),
        (0.281241, 0.755099, 0.432683),
        (0.345678, 0.780606, 0.396463),
        (0.416685, 0.804187, 0.355022),
        (0.493212, 0.825508, 0.308486),
        (0.574264, 0.844290, 0.257249),
        (0.658650, 0.860391, 0.202425),
        (0.744774, 0.873934, 0.147518),
        (0.830605, 0.885438, 0.104259),
        (0.914000, 0.895812, 0.100132),
        (0.993248, 0.906157, 0.143936),
    ]
)
"""(32, 3) sRGB in [0, 1]: matplotlib's viridis (CC0; van der Walt and Smith) at 32 equally spaced positions;
linear interpolation between them stays within 1.8/255 of its 256-entry table."""


def colormap_rgb(values: np.ndarray, low: float, high: float, *, no_value_rgb: tuple[int, int, int]) -> np.ndarray:
    """(k, 3) uint8 sRGB viridis colours of `values` (k,) on [low, high]: low dark blue, high yellow, values
    outside clamped to the ends, NaN in `no_value_rgb`."""
    if not high > low:
        raise ValueError(f"colour range: high ({high}) must exceed low ({low}); see field_range")
    values = np.asarray(values, dtype=float)
    missing = np.isnan(values)
    position = np.clip((np.where(missing, low, values) - low) / (high - low), 0.0, 1.0)
    stops = np.linspace(0.0, 1.0, len(VIRIDIS_RGB))
    rgb = np.column_stack([np.interp(position, stops, VIRIDIS_RGB[:, k]) for k in range(3)])
    colours = np.round(255.0 * rgb).astype(np.uint8)
    colours[missing] = no_value_rgb
    return colours


def field_range(values: np.ndarray) -> tuple[float, float]:
    """(low, high) of the finite `values` (NaN and inf ignored), never empty: a constant c spans c ± |c|/2
    (c shows in the map's middle colour), a constant 0 (or no finite value) spans 0 to 1."""
    values = np.asarray(values, dtype=float)
    finite = values[np.isfinite(values)]
    if len(finite) == 0:
        return 0.0, 1.0
    low, high = float(finite.min()), float(finite.max())
    if high > low:
        return low, high
    if low == 0.0:
        return 0.0, 1.0
    return low - 0.5 * abs(low), high + 0.5 * abs(high)


def tick_labels(low: float, high: float, count: int) -> list[str]:
    """`count` (≥ 2) equally spaced values from low to high, all with the fewest decimals (0–12) that put
    each within 5% of a step of its value."""
    values = np.linspace(low, high, count)
    step = (high - low) / (count - 1)
    decimals = next((d for d in range(13) if np.all(np.abs(np.round(values, d) - values) <= 0.05 * step)), 12)
    return [f"{value + 0.0:.{decimals}f}" for value in np.round(values, decimals)]  # + 0.0: no "-0"


def colour_bar_html(low: float, high: float, label: str, unit: str, ticks: int = 5) -> str:
    """An HTML colour bar for viser's `gui.add_html`: the label and unit, the viridis gradient of
    `colormap_rgb` from low (left) to high (right), and `ticks` (≥ 2) tick labels."""
    stops = ", ".join(
        f"rgb({r}, {g}, {b}) {100 * k / (len(VIRIDIS_RGB) - 1):.1f}%" for k, (r, g, b) in enumerate(np.round(255 * VIRIDIS_RGB).astype(int))
    )
    title = html.escape(f"{label} ({unit})" if unit else label)
    labels = []
    for k, text in enumerate(tick_labels(low, high, ticks)):
        position = 100 * k / (ticks - 1)
        shift = "0" if k == 0 else "-100%" if k == ticks - 1 else "-50%"  # the end labels stay inside the bar's width
        labels.append(
            f'<span style="position: absolute; left: {position:.1f}%; transform: translateX({shift});">{html.escape(text)}</span>'
        )
    return (
        '<div style="font-size: 0.8em; padding: 0 0.5em;">'
        f'<div style="margin-bottom: 0.25em;">{title}</div>'
        f'<div style="height: 0.9em; border-radius: 2px; background: linear-gradient(to right, {stops});"></div>'
        f'<div style="position: relative; height: 1.3em; margin-top: 0.15em;">{"".join(labels)}</div>'
        "</div>"
    )


# --------------------------------------------------------------------------- GLB for viser
def _linear_of_srgb_bytes() -> np.ndarray:
    c = np.arange(256) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


LINEAR_OF_SRGB_BYTE = _linear_of_srgb_bytes()
"""(256,) linear intensity in [0, 1] of each 8-bit sRGB value (the IEC 61966-2-1 transfer function)."""


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """(k, 3) linear RGB in [0, 1] of uint8 sRGB colours (k, 3)."""
    return LINEAR_OF_SRGB_BYTE[np.asarray(rgb, dtype=np.uint8)]


def vertex_coloured_glb(vertices_m: np.ndarray, faces: np.ndarray, rgb: np.ndarray) -> bytes:
    """A binary glTF 2.0 (GLB) of one triangle mesh with a colour per vertex, for viser's `scene.add_glb`.

    Args:
        vertices_m: (k, 3) positions, metres.
        faces: (F, 3) vertex indices, wound outwards.
        rgb: (k, 3) uint8 sRGB colours.

    The colours are stored linear (glTF's COLOR_0 is linear; three.js shows it as given, while a mesh's
    uniform colour is taken as sRGB), so a vertex of colour c looks like `add_mesh_simple(color=c)`. The
    material is non-metallic and fully rough, as viser's standard mesh material; area-weighted vertex normals
    are included (without them three.js shades the mesh flat).
    """
    positions = np.ascontiguousarray(vertices_m, dtype="<f4")
    indices = np.ascontiguousarray(faces, dtype="<u4")
    colours = np.ascontiguousarray(srgb_to_linear(rgb), dtype="<f4")
    corners = positions[indices.astype(np.int64)].astype(float)
    face_normals = np.repeat(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), 3, axis=0)
    normals = np.column_stack([np.bincount(indices.ravel(), weights=face_normals[:, k], minlength=len(positions)) for k in range(3)])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.tile([0.0, 0.0, 1.0], (len(normals), 1)), where=length > 0).astype("<f4")
    blobs = [indices.tobytes(), positions.tobytes(), normals.tobytes(), colours.tobytes()]
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in blobs])]).tolist()
    targets = [34963, 34962, 34962, 34962]  # element array buffer (indices), array buffer (vertex attributes)
    document = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 1, "NORMAL": 2, "COLOR_0": 3}, "indices": 0, "material": 0, "mode": 4}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 1.0}}],
        "buffers": [{"byteLength": offsets[-1]}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": offsets[k], "byteLength": len(blob), "target": target}
            for k, (blob, target) in enumerate(zip(blobs, targets))
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5125, "count": int(indices.size), "type": "SCALAR"},
            {
                "bufferView": 1,
                "componentType": 5126,
                "count": len(positions),
                "type": "VEC3",
                "min": positions.min(axis=0).tolist(),
                "max": positions.max(axis=0).tolist(),
            },
            {"bufferView": 2, "componentType": 5126, "count": len(normals), "type": "VEC3"},
            {"bufferView": 3, "componentType": 5126, "count": len(colours), "type": "VEC3"},
        ],
    }
    text = json.dumps(document, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    binary = b"".join(blobs)  # float32 and uint32 data: every view is 4-byte aligned
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join(
        [
            struct.pack("<4sII", b"glTF", 2, total),
            struct.pack("<I4s", len(text), b"JSON"),
            text,
            struct.pack("<I4s", len(binary), b"BIN\x00"),
            binary,
        ]
    )
