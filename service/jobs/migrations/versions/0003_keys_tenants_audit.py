"""API keys, tenants and the audit trail (issue 16).

``jobs.tenant`` with its indexes (listing per tenant, round-robin claims); existing rows belong to the
tenant ``default``, the tenant of ``CATPLAN_AUTH_TOKEN`` and of an open service. The Idempotency-Key is
unique per tenant instead of globally. The tables ``api_keys`` (the SHA-256 of each key, never the key) and
``audit_events``.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _timestamp(name: str, nullable: bool) -> sa.Column[object]:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("tenant", sa.String(length=64), nullable=False, server_default="default"))
        batch.drop_constraint("uq_jobs_idempotency_key", type_="unique")
        batch.create_unique_constraint("uq_jobs_tenant_idempotency_key", ["tenant", "idempotency_key"])
        batch.create_index("ix_jobs_tenant_created", ["tenant", "created_at"])
        # Fair claims (round-robin across tenants): a tenant's oldest queued job, and its last start.
        batch.create_index("ix_jobs_status_tenant_created", ["status", "tenant", "created_at"])
        batch.create_index("ix_jobs_tenant_started", ["tenant", "started_at"])

    op.create_table(
        "api_keys",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("tenant", sa.String(length=64), nullable=False),
        sa.Column("scope", sa.String(length=16), nullable=False),
        sa.Column("key_hash", sa.String(length=64), nullable=False),
        _timestamp("created_at", nullable=False),
        _timestamp("expires_at", nullable=True),
        _timestamp("revoked_at", nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_api_keys"),
    )
    op.create_table(
        "audit_events",
        sa.Column("id", sa.Integer(), nullable=False),
        _timestamp("at", nullable=False),
        sa.Column("action", sa.String(length=32), nullable=False),
        sa.Column("job_id", sa.String(length=36), nullable=False),
        sa.Column("job_tenant", sa.String(length=64), nullable=False),
        sa.Column("key_id", sa.String(length=32), nullable=True),
        sa.Column("key_name", sa.String(length=200), nullable=False),
        sa.Column("key_tenant", sa.String(length=64), nullable=False),
        sa.Column("as_admin", sa.Boolean(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_audit_events"),
    )
    op.create_index("ix_audit_events_at", "audit_events", ["at"])


def downgrade() -> None:
    op.drop_index("ix_audit_events_at", table_name="audit_events")
    op.drop_table("audit_events")
    op.drop_table("api_keys")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_index("ix_jobs_tenant_started")
        batch.drop_index("ix_jobs_status_tenant_created")
        batch.drop_index("ix_jobs_tenant_created")
        batch.drop_constraint("uq_jobs_tenant_idempotency_key", type_="unique")
        batch.create_unique_constraint("uq_jobs_idempotency_key", ["idempotency_key"])
        batch.drop_column("tenant")
