"""Linear finite elements: plane-stress constant-strain triangles (thesis eqs. 3.1–3.3, 3.6–3.7)
and linear (constant-strain) tetrahedra with lumped gravity for solids (eqs. 5.1–5.3, §5.2).

DOF order everywhere is node-major: `[x0, y0, x1, y1, ...]` (3D: `[x0, y0, z0, ...]`).
Units: metres, pascals, newtons, joules.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

GRAVITY = 9.8
"""Gravitational acceleration g, m/s², the thesis' value (§5.2); gravity acts along −z."""

# Local faces (b, c, d), (a, d, c), (a, b, d), (a, c, b) of a positively oriented tetrahedron
# (a, b, c, d): face k is opposite vertex k and its right-hand normal points out of the element.
TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


def check_material(E: float, nu: float, thickness: float | None = None) -> None:
    """Raise ValueError naming the argument unless E > 0, -1 < nu < 0.5 and thickness > 0, all finite."""
    if not (np.isfinite(E) and E > 0):
        raise ValueError(f"E (Young's modulus, Pa) must be positive and finite, got {E}")
    if not (np.isfinite(nu) and -1.0 < nu < 0.5):
        raise ValueError(f"nu (Poisson's ratio) must lie in (-1, 0.5), got {nu}")
    if thickness is not None and not (np.isfinite(thickness) and thickness > 0):
        raise ValueError(f"thickness (m) must be positive and finite, got {thickness}")


def plane_stress_elasticity(E: float, nu: float) -> npt.NDArray[np.float64]:
    """(3, 3) matrix D with (σx, σy, τxy) = D (εx, εy, γxy): Hooke's law (3.2) in plane stress."""
    D: npt.NDArray[np.float64] = E / (1.0 - nu**2) * np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - nu)]])
    return D


def triangle_strain_operators(
    nodes: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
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
    nodes: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64], E: float, nu: float, thickness: float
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


def assemble(element_matrices: npt.NDArray[np.float64], elements: npt.NDArray[np.int64], dofs_per_node: int, n_nodes: int) -> sp.csr_matrix:
    """Sum element matrices (e, k·d, k·d) over elements (e, k) into a symmetric CSR matrix (n·d, n·d)."""
    element_dofs = (dofs_per_node * elements[:, :, None] + np.arange(dofs_per_node)).reshape(len(elements), -1)
    rows = np.repeat(element_dofs, element_dofs.shape[1], axis=1).ravel()
    cols = np.tile(element_dofs, (1, element_dofs.shape[1])).ravel()
    size = dofs_per_node * n_nodes
    matrix = sp.coo_matrix((element_matrices.ravel(), (rows, cols)), shape=(size, size)).tocsr()
    matrix.sum_duplicates()
    return matrix


