"""The web console in Debian's headless Chromium (Playwright's Python package, no browser download):
log in, change the one-time password, run an example, review it, approve with the two-step
confirmation, execute on the simulated rig, then press STOP during a second execution."""

from __future__ import annotations

from pathlib import Path

from playwright.sync_api import expect, sync_playwright

from tests.server.console import fast_settings, live_server

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run",
]
NEW_PASSWORD = "browser-admin-password"


def shoot(page, path: Path) -> None:
    """Full-page screenshot from the top (the sticky header stays at the top of the image)."""
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(path), full_page=True)


def test_console_login_run_approve_execute_and_stop(tmp_path):
    assert CHROMIUM.exists(), "Debian chromium is required (.ci/install installs it)"
    shots = tmp_path / "screenshots"
    shots.mkdir()
    with live_server(fast_settings(tmp_path / "data", device_time_scale=4.0)) as (url, announcements), sync_playwright() as p:
        one_time = next(a for a in announcements if "one-time password" in a).split("one-time password: ")[1].split()[0]
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS, timeout=30_000)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.set_default_timeout(20_000)
            external: list[str] = []
            page.on("request", lambda request: external.append(request.url) if not request.url.startswith(url) else None)
            page.goto(url + "/")
            expect(page.get_by_role("button", name="STOP")).to_be_hidden()
            page.get_by_label("User name").fill("admin")
            page.get_by_label("Password").fill(one_time)
            page.keyboard.press("Enter")
            expect(page.locator("#password-form")).to_be_visible()
            page.get_by_label("Current password").fill(one_time)
            page.get_by_label("New password").fill(NEW_PASSWORD)
            page.get_by_role("button", name="Change password").click()
            expect(page.get_by_role("button", name="STOP")).to_be_visible()
            page.get_by_role("button", name="Run resist_convex", exact=True).click()
            expect(page.locator("#run-state [data-state=solved]")).to_be_visible()
            expect(page.locator("#result-summary")).to_contain_text("resisted")
            expect(page.locator("#result-summary")).to_contain_text("C: 2")
            assert page.locator("#trajectory-plot polyline").count() == 3
            assert page.locator("#force-plot polyline").count() == 3
            assert page.locator("#displacement-plot polyline").count() == 3
            shoot(page, shots / "1-result.png")

            page.get_by_role("button", name="Derive and validate").click()
            expect(page.locator("#validation [data-state=valid]")).to_be_visible()
            sha = page.locator("#trajectory-sha").inner_text()
            assert len(sha) == 64
            page.get_by_role("button", name="Approve…").click()
            expect(page.locator("#confirm-panel")).to_contain_text("Adept Cobra 600")
            expect(page.locator("#confirm-panel")).to_contain_text(sha)
            shoot(page, shots / "2-confirm.png")
            page.get_by_role("button", name=f"Confirm approval of {sha[:12]}…").click()
            page.get_by_role("button", name="Execute on simulated").click()
            expect(page.locator("#execution-state [data-state=succeeded]")).to_be_visible()
            assert page.locator("#execution-progress").evaluate("p => p.value") == 1
            shoot(page, shots / "3-executed.png")

            page.locator("#trajectory-speed").fill("0.002")
            page.get_by_role("button", name="Derive and validate").click()
            expect(page.locator("#trajectory-sha")).not_to_have_text(sha)
            page.get_by_role("button", name="Approve…").click()
            page.locator("#confirm-approve").click()
            page.get_by_role("button", name="Execute on simulated").click()
            expect(page.locator("#execution-state [data-state=executing]")).to_be_visible()
            page.get_by_role("button", name="STOP").click()
            expect(page.locator("#execution-state [data-state=aborted]")).to_be_visible()
            expect(page.locator("#banner")).to_contain_text("stopped")
            shoot(page, shots / "4-stopped.png")

            page.get_by_role("link", name="Audit").click()
            expect(page.locator("main")).to_contain_text("execution.aborted")
            shoot(page, shots / "5-audit.png")
            assert external == []
        finally:
            browser.close()
    print(f"screenshots in {shots}")
