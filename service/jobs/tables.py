"""The database tables behind the API (docs/design.md §8.6): SQLModel classes, apart from the public schemas.

Eight tables, the same on SQLite and PostgreSQL:

- ``jobs``: one row per submitted problem or replan (linked to its parent job): the request as JSON text
  (formulas stay text, never pickles), its status, timestamps, the lease (owner, expiry, attempt number)
  that fences a worker's writes, the latest progress, the error, and the plan as JSON with its summary
  columns.
- ``trajectories``: one row per job and agent of a finished plan (docs/design.md §6.5).
- ``job_events``: the job's history as numbered events; the SSE stream reads it, so a client connected to any
  API process sees what a worker in any other process wrote, and resumes after ``Last-Event-ID``.
- ``workers``: one row per live worker process with its last heartbeat, for ``/readyz``.
- ``webhook_deliveries``: one row per job that carries a callback URL and reached a terminal status: the
  delivery's stable id (the ``webhook-id`` header), its state, when it is next due, and a lease like a
  job's so that two senders never send it at once (docs/design.md §6.7).
- ``webhook_attempts``: one row per attempt of a delivery: when, how long, the status code or the error.
- ``api_keys``: one row per API key: its id, name, tenant, scope, expiry and revocation, and the SHA-256 of
  the key (never the key itself; issue 16, :mod:`service.jobs.keys`).
- ``audit_events``: who (key name and id, tenant) created, cancelled or replanned which job, and whether as
  an admin acting on another tenant's job.

The schema is created and changed only by the Alembic revisions in :mod:`service.jobs.migrations`; a test
checks that they produce exactly these classes' metadata on both engines. Constraints are named by
:data:`NAMING_CONVENTION` so that a later revision can drop or alter them by the same name everywhere.

Timestamps are timezone-aware UTC in Python; SQLite stores them naive (in UTC) and :class:`UTCDateTime` puts
the zone back on the way out, so comparisons such as "lease expired" are the same on both engines.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import DateTime, Index, Text, UniqueConstraint
from sqlalchemy.engine import Dialect
from sqlalchemy.types import TypeDecorator
from sqlmodel import Field, SQLModel

from service.jobs.keys import DEFAULT_TENANT

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}
"""Constraint names, the same on SQLite and PostgreSQL (set before any table class is defined)."""
SQLModel.metadata.naming_convention = NAMING_CONVENTION


class UTCDateTime(TypeDecorator[datetime]):
    """A timestamp stored in UTC and always read back timezone-aware."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: Any, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        assert isinstance(value, datetime)
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def utcnow() -> datetime:
    """The current time, timezone-aware UTC (the clock every lease and timestamp uses)."""
    return datetime.now(UTC)


