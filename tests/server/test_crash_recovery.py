"""kill -9 of `softgrasp serve` during an execution on the emulators (real drivers, real links):
after restart the execution is aborted, stop reached both emulated devices before the API
answered, and nothing acknowledged was lost from the store (the run's result files included)."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import httpx

from hardware.adept.emulator import AdeptEmulator
from hardware.adept.simple_message import MsgType
from hardware.barrett.emulator import BarrettEmulator
from hardware.facts import load_facts
from tests.server.console import Console, real_rig_file, wait_for

REPO = Path(__file__).resolve().parents[2]
STOP_SEQ_BYTES = (-4).to_bytes(4, "little", signed=True)


class Serve:
    """`softgrasp serve` in a subprocess; its printed lines are collected."""

    def __init__(self, data: Path, adept: AdeptEmulator, barrett: BarrettEmulator) -> None:
        # The real backend runs in real time (the emulators run 2x faster) and needs a "real" rig file.
        rig = real_rig_file(data.parent / "rigs")
        command = [
            sys.executable,
            "-m",
            "app.cli",
            "serve",
            "--port",
            "0",
            "--data",
            str(data),
            "--no-viewer",
            "--backend",
            "real",
            "--rig",
            str(rig),
            "--adept-host",
            "127.0.0.1",
            "--adept-motion-port",
            str(adept.motion_port),
            "--adept-system-port",
            str(adept.system_port),
            "--barrett-port",
            barrett.slave_path,
        ]
        self.process = subprocess.Popen(
            command, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: list[str] = []
        deadline = time.monotonic() + 60
        while not any(line.startswith("softgrasp console:") for line in self.lines):
            assert time.monotonic() < deadline and self.process.poll() is None, self.lines
            self.lines.append(self.process.stdout.readline().rstrip("\n"))
        self.url = next(line for line in self.lines if line.startswith("softgrasp console:")).split()[2].rstrip("/")
        self.ready_monotonic_s = time.monotonic()

    def kill(self) -> None:
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=10)

    def terminate(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        self.process.stdout.close()


def adept_stops(adept: AdeptEmulator, after_s: float) -> int:
    return sum(
        1
        for r in adept.received
        if r.time_monotonic_s >= after_s
        and r.connection == "system"
        and r.frame.msg_type == MsgType.JOINT_TRAJ_PT
        and r.frame.body[:4] == STOP_SEQ_BYTES
    )


def barrett_stops(barrett: BarrettEmulator, after_s: float) -> int:
    return sum(1 for at, text in barrett.received if at >= after_s and text.strip() == "2T")


def cart_lines(adept: AdeptEmulator) -> int:
    return sum(1 for r in adept.received if r.connection == "motion")


def test_kill_9_during_execution_then_restart(tmp_path):
    facts = load_facts()
    data = tmp_path / "data"
    with (
        AdeptEmulator(facts.adept, facts.cobra, time_scale=2.0) as adept,
        BarrettEmulator(facts.barrett, time_scale=2.0, initialized=True) as barrett,
    ):
        first = Serve(data, adept, barrett)
        try:
            with httpx.Client(base_url=first.url, timeout=20.0) as client:
                running = Console(client, [line for line in first.lines if "one-time password" in line])
                run_id = running.solved_run()
                result = client.get(f"/api/v1/runs/{run_id}/result", headers=running.admin).content
                last_frame = client.get(f"/api/v1/runs/{run_id}/frames/{len(json.loads(result)['frames']) - 1}", headers=running.admin)
                trajectory = running.trajectory(run_id, speed_m_s=0.005)
                refused = running.execute(999, trajectory["sha256"], "no-approval")  # the hand is initialised first
                assert refused.status_code == 404 and cart_lines(adept) == 0  # a refusal sends no motion
                approval = running.approve(trajectory).json()
                execution = running.execute(approval["id"], trajectory["sha256"], "crash").json()
                # Killed on the approach's first arm line: its first step (the finger to its start) is committed.
                wait_for(lambda: cart_lines(adept) > 0, 20.0, interval_s=0.005, what="the first CART_LINE")
                progressed = wait_for(
                    lambda: (e := running.execution(execution["id"]))["phase"] is not None and e,
                    30.0,
                    interval_s=0.005,
                    what="the first committed step",
                )
                assert progressed["state"] == "executing" and progressed["phase"] == "approach"
                audit_rows = len(running.audit())
        finally:
            first.kill()
        assert first.process.returncode == -signal.SIGKILL
        restarted_at = time.monotonic()
        second = Serve(data, adept, barrett)
        try:
            assert adept_stops(adept, restarted_at) >= 1 and barrett_stops(barrett, restarted_at) >= 1
            last_stop_s = max(r.time_monotonic_s for r in adept.received if r.frame.body[:4] == STOP_SEQ_BYTES)
            assert last_stop_s - restarted_at <= 10.0 and last_stop_s <= second.ready_monotonic_s
            with httpx.Client(base_url=second.url, timeout=20.0) as client:
                headers = login(client)
                after = client.get(f"/api/v1/executions/{execution['id']}", headers=headers).json()
                assert after["state"] == "aborted" and "restart" in after["detail"]
                # How far it got survived the kill: at least the step seen committed.
                assert after["phase"] is not None and after["segments_completed"] < 8
                assert cart_lines(adept) >= 1 + after["segments_completed"]
                rows = client.get("/api/v1/audit", headers=headers, params={"limit": 1000}).json()["data"]
                assert len(rows) >= audit_rows + 1
                assert any(r["action"] == "execution.aborted" and r["target_id"] == execution["id"] for r in rows)
                assert client.get(f"/api/v1/approvals/{approval['id']}", headers=headers).json()["used_by_execution"] == execution["id"]
                # The run solved before the kill: its result files, summary and frames as they were served.
                assert client.get(f"/api/v1/runs/{run_id}/result", headers=headers).content == result
                frame = client.get(f"/api/v1/runs/{run_id}/frames/{last_frame.json()['index']}", headers=headers)
                assert frame.status_code == 200 and frame.content == last_frame.content
        finally:
            second.terminate()
    connection = sqlite3.connect(data / "softgrasp.sqlite3")
    try:
        assert connection.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        assert connection.execute("PRAGMA journal_mode").fetchone() == ("wal",)
    finally:
        connection.close()


def test_sigterm_during_execution_is_recorded_as_server_shutdown(tmp_path):
    facts = load_facts()
    with AdeptEmulator(facts.adept, facts.cobra, time_scale=2.0) as adept, BarrettEmulator(facts.barrett, time_scale=2.0) as barrett:
        serve = Serve(tmp_path / "data", adept, barrett)
        try:
            with httpx.Client(base_url=serve.url, timeout=20.0) as client:
                running = Console(client, [line for line in serve.lines if "one-time password" in line])
                trajectory = running.trajectory(running.solved_run(), speed_m_s=0.005)
                execution = running.execute(running.approve(trajectory).json()["id"], trajectory["sha256"], "term").json()
                wait_for(lambda: cart_lines(adept) > 0, 20.0, what="the first CART_LINE")
                terminated_at = time.monotonic()
        finally:
            serve.terminate()
        assert serve.process.returncode in (0, -signal.SIGTERM)  # uvicorn re-raises the signal after its shutdown
        assert adept_stops(adept, terminated_at) >= 1 and barrett_stops(barrett, terminated_at) >= 1
        again = Serve(tmp_path / "data", adept, barrett)
        try:
            with httpx.Client(base_url=again.url, timeout=20.0) as client:
                after = client.get(f"/api/v1/executions/{execution['id']}", headers=login(client)).json()
                assert after["state"] == "aborted" and after["detail"] == "server shutdown"
        finally:
            again.terminate()


def login(client: httpx.Client) -> dict[str, str]:
    from tests.server.console import ADMIN_PASSWORD

    response = client.post("/api/v1/auth/token", json={"username": "admin", "password": ADMIN_PASSWORD})
    assert response.status_code == 200, response.text
    return {"Authorization": f"Bearer {response.json()['access_token']}"}
