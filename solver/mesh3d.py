"""Tetrahedral meshes of solids (thesis §5.2, §5.5).

`Mesh3D` is an immutable record of a conforming mesh of linear tetrahedra with its outward
surface triangulation. Generators: `sphere_mesh` (the §5.5 sphere: `THESIS_SPHERE_RESOLUTION`
gives a mesh of the thesis' size), `ellipsoid_mesh`, `box_mesh` (structured, no mesher),
`mesh_from_surface` for any watertight STL/OBJ/PLY/OFF surface, loaded with trimesh, and the
contact benchmarks' meshes locally refined at one point, `graded_hemisphere_mesh` and
`graded_block_mesh` (Gmsh's own OpenCASCADE geometry with a size field).
Coordinates are metres in the object frame.

Mesher: Gmsh (PyPI wheel `gmsh`, the library `libgmsh` is inside the wheel; GPL-2.0-or-later).
Chosen over TetGen (the `tetgen` wheel, AGPL-3.0) because, measured on the same 328-vertex sphere
surface, TetGen 1.6's quality refinement bounds the radius-edge ratio but leaves slivers (smallest
dihedral angle 2–5° for every -q/-O setting tried) while Gmsh's Delaunay mesher followed by its
Netgen optimiser gives radius-edge ratio ≤ 1.8 and smallest dihedral ≥ 18°; Gmsh also reports
failures as Python exceptions, is actively maintained and its licence is the less restrictive.
Every generated mesh is checked against `QualityBounds` before it is returned.

Gmsh keeps process-wide state: the meshing functions open their own Gmsh model (and initialise
and finalise Gmsh when nobody else has), so they must not run concurrently in one process.
"""

from __future__ import annotations

import ctypes
import io
import logging
import signal
import threading
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, Callable, Iterator

import numpy as np
import numpy.typing as npt

from solver.fem import TET_FACES, tetrahedron_volumes
from solver.mesh import check_simplices

log = logging.getLogger(__name__)

THESIS_SPHERE_RESOLUTION = 328
"""Surface vertices of the thesis' §5.5 sphere mesh (367 vertices, 328 on the surface, 1144 tets)."""

# Pairs of local faces (TET_FACES rows) meeting at each of the six edges of a tetrahedron.
_EDGE_FACE_PAIRS = [(i, j) for i in range(4) for j in range(i + 1, 4)]
_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


@dataclass(frozen=True)
class QualityBounds:
    """Element quality every generated mesh must meet.

    max_radius_edge_ratio: circumradius over shortest edge (regular tetrahedron: √6/4 ≈ 0.61);
        Delaunay refinement's classic criterion, bounded by 2 in Shewchuk's/Si's guarantees.
    min_dihedral_deg: the smallest dihedral angle (regular: 70.5°). A bounded radius-edge ratio
        does not exclude slivers (four nearly coplanar, well-spaced vertices, ratio ≈ 0.7 but
        dihedral angles near 0° and 180°); this bound does.
    """

    max_radius_edge_ratio: float = 2.5
    min_dihedral_deg: float = 8.0


class MeshQualityError(ValueError):
    """The mesher's output violates `QualityBounds` (the input is too thin or too detailed for the size)."""


@dataclass(frozen=True, eq=False)
class Mesh3D:
    """A conforming mesh of linear tetrahedra of a solid.

    Attributes
    ----------
    nodes: (n, 3) float, metres
    tets: (t, 4) int, positively oriented: det[p1 − p0, p2 − p0, p3 − p0] > 0
    surface: (f, 3) int, the boundary triangles, counter-clockwise seen from outside (outward normals)
    """

    nodes: npt.NDArray[np.float64]
    tets: npt.NDArray[np.int64]
    surface: npt.NDArray[np.int64]

    def __post_init__(self) -> None:
        nodes = np.array(self.nodes, dtype=float)
        tets = _as_index_array(self.tets, "tets", 4)
        surface = _as_index_array(self.surface, "surface", 3)
        _validate_mesh(nodes, tets, surface)
        for name, value in (("nodes", nodes), ("tets", tets), ("surface", surface)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def from_tets(cls, nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64]) -> Mesh3D:
        """The mesh of `tets` (t, 4) over `nodes` (n, 3), its surface the tetrahedra's boundary faces."""
        tets = _as_index_array(tets, "tets", 4)
        return cls(nodes=nodes, tets=tets, surface=boundary_faces(tets))

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    @property
    def dimension(self) -> int:
        return 3

    @property
    def surface_nodes(self) -> npt.NDArray[np.int64]:
        """(s,) int, sorted ids of the nodes on the surface."""
        return np.unique(self.surface)

    def tet_volumes(self) -> npt.NDArray[np.float64]:
        """(t,) float, m³: element volumes (positive)."""
        return tetrahedron_volumes(self.nodes, self.tets)

    @property
    def volume(self) -> float:
        """Total volume, m³."""
        return float(self.tet_volumes().sum())

    def center_of_mass(self) -> npt.NDArray[np.float64]:
        """(3,) float, metres: the centroid of the solid (uniform density)."""
        volumes = self.tet_volumes()
        centroids = self.nodes[self.tets].mean(axis=1)
        center: npt.NDArray[np.float64] = volumes @ centroids / volumes.sum()
        return center

    def surface_vertex_areas(self) -> npt.NDArray[np.float64]:
        """(n,) m²: the tributary surface area of each node, a third of every surface triangle at each of its vertices (0 inside)."""
        corners = self.nodes[self.surface]
        areas = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
        result = np.zeros(self.n_nodes)
        for k in range(3):
            np.add.at(result, self.surface[:, k], areas / 3.0)
        return result

    def surface_normals(self) -> npt.NDArray[np.float64]:
        """(f, 3) float: unit outward normals of the surface triangles."""
        p0, p1, p2 = (self.nodes[self.surface[:, k]] for k in range(3))
        normals = np.cross(p1 - p0, p2 - p0)
        unit_normals: npt.NDArray[np.float64] = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        return unit_normals

    def radius_edge_ratios(self) -> npt.NDArray[np.float64]:
        """(t,) float: circumradius over shortest edge of each tetrahedron."""
        return radius_edge_ratios(self.nodes, self.tets)

    def dihedral_angles_deg(self) -> npt.NDArray[np.float64]:
        """(t, 6) float, degrees: the six dihedral angles of each tetrahedron."""
        return dihedral_angles_deg(self.nodes, self.tets)

    def translated(self, offset: npt.NDArray[np.float64]) -> Mesh3D:
        """The same mesh moved by `offset` (3,), metres."""
        return Mesh3D(self.nodes + np.asarray(offset, dtype=float), self.tets, self.surface)