class Job(SQLModel, table=True):
    """A submitted problem and everything the queue knows about it."""

    __tablename__ = "jobs"
    __table_args__ = (
        Index("ix_jobs_status_created", "status", "created_at"),
        Index("ix_jobs_created_id", "created_at", "id"),
        Index("ix_jobs_status_lease", "status", "lease_expires_at"),
        Index("ix_jobs_tenant_created", "tenant", "created_at"),
        Index("ix_jobs_status_tenant_created", "status", "tenant", "created_at"),
        Index("ix_jobs_tenant_started", "tenant", "started_at"),
        Index("ix_jobs_parent_created", "parent_id", "created_at"),
        UniqueConstraint("tenant", "idempotency_key", name="uq_jobs_tenant_idempotency_key"),
    )

    id: str = Field(primary_key=True, max_length=36, description="Job id (a UUID, text).")
    tenant: str = Field(
        default=DEFAULT_TENANT,
        max_length=64,
        sa_column_kwargs={"server_default": DEFAULT_TENANT},
        description="Tenant of the key that created the job (issue 16).",
    )
    status: str = Field(max_length=16, description="A JobStatus value (service.jobs.status).")
    parent_id: str | None = Field(
        default=None,
        max_length=36,
        description="The job this one replans (docs/design.md §6.11); null for a problem submitted as such.",
    )
    request: str = Field(sa_type=Text, description="The problem as submitted (canonical JSON text).")
    options: str = Field(sa_type=Text, description="The effective solve options (JSON), time limit capped.")
    time_limit_s: float = Field(description="Effective solver time limit of this job.")
    encoding: str = Field(max_length=16, description="Encoding the job is solved with.")
    warnings: str = Field(default="[]", sa_type=Text, description="Validation warnings (JSON list).")
    created_at: datetime = Field(sa_type=UTCDateTime, description="When the job was accepted.")
    started_at: datetime | None = Field(default=None, sa_type=UTCDateTime, description="First claim.")
    finished_at: datetime | None = Field(default=None, sa_type=UTCDateTime, description="Terminal status.")
    updated_at: datetime = Field(sa_type=UTCDateTime, description="Last change of any column.")
    attempts: int = Field(default=0, description="Claims so far; with lease_owner it fences result writes.")
    lease_owner: str | None = Field(default=None, max_length=200, description="Worker holding the lease.")
    lease_expires_at: datetime | None = Field(default=None, sa_type=UTCDateTime, description="Lease end.")
    cancel_requested: bool = Field(default=False, description="DELETE was asked while the job ran.")
    progress: str | None = Field(default=None, sa_type=Text, description="Latest solver progress (JSON).")
    error: str | None = Field(default=None, sa_type=Text, description="Why the job failed.")
    plan: str | None = Field(default=None, sa_type=Text, description="The plan of docs/design.md §5 (JSON).")
    objective: int | None = Field(default=None, description="The plan's objective (summary column).")
    plan_status: str | None = Field(default=None, max_length=16, description="The plan's status.")
    solve_seconds: float | None = Field(default=None, description="Solver wall time of the final attempt.")
    final_gap: float | None = Field(default=None, description="The plan's optimality gap when it finished.")
    model_cells: int | None = Field(
        default=None, description="Model size: agents x nodes x (horizon + 1), the solver's position table."
    )
    callback_url: str | None = Field(
        default=None, sa_type=Text, description="Where a webhook goes when the job finishes (Callback-URL)."
    )
    idempotency_key: str | None = Field(
        default=None, max_length=255, description="Client's Idempotency-Key header, unique per tenant."
    )
    request_hash: str = Field(max_length=64, description="SHA-256 of the canonical request, for idempotency.")
    event_seq: int = Field(default=0, description="Sequence number of the job's latest event.")


class Trajectory(SQLModel, table=True):
    """One agent's part of a finished plan."""

    __tablename__ = "trajectories"
    __table_args__ = (UniqueConstraint("job_id", "agent_id", name="uq_trajectories_job_agent"),)

    id: int | None = Field(default=None, primary_key=True)
    job_id: str = Field(foreign_key="jobs.id", ondelete="CASCADE", max_length=36, index=True)
    agent_index: int = Field(description="Position of the agent in the problem's team.")
    agent_id: str = Field(max_length=128)
    nodes: str = Field(sa_type=Text, description="Node ids at times 0..T_p (JSON list).")
    satisfied: bool
    motion_cost: int
    performance: int


class JobEvent(SQLModel, table=True):
    """One entry of a job's history, numbered from 1 per job (the SSE event id)."""

    __tablename__ = "job_events"

    job_id: str = Field(foreign_key="jobs.id", ondelete="CASCADE", primary_key=True, max_length=36)
    seq: int = Field(primary_key=True)
    type: str = Field(max_length=16, description="status | progress | end.")
    data: str = Field(sa_type=Text, description="Event payload (JSON).")
    created_at: datetime = Field(sa_type=UTCDateTime)


class WorkerRow(SQLModel, table=True):
    """A live worker process and its last heartbeat."""

    __tablename__ = "workers"

    id: str = Field(primary_key=True, max_length=200, description="host:pid:random, also the lease owner.")
    hostname: str = Field(max_length=200)
    pid: int
    started_at: datetime = Field(sa_type=UTCDateTime)
    heartbeat_at: datetime = Field(sa_type=UTCDateTime, index=True)
    job_id: str | None = Field(default=None, max_length=36, description="Job being solved, if any.")


