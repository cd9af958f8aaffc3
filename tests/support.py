"""Shared test data and helpers."""

import numpy as np

FOAM = dict(E=2.0e5, nu=0.3, thickness=0.01)


def boundary_node_near(mesh, point) -> int:
    """The boundary node closest to `point` (metres)."""
    loop = mesh.boundary
    return int(loop[np.argmin(np.linalg.norm(mesh.nodes[loop] - np.asarray(point), axis=1))])


def cross2(a, b):
    """z-component of the cross product of 2D vectors (..., 2)."""
    a, b = np.asarray(a), np.asarray(b)
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
