"""Linear finite elements: plane-stress constant-strain triangles (thesis eqs. 3.1–3.3, 3.6–3.7).

DOF order everywhere is node-major: `[x0, y0, x1, y1, ...]` (3D: `[x0, y0, z0, ...]`).
Units: metres, pascals, newtons, joules.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def check_material(E: float, nu: float, thickness: float | None = None) -> None:
    """Raise ValueError naming the argument unless E > 0, -1 < nu < 0.5 and thickness > 0, all finite."""
    if not (np.isfinite(E) and E > 0):
        raise ValueError(f"E (Young's modulus, Pa) must be positive and finite, got {E}")
    if not (np.isfinite(nu) and -1.0 < nu < 0.5):
        raise ValueError(f"nu (Poisson's ratio) must lie in (-1, 0.5), got {nu}")
    if thickness is not None and not (np.isfinite(thickness) and thickness > 0):
        raise ValueError(f"thickness (m) must be positive and finite, got {thickness}")


def plane_stress_elasticity(E: float, nu: float) -> np.ndarray:
    """(3, 3) matrix D with (σx, σy, τxy) = D (εx, εy, γxy): Hooke's law (3.2) in plane stress."""
    return E / (1.0 - nu**2) * np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - nu)]])


def triangle_strain_operators(nodes: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Constant strain-displacement matrices of linear triangles (eq. 3.1).

    Returns `(B, areas)`: B (t, 3, 6) maps an element's DOFs (x0, y0, x1, y1, x2, y2), metres, to
    its strain (εx, εy, γxy); areas (t,) m².
    """
    p = nodes[triangles]  # (t, 3, 2)
    x, y = p[..., 0], p[..., 1]
    b = np.stack([y[:, 1] - y[:, 2], y[:, 2] - y[:, 0], y[:, 0] - y[:, 1]], axis=1)
    c = np.stack([x[:, 2] - x[:, 1], x[:, 0] - x[:, 2], x[:, 1] - x[:, 0]], axis=1)
    areas = 0.5 * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    B = np.zeros((len(triangles), 3, 6))
    B[:, 0, 0::2] = b
    B[:, 1, 1::2] = c
    B[:, 2, 0::2] = c
    B[:, 2, 1::2] = b
    B /= (2.0 * areas)[:, None, None]
    return B, areas


def plane_stress_stiffness(
    nodes: np.ndarray, triangles: np.ndarray, E: float, nu: float, thickness: float
) -> sp.csr_matrix:
    """Stiffness K (2n, 2n) of a thin plate of CST elements: U = ½ δᵀKδ equals the strain energy (3.3).

    nodes: (n, 2) float, metres; triangles: (t, 3) int, counter-clockwise; E in Pa; thickness in m.
    """
    check_material(E, nu, thickness)
    nodes = np.asarray(nodes, dtype=float)
    triangles = np.asarray(triangles, dtype=np.int64)
    B, areas = triangle_strain_operators(nodes, triangles)
    if np.any(areas <= 0):
        raise ValueError(f"triangles: triangle {int(np.flatnonzero(areas <= 0)[0])} is inverted or degenerate")
    D = plane_stress_elasticity(E, nu)
    element_matrices = thickness * areas[:, None, None] * np.einsum("eki,kl,elj->eij", B, D, B)
    return assemble(element_matrices, triangles, dofs_per_node=2, n_nodes=len(nodes))


def assemble(
    element_matrices: np.ndarray, elements: np.ndarray, dofs_per_node: int, n_nodes: int
) -> sp.csr_matrix:
    """Sum element matrices (e, k·d, k·d) over elements (e, k) into a symmetric CSR matrix (n·d, n·d)."""
    element_dofs = (dofs_per_node * elements[:, :, None] + np.arange(dofs_per_node)).reshape(len(elements), -1)
    rows = np.repeat(element_dofs, element_dofs.shape[1], axis=1).ravel()
    cols = np.tile(element_dofs, (1, element_dofs.shape[1])).ravel()
    size = dofs_per_node * n_nodes
    matrix = sp.coo_matrix((element_matrices.ravel(), (rows, cols)), shape=(size, size)).tocsr()
    matrix.sum_duplicates()
    return matrix


def rigid_modes(nodes: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n·d, r) of the rigid-body displacements: the null space of K (eq. 3.7).

    2D (r = 3): x translation, y translation, then the rotation field (−y, x) made orthogonal to
    both translations and normalised, exactly as in (3.7). 3D (r = 6): three translations, then the
    rotations about x, y, z, orthonormalised in that order (Gram–Schmidt).
    """
    nodes = np.asarray(nodes, dtype=float)
    n, d = nodes.shape
    if d == 2:
        rotations = [np.column_stack([-nodes[:, 1], nodes[:, 0]]).ravel()]
    elif d == 3:
        x, y, z = nodes.T
        zero = np.zeros(n)
        rotations = [
            np.column_stack([zero, -z, y]).ravel(),
            np.column_stack([z, zero, -x]).ravel(),
            np.column_stack([-y, x, zero]).ravel(),
        ]
    else:
        raise ValueError(f"nodes must have 2 or 3 columns, got {d}")
    basis = []
    for axis in range(d):
        translation = np.zeros((n, d))
        translation[:, axis] = 1.0
        basis.append(translation.ravel() / np.sqrt(n))
    for rotation in rotations:
        for previous in basis:
            rotation = rotation - (previous @ rotation) * previous
        basis.append(rotation / np.linalg.norm(rotation))
    return np.column_stack(basis)


def element_strains(nodes: np.ndarray, triangles: np.ndarray, displacements: np.ndarray) -> np.ndarray:
    """Strains (t, 3) = (εx, εy, γxy) of each CST element under nodal displacements (n, 2), metres."""
    B, _ = triangle_strain_operators(np.asarray(nodes, float), np.asarray(triangles, np.int64))
    element_displacements = np.asarray(displacements, float)[triangles].reshape(len(triangles), 6)
    return np.einsum("eij,ej->ei", B, element_displacements)


def element_stresses(
    nodes: np.ndarray, triangles: np.ndarray, displacements: np.ndarray, E: float, nu: float
) -> np.ndarray:
    """Plane stresses (t, 3) = (σx, σy, τxy), Pa, of each CST element (eq. 3.2)."""
    check_material(E, nu)
    return element_strains(nodes, triangles, displacements) @ plane_stress_elasticity(E, nu).T
