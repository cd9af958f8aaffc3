"""Headless Chromium for the browser tests and the viewer benchmark: Debian's chromium (installed by
.ci/install; Playwright downloads no browser), launched without the background services that would
reach for the network."""

from __future__ import annotations

from pathlib import Path
from typing import Any

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def launch_chromium(playwright: Any) -> Any:
    """A Playwright browser on Debian's chromium, headless."""
    assert CHROMIUM.exists(), "Debian's chromium is required for the browser tests: run .ci/install (apt package 'chromium')"
    return playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS, timeout=30_000)
