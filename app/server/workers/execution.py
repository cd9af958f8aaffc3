"""Hardware executions: one thread per execution, at most one per rig (the database enforces it).

The route commits the execution as ``executing`` (and its audit row) before ``start`` is called,
so the record exists before the first hardware byte. ``stop_all`` aborts every execution from
any thread and never waits on the database first. ``recover`` runs at start-up before serving:
it stops both devices and marks executions left ``executing`` by a crash as ``aborted``.
"""

from __future__ import annotations

import json
import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import select, update

from app.server.audit import audit
from app.server.db import Database
from app.server.models import ExecutionRow, utc_now
from app.server.rig import Rig
from app.server.workers.progress import ProgressBoard
from hardware.errors import ExecutionAborted, HardwareError
from hardware.executor import Executor, ExecutorSettings, Progress
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory

log = logging.getLogger(__name__)


@dataclass
class ActiveExecution:
    execution_id: int
    stop_requested: threading.Event = field(default_factory=threading.Event)
    executor: Executor | None = None
    thread: threading.Thread | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)


class ExecutionManager:
    def __init__(self, database: Database, rig: Rig, board: ProgressBoard, log_dir: Path) -> None:
        self.database = database
        self.rig = rig
        self.board = board
        self.log_dir = log_dir
        self._lock = threading.Lock()
        self._active: dict[int, ActiveExecution] = {}
        self.executor_settings = ExecutorSettings(time_scale=rig.settings.device_time_scale)

    def recorder_path(self, execution_id: int) -> Path:
        return self.log_dir / f"execution-{execution_id}.jsonl"

    def recover(self) -> list[int]:
        """Before serving: stop both devices, then abort every execution a crash left running."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        with Recorder(self.log_dir / "startup-stop.jsonl") as recorder:
            recorder.event("server", "start-up: stopping all devices")
            self.rig.stop_devices(recorder)
        with self.database.write_sessions.begin() as session:
            left = session.scalars(select(ExecutionRow.id).where(ExecutionRow.state == "executing")).all()
            for execution_id in left:
                session.execute(
                    update(ExecutionRow).where(ExecutionRow.id == execution_id, ExecutionRow.state == "executing")
                    .values(state="aborted", finished_at=utc_now(), detail="aborted at restart: the server stopped during the execution")
                )
                audit(session, "execution.aborted", actor=None, actor_name="server", target_type="execution",
                      target_id=execution_id, outcome="failed", reason="server restarted during the execution")
        if left:
            log.warning("aborted %d execution(s) left running by a previous server: %s", len(left), list(left))
        return list(left)

    def start(self, execution_id: int, trajectory: Trajectory) -> None:
        active = ActiveExecution(execution_id)
        thread = threading.Thread(target=self._run, args=(active, trajectory), name=f"execution-{execution_id}", daemon=True)
        active.thread = thread
        with self._lock:
            self._active[execution_id] = active
        self.board.publish("execution", execution_id, state="executing", segments_completed=0,
                           segment_count=trajectory.segment_count, phase="connecting")
        thread.start()

    def active_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._active)

    def stop_all(self) -> list[int]:
        """Abort every execution now; returns their ids."""
        with self._lock:
            actives = list(self._active.values())
        for active in actives:
            active.stop_requested.set()
            with active.lock:
                executor = active.executor
            if executor is not None:
                executor.abort()
        return [active.execution_id for active in actives]

    def stop_idle_devices(self) -> None:
        """/stop with nothing running still sends stop to both devices (real rig only)."""
        if self.rig.settings.backend == "simulated":
            return
        with Recorder(self.log_dir / "stop.jsonl") as recorder:
            self.rig.stop_devices(recorder)

    def join(self, timeout_s: float) -> None:
        with self._lock:
            threads = [a.thread for a in self._active.values() if a.thread is not None]
        for thread in threads:
            thread.join(timeout=timeout_s)

    def _run(self, active: ActiveExecution, trajectory: Trajectory) -> None:
        execution_id = active.execution_id
        state, detail, completed = "failed", "", 0
        progress_seen: list[Progress] = []

        def on_progress(progress: Progress) -> None:
            progress_seen.append(progress)
            done = 0 if progress.segment_index is None else progress.segment_index + 1
            self.board.publish(
                "execution", execution_id, state="executing", segments_completed=done,
                segment_count=progress.segment_count, phase="approached" if progress.segment_index is None else "moving",
                flange_pose_mm=[round(v, 3) for v in progress.flange_pose.as_tuple()[:3]],
                finger_counts=progress.finger_counts, finger_strain=progress.finger_strain,
            )

        try:
            with Recorder(self.recorder_path(execution_id)) as recorder:
                recorder.event("server", f"execution {execution_id} of {trajectory.sha256()}")
                with self.rig.devices(recorder, initialize_hand=True) as (arm, finger):
                    executor = Executor(arm, finger, self.rig.calibration, self.rig.facts, recorder,
                                        self.executor_settings, on_progress=on_progress)
                    with active.lock:
                        active.executor = executor
                    if active.stop_requested.is_set():
                        executor.abort()
                    report = executor.run(trajectory)
                    state, detail, completed = "succeeded", f"completed {report.segments_completed} segment(s)", report.segments_completed
        except ExecutionAborted as aborted:
            state = "aborted"
            detail = "stopped by operator" if active.stop_requested.is_set() else f"aborted: {aborted}"
            completed = sum(1 for p in progress_seen if p.segment_index is not None)
        except (HardwareError, OSError) as error:
            state, detail = ("aborted", "stopped by operator") if active.stop_requested.is_set() else ("failed", f"{type(error).__name__}: {error}")
            completed = sum(1 for p in progress_seen if p.segment_index is not None)
        except Exception as error:  # noqa: BLE001 - the execution record must end in a terminal state
            log.exception("execution %d failed unexpectedly", execution_id)
            state, detail = "failed", f"internal error: {type(error).__name__}: {error}"
        finally:
            self._finish(execution_id, state, detail, completed)
            with self._lock:
                self._active.pop(execution_id, None)

    def _finish(self, execution_id: int, state: str, detail: str, completed: int) -> None:
        with self.database.write_sessions.begin() as session:
            session.execute(
                update(ExecutionRow).where(ExecutionRow.id == execution_id, ExecutionRow.state == "executing")
                .values(state=state, detail=detail, segments_completed=completed, finished_at=utc_now())
            )
            audit(session, f"execution.{state}", actor=None, actor_name="executor", target_type="execution",
                  target_id=execution_id, outcome="ok" if state == "succeeded" else "failed", detail_text=detail)
        self.board.publish("execution", execution_id, state=state, detail=detail, segments_completed=completed)
        log.info("execution %d %s: %s", execution_id, state, detail)


def progress_json(state: dict) -> str:
    return json.dumps(state, allow_nan=False, default=str)
