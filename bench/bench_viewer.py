"""Benchmark: viewer frame switch and initial load (not a timed test).

Frame switch, server side: from submitting a frame change to its handles written, with one raw websocket tab
connected; then the size of the one websocket message that tab receives and when it arrives. Cases: extruded
2D sheets (through the session's writer), synthetic tetrahedral boxes up to ~60k nodes (`GraspScene.show`
directly) and the real result of examples/pickup_sphere.json (through the session). Initial load: a bundled
example from `ViewerApp(...)` to the scene built, and optionally (--browser N) the median of N first loads in
a freshly launched headless Chromium, split into phases (see `browser_load`; "loaded" = the frame containing
the complete object surface has been drawn). Prints Markdown tables. Targets (issue 5): 3D 20k-node frame
switch < 20 ms; load < 1 s.

    .venv/bin/python -m bench.bench_viewer [--repeats 20] [--browser 5]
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

from app.scenario import load_scenario  # noqa: E402
from app.solve import solve_scenario  # noqa: E402
from app.viewer.commands import SelectFrame  # noqa: E402
from app.viewer.scene import GraspScene, ViewOptions  # noqa: E402
from app.viewer.scene_data import FingerPose, FrameView, SceneModel  # noqa: E402
from app.viewer.server import ViewerApp, ViewerConfig  # noqa: E402
from app.viewer.solid import hemisphere_tip, solid_geometry  # noqa: E402
from tests.viewer.conftest import EXAMPLES, run_to_completion  # noqa: E402
from tests.viewer.solves import CannedSolve  # noqa: E402
from tests.viewer.synthetic import box_tetrahedra, frictional_document, sheet_mesh  # noqa: E402
from tests.viewer.wire import WireClient  # noqa: E402

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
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
        frames.append(
            FrameView(
                label=f"{k}",
                phase="squeeze",
                parameter=s,
                displacements_m=displacements,
                fingers={
                    "F1": FingerPose(np.array([-0.02 + s, 0.05, 0.05]), np.array([0.7071, 0.0, 0.7071, 0.0])),
                    "F2": FingerPose(np.array([0.12 - s, 0.05, 0.05]), np.array([0.7071, 0.0, -0.7071, 0.0])),
                },
                contact_nodes=contacts,
                contact_finger=("F1",) * 20 + ("F2",) * 20,
                contact_sliding=np.arange(40) % 3 == 0,
                contact_forces_n=np.tile([[1.0 + k, 0.0, 0.0]], (40, 1)),
            )
        )
    tips = {"F1": hemisphere_tip(0.02), "F2": hemisphere_tip(0.02)}
    return SceneModel(
        geometry=geometry,
        tips=tips,
        frames=tuple(frames),
        events=(),
        trajectories_m={},
        plots=None,
        status="synthetic",
        reason="",
        table_height_m=0.0,
    )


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
    return (
        f"| {label} | {nodes:,} | {vertices:,} | {1e3 * statistics.median(server_s):.2f} | {1e3 * max(server_s):.2f} "
        f"| {1e3 * statistics.median(arrival_s):.1f} | {statistics.median(sizes) / 1e6:.2f} |"
    )


def bench_session(label: str, scenario: Path, document: dict, repeats: int, folder: Path) -> str:
    """Frame switches through the session's writer of a viewer on `scenario` whose Run shows `document`."""
    app = ViewerApp(ViewerConfig(port=0, scenario=scenario, saved_dir=folder), solve=CannedSolve.of(document))
    try:
        session = app.session
        run_to_completion(session)
        tab = WireClient(app.server)
        tab.receive()

        def switch(index: int) -> None:
            session.submit(SelectFrame(index))
            session.wait_idle()

        result = measure_switches(switch, tab, len(document["frames"]), repeats)
        tab.close()
        geometry = session.model.geometry
        return row(label, len(geometry.marker_nodes_m), len(geometry.rest_vertices_m), *result)
    finally:
        app.stop()


def bench_sheet(target_nodes: int, repeats: int, folder: Path) -> str:
    document = frictional_document(sheet_mesh(target_nodes), n_frames=6)
    return bench_session("2D sheet, session", EXAMPLES / "resist_convex.json", document, repeats, folder)


