"""Hardware executions: one thread per execution, at most one per rig (the database enforces it).

The route commits the execution as ``executing`` (and its audit row) before ``start`` is called,
so the record exists before the first hardware byte. ``emergency_stop`` latches the rig's gate
first (from then on no device write but a stop begins, whether or not an execution has reached
this manager yet), stops every execution and the devices on a lane of its own, waits until the
stopped executions have left the devices, and persists the latch; it never waits on the
database. Each completed step is committed as it completes, so the record shows how far an
execution got also after a crash. ``recover`` runs at start-up before serving: it stops both
devices and marks executions left ``executing`` by a crash as ``aborted``.

Rig procedures (the hand's initialisation, a retract) run here too, one thread each, under the
same STOP: they hold the rig exclusively (no execution, no other procedure, no rig reading while
one runs), are audited, and publish progress on the board (kind ``procedure``). Rig readings (a
dry run's, a retract's review) also hold the rig while they read: the controller's TCP servers
take one client at a time. Any ERR 4 from the hand (motor not initialised) in an execution or a
procedure clears the hand's initialisation record.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Literal

from sqlalchemy import select, update

from app.server.audit import audit
from app.server.db import Database
from app.server.models import ExecutionRow, utc_now
from app.server.rig import Rig
from app.server.states import ExecutionState
from app.server.stop_latch import StopLatch, StopRecord
from app.server.store import move_execution
from app.server.workers.progress import ProgressBoard
from hardware.errors import ExecutionAborted, HardwareError, NotReady
from hardware.executor import Executor, ExecutorSettings, Progress
from hardware.plan import ExecutionPlan
from hardware.recorder import Recorder

log = logging.getLogger(__name__)


STOP_SETTLE_S = 2.0
RECENT_PROCEDURES = 50


@dataclass
class ActiveExecution:
    """An execution's (or a procedure's, then ``execution_id`` is the procedure's id) stop handle."""

    execution_id: int
    label: str = "execution"
    stop_requested: threading.Event = field(default_factory=threading.Event)
    stop_reason: str = ""
    executor: Executor | None = None
    thread: threading.Thread | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    left_devices: threading.Event = field(default_factory=threading.Event)


ProcedureKind = Literal["hand.initialize", "retract"]


class RigBusy(Exception):
    """The rig is held (an execution, a procedure or a reading) or latched; the message says by what."""


@dataclass
class Procedure:
    """A rig procedure's record (in memory: the audit log keeps its history)."""

    id: int
    kind: ProcedureKind
    started_by: str
    plan_sha256: str | None = None
    state: str = "running"
    detail: str | None = None
    started_at: datetime = field(default_factory=utc_now)
    finished_at: datetime | None = None


@dataclass(frozen=True)
class StopOutcome:
    record: StopRecord
    stopped_execution_ids: list[int]
    devices_stopped: bool
    device_error: str | None
    latch_durable: bool


