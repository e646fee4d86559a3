"""The bad-input campaign of issue 7: schemathesis generates requests from the committed ``openapi.json``.

Every operation of the document gets valid (positive) and schema-violating (negative) requests, sent to a
live server (a real uvicorn subprocess with one worker process and a temporary SQLite file). The server is
closed by an API key in its database (issue 16), made with ``catplan keys create`` before it starts, as an
operator makes the first key, and no ``CATPLAN_AUTH_TOKEN``: every request of the campaign authenticates by
looking that key up (schemathesis does not invent credentials), and every ``/v1/`` operation is sent again
without it and must answer 401. Each answer must pass schemathesis's checks: no 5xx, a documented
status code, the documented content type and headers, a body that matches the documented schema, and a
refusal for negative data. On top of those, every error (4xx) must be ``application/problem+json`` whose body
matches the documented ``ProblemDetails`` schema, with its ``status`` equal to the HTTP status and a ``type``
the API documents in :data:`service.http.errors.TITLES` (RFC 9457, issue 4 item 2).

Real job ids matter: random ids only ever reach the 404 path, so part of the campaign fixes ``job_id`` to a
finished job that exists. Generation is derandomised (the same requests on every run) and bounded by the
number of examples; solver time limits and problem sizes are capped on the server so the generated problems
that are valid (the case-study example is among them) solve in a fraction of a second.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema_rs
import pytest
import requests
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from schemathesis import APIOperation, Case, GenerationMode
from schemathesis.checks import CheckFunction, not_a_server_error
from schemathesis.core.failures import FailureGroup
from schemathesis.core.result import Ok
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from service.http.errors import PROBLEM_BASE, PROBLEM_MEDIA_TYPE, TITLES
from tests.conftest import ROOT
from tests.service.conftest import Server, service_env, start_server, tiny_problem, wait_for

OPENAPI = ROOT / "openapi.json"
CATPLAN = Path(sys.executable).parent / "catplan"
MIN_REQUESTS = 1000

CAMPAIGN_ENV = {
    # Generated problems that happen to be valid must not hog the two cores: tiny sizes, short solves.
    "CATPLAN_DEFAULT_TIME_LIMIT_S": "0.5",
    "CATPLAN_MAX_TIME_LIMIT_S": "0.5",
    "CATPLAN_MAX_WAIT_S": "0.5",
    "CATPLAN_MAX_NODES": "400",
    "CATPLAN_MAX_AGENTS": "8",
    "CATPLAN_MAX_HORIZON": "50",
    "CATPLAN_MAX_CELLS": "20000",
    "CATPLAN_READY_REQUIRES_WORKERS": "false",
}

CHECKS: list[CheckFunction] = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]

# `POST /v1/validate` answers 200 with `valid: false` and the errors for any JSON body, by design (its
# documentation says so: only a body that is not JSON is refused), so refusing negative data is not its
# contract; every other check still applies to it.
ACCEPTS_INVALID_PROBLEMS = {"validate_problem"}

# Examples per operation and generation mode, and for the operations that take a job id, again with the id
# of a job that exists. Operations without parameters (`/healthz`, ...) have a single possible request.
EXAMPLES = 70
EXAMPLES_REAL_ID = 40
EXAMPLES_NO_KEY = 10


@dataclass
class Campaign:
    """What the campaign sent and what failed."""

    sent: Counter[tuple[str, str, int]] = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    kinds: Counter[tuple[str, str]] = field(default_factory=Counter)

    def fail(self, operation: str, kind: str, text: str) -> None:
        self.failures.append(text)
        self.kinds[(operation, kind)] += 1

    @property
    def total(self) -> int:
        return sum(self.sent.values())


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    data_dir = tmp_path_factory.mktemp("schemathesis")
    key = create_key(data_dir)
    server = start_server(data_dir, workers=1, env=CAMPAIGN_ENV)
    server.token = key  # what server.client() sends: the database key, there is no token setting
    yield server
    server.stop()


def create_key(data_dir: Path) -> str:
    """An admin key made with ``catplan keys create`` in the (new) database of ``data_dir``."""
    made = subprocess.run(
        [CATPLAN, "keys", "create", "--name", "schemathesis", "--tenant", "campaign", "--scope", "admin"],
        capture_output=True,
        env=service_env(data_dir),
        timeout=60,
        check=False,
    )
    assert made.returncode == 0, made.stderr
    key = made.stdout.decode().strip()
    assert key.startswith("cpk_"), key
    return key


def bearer(server: Server) -> dict[str, str]:
    return {"Authorization": f"Bearer {server.token}"}


@pytest.fixture(scope="module")
def document() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(OPENAPI.read_text())
    return data


def problem_validator(document: dict[str, Any]) -> jsonschema_rs.Validator:
    """A validator of the documented ``ProblemDetails`` schema (its ``$ref`` resolved in the document)."""
    schema = {**document["components"]["schemas"]["ProblemDetails"], "components": document["components"]}
    return jsonschema_rs.validator_for(schema)


def problem_failures(
    status: int, content_types: list[str], content: bytes, validator: jsonschema_rs.Validator
) -> list[str]:
    """Why an error response is not a documented problem+json (empty if it is one)."""
    media = content_types[0].split(";", 1)[0].strip() if len(content_types) == 1 else repr(content_types)
    if media != PROBLEM_MEDIA_TYPE:
        return [f"content type {media!r}, not {PROBLEM_MEDIA_TYPE}"]
    try:
        body = json.loads(content)
    except ValueError:
        return ["body is not JSON"]
    found = [error.message for error in validator.iter_errors(body)]
    if found:
        return found
    if body["status"] != status:
        found.append(f"status field {body['status']} differs from HTTP {status}")
    slug = body["type"].removeprefix(PROBLEM_BASE)
    if not body["type"].startswith(PROBLEM_BASE) or slug not in TITLES:
        found.append(f"undocumented problem type {body['type']!r}")
    elif body["title"] != TITLES[slug]:
        found.append(f"title {body['title']!r} is not the fixed title of {slug}")
    return found


def run_operation(
    operation: APIOperation[Any, Any, Any, Any],
    mode: GenerationMode,
    examples: int,
    server: Server,
    session: requests.Session,
    validator: jsonschema_rs.Validator,
    campaign: Campaign,
    path_parameters: dict[str, Any] | None = None,
    authenticated: bool = True,
    expect: int | None = None,
) -> None:
    """Send ``examples`` generated requests for ``operation`` and record every failed check.

    Every request carries the server's key unless ``authenticated`` is false; ``expect`` is the one status
    every answer must have, if there is one.
    """
    headers = bearer(server) if authenticated else None
    strategy = operation.as_strategy(generation_mode=mode, path_parameters=path_parameters)
    checks = list(CHECKS)
    if mode is GenerationMode.NEGATIVE and operation.definition.raw["operationId"] not in (
        ACCEPTS_INVALID_PROBLEMS
    ):
        checks.append(negative_data_rejection)

    @settings(
        max_examples=examples,
        derandomize=True,
        database=None,
        deadline=None,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(case=strategy)
    def send(case: Case[Any]) -> None:
        where = f"{mode.value} {case.as_curl_command(headers=headers)}"
        try:
            response = case.call(base_url=server.url, session=session, headers=headers, timeout=15)
        except requests.RequestException as exc:  # e.g. a stream the server broke off: a failure too
            campaign.sent[(operation.label, mode.value, 0)] += 1
            campaign.fail(operation.label, "no complete response", f"{where}\nno complete response: {exc!r}")
            return
        campaign.sent[(operation.label, mode.value, response.status_code)] += 1
        try:
            case.validate_response(response, checks=checks, headers=headers)
        except FailureGroup as group:
            kind = ", ".join(sorted({f"{failure.code} {failure.kind_title}" for failure in group.exceptions}))
            campaign.fail(operation.label, kind, f"{where}\n{group}")
        if expect is not None and response.status_code != expect:
            campaign.fail(operation.label, f"not {expect}", f"{where}\nanswered {response.status_code}")
        if 400 <= response.status_code < 600:
            types = response.headers.get("content-type", [])
            for reason in problem_failures(response.status_code, types, response.content, validator):
                campaign.fail(operation.label, "not a documented problem", f"{where}\n{reason}")

    send()


def finished_job(server: Server) -> str:
    """The id of a job that exists and has finished with a plan."""
    with server.client() as client:
        job_id: str = client.post("/v1/jobs", json=tiny_problem(7)).json()["id"]
        job = wait_for(client, job_id, lambda job: job["status"] == "succeeded", timeout=30)
    return str(job["id"])


@pytest.mark.processes
def test_generated_requests_get_documented_answers(server: Server, document: dict[str, Any]) -> None:
    config = schemathesis.Config.from_dict(
        {
            "seed": 20250101,
            "generation": {
                "deterministic": True,
                # Unknown query parameters are ignored (as HTTP APIs do), not refused: do not send them.
                "allow-extra-parameters": False,
                # The key is a fixed header; generated credentials would only ever test the 401 path.
                "with-security-parameters": False,
            },
        }
    )
    schema = schemathesis.openapi.from_path(OPENAPI, config=config)
    validator = problem_validator(document)
    campaign = Campaign()
    real_id = finished_job(server)
    results = list(schema.get_all_operations())
    assert all(isinstance(result, Ok) for result in results), results  # the document loads whole
    operations = [result.ok() for result in results if isinstance(result, Ok)]
    assert {op.definition.raw["operationId"] for op in operations} == {
        op["operationId"] for path in document["paths"].values() for op in path.values()
    }
    with requests.Session() as session:
        for operation in operations:
            parameters = {p["name"] for p in operation.definition.raw.get("parameters", [])}
            has_body = "requestBody" in operation.definition.raw
            for mode in GenerationMode:
                negative = mode is GenerationMode.NEGATIVE
                if negative and not (parameters or has_body):
                    continue  # nothing to break: `/healthz` and the like take no input
                run_operation(operation, mode, EXAMPLES, server, session, validator, campaign)
                # With the id fixed, a negative case must break another input (as Last-Event-ID).
                if "job_id" in parameters and not (negative and parameters == {"job_id"}):
                    run_operation(
                        operation,
                        mode,
                        EXAMPLES_REAL_ID,
                        server,
                        session,
                        validator,
                        campaign,
                        path_parameters={"job_id": real_id},
                    )
            if operation.path.startswith("/v1/"):
                # Without the key, whatever else the request holds: 401 problem+json, body unread.
                run_operation(
                    operation,
                    GenerationMode.POSITIVE,
                    EXAMPLES_NO_KEY,
                    server,
                    session,
                    validator,
                    campaign,
                    authenticated=False,
                    expect=401,
                )

    by_operation = Counter[str]()
    for (label, _mode, _status), count in campaign.sent.items():
        by_operation[label] += count
    summary = "\n".join(f"{key}: {count}" for key, count in sorted(campaign.sent.items()))
    print(f"schemathesis campaign: {campaign.total} requests\n{summary}")
    assert not campaign.failures, (
        f"{len(campaign.failures)} failures in {campaign.total} requests:\n"
        + "\n".join(f"{count:5d} {label}: {kind}" for (label, kind), count in sorted(campaign.kinds.items()))
        + "\nfirst ones:\n"
        + "\n\n".join(campaign.failures[:10])
        + f"\n\nrequests by operation, mode and status:\n{summary}"
    )
    assert campaign.total >= MIN_REQUESTS, summary
    assert set(by_operation) == {op.label for op in operations}
    statuses = {status for (_label, _mode, status) in campaign.sent}
    # The campaign reached the success paths and the refusals, not one of them only.
    assert {200, 202, 400, 401, 404, 409, 422} <= statuses, statuses
    assert not [status for status in statuses if status >= 500]


@pytest.mark.processes
def test_the_campaign_reads_the_committed_document(server: Server, document: dict[str, Any]) -> None:
    """The document the campaign runs on is the one the live server serves."""
    with server.client() as client:
        served = client.get("/openapi.json").json()
    assert served == document
    assert Path(OPENAPI).is_file()


def test_the_problem_check_refuses_what_is_not_a_documented_problem(document: dict[str, Any]) -> None:
    """The campaign's own check fails on each way an error answer can be wrong (so it can catch them)."""
    validator = problem_validator(document)
    good = {"type": PROBLEM_BASE + "not-found", "title": TITLES["not-found"], "status": 404, "detail": "x"}
    assert problem_failures(404, [PROBLEM_MEDIA_TYPE], json.dumps(good).encode(), validator) == []
    wrong = [
        (404, ["application/json"], good),
        (404, [], good),
        (500, [PROBLEM_MEDIA_TYPE], good),
        (404, [PROBLEM_MEDIA_TYPE], {**good, "type": PROBLEM_BASE + "nonsense"}),
        (404, [PROBLEM_MEDIA_TYPE], {**good, "title": "Not found!"}),
        (404, [PROBLEM_MEDIA_TYPE], {k: v for k, v in good.items() if k != "detail"}),
        (404, [PROBLEM_MEDIA_TYPE], {**good, "errors": [{"path": 3, "message": "m"}]}),
    ]
    for status, types, body in wrong:
        assert problem_failures(status, types, json.dumps(body).encode(), validator), (status, types, body)
    assert problem_failures(404, [PROBLEM_MEDIA_TYPE], b"<html>", validator) == ["body is not JSON"]
