"""Server-side picking: a ray from the browser's camera against the drawn surface (pure NumPy)."""

from __future__ import annotations

import numpy as np


def ray_surface_hit(origin_m: np.ndarray, direction: np.ndarray, vertices_m: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """Nearest intersection (3,) of the ray origin + t·direction (t > 0) with the triangles, or None.

    Möller–Trumbore over all faces at once; both sides of a triangle count.

    Args:
        origin_m: (3,) ray origin, world frame.
        direction: (3,) ray direction (any length).
        vertices_m: (V, 3) surface vertices, world frame.
        faces: (F, 3) vertex indices.
    """
    origin = np.asarray(origin_m, dtype=float)
    direction = np.asarray(direction, dtype=float)
    a = vertices_m[faces[:, 0]].astype(float)
    edge1 = vertices_m[faces[:, 1]] - a
    edge2 = vertices_m[faces[:, 2]] - a
    p = np.cross(direction, edge2)
    determinant = np.einsum("ij,ij->i", edge1, p)
    scale = np.linalg.norm(edge1, axis=1) * np.linalg.norm(edge2, axis=1) * np.linalg.norm(direction)
    usable = np.abs(determinant) > 1e-12 * scale
    inverse = np.zeros_like(determinant)
    inverse[usable] = 1.0 / determinant[usable]
    s = origin - a
    u = np.einsum("ij,ij->i", s, p) * inverse
    q = np.cross(s, edge1)
    v = (q @ direction) * inverse
    t = np.einsum("ij,ij->i", edge2, q) * inverse
    hit = usable & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    if not hit.any():
        return None
    return origin + t[hit].min() * direction


def nearest_node(point_m: np.ndarray, candidates: np.ndarray, positions_m: np.ndarray) -> int:
    """The id among `candidates` whose position (rows of positions_m (n, 3), indexed by id) is closest to point_m."""
    candidates = np.asarray(candidates, dtype=np.int64)
    distances = np.linalg.norm(positions_m[candidates] - np.asarray(point_m), axis=1)
    return int(candidates[np.argmin(distances)])
