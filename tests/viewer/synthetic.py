"""Synthetic viewer inputs of any size: a frictional result document on an ellipse sheet, a 3D
tetrahedral box and a pickup result written as a summary and its store (used by the tests and
bench/bench_viewer.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from app.store import FrameFields, StoreWriter, WrittenResult, store_path, write_text
from solver.mesh import Mesh2D, ellipse_mesh
from solver.mesh3d import Mesh3D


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


PICKUP_PHASE_SHARES = (("rest", 0.005), ("squeeze", 0.5), ("lift", 0.49), ("carry", 0.005))


def pickup_phases(n_frames: int) -> list[str]:
    """The phase of each of `n_frames` frames: a few at rest, then about half squeeze, half lift, a few of carry."""
    counts = [max(1, round(share * n_frames)) for _, share in PICKUP_PHASE_SHARES]
    counts[2] = n_frames - counts[0] - counts[1] - counts[3]
    return [name for (name, _), count in zip(PICKUP_PHASE_SHARES, counts) for _ in range(count)]


def write_pickup_result(path: Path, mesh: Mesh3D, n_frames: int, contacts_per_frame: int, seed: int = 0) -> WrittenResult:
    """A synthetic pickup result of `mesh` written as a version-2 summary at `path` and its store beside it
    (`app.store`), frame by frame (memory: one frame's field), for results too large to hold inline.

    F1 and F2 squeeze the object from -x and +x and lift it off the table; each frame has about
    `contacts_per_frame` contacts (a third per body, from the surface nodes nearest each body; the table's
    from the start), random modes and small random forces, one contact event after the first frame, and a
    random small displacement field (smooth squeeze plus noise, so the store compresses as a real one would not).
    """
    rng = np.random.default_rng(seed)
    nodes = np.asarray(mesh.nodes, dtype=float)
    surface = np.unique(mesh.surface)
    per_body = max(1, contacts_per_frame // 3)
    near = {
        "F1": surface[np.argsort(nodes[surface, 0])[:per_body]],
        "F2": surface[np.argsort(-nodes[surface, 0])[:per_body]],
        "table": surface[np.argsort(nodes[surface, 2])[:per_body]],
    }
    table_height = float(nodes[:, 2].min())
    radius, size = 0.02, float(np.ptp(nodes[:, 0]))
    phases = pickup_phases(n_frames)
    parameters = {phase: 0.0 for phase in phases}
    events: list[dict] = []
    frames: list[dict] = []
    with StoreWriter(store_path(path), "pickup", len(nodes), 3) as writer:
        for k, phase in enumerate(phases):
            parameters[phase] += 0.0 if phase == "rest" else 2e-5
            depth = parameters["squeeze"]
            writer.append(
                FrameFields(
                    depth * np.column_stack([-nodes[:, 0], 0.3 * nodes[:, 1], 0.3 * nodes[:, 2]]) / size
                    + rng.normal(scale=1e-6, size=nodes.shape)
                )
            )
            bodies = {}
            for name in ("table",) if phase == "rest" else ("F1", "F2", "table"):
                count = int(rng.integers(per_body // 2, per_body + 1)) if name != "table" else per_body
                chosen = near[name][:count]
                forces = rng.normal(scale=0.05, size=(count, 3))
                sliding = rng.random(count) < 0.3
                side = {"F1": -1.0, "F2": 1.0}.get(name)
                position = [0.0, 0.0, table_height] if side is None else [side * (0.5 * size + radius - depth), 0.0, parameters["lift"]]
                bodies[name] = {
                    "position": position,
                    "contacts": [
                        {"node": int(node), "mode": "slide" if slides else "stick", "force": force.tolist()}
                        for node, slides, force in zip(chosen, sliding, forces)
                    ],
                    "force": forces.sum(axis=0).tolist(),
                    "contact_triangles": count // 2,
                }
            if k > 0:
                body = "table" if phase == "rest" else ("F1", "F2")[k % 2]
                node = int(near[body][0])
                events.append({"type": "A", "body": body, "node": node, "parameter": parameters[phase], "phase": phase})
            frames.append(
                {
                    "phase": phase,
                    "parameter": parameters[phase],
                    "load_factor": 1.0,
                    "events": [len(events) - 1] if k > 0 else [],
                    "bodies": bodies,
                }
            )
        reference = writer.close()
    ranges = {phase: [0.0, parameters[phase]] for phase in dict.fromkeys(phases)}
    counts = {phase: {"A": sum(e["phase"] == phase for e in events), "B": 0, "C": 0, "D": 0} for phase in ranges}
    document = {
        "schema": 2,
        "analysis": "pickup",
        "name": f"synthetic pickup, {len(nodes)} nodes",
        "status": "lifted",
        "reason": "synthetic",
        "mesh": {
            "nodes": nodes.tolist(),
            "tets": np.asarray(mesh.tets).tolist(),
            "surface": np.asarray(mesh.surface).tolist(),
            "counts": {"nodes": len(nodes), "surface_nodes": len(surface), "tets": len(mesh.tets), "faces": len(mesh.surface)},
        },
        "rotation": np.eye(3).tolist(),
        "table": {"height": table_height, "triangle": np.asarray(mesh.surface[0]).tolist(), "mu": 0.8},
        "material": {"E": 5.0e4, "nu": 0.03, "mass": 0.42},
        "fingers": {name: {"node": int(near[name][0]), "tip_radius": radius, "mu": 0.8} for name in ("F1", "F2")},
        "force_closure": {"force_closure": True, "rank": 6, "margin": 0.03},
        "eta": 0.2,
        "lift_criterion": "trial",
        "lift_tests": [],
        "lift_depth": parameters["squeeze"],
        "release_height": None,
        "events": events,
        "frames": frames,
        "trajectories": {name: [f["bodies"][name]["position"] for f in frames if name in f["bodies"]] for name in ("F1", "F2")},
        "phases": {phase: {"parameter_range": ranges[phase], "counts": counts[phase], "stopped": None} for phase in ranges},
        "summary": {},
        "timings_s": {},
        "store": reference.model_dump(),
    }
    write_text(path, json.dumps(document, allow_nan=False))
    return WrittenResult(path, store_path(path))