def rigid_modes(nodes: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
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


def element_strains(
    nodes: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64], displacements: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Strains (t, 3) = (εx, εy, γxy) of each CST element under nodal displacements (n, 2), metres."""
    B, _ = triangle_strain_operators(np.asarray(nodes, float), np.asarray(triangles, np.int64))
    element_displacements = np.asarray(displacements, float)[triangles].reshape(len(triangles), 6)
    strains: npt.NDArray[np.float64] = np.einsum("eij,ej->ei", B, element_displacements)
    return strains


def element_stresses(
    nodes: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64], displacements: npt.NDArray[np.float64], E: float, nu: float
) -> npt.NDArray[np.float64]:
    """Plane stresses (t, 3) = (σx, σy, τxy), Pa, of each CST element (eq. 3.2)."""
    check_material(E, nu)
    return element_strains(nodes, triangles, displacements) @ plane_stress_elasticity(E, nu).T


def isotropic_elasticity(E: float, nu: float) -> npt.NDArray[np.float64]:
    """(6, 6) matrix D with σ = D ε for ε = (εx, εy, εz, γxy, γxz, γyz), the order of (5.1).

    It is the Hessian of the strain-energy density of (5.2): with G = E / (2(1 + ν)) and
    λ = 2Gν / (1 − 2ν), σ_ii = 2G ε_ii + λ(εx + εy + εz) and τ = G γ.
    """
    check_material(E, nu)
    shear = E / (2.0 * (1.0 + nu))
    lame = 2.0 * shear * nu / (1.0 - 2.0 * nu)
    D = np.zeros((6, 6))
    D[:3, :3] = lame
    D[np.arange(3), np.arange(3)] += 2.0 * shear
    D[np.arange(3, 6), np.arange(3, 6)] = shear
    return D


def tetrahedron_volumes(nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Signed volumes (t,), m³, of tetrahedra (t, 4) over nodes (n, 3); positive when positively oriented.

    Tetrahedron (a, b, c, d) is positively oriented when det[b − a, c − a, d − a] > 0.
    """
    corners = np.asarray(nodes, dtype=float)[np.asarray(tets, dtype=np.int64)]
    volumes: npt.NDArray[np.float64] = np.linalg.det(corners[:, 1:] - corners[:, :1]) / 6.0
    return volumes


def tetrahedral_strain_operators(
    nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Constant strain-displacement matrices of linear tetrahedra (eq. 5.1).

    Returns `(B, volumes)`: B (t, 6, 12) maps an element's DOFs (x0, y0, z0, ..., z3), metres, to
    its strain (εx, εy, εz, γxy, γxz, γyz); volumes (t,) m³, signed. A linear field u takes the
    values u_k at the corners p_k, so (p_k − p_0)·∇u = u_k − u_0 for k = 1, 2, 3: the shape
    function gradients are the columns of X⁻¹ (X's rows p_k − p_0) and ∇N_0 = −Σ ∇N_k.
    """
    corners = np.asarray(nodes, dtype=float)[np.asarray(tets, dtype=np.int64)]
    edges = corners[:, 1:] - corners[:, :1]  # (t, 3, 3), rows p_k − p_0
    volumes = np.linalg.det(edges) / 6.0
    inverse = np.linalg.inv(edges)  # (t, 3 coords, 3 corners): column k is ∇N_{k+1}
    gradients = np.concatenate([-inverse.sum(axis=2, keepdims=True), inverse], axis=2)  # (t, 3, 4)
    dx, dy, dz = gradients[:, 0], gradients[:, 1], gradients[:, 2]
    B = np.zeros((len(corners), 6, 12))
    B[:, 0, 0::3] = dx
    B[:, 1, 1::3] = dy
    B[:, 2, 2::3] = dz
    B[:, 3, 0::3], B[:, 3, 1::3] = dy, dx
    B[:, 4, 0::3], B[:, 4, 2::3] = dz, dx
    B[:, 5, 1::3], B[:, 5, 2::3] = dz, dy
    return B, volumes


def tetrahedral_stiffness(nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64], E: float, nu: float) -> sp.csr_matrix:
    """Stiffness K (3n, 3n) of a solid of linear tetrahedra: U = ½ ΔᵀKΔ equals the strain energy (5.2).

    nodes: (n, 3) float, metres; tets: (t, 4) int, positively oriented; E in Pa. DOFs node-major.
    """
    check_material(E, nu)
    nodes, tets = _check_tet_arrays(nodes, tets)
    B, volumes = tetrahedral_strain_operators(nodes, tets)
    _check_positive_volumes(volumes)
    D = isotropic_elasticity(E, nu)
    element_matrices = volumes[:, None, None] * np.einsum("eki,kl,elj->eij", B, D, B)
    return assemble(element_matrices, tets, dofs_per_node=3, n_nodes=len(nodes))


def lumped_mass_fractions(nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """(n,) each node's share of a uniform-density solid's mass: a quarter of each of its tetrahedra's
    volume, over the total (sums to 1). `fractions @ (nodes + u)` is the exact centre of mass for any
    displacement u linear in each tetrahedron (the mean of a tetrahedron's vertices is its centroid)."""
    nodes, tets = _check_tet_arrays(nodes, tets)
    volumes = tetrahedron_volumes(nodes, tets)
    _check_positive_volumes(volumes)
    shares = np.repeat(volumes / (4.0 * volumes.sum()), 4)
    fractions: npt.NDArray[np.float64] = np.bincount(tets.ravel(), weights=shares, minlength=len(nodes)).astype(np.float64)
    return fractions


def gravity_loads(nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64], mass: float) -> npt.NDArray[np.float64]:
    """Nodal gravity G (3n,), newtons, of a solid of uniform density (§5.2).

    Each tetrahedron weighs m·g·V_e/V (V the total volume, g = `GRAVITY`) along −z, shared equally
    by its four vertices. Hence t_z·G = −mg, and, the tetrahedron's centroid being the mean of its
    vertices, r_x·G = −mg·y_c and r_y·G = mg·x_c with (x_c, y_c) the centre of mass: G is orthogonal
    to t_x, t_y, r_z always, and to r_x, r_y when the origin lies on the vertical through the
    centre of mass (the thesis puts the origin there).
    """
    if not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"mass (kg) must be positive and finite, got {mass}")
    loads = np.zeros((len(nodes), 3))
    loads[:, 2] = -mass * GRAVITY * lumped_mass_fractions(nodes, tets)
    return loads.ravel()


def tetrahedral_strains(
    nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64], displacements: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Strains (t, 6) = (εx, εy, εz, γxy, γxz, γyz) of each tetrahedron under displacements (n, 3), metres."""
    nodes, tets = _check_tet_arrays(nodes, tets)
    B, _ = tetrahedral_strain_operators(nodes, tets)
    element_displacements = np.asarray(displacements, float)[tets].reshape(len(tets), 12)
    strains: npt.NDArray[np.float64] = np.einsum("eij,ej->ei", B, element_displacements)
    return strains


def tetrahedral_stresses(
    nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64], displacements: npt.NDArray[np.float64], E: float, nu: float
) -> npt.NDArray[np.float64]:
    """Stresses (t, 6) = (σx, σy, σz, τxy, τxz, τyz), Pa, of each tetrahedron (Hooke's law from 5.2)."""
    return tetrahedral_strains(nodes, tets, displacements) @ isotropic_elasticity(E, nu).T


def _check_tet_arrays(nodes: npt.NDArray[np.float64], tets: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    nodes = np.asarray(nodes, dtype=float)
    tets = np.asarray(tets)
    if nodes.ndim != 2 or nodes.shape[1] != 3:
        raise ValueError(f"nodes must have shape (n, 3), got {nodes.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0:
        raise ValueError(f"tets must have shape (t >= 1, 4), got {tets.shape}")
    if not np.issubdtype(tets.dtype, np.integer):
        raise ValueError(f"tets must hold integer node ids, got dtype {tets.dtype}")
    if tets.min() < 0 or tets.max() >= len(nodes):
        raise ValueError(f"tets: node ids must lie in [0, {len(nodes) - 1}]")
    return nodes, tets.astype(np.int64)


def _check_positive_volumes(volumes: npt.NDArray[np.float64]) -> None:
    if np.any(volumes <= 0):
        raise ValueError(f"tets: tetrahedron {int(np.flatnonzero(volumes <= 0)[0])} is inverted or degenerate")