def bench_pickup(repeats: int, folder: Path) -> str:
    """The real examples/pickup_sphere.json result (solved once here)."""
    scenario = EXAMPLES / "pickup_sphere.json"
    return bench_session("3D pickup_sphere.json result, session", scenario, solve_scenario(load_scenario(scenario)), repeats, folder)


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


LOADED_JS = """() => { const P = window.__softgraspLoad = {};
  const poll = () => { const root = window.__viserMutable?.nodeRefFromName?.['/object/surface']; let full = false;
    if (root) root.traverse(c => { if (c.geometry?.attributes?.position?.count === window.__softgraspVertices) full = true; });
    if (full && P.mounted === undefined) { P.mounted = performance.now(); requestAnimationFrame(() => requestAnimationFrame(() => P.drawn = performance.now())); }
    if (P.drawn === undefined) requestAnimationFrame(poll); };
  requestAnimationFrame(poll); }"""


def browser_load(url: str, surface_vertices: int) -> dict[str, float]:
    """One first load in a freshly launched headless Chromium; seconds from page.goto to each phase:
    `socket` the client's websocket opens (viser's bundle parsed and started), `message` the first scene
    message arrives, `mounted` /object/surface is in the three.js scene with all its vertices, `drawn` two
    animation frames later (the frame that contains it has been rendered: the definition of loaded)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_FLAGS, timeout=30_000)
        try:
            page = chromium.new_page(viewport={"width": 1280, "height": 800})
            page.add_init_script(f"window.__softgraspVertices = {surface_vertices}; ({LOADED_JS})();")
            seen: dict[str, float] = {}

            def on_socket(socket) -> None:
                seen.setdefault("socket", time.time())
                socket.on("framereceived", lambda payload: seen.setdefault("message", time.time()))

            page.on("websocket", on_socket)
            start = time.time()
            page.goto(url)
            page.wait_for_function("() => window.__softgraspLoad.drawn !== undefined", timeout=60_000)
            origin_s = page.evaluate("() => performance.timeOrigin") / 1e3
            marks = page.evaluate("() => window.__softgraspLoad")
        finally:
            chromium.close()
    return {
        "socket": seen["socket"] - start,
        "message": seen["message"] - start,
        "mounted": origin_s + marks["mounted"] / 1e3 - start,
        "drawn": origin_s + marks["drawn"] / 1e3 - start,
    }


def bench_load(example: str, browser_samples: int, folder: Path) -> str:
    """A bundled example: ViewerApp(...) to its scene built (server), then the median of `browser_samples` first
    loads in Chromium (browser_load's phases)."""
    start = time.perf_counter()
    app = ViewerApp(ViewerConfig(port=0, scenario=EXAMPLES / example, saved_dir=folder))
    try:
        app.session.wait_idle(30.0)
        server_s = time.perf_counter() - start
        geometry = app.session.model.geometry
        cells = ["not measured (--browser)"] * 4
        if browser_samples:
            loads = [browser_load(app.url, len(geometry.rest_vertices_m)) for _ in range(browser_samples)]
            cells = [f"{statistics.median(load[phase] for load in loads):.2f}" for phase in ("socket", "message", "mounted", "drawn")]
        return f"| {example} | {len(geometry.marker_nodes_m):,} | {server_s:.2f} | " + " | ".join(cells) + " |"
    finally:
        app.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--browser", type=int, default=0, metavar="N", help="also time N first page loads per example in headless Chromium")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        print("| case | nodes | surface vertices | server switch median ms | max ms | arrived at tab median ms | message MB |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for target in (2_000, 20_000):
            print(bench_sheet(target, args.repeats, Path(folder)), flush=True)
        for cells in (26, 38):
            print(bench_solid(cells, args.repeats), flush=True)
        print(bench_pickup(args.repeats, Path(folder)), flush=True)
        print()
        print(
            "| bundled example | nodes | server: ViewerApp to scene built, s | Chromium: websocket open, s | first message, s "
            "| surface mounted, s | surface drawn (loaded), s |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|")
        for example in sorted(p.name for p in EXAMPLES.glob("*.json")):
            print(bench_load(example, args.browser, Path(folder)), flush=True)


if __name__ == "__main__":
    main()
