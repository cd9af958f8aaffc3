"""Planar triangle meshes for thin objects (thesis §3.1–3.2).

`Mesh2D` is an immutable record of a triangulated simple region; `polygon_mesh` and
`ellipse_mesh` generate quality meshes (Ruppert refinement through Shewchuk's Triangle).
Coordinates are metres in the object frame (origin anywhere; the thesis puts it at the centroid).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import triangle

DEFAULT_MIN_ANGLE_DEG = 20.0


@dataclass(frozen=True, eq=False)
class Mesh2D:
    """A triangulated simple planar region.

    Attributes
    ----------
    nodes: (n, 2) float, metres
    triangles: (t, 3) int, counter-clockwise node ids
    boundary: (b,) int, the boundary node loop, counter-clockwise (first node not repeated)
    """

    nodes: npt.NDArray[np.float64]
    triangles: npt.NDArray[np.int64]
    boundary: npt.NDArray[np.int64]

    def __post_init__(self) -> None:
        nodes = np.array(self.nodes, dtype=float)
        triangles = np.array(self.triangles, dtype=np.int64)
        boundary = np.array(self.boundary, dtype=np.int64)
        _validate_mesh(nodes, triangles, boundary)
        for name, value in (("nodes", nodes), ("triangles", triangles), ("boundary", boundary)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    @property
    def dimension(self) -> int:
        return 2

    def triangle_areas(self) -> npt.NDArray[np.float64]:
        """(t,) float, m²: signed areas (positive for counter-clockwise triangles)."""
        return signed_areas(self.nodes, self.triangles)

    def min_angles_deg(self) -> npt.NDArray[np.float64]:
        """(t,) float, degrees: the smallest interior angle of each triangle."""
        return triangle_min_angles_deg(self.nodes, self.triangles)

    def boundary_edge_lengths(self) -> npt.NDArray[np.float64]:
        """(b,) float, metres: length of boundary edge (boundary[k], boundary[k+1])."""
        loop = self.nodes[self.boundary]
        lengths: npt.NDArray[np.float64] = np.linalg.norm(np.roll(loop, -1, axis=0) - loop, axis=1)
        return lengths


def signed_areas(nodes: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Signed areas (t,) in m² of triangles (t, 3) over nodes (n, 2); positive when counter-clockwise."""
    p0, p1, p2 = (nodes[triangles[:, k]] for k in range(3))
    e1, e2 = p1 - p0, p2 - p0
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def triangle_min_angles_deg(nodes: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Smallest interior angle (t,) in degrees of each triangle."""
    corners = nodes[triangles]  # (t, 3, 2)
    angles = []
    for k in range(3):
        u = corners[:, (k + 1) % 3] - corners[:, k]
        v = corners[:, (k + 2) % 3] - corners[:, k]
        cos = np.einsum("ij,ij->i", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        angles.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    smallest: npt.NDArray[np.float64] = np.min(angles, axis=0)
    return smallest


def polygon_mesh(
    vertices: npt.NDArray[np.float64],
    edge_length: float,
    min_angle_deg: float = DEFAULT_MIN_ANGLE_DEG,
    interior_points: npt.NDArray[np.float64] | None = None,
) -> Mesh2D:
    """Quality triangle mesh of the simple polygon `vertices` ((k, 2) float, metres, either orientation).

    Boundary edges longer than `edge_length` (metres) are split evenly, interior triangles are
    refined to about that edge length, and no angle is below `min_angle_deg` (Ruppert's
    guarantee holds for min_angle_deg <= 20.7 when no polygon corner is sharper than that).
    Vertices spaced more finely than `edge_length` are kept, so the mesh grades from them;
    `interior_points` ((p, 2), strictly inside) become nodes too, to refine a region.
    """
    vertices = _as_points(vertices, "vertices")
    edge_length = _positive_finite(edge_length, "edge_length")
    if not 0.0 < min_angle_deg <= 33.0:
        raise ValueError(f"min_angle_deg must be in (0, 33], got {min_angle_deg}")
    if len(vertices) < 3:
        raise ValueError(f"vertices: a polygon needs at least 3 vertices, got {len(vertices)}")
    area = polygon_signed_area(vertices)
    if not abs(area) > 0.0:
        raise ValueError("vertices: the polygon has zero area")
    if area < 0:
        vertices = vertices[::-1]
    _check_simple_polygon(vertices)
    sharpest = np.min(_polygon_interior_angles_deg(vertices))
    if sharpest < min_angle_deg:
        raise ValueError(
            f"vertices: a polygon corner of {sharpest:.1f} degrees is sharper than "
            f"min_angle_deg={min_angle_deg}; no mesh of it can meet that angle bound"
        )
    outline = _subdivide_closed_polyline(vertices, edge_length)
    k = len(outline)
    segments = np.column_stack([np.arange(k), (np.arange(k) + 1) % k])
    if interior_points is not None:
        interior_points = _as_points(interior_points, "interior_points")
        outside = ~points_in_polygon(interior_points, vertices)
        if np.any(outside):
            raise ValueError(f"interior_points: point {int(np.flatnonzero(outside)[0])} is not inside the polygon")
        outline = np.vstack([outline, interior_points])
    max_area = np.sqrt(3.0) / 4.0 * edge_length**2
    switches = f"pq{min_angle_deg:.6f}a{np.format_float_positional(max_area, precision=16, trim='-')}Q"
    result = triangle.triangulate({"vertices": outline, "segments": segments}, switches)
    nodes = np.asarray(result["vertices"], dtype=float)
    triangles_ = np.asarray(result["triangles"], dtype=np.int64)
    areas = signed_areas(nodes, triangles_)
    flipped = areas < 0
    triangles_[flipped] = triangles_[flipped][:, [0, 2, 1]]
    return Mesh2D(nodes=nodes, triangles=triangles_, boundary=boundary_loop(triangles_))


def ellipse_mesh(
    semi_axes: tuple[float, float],
    edge_length: float,
    center: tuple[float, float] = (0.0, 0.0),
    rotation_rad: float = 0.0,
    min_angle_deg: float = DEFAULT_MIN_ANGLE_DEG,
) -> Mesh2D:
    """Quality triangle mesh of an ellipse with semi-axes (metres) about `center`, rotated by `rotation_rad`."""
    semi_a, semi_b = (_positive_finite(value, "semi_axes") for value in semi_axes)
    edge_length = _positive_finite(edge_length, "edge_length")
    outline = ellipse_outline(semi_a, semi_b, edge_length)
    c, s = np.cos(rotation_rad), np.sin(rotation_rad)
    outline = outline @ np.array([[c, s], [-s, c]]) + np.asarray(center, dtype=float)
    return polygon_mesh(outline, edge_length, min_angle_deg)


def ellipse_outline(semi_a: float, semi_b: float, spacing: float) -> npt.NDArray[np.float64]:
    """Counter-clockwise points (k, 2) on the ellipse, equally spaced in arc length at about `spacing`."""
    fine = np.linspace(0.0, 2.0 * np.pi, 4096, endpoint=False)
    points = np.column_stack([semi_a * np.cos(fine), semi_b * np.sin(fine)])
    step = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    count = max(12, int(np.ceil(arc[-1] / spacing)))
    targets = np.linspace(0.0, arc[-1], count, endpoint=False)
    angles = np.interp(targets, arc, np.append(fine, 2.0 * np.pi))
    return np.column_stack([semi_a * np.cos(angles), semi_b * np.sin(angles)])


def points_in_polygon(points: npt.NDArray[np.float64], vertices: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """(p,) bool: which points (p, 2) lie strictly inside the polygon (k, 2) (even–odd ray casting)."""
    start, end = vertices, np.roll(vertices, -1, axis=0)
    x, y = points[:, 0:1], points[:, 1:2]
    straddles = (start[None, :, 1] > y) != (end[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing_x = start[None, :, 0] + (y - start[None, :, 1]) * (end[None, :, 0] - start[None, :, 0]) / (
            end[None, :, 1] - start[None, :, 1]
        )
    inside: npt.NDArray[np.bool_] = np.count_nonzero(straddles & (x < crossing_x), axis=1) % 2 == 1
    return inside


def polygon_signed_area(vertices: npt.NDArray[np.float64]) -> float:
    """Shoelace area of a closed polygon (k, 2), m²; positive when counter-clockwise."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def boundary_loop(triangles: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """The counter-clockwise boundary node loop of a triangulated simply connected region.

    Edges used by exactly one triangle form the boundary; traversed in each counter-clockwise
    triangle's own order they run counter-clockwise around the region.
    """
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    keys = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    boundary_edges = edges[counts[inverse.ravel()] == 1]
    if len(boundary_edges) == 0:
        raise ValueError("triangles: the mesh has no boundary")
    successor: dict[int, int] = {}
    for start, end in boundary_edges.tolist():
        if start in successor:
            raise ValueError(f"triangles: boundary is not a simple loop (node {start} is pinched)")
        successor[start] = end
    first = int(boundary_edges[0, 0])
    loop = [first]
    while (following := successor[loop[-1]]) != first:
        loop.append(following)
        if len(loop) > len(successor):
            raise ValueError("triangles: boundary edges do not close into a loop")
    if len(loop) != len(successor):
        raise ValueError("triangles: the boundary has more than one loop (holes or several pieces are not supported)")
    return np.asarray(loop, dtype=np.int64)


def check_simplices(
    nodes: npt.NDArray[np.float64],
    cells: npt.NDArray[np.int64],
    signed_measure: Callable[[npt.NDArray[np.float64], npt.NDArray[np.int64]], npt.NDArray[np.float64]],
    *,
    field: str,
    cell: str,
    measure: str,
    orientation: str,
) -> None:
    """Checks shared by triangle and tetrahedron meshes, each failure a ValueError naming ``field``.

    nodes: (n, d) float; cells: (c, d + 1) int; signed_measure(nodes, cells): (c,) signed area or volume.
    Node ids in range, no cell repeating a node, every node used, no zero or negative measure
    (``orientation`` completes the message for inverted cells).
    """
    if cells.min() < 0 or cells.max() >= len(nodes):
        raise ValueError(f"{field}: node ids must lie in [0, {len(nodes) - 1}]")
    sorted_rows = np.sort(cells, axis=1)
    repeated = np.any(sorted_rows[:, 1:] == sorted_rows[:, :-1], axis=1)
    if np.any(repeated):
        raise ValueError(f"{field}: {cell} {int(np.flatnonzero(repeated)[0])} repeats a node (degenerate)")
    unreferenced = np.setdiff1d(np.arange(len(nodes)), cells.ravel())
    if len(unreferenced):
        raise ValueError(f"nodes: {len(unreferenced)} unreferenced node(s), first {int(unreferenced[0])}")
    signed_measures = signed_measure(nodes, cells)
    scale = np.ptp(nodes, axis=0).max() ** nodes.shape[1]
    degenerate = np.abs(signed_measures) <= 1e-14 * scale
    if np.any(degenerate):
        raise ValueError(f"{field}: {cell} {int(np.flatnonzero(degenerate)[0])} is degenerate (zero {measure})")
    if np.any(signed_measures < 0):
        raise ValueError(f"{field}: {cell} {int(np.flatnonzero(signed_measures < 0)[0])} is inverted ({orientation}")


def _validate_mesh(nodes: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64], boundary: npt.NDArray[np.int64]) -> None:
    if nodes.ndim != 2 or nodes.shape[1] != 2 or len(nodes) < 3:
        raise ValueError(f"nodes must have shape (n >= 3, 2), got {nodes.shape}")
    if not np.all(np.isfinite(nodes)):
        raise ValueError("nodes: coordinates must be finite")
    if triangles.ndim != 2 or triangles.shape[1] != 3 or len(triangles) == 0:
        raise ValueError(f"triangles must have shape (t >= 1, 3), got {triangles.shape}")
    check_simplices(
        nodes,
        triangles,
        signed_areas,
        field="triangles",
        cell="triangle",
        measure="area",
        orientation="clockwise); triangles must be counter-clockwise",
    )
    expected = boundary_loop(triangles)
    if boundary.ndim != 1 or len(boundary) != len(expected):
        raise ValueError(f"boundary must list the {len(expected)} boundary nodes in a loop")
    position = np.flatnonzero(boundary == expected[0])
    if len(position) != 1 or not np.array_equal(np.roll(boundary, -int(position[0])), expected):
        raise ValueError("boundary: not the mesh's counter-clockwise boundary node loop")


def _as_points(points: npt.NDArray[np.float64], name: str) -> npt.NDArray[np.float64]:
    array = np.asarray(points, dtype=float)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"{name} must have shape (k, 2), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: coordinates must be finite")
    return array


def _positive_finite(value: float, name: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


def _check_simple_polygon(vertices: npt.NDArray[np.float64]) -> None:
    """Raise ValueError if two non-adjacent edges of the closed polygon touch or cross."""
    k = len(vertices)
    start, end = vertices, np.roll(vertices, -1, axis=0)
    lengths = np.linalg.norm(end - start, axis=1)
    if np.any(lengths <= 1e-12 * np.ptp(vertices, axis=0).max()):
        raise ValueError(f"vertices: vertex {int(np.argmin(lengths))} repeats its successor")
    a, b = start[:, None, :], end[:, None, :]
    c, d = start[None, :, :], end[None, :, :]

    def orient(p: npt.NDArray[np.float64], q: npt.NDArray[np.float64], r: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    scale = np.ptp(vertices, axis=0).max() ** 2 * 1e-14
    proper = (o1 * o2 < 0) & (o3 * o4 < 0) & (np.abs(o1) > scale) & (np.abs(o2) > scale)

    def on_segment(
        p: npt.NDArray[np.float64], q: npt.NDArray[np.float64], r: npt.NDArray[np.float64], o: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.bool_]:
        """r lies on segment pq (given orient(p, q, r) = o ≈ 0)."""
        inside = np.all((np.minimum(p, q) - 1e-12 <= r) & (r <= np.maximum(p, q) + 1e-12), axis=-1)
        on: npt.NDArray[np.bool_] = (np.abs(o) <= scale) & inside
        return on

    crossing = proper | on_segment(a, b, c, o1) | on_segment(a, b, d, o2) | on_segment(c, d, a, o3) | on_segment(c, d, b, o4)
    index = np.arange(k)
    adjacent = (
        (index[:, None] == index[None, :]) | ((index[:, None] + 1) % k == index[None, :]) | ((index[None, :] + 1) % k == index[:, None])
    )
    crossing &= ~adjacent
    if np.any(crossing):
        i, j = np.argwhere(crossing)[0]
        raise ValueError(f"vertices: the polygon is self-intersecting (edges {int(i)} and {int(j)} meet)")


def _polygon_interior_angles_deg(vertices: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Interior angles (k,) in degrees at each vertex of a counter-clockwise polygon."""
    previous = np.roll(vertices, 1, axis=0) - vertices
    following = np.roll(vertices, -1, axis=0) - vertices
    angle = np.arctan2(previous[:, 1], previous[:, 0]) - np.arctan2(following[:, 1], following[:, 0])
    angles: npt.NDArray[np.float64] = np.degrees(np.mod(angle, 2.0 * np.pi))
    return angles


def _subdivide_closed_polyline(vertices: npt.NDArray[np.float64], edge_length: float) -> npt.NDArray[np.float64]:
    pieces = []
    for start, end in zip(vertices, np.roll(vertices, -1, axis=0)):
        count = max(1, int(np.ceil(np.linalg.norm(end - start) / edge_length - 1e-9)))
        fractions = np.arange(count)[:, None] / count
        pieces.append(start + fractions * (end - start))
    return np.concatenate(pieces)


def distance_to_boundary(mesh: Mesh2D, point: npt.ArrayLike) -> float:
    """Distance (m) from `point` (2,) to the mesh's boundary polygon (its edges), inside or outside."""
    start = mesh.nodes[mesh.boundary]
    edge = np.roll(start, -1, axis=0) - start
    offset = np.asarray(point, dtype=float) - start
    along = np.clip(np.einsum("ij,ij->i", offset, edge) / np.einsum("ij,ij->i", edge, edge), 0.0, 1.0)
    return float(np.min(np.linalg.norm(offset - along[:, None] * edge, axis=1)))
