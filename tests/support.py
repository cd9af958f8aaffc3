"""Shared test data and helpers."""

import numpy as np

FOAM = dict(E=2.0e5, nu=0.3, thickness=0.01)


def boundary_node_near(mesh, point) -> int:
    """The boundary node closest to `point` (metres)."""
    loop = mesh.boundary
    return int(loop[np.argmin(np.linalg.norm(mesh.nodes[loop] - np.asarray(point), axis=1))])
