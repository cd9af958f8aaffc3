"""Benchmark: viewer frame switch and initial load (not a timed test).

Frame switch, server side: from submitting a frame change to its handles written, with one raw websocket tab
connected; then the size of the one websocket message that tab receives and when it arrives. Cases: extruded
2D sheets (through the session's writer), synthetic tetrahedral boxes up to ~60k nodes (`GraspScene.show`
directly) and the real result of examples/pickup_sphere.json (through the session). Initial load: a bundled
example from `ViewerApp(...)` to the scene built, and optionally (--browser N) the median of N first loads in
a freshly launched headless Chromium, split into phases (see `browser_load`; "loaded" = the frame containing
the complete object surface has been drawn). Targets (issue 5): 3D 20k-node frame switch < 20 ms; load < 1 s.

A stored 20k-node pickup result (issue 15, item 3; `bench_stored`): a synthetic version-2 summary and store of
the size a 20k-node pickup gives (`sphere_mesh(0.05, 5000, interior_coarsening=1)`: 20,092 nodes; 1,200
frames of about 600 contacts; `tests.viewer.synthetic.write_pickup_result`), built once into --store-dir.
First scene, server side: from `ShowResult(scenario, summary path)` submitted to the scene built (the
summary read lazily, its store verified, the model built, the handles of frame 0 written), and with
--browser the same until an open Chromium tab has drawn the result's surface; frame switches to frames
spread over the whole run, each read from the store; with --api the console's result endpoints on the same
files. Prints Markdown tables; --json writes the stored case's numbers.

    .venv/bin/python -m bench.bench_viewer [--repeats 20] [--browser 5] [--stored-only] [--api] [--json bench/out/viewer.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.lazy_result import open_result  # noqa: E402
from app.scenario import load_scenario  # noqa: E402
from app.solve import solve_scenario  # noqa: E402
from app.store import read_document, store_path  # noqa: E402
from app.viewer.commands import DragPlacement, LoadScenario, SelectFrame, ShowResult  # noqa: E402
from app.viewer.scene import GraspScene, ViewOptions  # noqa: E402
from app.viewer.scene_data import FingerPose, FrameView, SceneModel  # noqa: E402
from app.viewer.server import ViewerApp, ViewerConfig  # noqa: E402
from app.viewer.solid import hemisphere_tip, model_from_pickup_result, solid_geometry  # noqa: E402
from tests.browser import launch_chromium  # noqa: E402
from tests.viewer.conftest import EXAMPLES, run_to_completion  # noqa: E402
from tests.viewer.solves import CannedSolve  # noqa: E402
from tests.viewer.synthetic import box_tetrahedra, frictional_document, sheet_mesh, write_pickup_result  # noqa: E402
from tests.viewer.wire import WireClient  # noqa: E402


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


def measure_switches(
    switch, tab: WireClient, n_frames: int, repeats: int, indices: list[int] | None = None
) -> tuple[list[float], list[float], list[int]]:
    """Server-side switch times (s), arrival times at the tab (s) and message sizes (bytes): to frame 1, 2, ...
    (or each of `indices`), each time back to frame 0 in between."""
    server_s, arrival_s, sizes = [], [], []
    for r in range(repeats if indices is None else len(indices)):
        index = 1 + r % (n_frames - 1) if indices is None else indices[r]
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


def bench_drag(target_nodes: int, repeats: int, folder: Path) -> str:
    """Live preview while dragging (issue 16, item 5): `repeats` drag steps of A over the boundary of the
    examples/resist_convex.json sheet remeshed to about `target_nodes` nodes, each from submitting the drag
    update to its frame written (the fixed-contact solve on the kept factorisation and the scene's frame).
    The first step also builds and factors the sheet's model; it is reported apart."""
    document = json.loads((EXAMPLES / "resist_convex.json").read_text())
    x, y = np.asarray(document["object"]["vertices"]).T
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    # the mesher makes about 1.6 times the nodes of equilateral triangles of the edge length
    document["object"]["edge_length"] = float(np.sqrt(1.6 * area / (0.866 * target_nodes)))
    scenario = folder / "drag.json"
    scenario.write_text(json.dumps(document))
    app = ViewerApp(ViewerConfig(port=0, scenario=scenario, saved_dir=folder / "saved"))
    try:
        session = app.session
        session.wait_idle(60.0)
        boundary = session.mesh.boundary
        step = max(len(boundary) // (repeats + 2), 1)
        times = []
        for k in range(repeats + 1):
            node = int(boundary[(k + 1) * step % len(boundary)])
            tic = time.perf_counter()
            session.submit(DragPlacement("A", np.array([*(session.mesh.nodes[node] * 1.05), 0.01]), "update"))
            session.wait_idle(60.0)
            times.append(time.perf_counter() - tic)
            assert session.model.status == "live preview", session.model.reason
        later = 1e3 * np.array(times[1:])
        return (
            f"| drag preview, 2D sheet | {session.mesh.n_nodes} | {1e3 * times[0]:.0f} | {np.median(later):.1f} | "
            f"{np.percentile(later, 90):.1f} | {later.max():.1f} |"
        )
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
        chromium = launch_chromium(playwright)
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


STORED = {"radius_m": 0.05, "surface_nodes": 5000, "interior_coarsening": 1.0, "frames": 1200, "contacts_per_frame": 600, "seed": 0}


def stored_pickup(store_dir: Path) -> Path:
    """The synthetic 20k-node pickup result's summary in `store_dir` (written once: about 30 s, 0.6 GB)."""
    from solver.mesh3d import sphere_mesh

    document, recipe = store_dir / "pickup-20k.json", store_dir / "pickup-20k.recipe.json"
    if document.is_file() and store_path(document).is_file() and recipe.is_file() and json.loads(recipe.read_text()) == STORED:
        return document
    store_dir.mkdir(parents=True, exist_ok=True)
    mesh = sphere_mesh(STORED["radius_m"], STORED["surface_nodes"], interior_coarsening=STORED["interior_coarsening"])
    write_pickup_result(document, mesh, STORED["frames"], STORED["contacts_per_frame"], STORED["seed"])
    recipe.write_text(json.dumps(STORED))
    return document


def resident_mb() -> float:
    """This process's resident memory, MB (VmRSS)."""
    line = next(line for line in Path("/proc/self/status").read_text().splitlines() if line.startswith("VmRSS:"))
    return int(line.split()[1]) / 1024


def browser_first_scene(url: str, show, preview_vertices: int, result_vertices: int, settle_s: float = 2.0) -> float:
    """Seconds from `show()` being called (a tab open on the viewer's preview, idle for `settle_s` after drawing it)
    to that tab having drawn the result's surface (`result_vertices` vertices; see browser_load's "drawn")."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = launch_chromium(playwright)
        try:
            page = chromium.new_page(viewport={"width": 1280, "height": 800})
            page.add_init_script(f"window.__softgraspVertices = {preview_vertices}; ({LOADED_JS})();")
            page.goto(url)
            page.wait_for_function("() => window.__softgraspLoad.drawn !== undefined", timeout=60_000)
            time.sleep(settle_s)  # the client compiles its remaining shader programs after the first draw
            page.evaluate(f"() => {{ window.__softgraspVertices = {result_vertices}; ({LOADED_JS})(); }}")
            origin_s = page.evaluate("() => performance.timeOrigin") / 1e3
            start = time.time()
            show()
            page.wait_for_function("() => window.__softgraspLoad.drawn !== undefined", timeout=120_000)
            drawn_ms = page.evaluate("() => window.__softgraspLoad.drawn")
        finally:
            chromium.close()
    return origin_s + drawn_ms / 1e3 - start


def bench_stored(store_dir: Path, repeats: int, browser_samples: int, folder: Path) -> dict:
    """The stored 20k-node pickup result through the session: first scene (server, and in a browser tab) and
    frame switches to frames spread over the run; the parts of the first scene; memory."""
    built = time.perf_counter()
    document = stored_pickup(store_dir)
    numbers: dict = {"case": STORED, "fixture_s": time.perf_counter() - built}
    numbers["summary_mb"], numbers["store_mb"] = document.stat().st_size / 1e6, store_path(document).stat().st_size / 1e6
    started = time.perf_counter()
    read_document(document)  # the whole summary through the result models: what the viewer no longer does
    numbers["whole_summary_parse_s"] = time.perf_counter() - started
    parts: dict[str, list[float]] = {"open_result_verified_s": [], "open_result_s": [], "model_s": []}
    for _ in range(3):
        started = time.perf_counter()
        open_result(document).close()
        parts["open_result_verified_s"].append(time.perf_counter() - started)
        started = time.perf_counter()
        result = open_result(document, verify=False)
        parts["open_result_s"].append(time.perf_counter() - started)
        started = time.perf_counter()
        model_from_pickup_result(result)
        parts["model_s"].append(time.perf_counter() - started)
        result.close()
    numbers.update({name: statistics.median(values) for name, values in parts.items()})
    scenario_path = EXAMPLES / "pickup_sphere.json"
    scenario = load_scenario(scenario_path)
    app = ViewerApp(ViewerConfig(port=0, scenario=scenario_path, saved_dir=folder))
    try:
        session = app.session
        assert session.wait_idle(60.0)
        preview_vertices = len(session.model.geometry.rest_vertices_m)
        tab = WireClient(app.server)
        tab.receive()
        before_mb = resident_mb()
        first_scene_s = []
        for k in range(3):
            started = time.perf_counter()
            session.submit(ShowResult(scenario, document, f"stored {k}"))
            assert session.wait_idle(120.0)
            first_scene_s.append(time.perf_counter() - started)
            assert session.result is not None and session.model.status == "lifted", "the stored result was not shown"
            tab.receive(quiet_s=0.3, timeout_s=30.0)
        numbers["first_scene_server_s"] = first_scene_s
        numbers["resident_mb_while_shown"] = resident_mb() - before_mb
        n_frames = len(session.model.steps)
        geometry = session.model.geometry
        numbers["nodes"], numbers["surface_vertices"], numbers["frames"] = (
            len(geometry.marker_nodes_m),
            len(geometry.rest_vertices_m),
            n_frames,
        )

        def switch(index: int) -> None:
            session.submit(SelectFrame(index))
            session.wait_idle()

        indices = [int(k) for k in np.linspace(1, n_frames - 1, repeats)]
        server_s, arrival_s, sizes = measure_switches(switch, tab, n_frames, repeats, indices)
        tab.close()
        ordered = sorted(server_s)
        numbers["switch_server_ms"] = {
            "median": 1e3 * statistics.median(ordered),
            "p90": 1e3 * ordered[int(0.9 * (len(ordered) - 1))],
            "max": 1e3 * ordered[-1],
            "all": [1e3 * t for t in server_s],
        }
        numbers["switch_arrival_ms_median"] = 1e3 * statistics.median(arrival_s)
        numbers["switch_message_mb_median"] = statistics.median(sizes) / 1e6
        numbers["first_scene_browser_s"] = []
        for _ in range(browser_samples):
            session.submit(LoadScenario(f"file: {scenario_path}"))  # a tab opens on the preview, then the result is shown
            assert session.wait_idle(60.0)
            numbers["first_scene_browser_s"].append(
                browser_first_scene(
                    app.url,
                    lambda: (session.submit(ShowResult(scenario, document, "stored, browser")), session.wait_idle(120.0)),
                    preview_vertices,
                    len(geometry.rest_vertices_m),
                )
            )
    finally:
        app.stop()
    return numbers


def bench_stored_api(document: Path, repeats: int, folder: Path) -> dict:
    """The console's result endpoints on the stored result's files: a solved run's row pointed at them (its
    files replaced by links to them, its SHA-256 updated), then through the ASGI test client: the first frame
    request (which opens and verifies the result), frame k for frames spread over the run, a page of 1000
    frames and the summary."""
    import hashlib
    import os
    import sqlite3

    from tests.server.console import console, fast_settings

    data = folder / "console"
    numbers: dict = {}
    with console(fast_settings(data)) as running:
        run_id = running.solved_run()
        results = data / "results"
        for name in (f"run-{run_id}.json", f"run-{run_id}.h5"):
            (results / name).unlink()
        os.symlink(document, results / f"run-{run_id}.json")
        os.symlink(store_path(document), results / store_path(document).name)
        with sqlite3.connect(data / "softgrasp.sqlite3") as connection:
            sha256 = hashlib.sha256(document.read_bytes()).hexdigest()
            connection.execute("UPDATE runs SET result_sha256 = ? WHERE id = ?", (sha256, run_id))
        client, admin = running.client, running.admin

        def timed(path: str, **params) -> tuple[float, int]:
            started = time.perf_counter()
            answer = client.get(f"/api/v1/runs/{run_id}/{path}", headers=admin, params=params)
            assert answer.status_code == 200, answer.text
            return time.perf_counter() - started, len(answer.content)

        numbers["first_frame_request_s"] = timed("frames/0")[0]
        n_frames = client.get(f"/api/v1/runs/{run_id}/frames", headers=admin, params={"limit": 1}).json()["count"]
        frames = [timed(f"frames/{int(k)}") for k in np.linspace(1, n_frames - 1, repeats)]
        ordered = sorted(t for t, _ in frames)
        numbers["frame_ms"] = {"median": 1e3 * statistics.median(ordered), "max": 1e3 * ordered[-1]}
        numbers["frame_mb"] = frames[0][1] / 1e6
        page_s, page_bytes = timed("frames", offset=100, limit=1000)
        numbers["page_of_1000_ms"], numbers["page_of_1000_mb"] = 1e3 * page_s, page_bytes / 1e6
        summary_s, summary_bytes = timed("result")
        numbers["summary_s"], numbers["summary_mb"] = summary_s, summary_bytes / 1e6
    return numbers


def stored_tables(numbers: dict) -> str:
    first = numbers["first_scene_server_s"]
    browser = numbers.get("first_scene_browser_s")
    rows = [
        "| stored pickup result | nodes | surface vertices | frames | summary MB | store MB | whole summary parse, s "
        "| open (store verified), s | open (not verified), s | model, s | first scene (server), s | first scene (browser tab drawn), s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        f"| synthetic, {STORED['contacts_per_frame']} contacts/frame | {numbers['nodes']:,} | {numbers['surface_vertices']:,} "
        f"| {numbers['frames']:,} | {numbers['summary_mb']:.1f} | {numbers['store_mb']:.0f} | {numbers['whole_summary_parse_s']:.2f} "
        f"| {numbers['open_result_verified_s']:.2f} | {numbers['open_result_s']:.2f} | {numbers['model_s']:.2f} "
        f"| {statistics.median(first):.2f} (max {max(first):.2f}) "
        f"| {f'{statistics.median(browser):.2f} (max {max(browser):.2f})' if browser else 'not measured (--browser)'} |",
        "",
        "| stored pickup result | server switch median ms | 90th percentile ms | max ms | arrived at tab median ms | message MB "
        "| memory while shown, MB |",
        "|---|---:|---:|---:|---:|---:|---:|",
        f"| frames spread over the run, each read from the store | {numbers['switch_server_ms']['median']:.2f} "
        f"| {numbers['switch_server_ms']['p90']:.2f} | {numbers['switch_server_ms']['max']:.2f} | {numbers['switch_arrival_ms_median']:.1f} "
        f"| {numbers['switch_message_mb_median']:.2f} | {numbers['resident_mb_while_shown']:.0f} |",
    ]
    api = numbers.get("api")
    if api is not None:
        rows += [
            "",
            "| console, same files | first frame request (opens, verifies), s | frame k median ms | max ms | frame k MB "
            "| page of 1000 frames, ms | page MB | summary, s | summary MB |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
            f"| `GET .../frames/{{k}}`, `.../frames`, `.../result` | {api['first_frame_request_s']:.2f} | {api['frame_ms']['median']:.1f} "
            f"| {api['frame_ms']['max']:.1f} | {api['frame_mb']:.2f} | {api['page_of_1000_ms']:.1f} | {api['page_of_1000_mb']:.2f} "
            f"| {api['summary_s']:.2f} | {api['summary_mb']:.1f} |",
        ]
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--browser", type=int, default=0, metavar="N", help="also time N first page loads per example in headless Chromium")
    parser.add_argument(
        "--store-dir", type=Path, default=Path(tempfile.gettempdir()) / "softgrasp-bench-viewer", help="the stored case's files"
    )
    parser.add_argument("--stored-only", action="store_true", help="only the stored 20k-node pickup result")
    parser.add_argument("--api", action="store_true", help="also time the console's result endpoints on the stored case's files")
    parser.add_argument("--json", type=Path, help="write the stored case's numbers here")
    parser.add_argument("--drag-only", action="store_true", help="only the live preview while dragging (2k and 8k nodes)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        print("| case | nodes | first step (builds the model), ms | median ms | p90 ms | max ms |")
        print("|---|---:|---:|---:|---:|---:|")
        for target in (2_000, 8_000):
            print(bench_drag(target, args.repeats, Path(folder)), flush=True)
        if args.drag_only:
            return
        print()
        stored = bench_stored(args.store_dir, args.repeats, args.browser, Path(folder))
        if args.api:
            stored["api"] = bench_stored_api(stored_pickup(args.store_dir), args.repeats, Path(folder))
        print(stored_tables(stored), flush=True)
        if args.json is not None:
            args.json.write_text(json.dumps(stored, indent=1) + "\n")
        if args.stored_only:
            return
        print()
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
