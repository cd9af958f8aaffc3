"""`softgrasp serve` and `softgrasp user add` as an operator runs them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def softgrasp(*args: str, stdin: str | None = None, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args], cwd=REPO, env=ENV, input=stdin, capture_output=True, text=True, timeout=timeout_s
    )


def test_user_add_creates_the_first_admin_and_serve_prints_its_urls(tmp_path):
    data = tmp_path / "data"
    added = softgrasp("user", "add", "chief", "--role", "admin", "--data", str(data), "--password-stdin", stdin="chief-password-123\n")
    assert added.returncode == 0 and "created" in added.stdout
    again = softgrasp("user", "add", "chief", "--role", "admin", "--data", str(data), "--password-stdin", stdin="chief-password-123\n")
    assert again.returncode == 1 and "exists" in again.stderr
    weak = softgrasp("user", "add", "x", "--role", "viewer", "--data", str(data), "--password-stdin", stdin="short\n")
    assert weak.returncode == 2 and "password" in weak.stderr
    server = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", "0", "--data", str(data)],
        cwd=REPO,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        lines = []
        while not any(line.startswith("softgrasp viewer:") for line in lines):
            line = server.stdout.readline()
            assert line, lines
            lines.append(line.strip())
        assert not any("one-time password" in line for line in lines)  # the store already had an admin
        console_url = next(line for line in lines if line.startswith("softgrasp console:")).split()[2]
        viewer_url = next(line for line in lines if line.startswith("softgrasp viewer:")).split()[2]
        assert console_url.startswith("http://127.0.0.1:") and viewer_url.startswith("http://127.0.0.1:")
        with httpx.Client(base_url=console_url, timeout=10.0) as client:
            page = client.get("/")
            assert page.status_code == 200 and "STOP" in page.text and "content-security-policy" in page.headers
            token = client.post("/api/v1/auth/token", json={"username": "chief", "password": "chief-password-123"}).json()["access_token"]
            info = client.get("/api/v1/info", headers={"Authorization": f"Bearer {token}"}).json()
            assert info["viewer_url"] == viewer_url and info["backend"] == "simulated" and info["database"] == "sqlite"
            assert client.get("/docs").status_code == 404
        assert httpx.get(viewer_url, timeout=10.0).status_code == 200
    finally:
        server.terminate()
        server.wait(timeout=20)
        server.stdout.close()


def test_non_loopback_needs_the_flag(tmp_path):
    refused = softgrasp("serve", "--host", "0.0.0.0", "--port", "0", "--data", str(tmp_path / "d"))
    assert refused.returncode == 2 and "allow-non-loopback" in refused.stderr


def test_existing_commands_still_work():
    solved = softgrasp("solve", "examples/fixed_contacts.json")
    assert solved.returncode == 0 and '"schema": 1' in solved.stdout
    assert softgrasp("--help").stdout.count("serve") >= 1
