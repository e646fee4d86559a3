"""The service's settings: one pydantic-settings class, read once from the environment (docs/design.md §8.8).

Every knob the API, the job queue and the workers have lives here with its documentation. Variables are
named ``CATPLAN_<FIELD>`` (``CATPLAN_LEASE_S=10``); the database URL also answers to the plain
``DATABASE_URL`` that hosting platforms set. The process that starts the service builds one
:class:`Settings` and passes it (or plain values taken from it) down; worker processes it spawns receive the
same values through :meth:`Settings.to_env`, so a setting given in code reaches every process.

The planner never sees this class: it receives only its solve options and a :class:`planner.problem.Limits`.

**Schema migrations** (issue 7). The schema is versioned with Alembic (:mod:`service.jobs.migrations`) and
``catplan db upgrade`` applies it. Every process checks at start that the database is at the newest
revision, and what it does when it is not depends on where the database is:

- the embedded engine, SQLite (``DATABASE_URL`` unset: a file under ``data_dir``; or an explicit
  ``sqlite:///path.db``, the natural way to move that file), is upgraded automatically, so ``make run``
  stays one command: a SQLite file serves one host, so there are no old workers elsewhere to protect;
- an external database (a PostgreSQL ``DATABASE_URL``) is never changed behind the operator's back: the
  process refuses to start with one line telling them to run ``catplan db upgrade``, because with several
  hosts the upgrade is a deliberate step (old workers must not meet a new schema);
- ``CATPLAN_AUTO_MIGRATE=true`` upgrades any database at start (concurrent starts are serialised by a lock),
  ``CATPLAN_AUTO_MIGRATE=false`` refuses even for the embedded default.

A problem found at start (a data directory that cannot be created or written, a full disk, a database that
does not answer, a schema that is behind) stops the process with exit code 1 and one readable line.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AliasChoices, Field, ValidationError, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from planner.problem import Limits


def machine_cores(cgroup: Path = Path("/sys/fs/cgroup"), own: Path = Path("/proc/self/cgroup")) -> int:
    """The CPU cores this process may use: its affinity (where the OS has one, else the machine's count),
    at most the CPU quota of its cgroup and of every cgroup above it (cgroup v2 ``cpu.max``, or v1
    ``cpu.cfs_quota_us`` over its period), rounded up. Its cgroup is the one ``own`` (``/proc/self/cgroup``)
    names under the hierarchy mounted at ``cgroup``: a systemd unit's ``CPUQuota=`` is its own cgroup's,
    deeper than the mount's root, and a container with its own cgroup namespace sees its cgroup as the root.
    A level that is not mounted (a container's view of the host's hierarchy) is passed over.

    A worker runs no more solver threads than this (:mod:`service.runtime.worker`): more CP-SAT threads than
    cores only share them, and a 6-agent job given 64 on 2 cores ended at -24 where 2 threads reached 156 in
    the same 5 s (2026-12-24).
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this OS
        cores = os.cpu_count() or 1
    v2, v1 = _own_cgroups(own)
    quota = _tightest_quota(_levels(cgroup, v2), _v2_quota)
    if quota is None:
        quota = _tightest_quota(_levels(cgroup / "cpu", v1), _v1_quota)
    return max(1, min(cores, quota)) if quota is not None else cores


def _own_cgroups(own: Path) -> tuple[str, str]:
    """This process's cgroup paths from ``own`` (``/proc/self/cgroup``): the v2 one (``0::PATH``) and the v1
    ``cpu`` controller's (``N:cpu,cpuacct:PATH``); "/" for one not listed or where the file cannot be read."""
    v2 = v1 = "/"
    try:
        lines = own.read_text().splitlines()
    except OSError:
        return v2, v1
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        hierarchy, controllers, path = parts
        if hierarchy == "0" and controllers == "":
            v2 = path
        elif "cpu" in controllers.split(","):
            v1 = path
    return v2, v1


def _levels(root: Path, path: str) -> list[Path]:
    """The directories from cgroup ``path`` under ``root`` up to ``root`` itself, deepest first."""
    names = [name for name in path.split("/") if name and name not in (".", "..")]
    return [root.joinpath(*names[:depth]) for depth in range(len(names), -1, -1)]


def _tightest_quota(levels: list[Path], read: Callable[[Path], tuple[int, int] | None]) -> int | None:
    """The tightest CPU quota of ``levels`` in whole cores, rounded up: ``read`` gives a level's quota and
    period (None: it has none); a level whose files are missing or unreadable is passed over."""
    found: list[int] = []
    for directory in levels:
        try:
            pair = read(directory)
        except (OSError, ValueError):
            continue
        if pair is not None:
            found.append(math.ceil(pair[0] / pair[1]))
    return min(found) if found else None


def _v2_quota(directory: Path) -> tuple[int, int] | None:
    """A cgroup v2 level's quota and period (``cpu.max``: "max 100000" for none, or "150000 100000")."""
    quota, period = (directory / "cpu.max").read_text().split()[:2]
    return None if quota == "max" or int(period) <= 0 else (int(quota), int(period))


def _v1_quota(directory: Path) -> tuple[int, int] | None:
    """A cgroup v1 level's quota and period (``cpu.cfs_quota_us``, -1 for none, and ``cpu.cfs_period_us``)."""
    quota_us = int((directory / "cpu.cfs_quota_us").read_text())
    period_us = int((directory / "cpu.cfs_period_us").read_text())
    return None if quota_us <= 0 or period_us <= 0 else (quota_us, period_us)


LogLevel = Literal["debug", "info", "warning", "error", "critical"]

SECRET_FIELDS = frozenset({"auth_token", "metrics_token", "webhook_secret"})
"""Settings never handed to worker processes (:meth:`Settings.to_env`)."""


class Settings(BaseSettings):
    """catplan service settings (environment variables ``CATPLAN_*``; ``DATABASE_URL`` for the database)."""

    model_config = SettingsConfigDict(env_prefix="CATPLAN_", extra="ignore", frozen=True)

    # -- storage -----------------------------------------------------------------------------------------
    data_dir: Path = Field(
        default=Path("data"),
        description="Directory of the default SQLite database file (created at start if missing).",
    )
    database_url: str | None = Field(
        default=None,
        validation_alias=AliasChoices("CATPLAN_DATABASE_URL", "DATABASE_URL"),
        description=(
            "SQLAlchemy URL of the job store. Unset: a SQLite file `catplan.db` under data_dir. "
            "`postgresql://...` is read as `postgresql+psycopg://...` (psycopg 3)."
        ),
    )
    auto_migrate: bool | None = Field(
        default=None,
        description=(
            "Upgrade the schema at start. Unset: only for SQLite (the default file or a `sqlite:` "
            "DATABASE_URL); a PostgreSQL DATABASE_URL must be upgraded with `catplan db upgrade` first "
            "(see the module docstring)."
        ),
    )
    sqlite_busy_timeout_ms: int = Field(
        default=10_000,
        ge=0,
        description=(
            "SQLite busy_timeout: how long a writer waits for the write lock before the request fails "
            "with 503 database-unavailable."
        ),
    )
    min_free_bytes: int = Field(
        default=1_048_576,
        ge=0,
        description="Least free space the SQLite data directory must have at start (0: not checked).",
    )
    db_connect_timeout_s: int = Field(
        default=5,
        ge=1,
        description="How long opening a PostgreSQL connection may take before the request fails with 503.",
    )
    db_pool_size: int = Field(
        default=10,
        ge=1,
        description=(
            "Connections kept open per process (on PostgreSQL a worker process holds one more, its queue "
            "listener's, and an API process one while it has event streams or waiting submissions)."
        ),
    )
    db_max_overflow: int = Field(
        default=30, ge=0, description="Extra connections a process may open under load."
    )

    # -- HTTP ----------------------------------------------------------------------------------------------
    max_body_bytes: int = Field(
        default=1_048_576, ge=1024, description="Largest request body accepted; larger ones get 413 unread."
    )
    max_wait_s: float = Field(
        default=60.0, ge=0, description="Cap on `POST /v1/jobs?wait=S`: the longest a submission blocks."
    )
    auth_token: str | None = Field(
        default=None,
        description=(
            "If set, every /v1 request needs `Authorization: Bearer <token>` or an API key; the token "
            "acts as one admin key of the tenant `default` (compared in constant time)."
        ),
    )
    metrics_access: Literal["open", "token", "admin"] = Field(
        default="admin",
        description=(
            "Who may read /metrics: `open` (anyone), `token` (Bearer CATPLAN_METRICS_TOKEN, or an admin "
            "key), `admin` (an admin key or CATPLAN_AUTH_TOKEN). A service without keys or token is open."
        ),
    )
    metrics_token: str | None = Field(
        default=None, description="The bearer token of /metrics when metrics_access is `token`."
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Origins allowed by CORS, comma-separated or a JSON list. Empty (default): CORS is off.",
    )
    sse_poll_s: float = Field(
        default=0.25,
        gt=0,
        description=(
            "How often an open event stream looks for new events (reading the database only once the SQLite "
            "file changed or a PostgreSQL notification came, and once a second)."
        ),
    )
    sse_keepalive_s: float = Field(
        default=15.0, gt=0, description="Idle time after which an event stream sends a keep-alive comment."
    )
    ready_requires_workers: bool = Field(
        default=True,
        description="If true, /readyz answers 503 while no worker has sent a heartbeat recently.",
    )
    access_log: bool = Field(default=False, description="Log every HTTP request line (uvicorn's access log).")
    log_level: LogLevel = Field(default="info", description="Log level of the API and the workers.")

    # -- queue ---------------------------------------------------------------------------------------------
    queue_max: int = Field(
        default=10_000, ge=1, description="Most queued jobs; further submissions get 429 with Retry-After."
    )
    retry_after_s: int = Field(default=5, ge=1, description="Retry-After (seconds) sent with 429 queue-full.")
    tenant_max_jobs: int = Field(
        default=0,
        ge=0,
        description="Most queued and running jobs one tenant may have; more get 429 (0: no limit).",
    )
    default_time_limit_s: float = Field(
        default=30.0,
        gt=0,
        description="Solver time limit of a job whose problem does not set options.time_limit_s.",
    )
    max_time_limit_s: float = Field(
        default=300.0,
        gt=0,
        description="Server cap on any job's solver time limit (larger requests are capped, with a warning "
        "on the job).",
    )
    max_solver_threads: int | None = Field(
        default=None,
        ge=1,
        description="Cap on the solver threads one job may use (a job that names more is solved with the "
        "cap, with a warning); a job that names none gets the planner's default for its size, at most the "
        "cap (unset: no cap; a worker never runs more threads than its machine's cores either way).",
    )
    lease_s: float = Field(
        default=15.0,
        gt=0,
        description="A claimed job's lease: a job whose worker stops heartbeating is claimed again after it.",
    )
    heartbeat_s: float = Field(
        default=2.0, gt=0, description="How often a worker extends its lease and reports that it is alive."
    )
    cancel_poll_s: float = Field(
        default=0.5,
        gt=0,
        description="How often a busy worker checks for cancellation (cancel stops within 2 s).",
    )
    progress_interval_s: float = Field(
        default=1.0,
        ge=0,
        description="Least time between two progress writes (and SSE progress events) of a job.",
    )
    max_attempts: int = Field(
        default=3,
        ge=1,
        description="Claims a job may have; a job whose worker died this often fails with the reason.",
    )
    worker_poll_s: float = Field(
        default=0.01,
        gt=0,
        description=(
            "How long an idle worker waits before looking for a queued job again (a read that takes no "
            "write lock, and only once the SQLite file changed or a PostgreSQL notification came; 10 ms "
            "keeps a trivial job's pick-up short, see bench/README.md)."
        ),
    )
    shutdown_grace_s: float = Field(
        default=10.0,
        ge=0,
        description="How long a stopping server waits for its workers before killing them.",
    )

    worker_memory_mb: int = Field(
        default=4096,
        ge=0,
        description=(
            "Resident memory (MiB) a worker process may use; the supervisor kills a worker above it and its "
            "job is retried, then fails with the reason after max_attempts (0: unbounded)."
        ),
    )

    # -- webhooks (service.jobs.webhooks) ------------------------------------------------------------------
    webhook_allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description=(
            "Hosts a job's Callback-URL may name, comma-separated or a JSON list; `*.example.com` matches "
            "its subdomains. Empty (default): webhooks are refused at submission."
        ),
    )
    webhook_secret: str | None = Field(
        default=None,
        description=(
            "Key that signs webhook deliveries (Standard Webhooks): `whsec_<base64>` or any text. "
            "Required for webhooks."
        ),
    )
    webhook_timeout_s: float = Field(
        default=10.0, gt=0, description="How long one webhook attempt may take before it counts as failed."
    )
    webhook_backoff_s: float = Field(
        default=5.0,
        gt=0,
        description="Pause after a delivery's first failed attempt; it doubles after each (at most 1 h).",
    )
    webhook_retry_for_s: float = Field(
        default=86_400.0,
        gt=0,
        description="How long a delivery is retried after the job finished before it is given up.",
    )
    webhook_poll_s: float = Field(
        default=0.5, gt=0, description="How often an idle webhook sender looks for deliveries that are due."
    )
    webhook_senders: int = Field(
        default=4, ge=1, description="Deliveries one process sends at the same time (its sender threads)."
    )

    # -- problem size limits (planner.problem.Limits) ------------------------------------------------------
    max_nodes: int = Field(
        default=10_000, ge=1, description="Largest environment (nodes) a problem may have."
    )
    max_agents: int = Field(default=64, ge=1, description="Largest team a problem may have.")
    max_horizon: int = Field(default=500, ge=1, description="Largest task horizon T_phi a problem may have.")
    max_cells: int = Field(
        default=5_000_000,
        ge=1,
        description="Cap on agents x nodes x (horizon + 1), the solver's position table.",
    )

    @field_validator("database_url")
    @classmethod
    def _known_database(cls, value: str | None) -> str | None:
        """Only the two engines the job store is built and tested on (docs/design.md §6): a typo in the
        scheme is refused here, with what is accepted, rather than as SQLAlchemy's missing plugin."""
        if not value:
            return value
        scheme = value.split("://", 1)[0] if "://" in value else ""
        # A driver may follow "sqlite" or "postgresql"; "postgres" only bare, which effective_database_url
        # rewrites (SQLAlchemy has no dialect of that name, so "postgres+psycopg" failed as a missing plugin).
        if scheme != "postgres" and scheme.split("+", 1)[0] not in ("sqlite", "postgresql"):
            raise ValueError(
                "must be a sqlite:///PATH or postgresql://USER@HOST/DB URL"
                + (f", not {scheme!r}" if scheme else " (it has no '://')")
            )
        return value

    @field_validator("cors_origins", "webhook_allowed_hosts", mode="before")
    @classmethod
    def _split_origins(cls, value: Any) -> Any:
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                return json.loads(text)
            return [part.strip() for part in text.split(",") if part.strip()]
        return value

    @staticmethod
    def describe_error(error: ValidationError) -> str:
        """One line for settings the environment got wrong, naming each variable (never its value: it may be
        a secret)."""
        parts = []
        for problem in error.errors():
            field = str(problem["loc"][0]) if problem["loc"] else ""
            name = f"CATPLAN_{field.upper()}" if field in Settings.model_fields else field
            if field == "database_url" or field in ("CATPLAN_DATABASE_URL", "DATABASE_URL"):
                name = "DATABASE_URL (or CATPLAN_DATABASE_URL)"
            message = str(problem["msg"]).removeprefix("Value error, ")
            parts.append(f"{name}: {message}")
        return "invalid settings: " + "; ".join(parts)

    @property
    def embedded_database(self) -> bool:
        """Whether the database is the embedded engine, SQLite: the default file under data_dir, or a file
        an explicit ``sqlite:`` DATABASE_URL names (one host only, so it is upgraded at start)."""
        return not self.database_url or self.database_url.startswith("sqlite")

    @property
    def effective_database_url(self) -> str:
        """The database URL in use: the configured one (psycopg 3 for PostgreSQL) or the SQLite default."""
        url = self.database_url
        if not url:
            return f"sqlite:///{(self.data_dir / 'catplan.db').absolute().as_posix()}"
        for plain in ("postgresql://", "postgres://"):
            if url.startswith(plain):
                return "postgresql+psycopg://" + url[len(plain) :]
        return url

    @property
    def limits(self) -> Limits:
        """The planner's size limits, as configured."""
        return Limits(
            max_nodes=self.max_nodes,
            max_agents=self.max_agents,
            max_horizon=self.max_horizon,
            max_cells=self.max_cells,
        )

    def to_env(self) -> dict[str, str]:
        """These settings as ``CATPLAN_*`` variables, for a child process to read back identically.

        The bearer token and the webhook secret are left out: workers serve no HTTP and send no webhooks.
        """
        env: dict[str, str] = {"CATPLAN_DATABASE_URL": self.effective_database_url}
        for name, value in self.model_dump(mode="json").items():
            if name in SECRET_FIELDS or name == "database_url" or value is None:
                continue
            key = f"CATPLAN_{name.upper()}"
            if isinstance(value, list):
                env[key] = json.dumps(value)
            elif isinstance(value, bool):
                env[key] = "true" if value else "false"
            else:
                env[key] = str(value)
        return env
