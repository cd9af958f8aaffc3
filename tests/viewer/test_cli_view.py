"""`softgrasp view`: serves on 127.0.0.1, prints the port actually bound, exits cleanly on Ctrl-C."""

import os
import re
import selectors
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from tests.viewer.conftest import EXAMPLES

ROOT = Path(__file__).resolve().parents[2]


def read_line_matching(process, pattern, timeout_s):
    selector = selectors.DefaultSelector()
    selector.register(process.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if selector.select(timeout=deadline - time.monotonic()):
            line = process.stdout.readline()
            if not line:
                break
            if match := re.search(pattern, line):
                return match
    raise AssertionError(f"no line matching {pattern!r} within {timeout_s} s")


def test_view_serves_the_client_and_prints_the_bound_port(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XDG_DATA_HOME": str(tmp_path)}
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "view", "--port", "0", str(EXAMPLES / "resist_convex.json")],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        match = read_line_matching(process, r"softgrasp viewer: (http://127\.0\.0\.1:(\d+)/)", 30.0)
        assert int(match.group(2)) > 0
        with urllib.request.urlopen(match.group(1), timeout=10) as response:
            assert response.status == 200 and b"<html" in response.read(4096).lower()
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=15) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=5)


def test_view_refuses_an_invalid_scenario_without_a_traceback(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": 1, "object": {"shape": "ellipse"}}')
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "view", "--port", "0", str(bad)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 2
    assert "invalid scenario" in result.stderr and "Traceback" not in result.stderr
