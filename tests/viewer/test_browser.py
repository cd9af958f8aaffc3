"""Real browser: Debian's headless Chromium driven by Playwright (no browser download) against the viewer.

Chromium is required, not optional: .ci/install installs the Debian package `chromium`.
"""

import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import sync_playwright

from app.viewer.commands import EditScenario, SelectFrame
from tests.browser import launch_chromium
from tests.viewer.conftest import EXAMPLES, run_to_completion, start_viewer

SURFACE_MOUNTED = "() => window.__viserMutable?.nodeRefFromName?.['/object/surface'] !== undefined"
SURFACE_POSITIONS = """() => { let out = null;
  window.__viserMutable.nodeRefFromName['/object/surface'].traverse(c => { if (c.geometry && !out) out = Array.from(c.geometry.attributes.position.array.slice(0, 30)); });
  return out; }"""
WORLD_TO_PIXELS = """([x, y, z]) => { const m = window.__viserMutable; let mesh = null;
  m.nodeRefFromName['/object/surface'].traverse(c => { if (c.geometry && !mesh) mesh = c; });
  mesh.updateMatrixWorld(true); m.camera.updateMatrixWorld(true);
  const v = m.camera.position.clone().set(x, y, z).applyMatrix4(mesh.matrixWorld).project(m.camera);
  const r = m.canvas.getBoundingClientRect();
  return [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height]; }"""


