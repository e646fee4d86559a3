"""The OpenAPI document: operation ids, problem+json errors, the case study as the example, descriptions."""

from __future__ import annotations

import json
from typing import Any

import pytest

from planner.plan import PlanStatus
from service.http.app import openapi_document
from service.jobs.status import JobStatus
from tests.conftest import EXAMPLES, fixture

OPERATIONS = {
    ("post", "/v1/jobs"): "create_job",
    ("get", "/v1/jobs"): "list_jobs",
    ("get", "/v1/jobs/{job_id}"): "get_job",
    ("delete", "/v1/jobs/{job_id}"): "cancel_job",
    ("get", "/v1/jobs/{job_id}/plan"): "get_plan",
    ("get", "/v1/jobs/{job_id}/plan.svg"): "get_plan_svg",
    ("post", "/v1/jobs/{job_id}/replan"): "replan_job",
    ("get", "/v1/examples"): "list_examples",
    ("get", "/v1/examples/{name}"): "get_example",
    ("get", "/v1/jobs/{job_id}/events"): "job_events",
    ("post", "/v1/validate"): "validate_problem",
    ("post", "/v1/evaluate"): "evaluate_plan",
    ("get", "/healthz"): "health",
    ("get", "/readyz"): "readiness",
    ("get", "/metrics"): "metrics",
    ("post", "/v1/keys"): "create_key",
    ("get", "/v1/keys"): "list_keys",
    ("delete", "/v1/keys/{key_id}"): "revoke_key",
    ("get", "/v1/audit"): "list_audit",
}

SERVICE_SCHEMAS = (
    "JobOut",
    "JobPage",
    "JobLinks",
    "ProgressOut",
    "IssueOut",
    "ValidationResult",
    "EvaluateRequest",
    "EvaluationOut",
    "ReplanRequest",
    "Observation",
    "ProblemDetails",
    "Health",
    "Readiness",
)


@pytest.fixture(scope="module")
def document() -> dict[str, Any]:
    return openapi_document()


def test_operation_ids(document: dict[str, Any]) -> None:
    found = {
        (method, path): op["operationId"]
        for path, ops in document["paths"].items()
        for method, op in ops.items()
    }
    assert found == OPERATIONS


def test_errors_are_problem_json(document: dict[str, Any]) -> None:
    for path, ops in document["paths"].items():
        for method, op in ops.items():
            for code, response in op["responses"].items():
                if code[0] in "45":
                    assert list(response["content"]) == ["application/problem+json"], (method, path, code)
                    schema = response["content"]["application/problem+json"]["schema"]
                    assert schema == {"$ref": "#/components/schemas/ProblemDetails"}
    assert "HTTPValidationError" not in document["components"]["schemas"]
    create = document["paths"]["/v1/jobs"]["post"]["responses"]
    assert {"202", "400", "401", "413", "415", "422", "429", "500"} <= set(create)


def test_the_case_study_is_the_request_example(document: dict[str, Any]) -> None:
    body = document["paths"]["/v1/jobs"]["post"]["requestBody"]["content"]["application/json"]
    assert body["schema"]["$ref"] == "#/components/schemas/ProblemSpec"
    example = body["examples"]["case_study"]["value"]
    assert example == fixture("case_study_3_agents_cat.json")
    assert example == json.loads((EXAMPLES / "case_study_3_agents.json").read_text())
    validate = document["paths"]["/v1/validate"]["post"]["requestBody"]["content"]["application/json"]
    assert validate["schema"] == {"$ref": "#/components/schemas/ProblemSpec"}


