"""The web console in Debian's headless Chromium (Playwright's Python package, no browser download):
log in, change the one-time password, run an example, review it, initialise the hand (confirmed),
choose the speed scale, approve the device plan with the two-step confirmation (every motion
listed, the speed shown, a dry run with every frame, the approval bound to the plan hash), execute
on the simulated rig, press STOP during a second execution, see the latch, clear it with a reason,
retract from where the devices stopped (reviewed, then confirmed); then STOP without being logged
in (the safe direction needs no token)."""

from __future__ import annotations

import re

from pathlib import Path

import httpx
from playwright.sync_api import expect, sync_playwright

from tests.browser import launch_chromium
from tests.server.console import fast_settings, live_server

NEW_PASSWORD = "browser-admin-password"
SLOW_MS = 60_000  # a solve or an execution on shared cores (Playwright's expect waits 5 s by default)
CONFIRM_SHOT = Path("/tmp/console-confirm.png")
LATCHED_SHOT = Path("/tmp/console-latched.png")
CLEAR_SHOT = Path("/tmp/console-clear.png")
RETRACT_SHOT = Path("/tmp/console-retract.png")
DRY_RUN_SHOT = Path("/tmp/console-dry-run.png")


def shoot(page, path: Path) -> None:
    """Full-page screenshot from the top (the sticky header stays at the top of the image)."""
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(path), full_page=True)


def shoot_element(page, locator, path: Path, margin: int = 8) -> None:
    """One element, cut from a full-page screenshot (so the sticky header cannot cover it)."""
    page.evaluate("window.scrollTo(0, 0)")
    box = locator.evaluate(
        "e => { const r = e.getBoundingClientRect(); return { x: r.x + scrollX, y: r.y + scrollY, width: r.width, height: r.height }; }"
    )
    clip = {
        "x": max(0, box["x"] - margin),
        "y": max(0, box["y"] - margin),
        "width": box["width"] + 2 * margin,
        "height": box["height"] + 2 * margin,
    }
    page.screenshot(path=str(path), full_page=True, clip=clip)


