"""schemathesis against the OpenAPI schema, in process over ASGI, as an admin: zero 5xx, and every
response's status code, content type and body as the schema documents them.

Two phases: each operation alone, and stateful sequences (links schemathesis infers from the schema,
e.g. POST /runs/{run_id}/trajectories -> GET /trajectories/{trajectory_id}) each on a fresh copy of
a store holding a solved run, a trajectory and an approval. SOFTGRASP_FUZZ_EXAMPLES sets the cases per operation and the number of
sequences (default 12 here to keep the suite fast; the reliability goal of >= 100 per operation is
a run with SOFTGRASP_FUZZ_EXAMPLES=100).
"""

from __future__ import annotations

import os
import shutil
from collections import Counter

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from schemathesis.core.transport import Response

from app.server.main import create_app
from tests.server.console import console, fast_settings

EXAMPLES_PER_OPERATION = int(os.environ.get("SOFTGRASP_FUZZ_EXAMPLES", "12"))
CHECKS = [schemathesis.checks.not_a_server_error, schemathesis.checks.status_code_conformance,
          schemathesis.checks.content_type_conformance, schemathesis.checks.response_schema_conformance]


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory):
    with console(fast_settings(tmp_path_factory.mktemp("fuzz") / "data", solver_queue_size=1000)) as running:
        running.solved_run()
        yield running


def test_no_5xx_and_responses_match_the_schema(fuzzed):
    app = fuzzed.client.app
    schema = schemathesis.openapi.from_asgi("/api/v1/openapi.json", app)
    failures: list[str] = []
    cases = 0
    skipped = {("POST", "/api/v1/auth/logout"), ("POST", "/api/v1/auth/password"), ("PATCH", "/api/v1/users/{user_id}")}
    for result in schema.get_all_operations():
        operation = result.ok()
        if (operation.method.upper(), operation.path) in skipped:
            continue

        @settings(max_examples=EXAMPLES_PER_OPERATION, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        @given(case=operation.as_strategy())
        def check(case) -> None:  # type: ignore[no-untyped-def]
            nonlocal cases
            cases += 1
            response = case.call(headers=fuzzed.admin)
            if response.status_code >= 500:
                failures.append(f"{case.method} {case.formatted_path} -> {response.status_code}: {response.text[:200]}")
            case.validate_response(response, checks=CHECKS)

        check()
    assert not failures, failures[:10]
    assert cases >= 5 * len(list(schema.get_all_operations()))


def test_stateful_sequences_on_a_fresh_store_give_no_5xx_and_follow_the_schema(tmp_path):
    template = tmp_path / "template"
    with console(fast_settings(template)) as running:
        trajectory = running.trajectory(running.solved_run())
        assert running.approve(trajectory).status_code == 201
        admin = running.admin
        schema = schemathesis.openapi.from_dict(running.client.get("/api/v1/openapi.json").json())
    # Left out: what answers differently depending on how far a background solve or motion has got
    # (starting one, and the progress streams), which would make a sequence unrepeatable. Their
    # state machines have tests of their own (test_runs.py, test_workflow.py).
    schema = (schema.exclude(method="POST", path="/api/v1/runs").exclude(method="POST", path="/api/v1/executions")
              .exclude(path_regex=r"/events$"))
    statuses: Counter[tuple[str, str, int]] = Counter()
    sequences = 0

    class OnAFreshStore(schema.as_state_machine()):  # type: ignore[misc]
        """Each sequence starts from the template: state left by one sequence cannot steer the next."""

        def setup(self) -> None:
            nonlocal sequences
            sequences += 1
            copy = tmp_path / f"sequence-{sequences}"
            shutil.copytree(template, copy)
            self.client = TestClient(create_app(fast_settings(copy), announce=lambda message: None))
            self.client.__enter__()

        def teardown(self) -> None:
            self.client.__exit__(None, None, None)

        def call(self, case, **kwargs) -> Response:  # type: ignore[no-untyped-def]
            request = case.as_transport_kwargs(base_url="http://testserver", headers=admin)
            if not request.get("cookies"):  # the API has no cookie parameters
                request.pop("cookies", None)
            if isinstance(request.get("data"), bytes | str):
                request["content"] = request.pop("data")
            return Response.from_httpx(self.client.request(**request), verify=False)

        def validate_response(self, response, case, **kwargs) -> None:  # type: ignore[no-untyped-def]
            statuses[(case.method, case.path, response.status_code)] += 1
            case.validate_response(response, checks=CHECKS)

    OnAFreshStore.run(settings=settings(max_examples=EXAMPLES_PER_OPERATION * 4, stateful_step_count=10, deadline=None,
                                        database=None, derandomize=True, suppress_health_check=list(HealthCheck)))
    assert sequences >= EXAMPLES_PER_OPERATION * 4
    # The sequences reached stored resources through inferred links, not only random ids.
    reached = {(method, path) for method, path, status in statuses if status in (200, 201, 202)}
    by_id = {(method, path) for method, path in reached if "{" in path}
    assert len(reached) >= 12 and len(by_id) >= 4, sorted(reached)