# --------------------------------------------------------------------------- geometry and quality
def distance_to_surface(nodes: npt.NDArray[np.float64], surface: npt.NDArray[np.int64], point: npt.ArrayLike) -> float:
    """Distance (m) from `point` (3,) to a triangulated surface (nodes (n, 3), triangles (f, 3))."""
    closest, _ = closest_surface_point(nodes, surface, point)
    return float(np.linalg.norm(np.asarray(point, dtype=float) - closest))


def closest_surface_point(
    nodes: npt.NDArray[np.float64], surface: npt.NDArray[np.int64], point: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], int]:
    """The point (3,) of a triangulated surface (nodes (n, 3), triangles (f, 3)) nearest to `point`
    (3,), and the index of the triangle it lies on.

    Per triangle: the projection on its plane when it falls inside, else the nearest point of its
    three edges (the closest point of a triangle is on its boundary when the projection is not).
    """
    p = np.asarray(point, dtype=float)
    a, b, c = (nodes[surface[:, k]] for k in range(3))
    ab, ac, ap = b - a, c - a, p - a
    normal = np.cross(ab, ac)
    area2 = np.einsum("ij,ij->i", normal, normal)
    # barycentric coordinates of the projection of p on each triangle's plane
    v = np.einsum("ij,ij->i", np.cross(ap, ac), normal) / area2
    w = np.einsum("ij,ij->i", np.cross(ab, ap), normal) / area2
    inside = (v >= 0) & (w >= 0) & (v + w <= 1)
    candidates = [np.where(inside[:, None], p - (np.einsum("ij,ij->i", ap, normal) / area2)[:, None] * normal, np.inf)]
    for start, end in ((a, b), (b, c), (c, a)):
        edge = end - start
        along = np.clip(np.einsum("ij,ij->i", p - start, edge) / np.einsum("ij,ij->i", edge, edge), 0.0, 1.0)
        candidates.append(start + along[:, None] * edge)
    points = np.stack(candidates)  # (4, f, 3)
    distances = np.linalg.norm(points - p, axis=2)
    which, triangle = np.unravel_index(int(np.argmin(distances)), distances.shape)
    return points[which, triangle].copy(), int(triangle)


