"""Synthetic viewer inputs of any size: a frictional result document on an ellipse sheet and a 3D
tetrahedral box (used by the tests and bench/bench_viewer.py)."""

from __future__ import annotations

import numpy as np

from solver.mesh import Mesh2D, ellipse_mesh


def sheet_mesh(target_nodes: int, semi_axes_m: tuple[float, float] = (0.06, 0.05)) -> Mesh2D:
    """An ellipse mesh with about `target_nodes` nodes (edge length from the area per node)."""
    area = np.pi * semi_axes_m[0] * semi_axes_m[1]
    return ellipse_mesh(semi_axes_m, float(np.sqrt(1.8 * area / target_nodes)), (0.0, 0.0), 0.0)


def frictional_document(mesh: Mesh2D, n_frames: int, thickness_m: float = 0.01) -> dict:
    """A frictional result document (valid for `app.results.FrictionalResult`): F1 below and F2 above squeeze
    along y; the field u(x, y) = s·(0.1 x y, -0.2 y) grows linearly; one contact event per frame after the first."""
    nodes, loop = mesh.nodes, mesh.boundary
    bottom, top = int(loop[np.argmin(nodes[loop, 1])]), int(loop[np.argmax(nodes[loop, 1])])
    radius = 0.02
    events, frames = [], []
    depth = 0.002
    for k in range(n_frames):
        s = depth * k / max(n_frames - 1, 1)
        displacements = s * np.column_stack([0.1 * nodes[:, 0] * nodes[:, 1] / 0.05**2, -0.2 * nodes[:, 1] / 0.05])
        if k > 0:
            events.append(
                {"type": "A", "finger": "F1" if k % 2 else "F2", "node": bottom if k % 2 else top, "parameter": s, "phase": "squeeze"}
            )
        fingers, work = {}, {}
        for name, node, sign in (("F1", bottom, -1.0), ("F2", top, 1.0)):
            force = [0.0, -sign * 50.0 * s]
            center = nodes[node] + displacements[node] + [0.0, sign * radius]
            mode = "slide" if (name == "F2" and k % 3 == 2) else "stick"
            fingers[name] = {"position": center.tolist(), "contacts": [{"node": node, "mode": mode, "force": force}], "force": force}
            work[name] = 0.5 * float(np.dot(force, displacements[node]))  # force and displacement both grow linearly
        frames.append(
            {
                "phase": "squeeze",
                "parameter": s,
                "events": [len(events) - 1] if k > 0 else [],
                "fingers": fingers,
                "work": work,
                "displacements": displacements.tolist(),
            }
        )
    translations = {
        name: np.subtract(frames[-1]["fingers"][name]["position"], frames[0]["fingers"][name]["position"]) for name in ("F1", "F2")
    }
    summary = {
        "parameter_range": [0.0, depth],
        "counts": {"A": len(events), "B": 0, "C": 0, "D": 0},
        "work": frames[-1]["work"],
        "translations": {name: translation.tolist() for name, translation in translations.items()},
        "force_along_translation": {
            name: {
                edge: float(np.dot(frames[k]["fingers"][name]["force"], translation) / np.linalg.norm(translation))
                for edge, k in (("start", 0), ("end", -1))
            }
            for name, translation in translations.items()
        },
    }
    return {
        "schema": 1,
        "analysis": "frictional",
        "name": "synthetic",
        "status": "completed",
        "reason": "squeeze completed",
        "mesh": {"nodes": nodes.tolist(), "triangles": mesh.triangles.tolist(), "boundary": loop.tolist()},
        "material": {"E": 2.0e5, "nu": 0.3, "thickness": thickness_m},
        "fingers": {"F1": {"node": bottom, "tip_radius": radius, "mu": 0.4}, "F2": {"node": top, "tip_radius": radius, "mu": 0.4}},
        "events": events,
        "frames": frames,
        "trajectories": {name: [f["fingers"][name]["position"] for f in frames] for name in ("F1", "F2")},
        "phases": {"squeeze": summary},
        "work": summary["work"],
        "counts": summary["counts"],
        "force_along_translation": summary["force_along_translation"],
    }


def box_tetrahedra(cells: int, size_m: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """A cube of side size_m split into cells³ cubes of 6 tetrahedra each: nodes ((cells+1)³, 3), tets (6·cells³, 4)."""
    ticks = np.linspace(0.0, size_m, cells + 1)
    nodes = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 3)
    index = np.arange((cells + 1) ** 3).reshape(cells + 1, cells + 1, cells + 1)
    corners = np.stack([index[i : cells + i, j : cells + j, k : cells + k].reshape(-1) for i, j, k in np.ndindex(2, 2, 2)], axis=1)
    c = corners  # cube corner (i, j, k) is column 4i + 2j + k
    paths = [(1, 3), (1, 5), (2, 3), (2, 6), (4, 5), (4, 6)]
    tets = np.concatenate([np.stack([c[:, 0], c[:, a], c[:, b], c[:, 7]], axis=1) for a, b in paths])
    return nodes, tets