def wait_until(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def close_software_webgl_toast(page):
    """Dismiss viser's "Software WebGL rendering detected" notification (SwiftShader) so it hides nothing."""
    toast = page.locator(".mantine-Notification-root", has_text="Software WebGL")
    if toast.count():
        toast.locator("button").first.click()
    page.wait_for_timeout(500)


@pytest.fixture(scope="module")
def chromium():
    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        yield browser
        browser.close()


def test_browser_loads_places_by_click_and_steps_frames(chromium, viewer, tmp_path, resist_document):
    session = viewer.session
    run_to_completion(session)
    mesh = session.mesh
    right = int(mesh.boundary[np.argmax(mesh.nodes[mesh.boundary, 0])])
    left = int(mesh.boundary[np.argmin(mesh.nodes[mesh.boundary, 0])])
    session.submit(EditScenario(("fingers", "F1", "node"), left))
    assert session.wait_idle() and session.placements["F1"] == left

    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(20_000)
    try:
        page.goto(viewer.url)
        page.wait_for_function(SURFACE_MOUNTED, timeout=30_000)
        close_software_webgl_toast(page)

        target = [*(mesh.nodes[right] * 0.97), resist_document["material"]["thickness"]]
        x, y = page.evaluate(WORLD_TO_PIXELS, target)
        page.mouse.click(x, y)
        wait_until(lambda: session.placements.get("F1") == right, 10.0, f"F1 placed on node {right} by the click")
        page.get_by_text(f"F1 → node {right}").wait_for()

        before = page.evaluate(SURFACE_POSITIONS)
        slider = page.get_by_role("slider").first
        slider.focus()
        slider.press("End")
        last = len(resist_document["frames"]) - 1
        wait_until(lambda: session.frame == last, 10.0, "the slider to select the last frame")
        page.get_by_text(f"frame {last + 1} of {last + 1}").wait_for()
        page.wait_for_function(f"(before) => JSON.stringify(({SURFACE_POSITIONS})()) !== JSON.stringify(before)", arg=before)
        after = page.evaluate(SURFACE_POSITIONS)
        expected = (np.array(resist_document["mesh"]["nodes"]) + resist_document["frames"][last]["displacements"])[:10]
        np.testing.assert_allclose(np.reshape(after, (10, 3))[:, :2], expected, atol=1e-6)

        page.mouse.move(5, 790)
        page.wait_for_timeout(500)
        screenshot = tmp_path / "viewer.png"
        page.screenshot(path=str(screenshot))
        assert screenshot.stat().st_size > 20_000
        shutil.copy(screenshot, Path("/tmp") / "softgrasp_viewer_browser_test.png")
    finally:
        page.close()


def test_browser_shows_a_3d_pickup_result(chromium, pickup_viewer, tmp_path, pickup_document):
    session = pickup_viewer.session
    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(20_000)
    try:
        page.goto(pickup_viewer.url)
        page.wait_for_function(SURFACE_MOUNTED, timeout=30_000)
        close_software_webgl_toast(page)
        canvas = page.evaluate(
            "() => { const r = window.__viserMutable.canvas.getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; }"
        )
        center = np.array(pickup_document["mesh"]["nodes"]).mean(axis=0)
        x, y = page.evaluate(WORLD_TO_PIXELS, center.tolist())
        assert canvas[0] < x < canvas[2] and canvas[1] < y < canvas[3], "the initial camera shows the object"
        before = page.evaluate(SURFACE_POSITIONS)
        slider = page.get_by_role("slider").first
        slider.focus()
        slider.press("End")
        last = len(pickup_document["frames"]) - 1
        wait_until(lambda: session.frame == last, 10.0, "the slider to select the last frame")
        page.get_by_text(f"frame {last + 1} of {last + 1}").wait_for()
        page.wait_for_function(f"(before) => JSON.stringify(({SURFACE_POSITIONS})()) !== JSON.stringify(before)", arg=before)
        after = page.evaluate(SURFACE_POSITIONS)
        surface_nodes = np.unique(pickup_document["mesh"]["surface"])
        deformed = np.array(pickup_document["mesh"]["nodes"]) + pickup_document["frames"][last]["displacements"]
        np.testing.assert_allclose(np.reshape(after, (10, 3)), deformed[surface_nodes[:10]], atol=1e-6)
        bodies = pickup_document["frames"][last]["bodies"]
        (x1, _), (x2, _) = (page.evaluate(WORLD_TO_PIXELS, bodies[name]["position"]) for name in ("F1", "F2"))
        assert canvas[0] < x1 < x2 < canvas[2], "both tips in view, F1 on the left"
        page.mouse.move(5, 790)
        page.wait_for_timeout(500)
        screenshot = tmp_path / "viewer_pickup.png"
        page.screenshot(path=str(screenshot))
        assert screenshot.stat().st_size > 20_000
        shutil.copy(screenshot, Path("/tmp") / "softgrasp_viewer_pickup_browser_test.png")
    finally:
        page.close()


FIELD_MOUNTED = "() => window.__viserMutable?.nodeRefFromName?.['/object/field'] !== undefined"
FIELD_COLOURS = """() => { let out = null;
  window.__viserMutable.nodeRefFromName['/object/field'].traverse(c => { if (c.geometry && c.geometry.attributes.color && !out) out = Array.from(c.geometry.attributes.color.array); });
  return out; }"""
CAMERA = """() => { const m = window.__viserMutable; let mesh = null;
  m.nodeRefFromName['/object/surface'].traverse(c => { if (c.geometry && !mesh) mesh = c; });
  mesh.updateMatrixWorld(true); const p = mesh.worldToLocal(m.camera.position.clone()); return [p.x, p.y, p.z]; }"""


def choose_in_dropdown(page, label, option):
    """Pick `option` in the viser dropdown labelled `label`, as a user does: open it, click the option."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def open_tab(page, name):
    page.get_by_role("tab", name=name).click()


def test_browser_colours_by_fields_turns_cameras_and_jumps_to_a_filtered_event(chromium, pickup_viewer, tmp_path, pickup_document):
    from app.viewer.camera import magnified, preset_view
    from app.viewer.fields import FIELDS, srgb_to_linear

    session = pickup_viewer.session
    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(20_000)
    try:
        page.goto(pickup_viewer.url)
        page.wait_for_function(SURFACE_MOUNTED, timeout=30_000)
        close_software_webgl_toast(page)
        for entry in ("sticking contact", "first contact of F1", "force on the object from table", "tip-centre path of F2", "Arrow scale"):
            page.get_by_text(entry).first.wait_for()
        squeezed = max(k for k, f in enumerate(pickup_document["frames"]) if f["phase"] == "squeeze")
        session.submit(SelectFrame(squeezed))
        assert session.wait_idle()
        for spec in FIELDS[1:]:
            choose_in_dropdown(page, "Colour by", spec.label)
            wait_until(lambda spec=spec: session.scene.shown_field is not None and session.scene.shown_field.spec == spec, 10.0, spec.label)
            page.wait_for_function(FIELD_MOUNTED)
            shown = session.scene.shown_field
            page.get_by_text(f"{spec.label} ({spec.unit})").wait_for()
            colours = np.reshape(page.evaluate(FIELD_COLOURS), (-1, 3))
            source = session.model.field_source
            assert len(colours) == (3 * len(source.surface.faces) if spec.location == "element" else len(source.vertex_node))
            assert colours.min() >= 0 and colours.max() <= 1 and shown.largest > shown.smallest and np.ptp(colours) > 0.1, (
                "coloured, not grey"
            )
            if spec.key == "displacement":
                low_rgb = srgb_to_linear(np.array([[68, 1, 84]]))[0]
                assert np.min(np.abs(colours - low_rgb).sum(axis=1)) < 0.02, "the least displaced vertex in the colour map's low colour"
        names = set(page.evaluate("() => Object.keys(window.__viserMutable.nodeRefFromName)"))
        expected = {"/object/surface", "/object/field", "/object/mesh_edges", "/contacts/stick", "/contacts/slide", "/forces", "/table"}
        expected |= (
            {f"/fingers/{name}" for name in ("F1", "F2")} | {f"/trajectories/{name}" for name in ("F1", "F2")} | {"/lift/center_of_mass"}
        )
        assert expected <= names, f"drawn: {sorted(names)}"
        material = page.evaluate(
            """() => { let out = null; window.__viserMutable.nodeRefFromName['/object/field'].traverse(c => {
                 if (c.material && !out) out = [c.material.vertexColors, c.material.metalness, c.material.roughness]; }); return out; }"""
        )
        assert material == [True, 0, 1], "vertex colours on a matte, non-metal material, like the plain surface"
        page.mouse.move(5, 790)
        page.wait_for_timeout(500)
        page.screenshot(path=str(Path("/tmp") / "softgrasp_viewer_field.png"))

        last = len(pickup_document["frames"]) - 1
        session.submit(SelectFrame(last))
        assert session.wait_idle()
        choose_in_dropdown(page, "Camera", "F1 patch")
        expected = preset_view(session.model, "F1 patch", magnified(session.model, session.model.frames[last], 1.0))
        page.wait_for_function(
            f"() => {{ const p = ({CAMERA})(); const e = {expected.position_m.tolist()}; return Math.hypot(p[0]-e[0], p[1]-e[1], p[2]-e[2]) < 1e-4; }}"
        )
        page.screenshot(path=str(Path("/tmp") / "softgrasp_viewer_f1_patch.png"))

        open_tab(page, "Events")
        choose_in_dropdown(page, "Type", "B release")
        releases = [k for k, e in enumerate(session.model.events) if e.kind == "B"]
        page.get_by_text(f"{len(releases)} of {len(session.model.events)} events").wait_for()
        target = releases[len(releases) // 2]
        number = page.get_by_label("Event #", exact=True)
        number.fill(str(target))
        number.press("Enter")
        page.get_by_role("button", name="Show its frame").click()
        wait_until(lambda: session.frame == session.model.events[target].frame, 10.0, f"the frame of event {target}")
        page.screenshot(path=str(Path("/tmp") / "softgrasp_viewer_events.png"))
    finally:
        page.close()


@pytest.mark.parametrize("example", sorted(path.name for path in EXAMPLES.glob("*.json")))
def test_every_bundled_example_opens_with_its_legend_and_colours_by_a_field(chromium, tmp_path, example):
    from app.viewer.fields import FIELDS

    app = start_viewer(tmp_path, solve=None, scenario=EXAMPLES / example)
    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(20_000)
    try:
        session = app.session
        page.goto(app.url)
        page.wait_for_function(SURFACE_MOUNTED, timeout=30_000)
        bodies = list(session.model.tips) + (["table"] if session.model.table_height_m is not None else [])
        page.get_by_text("sticking contact").first.wait_for()
        legend = page.locator("div:has-text('sticking contact')").last.inner_text()
        for name in bodies:
            assert ("table" if name == "table" else f"tip {'adversary A' if name == 'A' else name}") in legend
        assert "force on the object from" in legend and "tip-centre path of" in legend
        assert len(session.model.geometry.faces) > 0 and set(session.placements) <= set(session.model.tips)
        choose_in_dropdown(page, "Colour by", next(spec.label for spec in FIELDS if spec.key == "von_mises_nodal"))
        page.wait_for_function(FIELD_MOUNTED)
        page.get_by_text("von Mises stress (nodal average) (kPa)").wait_for()
        shown = session.scene.shown_field
        assert shown is not None and shown.largest == shown.smallest == 0.0, "a preview is unloaded: zero stress everywhere"
    finally:
        page.close()
        app.stop()