def boundary_faces(tets: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Faces (f, 3) used by exactly one tetrahedron, oriented outward (tets positively oriented)."""
    faces = np.asarray(tets)[:, TET_FACES].reshape(-1, 3)
    _, inverse, counts = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True, return_counts=True)
    boundary: npt.NDArray[np.int64] = faces[counts[inverse.ravel()] == 1]
    return boundary


def radius_edge_ratios(nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Circumradius over shortest edge (t,) of tetrahedra (t, 4) over nodes (n, 3).

    The circumcentre c solves 2(p_k − p_0)·(c − p_0) = |p_k − p_0|², k = 1, 2, 3.
    """
    corners = np.asarray(nodes, dtype=float)[tets]
    edges = corners[:, 1:] - corners[:, :1]
    offset = np.linalg.solve(2.0 * edges, np.einsum("tij,tij->ti", edges, edges)[..., None])[..., 0]
    lengths = np.linalg.norm(corners[:, _TET_EDGES[:, 1]] - corners[:, _TET_EDGES[:, 0]], axis=2)
    ratios: npt.NDArray[np.float64] = np.linalg.norm(offset, axis=1) / lengths.min(axis=1)
    return ratios


def dihedral_angles_deg(nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Dihedral angles (t, 6), degrees, of tetrahedra (t, 4): π minus the angle between outward face normals."""
    corners = np.asarray(nodes, dtype=float)[tets]
    normals = []
    for a, b, c in TET_FACES:
        normal = np.cross(corners[:, b] - corners[:, a], corners[:, c] - corners[:, a])
        normals.append(normal / np.linalg.norm(normal, axis=1, keepdims=True))
    cosines = np.stack([np.einsum("ij,ij->i", normals[i], normals[j]) for i, j in _EDGE_FACE_PAIRS], axis=1)
    angles: npt.NDArray[np.float64] = np.degrees(np.pi - np.arccos(np.clip(cosines, -1.0, 1.0)))
    return angles


def check_quality(mesh: Mesh3D, bounds: QualityBounds = QualityBounds()) -> None:
    """Raise MeshQualityError naming the worst element unless `mesh` meets `bounds`."""
    ratios = mesh.radius_edge_ratios()
    worst = int(np.argmax(ratios))
    if ratios[worst] > bounds.max_radius_edge_ratio:
        raise MeshQualityError(
            f"mesh: tetrahedron {worst} has radius-edge ratio {ratios[worst]:.2f} "
            f"> {bounds.max_radius_edge_ratio}; try a smaller edge_length"
        )
    smallest = mesh.dihedral_angles_deg().min(axis=1)
    worst = int(np.argmin(smallest))
    if smallest[worst] < bounds.min_dihedral_deg:
        raise MeshQualityError(
            f"mesh: tetrahedron {worst} is a sliver (dihedral angle {smallest[worst]:.1f}° "
            f"< {bounds.min_dihedral_deg}°); try a smaller edge_length"
        )


# --------------------------------------------------------------------------- generators
def sphere_mesh(
    radius: float,
    resolution: int = THESIS_SPHERE_RESOLUTION,
    center: tuple[float, float, float] = (0.0, 0.0, 0.0),
    interior_coarsening: float = 2.0,
) -> Mesh3D:
    """Tetrahedral mesh of a ball of `radius` (metres) with exactly `resolution` surface vertices.

    The surface vertices are a Fibonacci lattice on the sphere (nearly uniform, spacing
    h ≈ √(8π/√3 / resolution)·radius), triangulated by their convex hull and kept as they are; the
    interior is meshed with edge length `interior_coarsening`·h. The default `resolution`
    (`THESIS_SPHERE_RESOLUTION` = 328) with the default coarsening gives a mesh of the size of the
    thesis' §5.5 mesh (328 surface vertices, about 370 vertices and 1100 tetrahedra in all).
    """
    radius = _positive_finite(radius, "radius")
    if int(resolution) != resolution or resolution < 12:
        raise ValueError(f"resolution (surface vertices) must be an integer >= 12, got {resolution}")
    coarsening = _positive_finite(interior_coarsening, "interior_coarsening")
    points = radius * _fibonacci_sphere(int(resolution))
    spacing = _surface_spacing(4.0 * np.pi * radius**2, int(resolution))
    mesh = _tetrahedralise(points, _outward_hull(points), coarsening * spacing, remesh=False)
    return mesh.translated(_point(center, "center"))


def ellipsoid_mesh(
    semi_axes: tuple[float, float, float],
    edge_length: float,
    center: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Mesh3D:
    """Tetrahedral mesh of the solid ellipsoid x²/a² + y²/b² + z²/c² ≤ 1 about `center`, edge length about `edge_length` (m).

    Surface vertices: a Fibonacci lattice mapped onto the ellipsoid, then equalised by Laplacian
    smoothing along the surface (re-projected after each sweep), triangulated by their convex hull.
    """
    axes = np.array([_positive_finite(value, "semi_axes") for value in semi_axes])
    if axes.shape != (3,):
        raise ValueError(f"semi_axes must hold 3 lengths, got {len(axes)}")
    edge_length = _positive_finite(edge_length, "edge_length")
    if edge_length > axes.min():
        raise ValueError(f"edge_length {edge_length} must not exceed the smallest semi-axis {axes.min()}")
    count = max(12, int(round(_ellipsoid_area(axes) / (np.sqrt(3.0) / 2.0 * edge_length**2))))
    points = axes * _fibonacci_sphere(count)
    for _ in range(20):
        triangles = _outward_hull(points)
        edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
        sums = np.zeros_like(points)
        np.add.at(sums, edges[:, 0], points[edges[:, 1]])
        degree = np.bincount(edges[:, 0], minlength=count)[:, None]
        points = 0.5 * points + 0.5 * sums / degree
        points /= np.linalg.norm(points / axes, axis=1, keepdims=True)
    mesh = _tetrahedralise(points, _outward_hull(points), edge_length, remesh=False)
    return mesh.translated(_point(center, "center"))


def box_mesh(
    size: tuple[float, float, float],
    edge_length: float,
    center: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Mesh3D:
    """Structured tetrahedral mesh of the box of side lengths `size` (m) about `center`.

    ceil(L / edge_length) cells per side; each cell is split into the six Kuhn (Freudenthal)
    tetrahedra along its main diagonal, which conform across cells. For cubic cells the radius-edge
    ratio is √3/2 and the dihedral angles are 45°, 60° and 90°.
    """
    lengths = np.array([_positive_finite(value, "size") for value in size])
    if lengths.shape != (3,):
        raise ValueError(f"size must hold 3 lengths, got {len(lengths)}")
    edge_length = _positive_finite(edge_length, "edge_length")
    cells = np.maximum(1, np.ceil(lengths / edge_length - 1e-9).astype(int))
    axes = [np.linspace(-0.5 * length, 0.5 * length, count + 1) for length, count in zip(lengths, cells)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    stride = np.array([(cells[1] + 1) * (cells[2] + 1), cells[2] + 1, 1])
    origins = np.stack(np.meshgrid(*(np.arange(c) for c in cells), indexing="ij"), axis=-1).reshape(-1, 3) @ stride
    unit = np.eye(3, dtype=np.int64)
    tets_by_permutation = []
    for permutation in ([0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]):
        corners = np.cumsum(np.vstack([np.zeros(3, np.int64), unit[permutation]]), axis=0) @ stride
        tets_by_permutation.append(origins[:, None] + corners[None, :])
    tets = np.concatenate(tets_by_permutation)
    negative = tetrahedron_volumes(grid, tets) < 0
    tets[negative] = tets[negative][:, [0, 2, 1, 3]]
    return Mesh3D.from_tets(grid + _point(center, "center"), tets)


def graded_hemisphere_mesh(
    radius: float, fine_size: float, fine_radius: float, coarse_size: float | None = None, gradient: float = 0.3
) -> Mesh3D:
    """The lower half ball of `radius` (m) about the origin: flat face z = 0, pole (0, 0, −radius) a node.

    Locally refined at the pole (a contact there): element size `fine_size` within `fine_radius` of
    it, growing by `gradient` per unit distance up to `coarse_size` (default radius/3). Meshed by
    Gmsh from its own OpenCASCADE sphere; checked against `QualityBounds`.
    """
    radius = _positive_finite(radius, "radius")
    fine_size, fine_radius, coarse_size, gradient = _grading(fine_size, fine_radius, coarse_size or radius / 3, gradient)
    return _graded_occ_mesh(
        lambda occ: occ.addSphere(0.0, 0.0, 0.0, radius, -1, -np.pi / 2, 0.0, 2 * np.pi),
        np.array([0.0, 0.0, -radius]),
        fine_size,
        coarse_size,
        fine_radius,
        gradient,
    )


def graded_block_mesh(
    size: tuple[float, float, float], fine_size: float, fine_radius: float, coarse_size: float, gradient: float = 0.3
) -> Mesh3D:
    """The box [−x/2, x/2] × [−y/2, y/2] × [−z, 0] (m) for `size` = (x, y, z): top face z = 0, its centre a node.

    Locally refined at the top centre (an indenter there): element size `fine_size` within
    `fine_radius`, growing by `gradient` per unit distance up to `coarse_size`. Gmsh, OpenCASCADE box;
    checked against `QualityBounds`.
    """
    lengths = np.array([_positive_finite(value, "size") for value in size])
    if lengths.shape != (3,):
        raise ValueError(f"size must hold 3 lengths, got {len(lengths)}")
    fine_size, fine_radius, coarse_size, gradient = _grading(fine_size, fine_radius, coarse_size, gradient)
    x, y, z = lengths
    return _graded_occ_mesh(lambda occ: occ.addBox(-x / 2, -y / 2, -z, x, y, z), np.zeros(3), fine_size, coarse_size, fine_radius, gradient)


def _grading(fine_size: float, fine_radius: float, coarse_size: float, gradient: float) -> tuple[float, float, float, float]:
    fine_size = _positive_finite(fine_size, "fine_size")
    fine_radius = _positive_finite(fine_radius, "fine_radius")
    coarse_size = _positive_finite(coarse_size, "coarse_size")
    gradient = _positive_finite(gradient, "gradient")
    if coarse_size < fine_size:
        raise ValueError(f"coarse_size {coarse_size} must not be below fine_size {fine_size}")
    return fine_size, fine_radius, coarse_size, gradient


def mesh_from_surface(
    source: str | Path | bytes,
    file_type: str | None = None,
    edge_length: float | None = None,
    scale: float = 1.0,
    remesh: bool = True,
) -> Mesh3D:
    """Tetrahedral mesh of the solid bounded by a watertight triangulated surface file.

    source: a path, or the file's bytes (then `file_type` is required): any format trimesh reads
        as a single mesh (stl, obj, ply, off, ...). Coordinates times `scale` are metres (STL has no
        units: pass 1e-3 for a file in millimetres).
    edge_length: target element size, metres; default the input's median edge length.
    remesh: re-triangulate the surface at `edge_length` (Gmsh's classify/reparametrise route, which
        keeps sharp feature edges) before meshing the volume; False keeps the input triangles as
        they are, which only meets the quality bounds when they are already well shaped.

    Raises ValueError naming `source` for unreadable, empty, non-watertight, inconsistently
    oriented, multi-body or self-intersecting input, and MeshQualityError when the result misses
    `QualityBounds`.
    """
    import trimesh

    scale = _positive_finite(scale, "scale")
    if isinstance(source, (bytes, bytearray)):
        if not file_type:
            raise ValueError("file_type is required when source is bytes (e.g. 'stl' or 'obj')")
        if len(source) == 0:
            raise ValueError("source: the surface is empty (no bytes)")
        file_obj: io.BytesIO | str = io.BytesIO(bytes(source))
    else:
        path = Path(source)
        try:
            exists = path.is_file()
        except OSError:  # e.g. a file's text passed as a path: name too long
            exists = False
        if not exists:
            raise ValueError(f"source: no such file {str(path)[:80]!r} (pass file contents as bytes)")
        file_obj = str(path)
        file_type = file_type or path.suffix.lstrip(".").lower()
    try:
        surface = trimesh.load(file_obj, file_type=file_type, force="mesh", process=True)
    except Exception as error:  # trimesh's loaders raise many unrelated types on malformed input
        raise ValueError(f"source: could not read a {file_type} surface: {error}") from error
    if not isinstance(surface, trimesh.Trimesh) or len(surface.faces) == 0:
        raise ValueError("source: the surface is empty (no triangles)")
    surface.remove_unreferenced_vertices()
    if not surface.is_watertight:
        raise ValueError("source: the surface is not watertight (it has open or non-manifold edges)")
    if not surface.is_winding_consistent:
        raise ValueError("source: the surface's triangles are not consistently oriented")
    if surface.body_count != 1:
        raise ValueError(f"source: the surface has {surface.body_count} disconnected pieces; one solid is needed")
    points = np.asarray(surface.vertices, dtype=float) * scale
    triangles = np.asarray(surface.faces, dtype=np.int64)
    if _enclosed_volume(points, triangles) < 0:
        triangles = triangles[:, ::-1]
    if not _enclosed_volume(points, triangles) > 0:
        raise ValueError("source: the surface encloses no volume")
    _check_no_self_intersections(points, triangles)
    if edge_length is None:
        lengths = np.linalg.norm(points[triangles] - points[np.roll(triangles, -1, axis=1)], axis=2)
        edge_length = float(np.median(lengths))
    edge_length = _positive_finite(edge_length, "edge_length")
    return _tetrahedralise(points, triangles, edge_length, remesh=remesh)


# --------------------------------------------------------------------------- meshing internals
def _tetrahedralise(points: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64], edge_length: float, remesh: bool) -> Mesh3D:
    """Gmsh's 3D Delaunay mesh (with Netgen optimisation) of the solid bounded by outward `triangles`.

    When the surface is remeshed, Gmsh's surface algorithms MeshAdapt, Frontal-Delaunay and
    Delaunay are tried in turn and the first mesh meeting `QualityBounds` is returned (they fail on
    different inputs: tiny patch-boundary segments on one, poor caps on another).
    """
    failures: list[MeshQualityError] = []
    for surface_algorithm in (1, 6, 5) if remesh else (1,):
        mesh = _gmsh_tetrahedra(points, triangles, edge_length, remesh, surface_algorithm)
        try:
            check_quality(mesh)
        except MeshQualityError as error:
            log.debug("surface algorithm %d: %s", surface_algorithm, error)
            failures.append(error)
            continue
        log.info("meshed %d nodes (%d on the surface), %d tetrahedra", mesh.n_nodes, len(mesh.surface_nodes), len(mesh.tets))
        return mesh
    raise failures[-1]


def _initialize_gmsh(gmsh: ModuleType) -> None:
    """`gmsh.initialize()`, keeping the process' SIGPIPE disposition.

    Gmsh's initialisation resets SIGPIPE to its default action (terminate the process) and never
    restores it. Python ignores SIGPIPE so that a write to a closed socket raises BrokenPipeError;
    without this restoration a server that once meshed a solid dies silently the first time a
    client disconnects while it is writing.
    """
    previous = signal.getsignal(signal.SIGPIPE)
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    if threading.current_thread() is threading.main_thread() and previous is not None:
        signal.signal(signal.SIGPIPE, previous)
    elif previous in (signal.SIG_IGN, signal.SIG_DFL):
        # signal.signal() refuses to run off the main thread; the disposition is process-wide, so
        # libc's signal() restores it from any thread.
        libc = ctypes.CDLL(None, use_errno=True)
        libc.signal.restype = ctypes.c_void_p
        libc.signal.argtypes = (ctypes.c_int, ctypes.c_void_p)
        libc.signal(int(signal.SIGPIPE), int(previous))
    else:
        log.warning("gmsh reset SIGPIPE and its Python handler cannot be reinstalled off the main thread")


@contextmanager
def _gmsh_model(options: dict[str, float]) -> Iterator[ModuleType]:
    """A fresh Gmsh model with `options` set over the defaults below; removed afterwards.

    Defaults: one thread, no terminal output, Delaunay 3D with Gmsh's and Netgen's optimisers,
    element sizes from the size options or fields only. Gmsh is initialised (and finalised) here
    unless a caller already did; its log goes to `log`.
    """
    import gmsh

    owner = not gmsh.isInitialized()
    if owner:
        _initialize_gmsh(gmsh)
    gmsh.model.add(f"softgrasp-{uuid.uuid4().hex}")
    gmsh.logger.start()
    try:
        defaults = {
            "General.Terminal": 0,
            "General.NumThreads": 1,
            "Mesh.Algorithm3D": 1,
            "Mesh.Optimize": 1,
            "Mesh.OptimizeNetgen": 1,
            "Mesh.MeshSizeExtendFromBoundary": 0,
            "Mesh.MeshSizeFromPoints": 0,
            "Mesh.MeshSizeFromCurvature": 0,
        }
        for name, value in {**defaults, **options}.items():
            gmsh.option.setNumber(name, value)
        yield gmsh
    finally:
        for message in gmsh.logger.get():
            log.debug("gmsh: %s", message)
        gmsh.logger.stop()
        gmsh.model.remove()
        if owner:
            gmsh.finalize()


def _meshed_tetrahedra(gmsh: ModuleType) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Nodes (n, 3) and positively oriented tets (t, 4) of the current Gmsh model's 3D mesh, unused nodes dropped."""
    node_tags, coordinates, _ = gmsh.model.mesh.getNodes()
    _, element_nodes = gmsh.model.mesh.getElementsByType(4)
    if len(element_nodes) == 0:
        raise ValueError("source: the mesher produced no tetrahedra (is the surface closed and non-intersecting?)")
    lookup = np.full(int(node_tags.max()) + 1, -1, dtype=np.int64)
    lookup[node_tags.astype(np.int64)] = np.arange(len(node_tags))
    nodes = coordinates.reshape(-1, 3)
    tets = lookup[element_nodes.astype(np.int64).reshape(-1, 4)]
    used = np.unique(tets)
    renumber = np.full(len(nodes), -1, dtype=np.int64)
    renumber[used] = np.arange(len(used))
    nodes, tets = nodes[used], renumber[tets]
    negative = tetrahedron_volumes(nodes, tets) < 0
    tets[negative] = tets[negative][:, [0, 2, 1, 3]]
    return nodes, tets


def _gmsh_tetrahedra(
    points: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64], edge_length: float, remesh: bool, surface_algorithm: int
) -> Mesh3D:
    options = {"Mesh.Algorithm": surface_algorithm, "Mesh.MeshSizeMin": edge_length, "Mesh.MeshSizeMax": edge_length}
    with _gmsh_model(options) as gmsh:
        try:
            entity = gmsh.model.addDiscreteEntity(2)
            gmsh.model.mesh.addNodes(2, entity, np.arange(1, len(points) + 1), points.ravel())
            gmsh.model.mesh.addElementsByType(entity, 2, [], (triangles + 1).ravel())
            if remesh:
                # Patches split at dihedral angles above 40° (sharp features kept); curves are not split
                # at corners (curveAngle 180°), which on smooth inputs such as capsules otherwise leaves
                # tiny curve segments and slivers. With MeshAdapt (Mesh.Algorithm 1) for the patches,
                # boxes, cylinders and tori meet the quality bounds
                # (see _tetrahedralise for the fallbacks).
                gmsh.model.mesh.classifySurfaces(np.radians(40.0), True, True, np.radians(180.0))
                gmsh.model.mesh.createGeometry()
            surfaces = [tag for _, tag in gmsh.model.getEntities(2)]
            loop = gmsh.model.geo.addSurfaceLoop(surfaces)
            gmsh.model.geo.addVolume([loop])
            gmsh.model.geo.synchronize()
            gmsh.model.mesh.generate(3)
        except Exception as error:  # the Gmsh API raises bare Exception with its last error message
            raise ValueError(f"source: the mesher could not tetrahedralise the surface: {error}") from error
        nodes, tets = _meshed_tetrahedra(gmsh)
    return Mesh3D.from_tets(nodes, tets)


def _graded_occ_mesh(
    add_volume: Callable[[Any], object],
    point: npt.NDArray[np.float64],
    fine_size: float,
    coarse_size: float,
    fine_radius: float,
    gradient: float,
) -> Mesh3D:
    """Gmsh mesh of the OpenCASCADE solid made by `add_volume(gmsh.model.occ)`, graded about `point` (3,).

    Element size `fine_size` within `fine_radius` of the point, growing by `gradient` per unit
    distance up to `coarse_size` (a Distance + Threshold background field). The point is a mesh node:
    a geometric vertex already, or embedded in the boundary surface through it.
    """
    options = {"Mesh.Algorithm": 6, "Mesh.MeshSizeMin": fine_size, "Mesh.MeshSizeMax": coarse_size}
    with _gmsh_model(options) as gmsh:
        occ = gmsh.model.occ
        add_volume(occ)
        occ.synchronize()
        tolerance = 1e-9 * coarse_size
        vertices = [tag for _, tag in gmsh.model.getEntities(0) if np.linalg.norm(gmsh.model.getValue(0, tag, []) - point) <= tolerance]
        if vertices:
            vertex = vertices[0]
        else:
            vertex = occ.addPoint(*point)
            occ.synchronize()
            faces = [
                tag
                for _, tag in gmsh.model.getEntities(2)
                if np.linalg.norm(np.asarray(gmsh.model.getClosestPoint(2, tag, point)[0]) - point) <= tolerance
            ]
            if not faces:
                raise ValueError(f"point {point.tolist()} is not on the solid's boundary")
            gmsh.model.mesh.embed(0, [vertex], 2, faces[0])
        field = gmsh.model.mesh.field
        distance = field.add("Distance")
        field.setNumbers(distance, "PointsList", [vertex])
        threshold = field.add("Threshold")
        for name, value in (
            ("InField", distance),
            ("SizeMin", fine_size),
            ("SizeMax", coarse_size),
            ("DistMin", fine_radius),
            ("DistMax", fine_radius + (coarse_size - fine_size) / gradient),
        ):
            field.setNumber(threshold, name, value)
        field.setAsBackgroundMesh(threshold)
        try:
            gmsh.model.mesh.generate(3)
        except Exception as error:  # the Gmsh API raises bare Exception with its last error message
            raise ValueError(f"the mesher could not mesh the graded solid: {error}") from error
        nodes, tets = _meshed_tetrahedra(gmsh)
    mesh = Mesh3D.from_tets(nodes, tets)
    check_quality(mesh)
    log.info("graded mesh: %d nodes (%d on the surface), %d tetrahedra", mesh.n_nodes, len(mesh.surface_nodes), len(mesh.tets))
    return mesh


def _fibonacci_sphere(count: int) -> npt.NDArray[np.float64]:
    """(count, 3) nearly uniform unit vectors: the Fibonacci (golden-angle) lattice."""
    index = np.arange(count) + 0.5
    z = 1.0 - 2.0 * index / count
    rho = np.sqrt(1.0 - z**2)
    phi = np.pi * (1.0 + np.sqrt(5.0)) * index
    return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])


