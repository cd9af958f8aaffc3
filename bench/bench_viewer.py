"""Benchmark: viewer frame switch and initial load (not a timed test).

Frame switch, server side: from submitting a frame change to its handles written (2D: through the session's
writer; 3D: `GraspScene.show`, as the 3D adapter is not written yet), with one raw websocket tab connected;
then the size of the one websocket message that tab receives and when it arrives. Cases: extruded 2D sheets
and tetrahedral boxes up to ~60k nodes (synthetic frames). Initial load: a bundled example from
`ViewerApp(...)` to the scene built, and optionally (--browser) in headless Chromium from page load to the
surface mounted. Prints Markdown tables. Targets (issue 5): 3D 20k-node frame switch < 20 ms; load < 1 s.

    .venv/bin/python bench/bench_viewer.py [--repeats 20] [--browser]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.viewer.commands import SelectFrame  # noqa: E402
from app.viewer.scene import GraspScene, ViewOptions  # noqa: E402
from app.viewer.scene_data import FingerPose, FrameView, SceneModel  # noqa: E402
from app.viewer.server import ViewerApp, ViewerConfig  # noqa: E402
from app.viewer.solid import hemisphere_tip, solid_geometry  # noqa: E402
from tests.viewer.conftest import EXAMPLES, canned_solve, run_to_completion  # noqa: E402
from tests.viewer.synthetic import box_tetrahedra, frictional_document, sheet_mesh  # noqa: E402
from tests.viewer.wire import WireClient  # noqa: E402

CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run",
]


def solid_model(cells: int, n_frames: int) -> SceneModel:
    """A 0.1 m tetrahedral box on a table, squeezed from ±x by two hemispherical tips, with contacts on 40 nodes."""
    nodes, tets = box_tetrahedra(cells)
    geometry = solid_geometry(nodes, tets)
    left = np.flatnonzero(np.isclose(nodes[:, 0], 0.0))[:20]
    right = np.flatnonzero(np.isclose(nodes[:, 0], 0.1))[:20]
    contacts = np.concatenate([left, right])
    frames = []
    for k in range(n_frames):
        s = 0.002 * k / (n_frames - 1)
        displacements = s * np.column_stack([0.5 - nodes[:, 0] / 0.1, 0.1 * nodes[:, 1] / 0.1, 0.2 * nodes[:, 2] / 0.1])
        frames.append(FrameView(
            label=f"{k}", phase="squeeze", parameter=s, displacements_m=displacements,
            fingers={"F1": FingerPose(np.array([-0.02 + s, 0.05, 0.05]), np.array([0.7071, 0.0, 0.7071, 0.0])),
                     "F2": FingerPose(np.array([0.12 - s, 0.05, 0.05]), np.array([0.7071, 0.0, -0.7071, 0.0]))},
            contact_nodes=contacts, contact_finger=("F1",) * 20 + ("F2",) * 20,
            contact_sliding=np.arange(40) % 3 == 0, contact_forces_n=np.tile([[1.0 + k, 0.0, 0.0]], (40, 1)),
        ))
    tips = {"F1": hemisphere_tip(0.02), "F2": hemisphere_tip(0.02)}
    return SceneModel(geometry=geometry, tips=tips, frames=tuple(frames), events=(), trajectories_m={}, plots=None,
                      status="synthetic", reason="", table_height_m=0.0)


def measure_switches(switch, tab: WireClient, n_frames: int, repeats: int) -> tuple[list[float], list[float], list[int]]:
    """Server-side switch times (s), arrival times at the tab (s) and message sizes (bytes)."""
    server_s, arrival_s, sizes = [], [], []
    for r in range(repeats):
        index = 1 + r % (n_frames - 1)
        start = time.perf_counter()
        switch(index)
        server_s.append(time.perf_counter() - start)
        message = tab.connection.recv(timeout=10.0)
        arrival_s.append(time.perf_counter() - start)
        sizes.append(len(message))
        extra = tab.receive(quiet_s=0.05, timeout_s=1.0)
        assert not extra, "a frame change must be one websocket message"
        switch(0)
        tab.receive(quiet_s=0.05, timeout_s=1.0)
    return server_s, arrival_s, sizes


def row(label: str, nodes: int, vertices: int, server_s: list[float], arrival_s: list[float], sizes: list[int]) -> str:
    return (f"| {label} | {nodes:,} | {vertices:,} | {1e3 * statistics.median(server_s):.2f} | {1e3 * max(server_s):.2f} "
            f"| {1e3 * statistics.median(arrival_s):.1f} | {statistics.median(sizes) / 1e6:.2f} |")


def bench_sheet(target_nodes: int, repeats: int, folder: Path) -> str:
    document = frictional_document(sheet_mesh(target_nodes), n_frames=6)
    app = ViewerApp(ViewerConfig(port=0, scenario=EXAMPLES / "resist_convex.json", saved_dir=folder), solve=canned_solve(document))
    try:
        session = app.session
        run_to_completion(session)
        tab = WireClient(app.server)
        tab.receive()

        def switch(index: int) -> None:
            session.submit(SelectFrame(index))
            session.wait_idle()

        result = measure_switches(switch, tab, 6, repeats)
        tab.close()
        nodes = len(document["mesh"]["nodes"])
        return row("2D sheet, session", nodes, 2 * nodes, *result)
    finally:
        app.stop()


def bench_solid(cells: int, repeats: int) -> str:
    import viser

    model = solid_model(cells, n_frames=6)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = GraspScene(server, on_surface_click=lambda event: None, on_gizmo_drag=lambda name, event: None)
        options = ViewOptions()
        scene.load(model, options)
        tab = WireClient(server)
        tab.receive()
        result = measure_switches(lambda index: scene.show(index, options), tab, 6, repeats)
        tab.close()
        return row("3D box, scene", len(model.geometry.marker_nodes_m), len(model.geometry.rest_vertices_m), *result)
    finally:
        server.stop()


def bench_load(example: str, browser: bool, folder: Path) -> str:
    start = time.perf_counter()
    app = ViewerApp(ViewerConfig(port=0, scenario=EXAMPLES / example, saved_dir=folder))
    try:
        app.session.wait_idle(30.0)
        server_s = time.perf_counter() - start
        mounted = "not measured (--browser)"
        if browser:
            from playwright.sync_api import sync_playwright

            with sync_playwright() as playwright:
                chromium = playwright.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_FLAGS, timeout=30_000)
                page = chromium.new_page(viewport={"width": 1280, "height": 800})
                start = time.perf_counter()
                page.goto(app.url)
                page.wait_for_function("() => window.__viserMutable?.nodeRefFromName?.['/object/surface'] !== undefined", timeout=30_000)
                mounted = f"{time.perf_counter() - start:.2f}"
                chromium.close()
        return f"| {example} | {len(app.session.mesh.nodes):,} | {server_s:.2f} | {mounted} |"
    finally:
        app.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--browser", action="store_true", help="also time the first page load in headless Chromium")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        print("| case | nodes | surface vertices | server switch median ms | max ms | arrived at tab median ms | message MB |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for target in (2_000, 20_000):
            print(bench_sheet(target, args.repeats, Path(folder)), flush=True)
        for cells in (26, 38):
            print(bench_solid(cells, args.repeats), flush=True)
        print()
        print("| bundled example | nodes | server: ViewerApp to scene built, s | Chromium: page load to surface mounted, s |")
        print("|---|---:|---:|---:|")
        for example in sorted(p.name for p in EXAMPLES.glob("*.json")):
            print(bench_load(example, args.browser, Path(folder)), flush=True)


if __name__ == "__main__":
    main()
