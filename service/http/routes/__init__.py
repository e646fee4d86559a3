"""The API's routes, one module per resource: a route parses, calls one function, returns a public model."""

from __future__ import annotations

from typing import Any

from service.http.schemas import ProblemDetails

_DESCRIPTIONS = {
    400: "The body is not valid JSON.",
    401: "The server has API keys or a token and the request has neither (or a revoked or expired key).",
    403: "The key's scope does not allow this (scopes: read < submit < admin).",
    404: "No such job (another tenant's job is answered exactly like an unknown id).",
    409: "The job is in a state that does not allow this.",
    413: "The body is larger than the configured limit (refused before it is parsed).",
    415: "The body is not declared `application/json` (or another `+json` type), or has no Content-Type.",
    422: "The request is well-formed JSON but invalid: every error is listed with its field path.",
    429: "The job queue, or the tenant's share of it, is full; retry after the seconds in `Retry-After`.",
    500: "Internal error (details are in the server log, never in the response).",
    503: "The database or the workers are unavailable.",
}


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for problem+json errors (the media type is fixed in
    service.http.openapi)."""
    every = dict.fromkeys((*codes, 500, 503))  # any route can meet an internal error or a database outage
    return {code: {"model": ProblemDetails, "description": _DESCRIPTIONS[code]} for code in every}