def _outward_hull(points: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """Convex-hull triangles (f, 3) of points in convex position, oriented outward."""
    from scipy.spatial import ConvexHull  # 0.06-0.2 s of imports, not for a 2D solve (which imports this module via solver.pickup)

    triangles = ConvexHull(points).simplices.astype(np.int64)
    corners = points[triangles]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    inward = np.einsum("ij,ij->i", normals, corners.mean(axis=1) - points.mean(axis=0)) < 0
    triangles[inward] = triangles[inward][:, ::-1]
    return triangles


def _surface_spacing(area: float, count: int) -> float:
    """Edge length of `count` vertices triangulating `area` equilaterally (2 triangles per vertex)."""
    return float(np.sqrt(area / (count * np.sqrt(3.0) / 2.0)))


def _ellipsoid_area(axes: npt.NDArray[np.float64]) -> float:
    """Surface area of an ellipsoid, m² (Knud Thomsen's formula, relative error ≤ 1.1 %)."""
    p = 1.6075
    a, b, c = axes**p
    return float(4.0 * np.pi * ((a * b + a * c + b * c) / 3.0) ** (1.0 / p))


def _enclosed_volume(points: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64]) -> float:
    """Signed volume, m³, enclosed by a closed triangulated surface (positive for outward orientation)."""
    corners = points[triangles]
    return float(np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6.0)