def test_bearer_scheme_is_declared_on_v1_and_metrics(document: dict[str, Any]) -> None:
    assert document["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    for path, ops in document["paths"].items():
        for op in ops.values():
            assert ("security" in op) == (path.startswith("/v1") or path == "/metrics"), path


@pytest.mark.parametrize("name", SERVICE_SCHEMAS)
def test_service_schemas_describe_every_field(document: dict[str, Any], name: str) -> None:
    schema = document["components"]["schemas"][name]
    assert schema.get("description"), name
    for field, prop in schema["properties"].items():
        assert prop.get("description"), f"{name}.{field} has no description"


def test_every_operation_is_documented(document: dict[str, Any]) -> None:
    for path, ops in document["paths"].items():
        for method, op in ops.items():
            assert op.get("summary") and op.get("description"), (method, path)


def _nodes(node: Any, where: str = "") -> list[tuple[str, Any]]:
    """Every dict in the document with its JSON path."""
    found: list[tuple[str, Any]] = []
    if isinstance(node, dict):
        found.append((where, node))
        for key, value in node.items():
            found += _nodes(value, f"{where}/{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            found += _nodes(value, f"{where}/{i}")
    return found


@pytest.mark.parametrize("enum", [JobStatus, PlanStatus], ids=lambda e: e.__name__)
def test_each_status_is_one_named_enum_referenced_everywhere(document: dict[str, Any], enum: Any) -> None:
    """SDK generators make one type per inline enum: the statuses are spelled once, as a component."""
    values = [member.value for member in enum]
    assert document["components"]["schemas"][enum.__name__]["enum"] == values
    inline = [path for path, node in _nodes(document) if node.get("enum") == values]
    assert inline == [f"/components/schemas/{enum.__name__}"]
    ref = {"$ref": f"#/components/schemas/{enum.__name__}"}
    users = {path for path, node in _nodes(document) if node == ref or node.get("$ref") == ref["$ref"]}
    assert users, f"nothing references {enum.__name__}"


def test_every_status_field_and_parameter_uses_the_enums(document: dict[str, Any]) -> None:
    schemas = document["components"]["schemas"]
    job_status = {"$ref": "#/components/schemas/JobStatus"}
    plan_status = {"$ref": "#/components/schemas/PlanStatus"}
    assert schemas["JobOut"]["properties"]["status"]["$ref"] == job_status["$ref"]
    assert plan_status in schemas["JobOut"]["properties"]["plan_status"]["anyOf"]
    assert schemas["Plan"]["properties"]["status"]["$ref"] == plan_status["$ref"]
    (status,) = [p for p in document["paths"]["/v1/jobs"]["get"]["parameters"] if p["name"] == "status"]
    assert {"type": "array", "items": job_status} in status["schema"]["anyOf"]


def test_last_event_id_is_an_optional_integer_without_null(document: dict[str, Any]) -> None:
    params = document["paths"]["/v1/jobs/{job_id}/events"]["get"]["parameters"]
    (header,) = [p for p in params if p["name"] == "Last-Event-ID"]
    assert header["in"] == "header" and header["required"] is False
    assert header["schema"]["type"] == "integer" and "null" not in json.dumps(header["schema"])


def test_the_replan_operation_documents_its_answers(document: dict[str, Any]) -> None:
    operation = document["paths"]["/v1/jobs/{job_id}/replan"]["post"]
    body = operation["requestBody"]["content"]["application/json"]["schema"]
    assert body["$ref"] == "#/components/schemas/ReplanRequest"
    assert {"200", "202", "404", "409", "422", "429"} <= set(operation["responses"])
    parameters = {p["name"] for p in operation["parameters"]}
    assert {"job_id", "wait", "Idempotency-Key", "Callback-URL"} <= parameters
    listing = {p["name"] for p in document["paths"]["/v1/jobs"]["get"]["parameters"]}
    assert "parent" in listing
    job = document["components"]["schemas"]["JobOut"]["properties"]
    links = document["components"]["schemas"]["JobLinks"]["properties"]
    assert "parent" in job and {"parent", "replans"} <= set(links)


def test_the_method_table_holds_every_operation_of_the_document(tmp_path: Any) -> None:
    """HEAD and the Allow header of a 405 read ``app.state.route_methods``, built from a list of routers in
    ``create_app``: a router left out of it would answer HEAD with 405 and leave its methods out of Allow."""
    from service.http.app import create_app
    from service.settings import Settings

    app = create_app(Settings(data_dir=tmp_path))
    table = {(route.path, method) for route in app.state.route_methods for method in route.methods}
    operations = {(path, method.upper()) for path, item in app.openapi()["paths"].items() for method in item}
    assert operations and operations <= table, operations - table
