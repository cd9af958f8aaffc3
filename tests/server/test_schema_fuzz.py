"""schemathesis with every check against the published OpenAPI schema: it must find nothing.

The schemathesis CLI (``--checks all``: no 5xx; status codes, content types, headers and bodies as
documented; schema-valid requests accepted, schema-violating ones refused; required headers; 405 and
``Allow`` for undeclared methods, ``Allow`` on OPTIONS; auth enforced where declared; created
resources readable, deleted ones gone) runs all its phases (examples, coverage, fuzzing, stateful
sequences along the links it infers) against ``softgrasp serve`` under uvicorn on a fresh store that
holds a solved run, a trajectory and an approval. It fuzzes whatever the app publishes, so new
operations are covered as they appear. tests/server/schemathesis.toml is the configuration (the
same command works against any running console) and tests/server/schemathesis_hooks.py gives it
mesh files for the mesh upload.

SOFTGRASP_FUZZ_EXAMPLES sets the fuzzing cases per operation (default 30: about 2,300 cases in all,
a minute and a half on 2 cores), SOFTGRASP_FUZZ_SEED the seed (fixed by default, so a failure
reproduces), SOFTGRASP_FUZZ_WORKERS the client's concurrency (default 1: schemathesis' workers are threads, and
CPython 3.11's AST constructor is not thread-safe; hypothesis parses its filter lambdas with
``ast.parse``, which then fails at random with "AST constructor recursion depth mismatch",
python/cpython#106905).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import httpx
import pytest

from tests.server.console import ADMIN_PASSWORD, REQUEST_TIMEOUT_S, Console, fast_settings, live_server

REPOSITORY = Path(__file__).resolve().parents[2]
CONFIG = Path(__file__).with_name("schemathesis.toml")
EXAMPLES_PER_OPERATION = int(os.environ.get("SOFTGRASP_FUZZ_EXAMPLES", "30"))
SEED = os.environ.get("SOFTGRASP_FUZZ_SEED", "1")
WORKERS = os.environ.get("SOFTGRASP_FUZZ_WORKERS", "1")
MIN_CASES = 2000


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    # A short solver queue, solve time limit and progress streams: fuzzed POST /runs get 429 rather than
    # queueing solves of absurd (valid) scenarios for minutes, and a stream of a run that never ends closes after 2 s.
    settings = fast_settings(
        tmp_path_factory.mktemp("contract") / "data", solver_queue_size=2, sse_max_duration_s=2.0, solve_time_limit_s=15.0
    )
    with live_server(settings) as (url, announcements), httpx.Client(base_url=url, timeout=REQUEST_TIMEOUT_S) as client:
        running = Console(client, announcements)
        trajectory = running.trajectory(running.solved_run())
        running.approve(trajectory)
        # User 2, the only account PATCH /users/{user_id} may target (schemathesis.toml).
        running.user("planner", "fuzz-target")
        assert [u["id"] for u in client.get("/api/v1/users", headers=running.admin).json() if u["username"] == "fuzz-target"] == [2]
        spare = running.login("admin", ADMIN_PASSWORD)  # for POST /auth/logout to revoke
        yield url, running.admin, spare


def read_report(report_dir: Path) -> tuple[Counter[str], Counter[str], list[str], list[dict]]:
    """Cases per phase, cases per operation, failed checks, and the operations' responses (from the NDJSON report)."""
    (report,) = report_dir.glob("*.ndjson")
    phases: Counter[str] = Counter()
    operations: Counter[str] = Counter()
    failures: list[str] = []
    responses: list[dict] = []
    for line in report.read_text().splitlines():
        event = json.loads(line)
        finished = event.get("ScenarioFinished")
        if finished is None:
            continue
        recorder = finished["recorder"]
        phases[finished["phase"]] += len(recorder.get("cases", {}))
        operations[recorder["label"]] += len(recorder.get("cases", {}))
        for checks in recorder.get("checks", {}).values():
            for check in checks:
                if check["status"] != "success":
                    failure = (check.get("failure_info") or {}).get("failure", {})
                    failures.append(
                        f"{failure.get('operation', recorder['label'])}: {check['name']} "
                        f"{failure.get('code', '')} {failure.get('message', '')}".strip()
                    )
        for case_id, interaction in recorder.get("interactions", {}).items():
            case = recorder["cases"].get(case_id, {}).get("value", {})
            if interaction.get("response") and case:
                responses.append(
                    {
                        "operation": f"{case['method']} {case['path']}",
                        "phase": finished["phase"],
                        "status": interaction["response"]["status_code"],
                    }
                )
    return phases, operations, failures, responses


def test_schemathesis_with_every_check_finds_nothing(served, tmp_path):
    url, admin, spare = served
    published = httpx.get(f"{url}/api/v1/openapi.json", timeout=REQUEST_TIMEOUT_S).json()
    # Run from the test's own folder (schemathesis keeps a cache in the working directory), the
    # repository on the path for the hooks module.
    env = {
        **os.environ,
        "SOFTGRASP_TOKEN": admin["Authorization"].split()[1],
        "SOFTGRASP_SPARE_TOKEN": spare["Authorization"].split()[1],
        "NO_COLOR": "1",
        "PYTHONPATH": os.pathsep.join([str(REPOSITORY), *filter(None, [os.environ.get("PYTHONPATH")])]),
    }
    command = [
        sys.executable,
        "-m",
        "schemathesis.cli",
        "--config-file",
        str(CONFIG),
        "run",
        f"{url}/api/v1/openapi.json",
        "--checks",
        "all",
        "--max-examples",
        str(EXAMPLES_PER_OPERATION),
        "--seed",
        SEED,
        "--workers",
        WORKERS,
        "--report",
        "ndjson",
        "--report-dir",
        str(tmp_path / "report"),
    ]
    ran = subprocess.run(command, check=False, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    output = ran.stdout + ran.stderr

    phases, operations, failures, responses = read_report(tmp_path / "report")
    details = output[output.find("= FAILURES =") :][:6000] if "= FAILURES =" in output else output[-6000:]
    assert ran.returncode == 0 and not failures, "\n".join([*failures[:20], details])
    assert "Schema Error" not in output and "Errors:" not in output, output[-6000:]

    # Every published operation was exercised, in all phases the run had, with the cases counted.
    declared = {f"{method.upper()} {path}" for path, item in published["paths"].items() for method in item}
    assert declared <= set(operations), sorted(declared - set(operations))
    assert sum(phases.values()) >= MIN_CASES, (phases, output[-2000:])
    assert phases["coverage"] > 0 and phases["fuzzing"] > 0 and phases["stateful"] > 0, phases
    # Not only refusals: valid requests went through, along links to resources the sequences created.
    succeeded = {r["operation"] for r in responses if 200 <= r["status"] < 300}
    assert len(succeeded & declared) >= 25, sorted(declared - succeeded)
    # Which linked operations succeed depends on how far background solves have got (2 in one run, 4 in
    # others, same seed), so this asks only that the sequences did follow links to created resources.
    by_link = {r["operation"] for r in responses if r["phase"] == "stateful" and 200 <= r["status"] < 300 and "{" in r["operation"]}
    assert len(by_link) >= 2, sorted(by_link)