def _check_no_self_intersections(points: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64]) -> None:
    """Raise ValueError if two triangles that share no vertex intersect.

    Candidate pairs come from overlapping bounding boxes (a sort-and-sweep along x); each is tested
    exactly as segment–triangle crossings of every edge of one against the other (two triangles
    meet iff an edge of one crosses the other, or they are coplanar and overlapping, which a
    watertight orientable surface cannot have without also having such a crossing nearby).
    """
    corners = points[triangles]
    low, high = corners.min(axis=1), corners.max(axis=1)
    tolerance = 1e-12 * np.ptp(points, axis=0).max()
    order = np.argsort(low[:, 0])
    ends = np.searchsorted(low[order, 0], high[order, 0] + tolerance, side="right")
    chunk = 4096
    for begin in range(0, len(order), chunk):
        rows = np.arange(begin, min(begin + chunk, len(order)))
        counts = ends[rows] - rows - 1
        first = np.repeat(rows, counts)
        second = first + 1 + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
        i, j = order[first], order[second]
        overlap = np.all((low[i] <= high[j] + tolerance) & (low[j] <= high[i] + tolerance), axis=1)
        i, j = i[overlap], j[overlap]
        shared = (triangles[i][:, :, None] == triangles[j][:, None, :]).any(axis=(1, 2))
        i, j = i[~shared], j[~shared]
        hits = _edges_cross_triangles(corners[i], corners[j]) | _edges_cross_triangles(corners[j], corners[i])
        if np.any(hits):
            a, b = int(i[hits][0]), int(j[hits][0])
            raise ValueError(f"source: the surface is self-intersecting (triangles {a} and {b} cross)")