def test_console_login_run_approve_execute_and_stop(tmp_path):
    shots = tmp_path / "screenshots"
    shots.mkdir()
    with live_server(fast_settings(tmp_path / "data", device_time_scale=4.0)) as (url, announcements), sync_playwright() as p:
        one_time = next(a for a in announcements if "one-time password" in a).split("one-time password: ")[1].split()[0]
        browser = launch_chromium(p)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.set_default_timeout(20_000)
            external: list[str] = []
            page.on("request", lambda request: external.append(request.url) if not request.url.startswith(url) else None)
            page.goto(url + "/")
            expect(page.get_by_role("button", name="STOP")).to_be_visible()  # logged out too: STOP is the safe direction
            expect(page.locator("#nav")).to_be_hidden()
            expect(page.locator("#latch")).to_be_hidden()
            page.get_by_label("User name").fill("admin")
            page.get_by_label("Password").fill(one_time)
            page.keyboard.press("Enter")
            expect(page.locator("#password-form")).to_be_visible()
            page.get_by_label("Current password").fill(one_time)
            page.get_by_label("New password").fill(NEW_PASSWORD)
            page.get_by_role("button", name="Change password").click()
            expect(page.get_by_role("button", name="STOP")).to_be_visible()
            page.get_by_role("button", name="Run resist_convex", exact=True).click()
            expect(page.locator("#run-state [data-state=solved]")).to_be_visible(timeout=SLOW_MS)
            expect(page.locator("#result-summary")).to_contain_text("resisted")
            expect(page.locator("#result-summary")).to_contain_text("C: 13")
            assert page.locator("#trajectory-plot polyline").count() == 3
            assert page.locator("#force-plot polyline").count() == 3
            assert page.locator("#displacement-plot polyline").count() == 3
            shoot(page, shots / "1-result.png")

            expect(page.locator("#hand-state [data-state=not-initialized]")).to_be_visible()
            page.get_by_role("button", name="Initialise hand…").click()
            go_hand = page.get_by_role("button", name="Initialise the hand now")
            expect(go_hand).to_be_disabled()  # until the operator confirms the fingers are clear
            page.locator("#hand-confirm-check").check()
            go_hand.click()
            expect(page.locator("#hand-state [data-state=initialized]")).to_be_visible(timeout=SLOW_MS)
            expect(page.locator("#banner")).to_contain_text("Hand initialisation succeeded")

            page.get_by_role("button", name="Derive and validate").click()
            expect(page.locator("#validation [data-state=valid]")).to_be_visible()
            sha = page.locator("#trajectory-sha").inner_text()
            assert len(sha) == 64
            expect(page.locator("#speed-scale")).to_have_value("0.1")  # the low default
            page.get_by_role("button", name="Approve…").click()
            # At 10 % the finger is slower than its slowest velocity in one segment: it moves in stages.
            expect(page.locator("#plan-table")).to_contain_text("stages")
            expect(page.locator("#confirm-panel")).to_contain_text("10 %")
            shoot(page, shots / "2-confirm-tenth.png")
            page.get_by_role("button", name="Cancel", exact=True).click()
            page.locator("#speed-scale").select_option("1")
            page.get_by_role("button", name="Approve…").click()
            panel = page.locator("#confirm-panel")
            plan_rows = page.locator("#plan-table tbody tr")
            expect(plan_rows.first).to_have_attribute("data-phase", "approach")
            expect(plan_rows.last).to_have_attribute("data-phase", "return")
            expect(page.locator("#plan-table tbody tr[data-phase=segment]").first).to_be_visible()
            expect(page.locator("#plan-speed")).to_contain_text("100 %")
            expect(page.locator("#plan-totals")).to_contain_text("arm travels")
            expect(panel).to_contain_text("Adept Cobra 600")
            expect(panel).to_contain_text(sha)
            plan_sha = page.locator("#plan-sha").inner_text()
            assert len(plan_sha) == 64 and plan_sha != sha
            opening, leg = plan_rows.nth(0).inner_text(), plan_rows.nth(1).inner_text()
            assert "finger to start" in opening and "counts" in opening and "holds" in opening, opening  # the arm holds
            assert "→" in leg and "mm/s" in leg, leg
            shoot_element(page, panel, CONFIRM_SHOT)
            shoot(page, shots / "2-confirm.png")
            page.get_by_role("button", name="Dry run: read the rig and list every frame…").click()
            frames = page.locator("#dry-run-frames tbody tr")
            expect(frames.first).to_be_visible(timeout=SLOW_MS)
            expect(page.locator("#dry-run-frames")).to_contain_text("CART_LINE seq")
            expect(page.locator("#dry-run-reading")).to_contain_text("finger: 300 counts")
            shoot_element(page, page.locator("#dry-run"), DRY_RUN_SHOT)
            page.get_by_role("button", name=f"Confirm approval of plan {plan_sha[:12]}…").click()
            page.get_by_role("button", name="Execute on simulated").click()
            expect(page.locator("#execution-state [data-state=succeeded]")).to_be_visible(timeout=SLOW_MS)
            assert page.locator("#execution-progress").evaluate("p => p.value") == 1
            shoot(page, shots / "3-executed.png")

            page.locator("#trajectory-speed").fill("0.005")
            page.get_by_role("button", name="Derive and validate").click()
            expect(page.locator("#trajectory-sha")).not_to_have_text(sha)
            page.locator("#speed-scale").select_option("1")
            page.get_by_role("button", name="Approve…").click()
            page.locator("#confirm-approve").click()
            page.get_by_role("button", name="Execute on simulated").click()
            expect(page.locator("#execution-state [data-state=executing]")).to_be_visible()
            expect(page.locator("#execution-phase")).to_contain_text(re.compile("connecting|last step done"))  # shown as it goes
            page.get_by_role("button", name="STOP").click()
            expect(page.locator("#execution-state [data-state=aborted]")).to_be_visible(timeout=SLOW_MS)
            expect(page.locator("#banner")).to_contain_text("stopped")
            expect(page.locator("#after-execution #retract")).to_be_visible()  # offered after an abort
            latch = page.locator("#latch")
            expect(latch).to_be_visible()
            expect(latch).to_contain_text("Rig stopped (STOP #1 at ")
            expect(latch).to_contain_text("from 127.0.0.1")
            expect(page.get_by_role("button", name="Clear stop…")).to_be_visible()
            page.evaluate("window.scrollTo(0, 0)")
            page.screenshot(path=str(LATCHED_SHOT))
            shoot(page, shots / "4-stopped.png")

            page.reload()  # the latch is the server's: it is shown again on load
            expect(latch).to_contain_text("Rig stopped (STOP #1")
            page.get_by_role("link", name="Executions").click()
            expect(page.locator("main")).to_contain_text("Last step")
            expect(latch).to_be_visible()  # on every page
            page.get_by_role("button", name="Clear stop…").click()
            page.locator("#clear-reason").fill("checked the rig, workspace clear")
            page.screenshot(path=str(CLEAR_SHOT))
            page.get_by_role("button", name="Clear stop", exact=True).click()
            expect(latch).to_be_hidden()
            expect(page.locator("#banner")).to_contain_text("STOP #1 cleared by admin")

            page.get_by_role("button", name="Retract…").click()  # the rig panel of the Executions page
            # Stopped on its way to the start: the finger is released (the arm returns home too if it had left it).
            expect(page.locator("#retract-table tbody tr").first).to_have_attribute("data-phase", "release")
            retract_sha = page.locator("#retract-sha").inner_text()
            assert len(retract_sha) == 64
            shoot_element(page, page.locator("#retract-panel"), RETRACT_SHOT)
            page.get_by_role("button", name=f"Confirm retract {retract_sha[:12]}…").click()
            expect(page.locator("#banner")).to_contain_text("Retract succeeded", timeout=SLOW_MS)

            page.get_by_role("link", name="Audit").click()
            expect(page.locator("main")).to_contain_text("execution.aborted")
            expect(page.locator("main")).to_contain_text("stop.clear")
            shoot(page, shots / "5-audit.png")

            page.get_by_role("button", name="Log out").click()  # STOP without a token
            expect(page.locator("#login-form")).to_be_visible()
            expect(page.locator("#nav")).to_be_hidden()
            page.get_by_role("button", name="STOP").click()
            expect(latch).to_contain_text("Rig stopped (STOP #2")
            expect(latch).to_contain_text("Log in as an operator to clear it")
            shoot(page, shots / "6-stopped-logged-out.png")
            page.get_by_label("User name").fill("admin")
            page.get_by_label("Password").fill(NEW_PASSWORD)
            page.keyboard.press("Enter")
            page.get_by_role("button", name="Clear stop…").click()
            page.locator("#clear-reason").fill("tested STOP from the login page")
            page.keyboard.press("Enter")
            expect(latch).to_be_hidden()
            lane = httpx.get(url + "/api/v1/stop/lane").json()["url"]
            assert external and set(external) == {lane}  # nothing left the server; STOP went to its own port
        finally:
            browser.close()
    print(f"screenshots in {shots}")
