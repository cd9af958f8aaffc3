"""Force closure of frictional point contacts on a rigid body (Algorithm 2, step 1, thesis §5.4).

Step 1 of Algorithm 2 checks whether the two fingertip contacts p_i, p_j and the centre of the
table triangle △p_q p_r p_s would hold the object in force closure if it were rigid, "applying the
procedure from (43)". The copy of the thesis in this project has no bibliography, so reference 43
cannot be identified from it; this module implements the standard qualitative test for 3D
frictional point contacts (the linear-programming formulation of Trinkle, the thesis' ref. 23, and
of Liu's qualitative test for 3-D frictional grasps), stated and justified here:

- Each contact k at p_k with inward unit normal n̂_k and friction coefficient μ_k admits forces
  in the Coulomb cone {f : |f − (f·n̂)n̂| ≤ μ f·n̂}. It is replaced by the inscribed polyhedral
  cone spanned by the `cone_edges` vectors n̂_k + μ_k(cos φ t̂₁ + sin φ t̂₂), φ = 2πl/`cone_edges`.
  The inscribed cone lies inside the true one, so closure with it implies true force closure
  (the test is conservative; with 8 edges it misses at most a μ(1 − cos 22.5°) ≈ 7.6 % sliver of
  each cone).
- Each edge force f gives a primitive wrench w = (f, (p − c) × f / L) about a reference point c
  (the centroid of the contacts) with torques scaled by a length L (their spread) for
  conditioning; neither choice changes the answer.
- The grasp is force closure iff the primitive wrenches positively span R⁶, i.e. the origin is an
  interior point of their convex hull (Mishra, Schwartz & Sharir 1987; Murray, Li & Sastry 1994,
  Prop. 5.2). A finite set W positively spans R⁶ iff (a) it spans R⁶ linearly and (b) some strictly
  positive combination of it vanishes, W λ = 0 with λ > 0 (if (b) holds, any x = W μ with μ of any
  sign equals W(μ + sλ) with s large enough that μ + sλ ≥ 0; conversely, for positive spanning
  −Σw is a non-negative combination, and adding Σw gives a strictly positive null combination).
- (a) is a rank test (SVD); (b) is the LP  max t  s.t.  W λ = 0, Σλ = 1, λ ≥ t, solved with
  `scipy.optimize.linprog` (HiGHS): (b) holds iff the optimum t* > 0. t* is also reported as a
  scale-free margin (0 when closure is lost).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from solver.mesh3d import Mesh3D

DEFAULT_CONE_EDGES = 8
_MARGIN_TOLERANCE = 1e-9
_RANK_TOLERANCE = 1e-9


@dataclass(frozen=True)
class ClosureResult:
    """Outcome of the force-closure test.

    force_closure: the primitive wrenches positively span R⁶
    rank: rank of the (6, k·cone_edges) primitive wrench matrix
    margin: the LP optimum t* (smallest weight of a normalised strictly positive null
        combination), > 0 iff condition (b) holds; dimensionless
    """

    force_closure: bool
    rank: int
    margin: float


def primitive_wrenches(
    points: npt.NDArray[np.float64],
    inward_normals: npt.NDArray[np.float64],
    friction: float | npt.NDArray[np.float64],
    cone_edges: int = DEFAULT_CONE_EDGES,
) -> npt.NDArray[np.float64]:
    """Primitive wrenches (6, k·cone_edges) of the linearised friction cones, torque rows scaled by length.

    points: (k, 3) float, metres; inward_normals: (k, 3), pointing into the object;
    friction: μ ≥ 0, one value or (k,). Forces are dimensionless edge vectors; torques are taken
    about the contacts' centroid and divided by their spread (metres).
    """
    points = _as_vectors(points, "points")
    normals = _as_vectors(inward_normals, "inward_normals")
    if normals.shape != points.shape:
        raise ValueError(f"inward_normals must have shape {points.shape}, got {normals.shape}")
    lengths = np.linalg.norm(normals, axis=1)
    if np.any(lengths <= 0):
        raise ValueError("inward_normals: every normal must be non-zero")
    normals = normals / lengths[:, None]
    mu = np.broadcast_to(np.asarray(friction, dtype=float), (len(points),))
    if not np.all(np.isfinite(mu)) or np.any(mu < 0):
        raise ValueError(f"friction: coefficients must be finite and >= 0, got {friction}")
    if int(cone_edges) != cone_edges or cone_edges < 3:
        raise ValueError(f"cone_edges must be an integer >= 3, got {cone_edges}")
    helper = np.where(np.abs(normals[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    tangent1 = np.cross(normals, helper)
    tangent1 /= np.linalg.norm(tangent1, axis=1, keepdims=True)
    tangent2 = np.cross(normals, tangent1)
    angles = 2.0 * np.pi * np.arange(int(cone_edges)) / int(cone_edges)
    forces = (
        normals[:, None, :]
        + mu[:, None, None] * (np.cos(angles)[None, :, None] * tangent1[:, None, :] + np.sin(angles)[None, :, None] * tangent2[:, None, :])
    ).reshape(-1, 3)
    center = points.mean(axis=0)
    spread = max(float(np.linalg.norm(points - center, axis=1).max()), 1e-300)
    arms = np.repeat(points - center, int(cone_edges), axis=0) / spread
    return np.vstack([forces.T, np.cross(arms, forces).T])


def force_closure(
    points: npt.NDArray[np.float64],
    inward_normals: npt.NDArray[np.float64],
    friction: float | npt.NDArray[np.float64],
    cone_edges: int = DEFAULT_CONE_EDGES,
) -> ClosureResult:
    """Whether frictional point contacts hold a rigid body in force closure (see the module docstring)."""
    wrenches = primitive_wrenches(points, inward_normals, friction, cone_edges)
    singular = np.linalg.svd(wrenches, compute_uv=False)
    rank = int(np.sum(singular > _RANK_TOLERANCE * singular[0]))
    count = wrenches.shape[1]
    # Variables (λ_1..λ_count, t); minimise −t.
    objective = np.zeros(count + 1)
    objective[-1] = -1.0
    equality = np.zeros((7, count + 1))
    equality[:6, :count] = wrenches
    equality[6, :count] = 1.0
    rhs = np.zeros(7)
    rhs[6] = 1.0
    inequality = np.hstack([-np.eye(count), np.ones((count, 1))])  # t − λ_i ≤ 0
    from scipy.optimize import linprog  # scipy.optimize: 0.15-0.4 s of imports, paid only by a force-closure test

    result = linprog(
        objective,
        A_ub=inequality,
        b_ub=np.zeros(count),
        A_eq=equality,
        b_eq=rhs,
        bounds=[(0.0, None)] * count + [(None, None)],
        method="highs",
    )
    if result.status == 2:  # infeasible: no non-negative null combination at all
        margin = 0.0
    elif result.status != 0:
        raise RuntimeError(f"force-closure LP failed: {result.message}")
    else:
        assert result.x is not None  # status 0: HiGHS returns the optimum
        margin = max(0.0, float(result.x[-1]))
    closure = rank == 6 and margin > _MARGIN_TOLERANCE / count
    return ClosureResult(force_closure=closure, rank=rank, margin=margin)


def pickup_force_closure(
    mesh: Mesh3D,
    finger_nodes: tuple[int, int],
    table_triangle: tuple[int, int, int],
    finger_friction: float,
    table_friction: float,
    cone_edges: int = DEFAULT_CONE_EDGES,
) -> ClosureResult:
    """Algorithm 2, step 1: do p_i, p_j and the centre of △p_q p_r p_s form force closure on the rigid shape?

    finger_nodes: surface node ids (i, j); their inward normals are the negated area-weighted means
    of the adjacent surface triangles' outward normals. table_triangle: a surface triangle
    (q, r, s); the contact is its centroid with the triangle's inward normal (the table's push).
    """
    surface_nodes = set(mesh.surface_nodes.tolist())
    for name, ids in (("finger_nodes", finger_nodes), ("table_triangle", table_triangle)):
        for node in ids:
            if int(node) not in surface_nodes:
                raise ValueError(f"{name}: node {node} is not a surface node of the mesh")
    if len(finger_nodes) != 2 or finger_nodes[0] == finger_nodes[1]:
        raise ValueError(f"finger_nodes must be two distinct node ids, got {finger_nodes}")
    triangle = np.sort(np.asarray(table_triangle, dtype=np.int64))
    rows = np.flatnonzero(np.all(np.sort(mesh.surface, axis=1) == triangle, axis=1))
    if len(rows) != 1:
        raise ValueError(f"table_triangle: {list(table_triangle)} is not a surface triangle of the mesh")
    corners = mesh.nodes[mesh.surface]
    area_normals = 0.5 * np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    vertex_normals = np.zeros_like(mesh.nodes)
    for k in range(3):
        np.add.at(vertex_normals, mesh.surface[:, k], area_normals)
    fingers = np.asarray(finger_nodes, dtype=np.int64)
    points = np.vstack([mesh.nodes[fingers], corners[rows[0]].mean(axis=0)])
    normals = -np.vstack([vertex_normals[fingers], area_normals[rows[0]]])
    friction = np.array([finger_friction, finger_friction, table_friction], dtype=float)
    return force_closure(points, normals, friction, cone_edges)


def _as_vectors(values: npt.NDArray[np.float64], name: str) -> npt.NDArray[np.float64]:
    array = np.asarray(values, dtype=float)
    if array.ndim != 2 or array.shape[1] != 3 or len(array) == 0:
        raise ValueError(f"{name} must have shape (k >= 1, 3), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array