class ExecutionManager:
    def __init__(self, database: Database, rig: Rig, board: ProgressBoard, log_dir: Path, latch: StopLatch) -> None:
        self.database = database
        self.rig = rig
        self.board = board
        self.log_dir = log_dir
        self.latch = latch
        self._lock = threading.Lock()
        self._active: dict[int, ActiveExecution] = {}
        self._procedures: dict[int, ActiveExecution] = {}
        self._holder: str | None = None  # a procedure or a reading holding the rig
        self._execution_claims = 0  # execution requests between their checks and ``start``
        self._procedure_ids = 0
        self._stopped_procedures: list[int] = []  # by the last stop_all
        self._recent: dict[int, Procedure] = {}  # the last RECENT_PROCEDURES procedures
        self.executor_settings = ExecutorSettings(time_scale=rig.settings.device_time_scale)
        # POST /api/v1/stop's own threads: never behind the shared thread pool, password hashing or the store.
        self._stop_threads = ThreadPoolExecutor(max_workers=2, thread_name_prefix="stop")

    def recorder_path(self, execution_id: int) -> Path:
        return self.log_dir / f"execution-{execution_id}.jsonl"

    def recover(self) -> list[int]:
        """Before serving: stop both devices, then abort every execution a crash left running."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        with Recorder(self.log_dir / "startup-stop.jsonl") as recorder:
            recorder.event("server", "start-up: stopping all devices")
            self.rig.stop_devices(recorder)
        with self.database.write_sessions.begin() as session:
            left = session.scalars(select(ExecutionRow.id).where(ExecutionRow.state == ExecutionState.EXECUTING)).all()
            for execution_id in left:
                move_execution(
                    session,
                    execution_id,
                    ExecutionState.ABORTED,
                    finished_at=utc_now(),
                    detail="aborted at restart: the server stopped during the execution",
                )
                audit(
                    session,
                    "execution.aborted",
                    actor=None,
                    actor_name="server",
                    target_type="execution",
                    target_id=execution_id,
                    outcome="failed",
                    reason="server restarted during the execution",
                )
        if left:
            log.warning("aborted %d execution(s) left running by a previous server: %s", len(left), list(left))
        return list(left)

    # --- who holds the rig ---------------------------------------------------------------------
    def busy_reason(self) -> str | None:
        """What holds the rig now, or None."""
        with self._lock:
            return self._busy_reason()

    def _busy_reason(self) -> str | None:
        if self._holder is not None:
            return f"the rig is busy: {self._holder}"
        if self._active:
            return f"the rig is busy with execution {', '.join(str(i) for i in sorted(self._active))}"
        if self._execution_claims:
            return "the rig is busy: an execution is starting"
        return None

    @contextmanager
    def execution_claim(self) -> Iterator[None]:
        """Around an execution request's checks and ``start``: refused (``RigBusy``) while a
        procedure or a reading holds the rig; executions among themselves are the store's to order."""
        with self._lock:
            if self._holder is not None:
                raise RigBusy(f"the rig is busy: {self._holder}; start the execution once it has ended")
            self._execution_claims += 1
        try:
            yield
        finally:
            with self._lock:
                self._execution_claims -= 1

    def _hold(self, what: str, *, moves: bool) -> None:
        with self._lock:
            if (busy := self._busy_reason()) is not None:
                raise RigBusy(busy)
            if moves and (latched := self.rig.gate.reason) is not None:
                raise RigBusy(latched)
            self._holder = what

    def _release(self) -> None:
        with self._lock:
            self._holder = None

    @contextmanager
    def reading(self, what: str) -> Iterator[Recorder]:
        """Hold the rig while reading it (read-only exchanges); yields the reading's recorder."""
        self._hold(what, moves=False)
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            with Recorder(self.log_dir / "readings.jsonl") as recorder:
                recorder.event("server", what)
                yield recorder
        except HardwareError as error:
            self.rig.hand.note_error(error)
            raise
        finally:
            self._release()

    # --- procedures ------------------------------------------------------------------------------
    def start_procedure(
        self, kind: ProcedureKind, started_by: str, work: Callable[[Executor], str], plan_sha256: str | None = None
    ) -> Procedure:
        """Run ``work`` (returning the outcome's detail) on an executor over the rig's devices, in
        a thread of its own; refused (``RigBusy``) while the rig is held or the stop latch is engaged."""
        with self._lock:
            self._procedure_ids += 1
            procedure = Procedure(self._procedure_ids, kind, started_by, plan_sha256)
        self._hold(f"{kind} (procedure {procedure.id})", moves=True)
        active = ActiveExecution(procedure.id, label=f"procedure ({kind})")
        thread = threading.Thread(
            target=self._run_procedure, args=(active, procedure, work), name=f"procedure-{procedure.id}-{kind}", daemon=True
        )
        active.thread = thread
        with self._lock:
            self._procedures[procedure.id] = active
            self._recent[procedure.id] = procedure
            for old in sorted(self._recent)[:-RECENT_PROCEDURES]:
                del self._recent[old]
        if self.rig.gate.reason is not None:  # a STOP between the hold and the registration
            self._request_stop(active, self.rig.gate.reason)
        self.board.publish("procedure", procedure.id, state="running", procedure=kind, phase="connecting")
        thread.start()
        return procedure

    def procedure(self, procedure_id: int) -> Procedure | None:
        with self._lock:
            return self._recent.get(procedure_id)

    @property
    def last_procedure(self) -> Procedure | None:
        with self._lock:
            return self._recent[max(self._recent)] if self._recent else None

    @contextmanager
    def _executor(self, active: ActiveExecution, recorder: Recorder, on_progress: Callable[[Progress], None]) -> Iterator[Executor]:
        """The rig's devices opened and an executor on them, registered so that a stop aborts it
        (at once, if the stop came first); closing the devices stops them."""
        with self.rig.devices(recorder) as (arm, finger):
            executor = Executor(
                arm, finger, self.rig.calibration, self.rig.facts, recorder, self.executor_settings, on_progress=on_progress
            )
            with active.lock:
                active.executor = executor
            if active.stop_requested.is_set():
                executor.abort()
            yield executor

    def _ended_by(self, active: ActiveExecution, error: HardwareError | OSError, *, aborted: bool) -> tuple[str, str]:
        """The terminal state and detail of a run the hardware ended: the stop's reason when a stop
        was requested, else ``aborted`` or failed."""
        self.rig.hand.note_error(error)
        if active.stop_requested.is_set():
            return "aborted", active.stop_reason
        if aborted:
            return "aborted", f"aborted: {error}"
        return "failed", f"{type(error).__name__}: {error}"

    def _run_procedure(self, active: ActiveExecution, procedure: Procedure, work: Callable[[Executor], str]) -> None:
        state, detail = "failed", ""

        def on_progress(progress: Progress) -> None:
            self.board.publish(
                "procedure",
                procedure.id,
                state="running",
                phase=progress.phase,
                flange_pose_mm=[round(v, 3) for v in progress.flange_pose.as_tuple()[:3]],
                finger_counts=progress.finger_counts,
            )

        try:
            path = self.log_dir / f"procedure-{procedure.id}-{procedure.kind}.jsonl"
            with Recorder(path) as recorder:
                recorder.event("server", f"procedure {procedure.id}: {procedure.kind} by {procedure.started_by}")
                with self._executor(active, recorder, on_progress) as executor:
                    state, detail = "succeeded", work(executor)
        except (HardwareError, OSError) as error:
            aborted = isinstance(error, ExecutionAborted) and not isinstance(error.cause, NotReady)
            state, detail = self._ended_by(active, error, aborted=aborted)
        except Exception as error:  # noqa: BLE001 - the procedure must end in a terminal state
            log.exception("procedure %d (%s) failed unexpectedly", procedure.id, procedure.kind)
            state, detail = "failed", f"internal error: {type(error).__name__}: {error}"
        finally:
            active.left_devices.set()
            procedure.state, procedure.detail, procedure.finished_at = state, detail, utc_now()
            with self._lock:
                self._procedures.pop(procedure.id, None)
            self._release()
            self._finish_procedure(procedure)

    def _finish_procedure(self, procedure: Procedure) -> None:
        try:
            with self.database.write_sessions.begin() as session:
                audit(
                    session,
                    f"rig.{procedure.kind}.{procedure.state}",
                    actor=None,
                    actor_name="executor",
                    target_type="procedure",
                    target_id=procedure.id,
                    outcome="ok" if procedure.state == "succeeded" else "failed",
                    detail_text=procedure.detail,
                    started_by=procedure.started_by,
                    plan_sha256=procedure.plan_sha256,
                )
        finally:
            self.board.publish("procedure", procedure.id, state=procedure.state, detail=procedure.detail)
            log.info("procedure %d (%s) %s: %s", procedure.id, procedure.kind, procedure.state, procedure.detail)

    def start(self, execution_id: int, plan: ExecutionPlan) -> None:
        active = ActiveExecution(execution_id)
        thread = threading.Thread(target=self._run, args=(active, plan), name=f"execution-{execution_id}", daemon=True)
        active.thread = thread
        with self._lock:
            self._active[execution_id] = active
        if self.rig.gate.reason is not None:
            self._request_stop(active, self.rig.gate.reason)
        self.board.publish(
            "execution",
            execution_id,
            state=ExecutionState.EXECUTING,
            segments_completed=0,
            segment_count=len(plan.segments),
            phase="connecting",
        )
        thread.start()

    def active_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._active)

    async def emergency_stop(self, client: str) -> StopOutcome:
        """POST /api/v1/stop: latch at once (on the event loop), then stop everything on the stop threads."""
        record = self.latch.engage(client)
        return await asyncio.wrap_future(self._stop_threads.submit(self._stop_everything, record))

    def stop_now(self, client: str) -> StopOutcome:
        """POST /stop on the STOP port: latch and stop everything in the calling (lane) thread."""
        return self._stop_everything(self.latch.engage(client))

    def _stop_everything(self, record: StopRecord) -> StopOutcome:
        stopped = self.stop_all(f"stopped by {record.describe()}")
        devices_stopped, problem = True, None
        with self._lock:
            # An execution about to open the devices, or a reading that has them open: a second
            # session on the same links would garble both; the gate is latched, so that session
            # sends no motion and stops both devices when it closes them.
            opening = self._execution_claims > 0 or self._holder is not None
        if opening:
            log.info("stop: the devices are being opened by %s; its close stops them", self._holder or "a starting execution")
        elif not stopped and not self._stopped_procedures:
            try:
                self.stop_idle_devices()
            except (HardwareError, OSError) as error:
                devices_stopped, problem = False, f"{type(error).__name__}: {error}"
                log.error("stop with no execution running: devices not reachable: %s", problem)
        return StopOutcome(record, stopped, devices_stopped, problem, self.latch.persist())

    def stop_all(self, reason: str, settle_s: float = STOP_SETTLE_S) -> list[int]:
        """Abort every execution now and wait (at most ``settle_s``) until each has left the devices.

        The gate must already be latched: an execution registered later never writes."""
        with self._lock:
            actives = list(self._active.values())
            procedures = list(self._procedures.values())
        for active in (*actives, *procedures):
            self._request_stop(active, reason)
        deadline = time.monotonic() + settle_s
        for active in (*actives, *procedures):
            if not active.left_devices.wait(max(0.0, deadline - time.monotonic())):
                log.error("%s %d had not left the devices %.1f s after the stop", active.label, active.execution_id, settle_s)
        self._stopped_procedures = [active.execution_id for active in procedures]
        return [active.execution_id for active in actives]

    def _request_stop(self, active: ActiveExecution, reason: str) -> None:
        with active.lock:
            if not active.stop_requested.is_set():
                active.stop_reason = reason
                active.stop_requested.set()
            executor = active.executor
        if executor is not None:
            executor.abort()

    def shutdown(self, timeout_s: float) -> None:
        """Server shutdown: latch the gate (in memory only), abort what runs, and wait for it."""
        self.rig.gate.latch("server shutdown")
        self.stop_all("server shutdown", settle_s=timeout_s)
        self.join(timeout_s)
        self._stop_threads.shutdown(wait=False, cancel_futures=True)
        self.latch.close()

    def stop_idle_devices(self) -> None:
        """/stop with nothing running still sends stop to both devices (real rig only)."""
        if self.rig.settings.backend == "simulated":
            return
        with Recorder(self.log_dir / "stop.jsonl") as recorder:
            self.rig.stop_devices(recorder)

    def join(self, timeout_s: float) -> None:
        with self._lock:
            threads = [a.thread for a in (*self._active.values(), *self._procedures.values()) if a.thread is not None]
        for thread in threads:
            thread.join(timeout=timeout_s)

    def _run(self, active: ActiveExecution, plan: ExecutionPlan) -> None:
        execution_id = active.execution_id
        state, detail = ExecutionState.FAILED, ""
        completed = 0

        def on_progress(progress: Progress) -> None:
            nonlocal completed
            completed = progress.segments_completed
            self._record_progress(execution_id, progress)

        try:
            with Recorder(self.recorder_path(execution_id)) as recorder:
                recorder.event("server", f"execution {execution_id}: plan {plan.sha256}, calibration {plan.calibration_sha256}")
                with self._executor(active, recorder, on_progress) as executor:
                    report = executor.run(plan)
                    state = ExecutionState.SUCCEEDED
                    detail = f"completed {report.segments_completed} segment(s) and the retract"
        except (HardwareError, OSError) as error:
            ended, detail = self._ended_by(active, error, aborted=isinstance(error, ExecutionAborted))
            state = ExecutionState(ended)
        except Exception as error:  # noqa: BLE001 - the execution record must end in a terminal state
            log.exception("execution %d failed unexpectedly", execution_id)
            state, detail = ExecutionState.FAILED, f"internal error: {type(error).__name__}: {error}"
        finally:
            active.left_devices.set()  # the devices are closed (and so stopped) by now
            self._finish(execution_id, state, detail, completed)
            with self._lock:
                self._active.pop(execution_id, None)

    def _record_progress(self, execution_id: int, progress: Progress) -> None:
        """Commit each completed step as it completes, then publish it."""
        with self.database.write_sessions.begin() as session:
            session.execute(
                update(ExecutionRow)
                .where(ExecutionRow.id == execution_id, ExecutionRow.state == ExecutionState.EXECUTING)
                .values(segments_completed=progress.segments_completed, phase=progress.phase)
            )
        self.board.publish(
            "execution",
            execution_id,
            state=ExecutionState.EXECUTING,
            segments_completed=progress.segments_completed,
            segment_count=progress.segment_count,
            phase=progress.phase,
            flange_pose_mm=[round(v, 3) for v in progress.flange_pose.as_tuple()[:3]],
            finger_counts=progress.finger_counts,
            finger_strain=progress.finger_strain,
        )

    def _finish(self, execution_id: int, state: ExecutionState, detail: str, completed: int) -> None:
        with self.database.write_sessions.begin() as session:
            move_execution(session, execution_id, state, detail=detail, segments_completed=completed, finished_at=utc_now())
            audit(
                session,
                f"execution.{state}",
                actor=None,
                actor_name="executor",
                target_type="execution",
                target_id=execution_id,
                outcome="ok" if state is ExecutionState.SUCCEEDED else "failed",
                detail_text=detail,
            )
        self.board.publish("execution", execution_id, state=state, detail=detail, segments_completed=completed)
        log.info("execution %d %s: %s", execution_id, state, detail)
