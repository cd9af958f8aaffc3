"""Triangle surfaces drawn by the viewer, built once per object or fingertip (pure NumPy, no viser).

All lengths in metres; vertices (n, 3) float32 in the frame named by each function; faces (m, 3) int32
wound counter-clockwise seen from outside (outward normals).
"""

from __future__ import annotations

import numpy as np


def signed_area(points_m: np.ndarray) -> float:
    """Shoelace area (m²) of the closed polygon `points_m` (k, 2): positive when counter-clockwise."""
    x, y = points_m[:, 0], points_m[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def extrude_planar_mesh(
    nodes_m: np.ndarray, triangles: np.ndarray, boundary: np.ndarray, thickness_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The closed prism of a planar mesh extruded along +z from z = 0 to z = thickness_m.

    Args:
        nodes_m: (n, 2) node positions in the object plane.
        triangles: (t, 3) node indices, either winding.
        boundary: (b,) the boundary loop's node indices, in order, either direction.
        thickness_m: the sheet's thickness.

    Returns:
        vertices (2n, 3): vertex i is node i on the bottom face, vertex n + i the same node on the top face;
        faces (2t + 2b, 3): top, bottom and side walls.
    """
    n = len(nodes_m)
    triangles = np.asarray(triangles, dtype=np.int64)
    first = nodes_m[triangles[:, 0]]
    u, v = nodes_m[triangles[:, 1]] - first, nodes_m[triangles[:, 2]] - first
    cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    ccw = np.where((cross > 0)[:, None], triangles, triangles[:, ::-1])
    loop = np.asarray(boundary, dtype=np.int64)
    if signed_area(nodes_m[loop]) < 0:
        loop = loop[::-1]
    p, q = loop, np.roll(loop, -1)
    walls = np.concatenate([np.stack([p, q, q + n], axis=1), np.stack([p, q + n, p + n], axis=1)])
    faces = np.concatenate([ccw + n, ccw[:, ::-1], walls]).astype(np.int32)
    return extruded_vertices(nodes_m, thickness_m), faces


def extruded_vertices(points_m: np.ndarray, thickness_m: float) -> np.ndarray:
    """(2n, 3) float32: the (n, 2) points at z = 0, then at z = thickness_m (the layout of extrude_planar_mesh)."""
    n = len(points_m)
    vertices = np.empty((2 * n, 3), dtype=np.float32)
    vertices[:n, :2] = points_m
    vertices[n:, :2] = points_m
    vertices[:n, 2] = 0.0
    vertices[n:, 2] = thickness_m
    return vertices


def half_disc_prism(radius_m: float, height_m: float, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A 2D fingertip: the half-disc x >= 0 of radius_m about the origin, extruded from z = 0 to height_m.

    The curved side faces local +x (towards the object); rotate about z to aim it.
    """
    angles = np.linspace(-np.pi / 2, np.pi / 2, segments + 1)
    outline = np.column_stack([radius_m * np.cos(angles), radius_m * np.sin(angles)])
    k = len(outline)
    fan = np.column_stack([np.zeros(k - 2, dtype=np.int64), np.arange(1, k - 1), np.arange(2, k)])
    return extrude_planar_mesh(outline, fan, np.arange(k), height_m)


def table_slab(object_vertices_m: np.ndarray, height_m: float, width_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The table: a square slab `width_m` wide, its top face at z = height_m, centred under the bounding box of
    `object_vertices_m` (k, 3), 1/500 of its width thick."""
    center = 0.5 * (object_vertices_m.min(axis=0) + object_vertices_m.max(axis=0))
    corners = center[:2] + 0.5 * width_m * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    thickness = 0.002 * width_m
    vertices, faces = extrude_planar_mesh(corners, np.array([[0, 1, 2], [0, 2, 3]]), np.arange(4), thickness)
    vertices[:, 2] += height_m - thickness
    return vertices, faces


def tetrahedra_surface(tetrahedra: np.ndarray, nodes_m: np.ndarray) -> np.ndarray:
    """(f, 3) int32 boundary triangles of a tetrahedral mesh (faces used by exactly one tetrahedron), wound outwards.

    Args:
        tetrahedra: (t, 4) node indices.
        nodes_m: (n, 3) node positions, used to orient each face away from its tetrahedron.
    """
    tetrahedra = np.asarray(tetrahedra, dtype=np.int64)
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    faces = tetrahedra[:, local].reshape(-1, 3)
    opposite = tetrahedra[:, [0, 1, 2, 3]].reshape(-1)
    keys = np.sort(faces, axis=1)
    if len(nodes_m) < 2**21:  # each sorted face as one int64, in the same order: a 1D sort, ten times faster than by rows
        keys = (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]
        _, first, counts = np.unique(keys, return_index=True, return_counts=True)
    else:
        _, first, counts = np.unique(keys, axis=0, return_index=True, return_counts=True)
    once = first[counts == 1]
    surface, apex = faces[once], nodes_m[opposite[once]]
    a, b, c = nodes_m[surface[:, 0]], nodes_m[surface[:, 1]], nodes_m[surface[:, 2]]
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), apex - a) > 0
    surface[inward] = surface[inward][:, ::-1]
    return surface.astype(np.int32)


def vertex_normals(faces: np.ndarray, nodes_m: np.ndarray) -> np.ndarray:
    """(n, 3) unit area-weighted normals of the outward-wound triangles `faces` (f, 3) at each of the nodes
    `nodes_m` (n, 3); zero rows for nodes on no face."""
    a, b, c = (nodes_m[faces[:, k]] for k in range(3))
    normals = np.zeros((len(nodes_m), 3))
    np.add.at(normals, faces.ravel(), np.repeat(np.cross(b - a, c - a), 3, axis=0))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def rotation_about_z_wxyz(angle_rad: float) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z) of a rotation by angle_rad about +z."""
    return np.array([np.cos(angle_rad / 2), 0.0, 0.0, np.sin(angle_rad / 2)])
