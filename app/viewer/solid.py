"""Scene geometry of 3D objects: the surface of a tetrahedral mesh and hemispherical fingertips.

The first half of the 3D path: a 3D result adapter (once issue 4 defines the document) builds its
`SceneModel` from `solid_geometry`, `hemisphere_tip` and per-frame (n_nodes, 3) displacements, with
`table_height_m` set and table contacts named "table".
"""

from __future__ import annotations

import numpy as np

from app.viewer.scene_data import ObjectGeometry, TipShape
from app.viewer.shapes import tetrahedra_surface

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
