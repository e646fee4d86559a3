"""``/v1/keys`` and ``/v1/audit``: API keys and the audit trail, for admin keys only (issue 16)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query
from starlette.concurrency import run_in_threadpool

from service.http.deps import Admin, StoreDep, require_json
from service.http.routes import error_responses
from service.http.schemas import AuditOut, AuditPage, KeyCreate, KeyCreated, KeyList, KeyOut
from service.jobs.keys import Scope

router = APIRouter(prefix="/v1", tags=["keys"])

KeyId = Annotated[str, Path(description="Key id, as `GET /v1/keys` lists it.", max_length=32)]


@router.post(
    "/keys",
    operation_id="create_key",
    summary="Create an API key",
    status_code=201,
    response_model=KeyCreated,
    dependencies=[Depends(require_json)],
    responses=error_responses(400, 401, 403, 413, 415, 422),
)
async def create_key(body: KeyCreate, store: StoreDep, caller: Admin) -> KeyCreated:
    """A new key for a tenant; the answer holds the key itself, the only time it is shown."""
    row, key = await run_in_threadpool(
        store.create_key, body.name, body.tenant, Scope(body.scope), body.expires_at
    )
    return KeyCreated(**KeyOut.of(row).model_dump(), key=key)


@router.get(
    "/keys",
    operation_id="list_keys",
    summary="List API keys",
    response_model=KeyList,
    responses=error_responses(401, 403),
)
def list_keys(store: StoreDep, caller: Admin) -> KeyList:
    """Every key, newest first, revoked and expired ones included (never the keys themselves)."""
    return KeyList(items=[KeyOut.of(row) for row in store.api_keys()])


@router.delete(
    "/keys/{key_id}",
    operation_id="revoke_key",
    summary="Revoke an API key",
    response_model=KeyOut,
    responses=error_responses(401, 403, 404, 422),
)
def revoke_key(key_id: KeyId, store: StoreDep, caller: Admin) -> KeyOut:
    """Revoke a key: every API process refuses it from the next request on (keys are read per request)."""
    return KeyOut.of(store.revoke_key(key_id))


@router.get(
    "/audit",
    operation_id="list_audit",
    summary="Read the audit trail",
    response_model=AuditPage,
    responses=error_responses(401, 403, 422),
)
def list_audit(
    store: StoreDep,
    caller: Admin,
    before: Annotated[
        int | None, Query(ge=1, le=2**63 - 1, description="`next_before` of the previous page.")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=500, description="Records per page.")] = 100,
) -> AuditPage:
    """Who created or cancelled which job, newest first."""
    rows = store.audit_events(limit + 1, before)
    items = [AuditOut.of(row) for row in rows[:limit]]
    return AuditPage(items=items, next_before=items[-1].id if len(rows) > limit else None)