class WebhookDelivery(SQLModel, table=True):
    """The webhook of one finished job: its stable id, state, schedule and the lease of its sender."""

    __tablename__ = "webhook_deliveries"
    __table_args__ = (Index("ix_webhook_deliveries_status_next", "status", "next_attempt_at"),)

    id: str = Field(primary_key=True, max_length=64, description="The webhook-id header (msg_<hex>).")
    job_id: str = Field(foreign_key="jobs.id", ondelete="CASCADE", max_length=36, unique=True)
    url: str = Field(sa_type=Text, description="The job's callback URL.")
    event: str = Field(max_length=32, description="job.succeeded | job.failed | job.cancelled.")
    status: str = Field(max_length=16, description="pending | delivered | failed.")
    attempts: int = Field(default=0, description="Attempts claimed so far; fences the sender's record.")
    created_at: datetime = Field(sa_type=UTCDateTime, description="When the job finished.")
    next_attempt_at: datetime = Field(sa_type=UTCDateTime, description="When the next attempt is due.")
    deadline_at: datetime = Field(sa_type=UTCDateTime, description="No attempt starts after this.")
    finished_at: datetime | None = Field(default=None, sa_type=UTCDateTime, description="Delivered/given up.")
    lease_owner: str | None = Field(default=None, max_length=200, description="Sender sending it now.")
    lease_expires_at: datetime | None = Field(default=None, sa_type=UTCDateTime, description="Lease end.")
    payload: str | None = Field(
        default=None, sa_type=Text, description="The body sent (fixed at the first attempt, resent as is)."
    )
    last_error: str | None = Field(default=None, sa_type=Text, description="Why the last attempt failed.")


class WebhookAttempt(SQLModel, table=True):
    """One attempt to deliver a webhook."""

    __tablename__ = "webhook_attempts"

    delivery_id: str = Field(
        foreign_key="webhook_deliveries.id", ondelete="CASCADE", primary_key=True, max_length=64
    )
    number: int = Field(primary_key=True, description="1 for the first attempt.")
    started_at: datetime = Field(sa_type=UTCDateTime)
    duration_s: float = Field(description="Seconds until the answer (or the error).")
    status_code: int | None = Field(default=None, description="The receiver's HTTP status, if it answered.")
    error: str | None = Field(default=None, sa_type=Text, description="Why no 2xx answer came, if none did.")


class ApiKey(SQLModel, table=True):
    """An API key: who holds it (name, tenant), what it may do (scope), and the digest that checks it."""

    __tablename__ = "api_keys"

    id: str = Field(primary_key=True, max_length=32, description="Key id, the part after `cpk_`.")
    name: str = Field(max_length=200, description="Who or what holds the key.")
    tenant: str = Field(max_length=64, description="Tenant whose jobs the key creates and sees.")
    scope: str = Field(max_length=16, description="read | submit | admin (service.jobs.keys.Scope).")
    key_hash: str = Field(max_length=64, description="SHA-256 (hex) of the whole key.")
    created_at: datetime = Field(sa_type=UTCDateTime)
    expires_at: datetime | None = Field(default=None, sa_type=UTCDateTime, description="Refused from then.")
    revoked_at: datetime | None = Field(default=None, sa_type=UTCDateTime, description="Refused from then.")


class AuditEvent(SQLModel, table=True):
    """One audited action on a job: who did it, to which job of which tenant."""

    __tablename__ = "audit_events"
    __table_args__ = (Index("ix_audit_events_at", "at"),)

    id: int | None = Field(default=None, primary_key=True)
    at: datetime = Field(sa_type=UTCDateTime)
    action: str = Field(max_length=32, description="job.created | job.cancelled | job.replanned.")
    job_id: str = Field(max_length=36, description="The job (no foreign key: the record outlives it).")
    job_tenant: str = Field(max_length=64, description="The job's tenant.")
    key_id: str | None = Field(default=None, max_length=32, description="The key used (None: token/open).")
    key_name: str = Field(max_length=200, description="The key's name (or the token's).")
    key_tenant: str = Field(max_length=64, description="The key's tenant.")
    as_admin: bool = Field(default=False, description="An admin key acted on another tenant's job.")
