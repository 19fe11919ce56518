"""The REST API fuzzed from its own OpenAPI schema (schemathesis) against a real `pbsc demo`
server: no 5xx and no hang (every response within RESPONSE_TIMEOUT), on every operation.

Positive and negative cases (schemathesis' defaults) for every operation in the schema,
EXAMPLES per operation. Every second case that names a session (or a trial) is sent to a live
one (a recorded one), so that bodies reach the session's commands, not only the 404 of an
unknown id; a case that deletes that session gets a fresh one for the next. Sessions a case
creates are deleted at once, so the server stays under its cap: a 503 "server full" is a
deliberate answer, not a fault, but the test counts any 5xx as a failure. Nothing is excluded.
"""

from __future__ import annotations

import itertools
from collections import Counter

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from app.tools.harness import DemoOptions

EXAMPLES = 40
"""Hypothesis examples per operation (14 operations): ~800 requests, ~25 s."""
RESPONSE_TIMEOUT = 5.0
"""Seconds a response may take; longer counts as a hang."""
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]
"""Every response: no 5xx, a documented status, content type and body. Not checked: that
schema-valid input is accepted (the API refuses, with a 422 naming the field, what the schema
does not express: a handle beyond reach, a parameter name or value LawParams refuses), nor
the Allow header of a 405."""


DEMO_OPTIONS = DemoOptions(max_sessions=4)
"""The module's `demo` (conftest)."""

pytestmark = pytest.mark.slow  # ~800 requests: nearly two minutes on the 2-core machine


@pytest.fixture(scope="module")
def target(demo):
    """The demo's base URL, a live session and a recorded trial of it; the tally of the
    statuses the fuzzer got, printed at the end."""
    with httpx.Client(base_url=demo.base, timeout=10) as http:
        sid = http.post("/api/sessions", json={}).json()["id"]
        http.post(f"/api/sessions/{sid}/trial", json={"action": "start"})
        stopped = http.post(f"/api/sessions/{sid}/trial", json={"action": "stop"}).json()
    live = {
        "base": demo.base, "session_id": sid, "trial_id": stopped["trial_id"],
        "statuses": Counter(),
    }  # fmt: skip
    yield live
    print(f"\nfuzz: {sum(live['statuses'].values())} requests, statuses {live['statuses']}")


@pytest.fixture(scope="module")
def api_schema(target):
    return schemathesis.openapi.from_url(f"{target['base']}/openapi.json")


schema = schemathesis.pytest.from_fixture("api_schema")
turn = itertools.count()


@schema.parametrize()
@settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
def test_no_server_error_and_no_hang(case, target):
    live_ids = next(turn) % 2 == 0
    for name in ("session_id", "trial_id"):
        if live_ids and name in (case.path_parameters or {}):
            case.path_parameters[name] = target[name]
    response = case.call(timeout=RESPONSE_TIMEOUT)
    target["statuses"][response.status_code] += 1
    with httpx.Client(base_url=target["base"], timeout=10) as http:
        if case.method == "POST" and case.path == "/api/sessions" and response.status_code == 201:
            http.delete(f"/api/sessions/{response.json()['id']}")
        if case.method == "DELETE" and response.status_code == 204:
            target["session_id"] = http.post("/api/sessions", json={}).json()["id"]
    case.validate_response(response, checks=CHECKS)
    if 400 <= response.status_code < 500 and response.status_code != 404:
        assert response.json()["detail"], "a 4xx names what is wrong"
