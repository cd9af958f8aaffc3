"""The hand's initialisation on the real backend against the emulated hand: what the hand received
(HSG before HI), STOP during HI, the durable record and its clearing on ERR 4; the real backend's
refusal of simulated and test rig files."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from app.server.hand_state import HandState
from app.server.rig import load_rig
from app.server.settings import SettingsError
from hardware.adept.emulator import AdeptEmulator
from hardware.barrett.emulator import BarrettEmulator
from hardware.errors import BarrettHandError, ExecutionAborted, MotionStopped
from hardware.facts import load_facts
from tests.server.console import (
    Console,
    fast_settings,
    live_server,
    real_rig_file,
    wait_for,
)

FACTS = load_facts()
REPO = Path(__file__).resolve().parents[2]


def real_settings(tmp_path, adept: AdeptEmulator, barrett: BarrettEmulator):  # type: ignore[no-untyped-def]
    return fast_settings(
        tmp_path / "data",
        backend="real",
        rig_file=real_rig_file(tmp_path / "rigs"),
        adept_host="127.0.0.1",
        adept_motion_port=adept.motion_port,
        adept_system_port=adept.system_port,
        barrett_port=barrett.slave_path,
        device_time_scale=1.0,
    )


def test_hand_initialisation_sets_the_strain_stop_first_and_is_durable(tmp_path):
    with (
        AdeptEmulator(FACTS.adept, FACTS.cobra, time_scale=25.0) as adept,
        BarrettEmulator(FACTS.barrett, time_scale=25.0, hi_duration_s=0.1) as barrett,
    ):
        settings = real_settings(tmp_path, adept, barrett)
        with live_server(settings) as (url, announcements), httpx.Client(base_url=url, timeout=20.0) as client:
            running = Console(client, announcements)
            rig = running.rig()
            assert rig["purpose"] == "real" and rig["hand"] == {**rig["hand"], "initialized": False, "durable": True}
            trajectory = running.trajectory(running.solved_run(), speed_m_s=0.01)
            approval = running.approve(trajectory).json()
            refused = running.execute(approval["id"], trajectory["sha256"], "before-hi", initialize=False)
            assert refused.status_code == 409 and "initialise it first" in refused.json()["detail"]
            assert adept.frames_received("motion") == [] and not barrett.motors["2"].initialized
            started_at = time.monotonic()
            running.initialize_hand()
            typed = [text.strip() for text in barrett.received_after(started_at) if text.strip()]
            assert typed.index("2FSET HSG 180") < typed.index("2HI") < typed.index("2M 300"), typed
            assert "RESET" not in typed and barrett.motors["2"].initialized and barrett.motors["2"].P == 300
            assert adept.frames_received("motion") == []  # HI never moves the arm
        with live_server(settings) as (url, _), httpx.Client(base_url=url, timeout=20.0) as client:
            running.client = client
            hand = running.rig()["hand"]
            assert hand["initialized"] and hand["initialized_by"] == "admin"  # the hand stayed powered: no HI again
            started = running.execute(approval["id"], trajectory["sha256"], "after-restart", initialize=False)
            assert started.status_code == 201, started.text
            assert running.wait_execution(started.json()["id"])["state"] == "succeeded"


def test_stop_during_hand_initialisation_aborts_it_and_leaves_it_not_initialised(tmp_path):
    with (
        AdeptEmulator(FACTS.adept, FACTS.cobra, time_scale=25.0) as adept,
        BarrettEmulator(FACTS.barrett, time_scale=1.0, hi_duration_s=3.0) as barrett,
        live_server(real_settings(tmp_path, adept, barrett)) as (url, announcements),
        httpx.Client(base_url=url, timeout=20.0) as client,
    ):
        running = Console(client, announcements)
        started = client.post("/api/v1/rig/hand/initialize", headers=running.admin, json={"confirm_fingers_move": True}).json()
        wait_for(lambda: any(text.strip() == "2HI" for _, text in barrett.received), 20.0, what="HI typed")
        stopped = client.post("/api/v1/stop").json()
        answered = time.monotonic()
        done = running.wait_procedure(started["id"], timeout_s=10.0)
        assert done["state"] == "aborted" and f"STOP #{stopped['stop_id']}" in done["detail"], done
        time.sleep(0.1)
        assert [t for t in barrett.received_after(answered) if t.strip() not in ("2T", "")] == []
        assert any(text.strip() == "2T" for _, text in barrett.received)
        assert running.rig()["hand"]["initialized"] is False and running.rig()["busy"] is None
        again = client.post("/api/v1/rig/hand/initialize", headers=running.admin, json={"confirm_fingers_move": True})
        assert again.status_code == 409 and "STOP #1" in again.json()["detail"]


def test_the_record_survives_a_reload_and_err_4_clears_it(tmp_path):
    path = tmp_path / "hand-state.json"
    state = HandState(path)
    assert not state.initialized
    state.mark_initialized("operator-1")
    assert HandState(path).record == state.record and HandState(path).initialized
    assert not state.note_error(ExecutionAborted(2, MotionStopped("barrett", "stopped")))
    assert state.initialized
    error = BarrettHandError("2M 7700", 4, FACTS.barrett.error_bits)
    assert state.note_error(ExecutionAborted(None, error))
    reloaded = HandState(path)
    assert not reloaded.initialized and "ERR 4" in (reloaded.record.cleared_reason or "")
    path.write_text("{torn")
    assert not HandState(path).initialized  # unreadable: fail closed


def test_the_real_backend_refuses_simulated_and_test_rig_files(tmp_path):
    base = dict(backend="real", adept_host="127.0.0.1", barrett_port="/dev/null", device_time_scale=1.0)
    for name in ("simulated.toml", "pickup.toml"):
        with pytest.raises(SettingsError, match="rig_file: .*purpose 'simulated'"):
            load_rig(fast_settings(tmp_path / "d", rig_file=REPO / "hardware" / "rigs" / name, **base))
    with pytest.raises(SettingsError, match="purpose 'test'"):
        load_rig(fast_settings(tmp_path / "d", rig_file=REPO / "tests" / "hardware" / "data" / "bench_rig.toml", **base))
    with pytest.raises(SettingsError, match="rig_file: .*simulated backend"):
        load_rig(fast_settings(tmp_path / "d", rig_file=real_rig_file(tmp_path / "rigs")))
    assert load_rig(fast_settings(tmp_path / "d", rig_file=real_rig_file(tmp_path / "rigs"), **base)).purpose == "real"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for extra in ([], ["--rig", str(REPO / "hardware" / "rigs" / "simulated.toml")]):
        served = subprocess.run(
            [
                sys.executable,
                "-m",
                "app.cli",
                "serve",
                "--port",
                "0",
                "--data",
                str(tmp_path / "d"),
                "--no-viewer",
                "--backend",
                "real",
                "--adept-host",
                "127.0.0.1",
                "--barrett-port",
                "/dev/null",
                *extra,
            ],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert served.returncode == 2 and served.stdout == "", served
        lines = served.stderr.strip().splitlines()
        assert len(lines) == 1 and "rig_file" in lines[0], lines