def _edges_cross_triangles(edge_triangles: npt.NDArray[np.float64], triangles: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """(k,) bool: does any edge of edge_triangles[k] (3, 3) cross triangles[k] (3, 3)? (Möller–Trumbore)"""
    hit = np.zeros(len(triangles), dtype=bool)
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = b - a, c - a
    for start, end in ((0, 1), (1, 2), (2, 0)):
        origin = edge_triangles[:, start]
        direction = edge_triangles[:, end] - origin
        p = np.cross(direction, e2)
        det = np.einsum("ij,ij->i", e1, p)
        scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1) * np.linalg.norm(direction, axis=1)
        usable = np.abs(det) > 1e-12 * scale
        safe = np.where(usable, det, 1.0)
        s = origin - a
        u = np.einsum("ij,ij->i", s, p) / safe
        q = np.cross(s, e1)
        v = np.einsum("ij,ij->i", direction, q) / safe
        t = np.einsum("ij,ij->i", e2, q) / safe
        hit |= usable & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)
    return hit


# --------------------------------------------------------------------------- validation
def _validate_mesh(nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64], surface: npt.NDArray[np.int64]) -> None:
    if nodes.ndim != 2 or nodes.shape[1] != 3 or len(nodes) < 4:
        raise ValueError(f"nodes must have shape (n >= 4, 3), got {nodes.shape}")
    if not np.all(np.isfinite(nodes)):
        raise ValueError("nodes: coordinates must be finite")
    if surface.min() < 0 or surface.max() >= len(nodes):
        raise ValueError(f"surface: node ids must lie in [0, {len(nodes) - 1}]")
    check_simplices(
        nodes,
        tets,
        tetrahedron_volumes,
        field="tets",
        cell="tetrahedron",
        measure="volume",
        orientation="negative volume); tetrahedra must be positively oriented",
    )
    faces = tets[:, TET_FACES].reshape(-1, 3)
    keys, inverse, counts = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True, return_counts=True)
    if np.any(counts > 2):
        raise ValueError(f"tets: face {keys[counts > 2][0].tolist()} is shared by more than two tetrahedra")
    parity = _permutation_parity(faces)
    shared = np.flatnonzero(counts[inverse.ravel()] == 2)
    by_key = shared[np.argsort(inverse.ravel()[shared], kind="stable")].reshape(-1, 2)
    same_side = parity[by_key[:, 0]] == parity[by_key[:, 1]]
    if np.any(same_side):
        tet = int(by_key[same_side][0, 0] // 4)
        raise ValueError(f"tets: tetrahedron {tet} overlaps a neighbour (both on the same side of a shared face)")
    _check_closed_surface(surface)
    expected = {tuple(_rotate_to_min(face)) for face in faces[counts[inverse.ravel()] == 1].tolist()}
    given = {tuple(_rotate_to_min(face)) for face in surface.tolist()}
    if len(given) != len(surface):
        raise ValueError("surface: a triangle is listed twice")
    if given != expected:
        missing = len(expected - given)
        extra = len(given - expected)
        raise ValueError(
            f"surface: not the outward boundary of the tetrahedra ({missing} boundary face(s) missing "
            f"or reversed, {extra} triangle(s) not on the boundary)"
        )


def _check_closed_surface(surface: npt.NDArray[np.int64]) -> None:
    """Raise ValueError unless every directed surface edge appears once and its reverse once."""
    directed = np.concatenate([surface[:, [0, 1]], surface[:, [1, 2]], surface[:, [2, 0]]])
    unique_directed, counts = np.unique(directed, axis=0, return_counts=True)
    if np.any(counts > 1):
        edge = unique_directed[counts > 1][0].tolist()
        raise ValueError(f"surface: edge {edge} is used twice in the same direction (inconsistent orientation)")
    present = {tuple(edge) for edge in unique_directed.tolist()}
    for a, b in unique_directed.tolist():
        if (b, a) not in present:
            raise ValueError(f"surface: not closed, edge ({a}, {b}) borders only one triangle")


def _permutation_parity(faces: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """(f,) int: 0 when the face's cyclic order equals that of its sorted vertices, else 1."""
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    parity: npt.NDArray[np.int64] = ((a > b).astype(int) + (a > c) + (b > c)) % 2
    return parity


def _rotate_to_min(face: list[int]) -> list[int]:
    k = face.index(min(face))
    return face[k:] + face[:k]


def _as_index_array(values: npt.ArrayLike, name: str, width: int) -> npt.NDArray[np.int64]:
    array = np.asarray(values)
    if array.ndim != 2 or array.shape[1] != width or len(array) == 0:
        raise ValueError(f"{name} must have shape (k >= 1, {width}), got {array.shape}")
    if not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{name} must hold integer node ids, got dtype {array.dtype}")
    return array.astype(np.int64)


def _positive_finite(value: float, name: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


def _point(value: tuple[float, float, float], name: str) -> npt.NDArray[np.float64]:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be 3 finite coordinates, got {value}")
    return array
