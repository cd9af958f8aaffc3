"""First start: the admin account with a one-time password, the bundled examples, crash recovery of runs."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path

from sqlalchemy import func, select

from app.scenario import ScenarioError, load_scenario
from app.server.audit import audit
from app.server.db import Database
from app.server.models import RunRow, ScenarioRow, User, utc_now
from app.server.run_results import RunResults
from app.server.states import RunState
from app.server.security import Passwords, one_time_password
from app.server.store import move_run
from app.stored_solve import remove_result_files

log = logging.getLogger(__name__)

BOOTSTRAP_ADMIN = "admin"


def ensure_admin(database: Database, passwords: Passwords, announce: Callable[[str], None]) -> bool:
    """With no users at all, create ``admin`` (password change forced) and announce its password once."""
    with database.write_sessions.begin() as session:
        if session.scalar(select(func.count()).select_from(User)):
            return False
        password = one_time_password()
        admin = User(username=BOOTSTRAP_ADMIN, password_hash=passwords.hash(password), role="admin", must_change_password=True)
        session.add(admin)
        session.flush()
        audit(
            session,
            "user.create",
            actor=None,
            actor_name="server",
            target_type="user",
            target_id=admin.id,
            username=BOOTSTRAP_ADMIN,
            role="admin",
            reason="first start with an empty store",
        )
    announce(f"softgrasp: created user 'admin' with one-time password: {password}  (change it at first login)")
    return True


def load_examples(database: Database, examples_dir: Path) -> list[str]:
    """Into a store that holds no scenario, insert the bundled examples."""
    added: list[str] = []
    with database.write_sessions.begin() as session:
        if session.scalar(select(func.count()).select_from(ScenarioRow)):
            return added
        for path in sorted(examples_dir.glob("*.json")):
            try:
                scenario = load_scenario(path)
            except ScenarioError as error:
                log.warning("bundled example %s skipped: %s", path.name, error)
                continue
            document = json.dumps(scenario.model_dump(mode="json", by_alias=True, exclude_none=True), allow_nan=False)
            row = ScenarioRow(name=path.stem, document=document)
            session.add(row)
            session.flush()
            audit(
                session,
                "scenario.create",
                actor=None,
                actor_name="server",
                target_type="scenario",
                target_id=row.id,
                name=path.stem,
                source="bundled example",
            )
            added.append(path.stem)
    return added


def fail_interrupted_runs(database: Database, results: RunResults) -> list[int]:
    """Runs a previous server left queued or solving lost their worker: mark them failed and remove the
    result files a worker may have left (all or part of them: the run was never recorded as solved)."""
    unfinished = (RunState.QUEUED, RunState.SOLVING)
    with database.write_sessions.begin() as session:
        left = list(session.scalars(select(RunRow.id).where(RunRow.state.in_(unfinished))))
        for run_id in left:
            move_run(
                session, run_id, unfinished, RunState.FAILED, error="the server stopped before the solve finished", finished_at=utc_now()
            )
            audit(
                session,
                "run.failed",
                actor=None,
                actor_name="server",
                target_type="run",
                target_id=run_id,
                outcome="failed",
                reason="server restarted",
            )
    for run_id in left:
        remove_result_files(results.document(run_id))
    return left
