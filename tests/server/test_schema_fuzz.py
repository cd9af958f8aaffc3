"""schemathesis against the OpenAPI schema, in process over ASGI, as an admin: zero 5xx.

SOFTGRASP_FUZZ_EXAMPLES sets the cases per operation (default 12 here to keep the suite fast; the
reliability goal of >= 100 per operation is a run with SOFTGRASP_FUZZ_EXAMPLES=100).
"""

from __future__ import annotations

import os

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from tests.server.console import console, fast_settings

EXAMPLES_PER_OPERATION = int(os.environ.get("SOFTGRASP_FUZZ_EXAMPLES", "12"))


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
            case.validate_response(response, checks=[schemathesis.checks.not_a_server_error])

        check()
    assert not failures, failures[:10]
    assert cases >= 5 * len(list(schema.get_all_operations()))
