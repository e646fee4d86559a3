"""All data access of the service (docs/design.md §8.7): the durable job queue, leases, results and events.

Routes and workers never write SQL; they call this module. Every write is one short transaction (see
:func:`service.jobs.db.write_session`: BEGIN IMMEDIATE on SQLite, row locks on PostgreSQL), so each method is
atomic across processes and hosts. Its expected failures are the :class:`StoreError` subclasses below; a
database that does not answer is one of them, :class:`StoreUnavailable`, whatever the driver raised.

The queue's guarantees (docs/design.md §6.4):

- **Claim.** :meth:`Store.claim_next` takes the oldest job whose lease expired (its worker died), else the
  oldest queued job of the tenant whose turn it is (round-robin across tenants, issue 16), locking the row
  (``FOR UPDATE SKIP LOCKED`` on PostgreSQL; the immediate transaction on SQLite) so two workers never claim
  the same job. A claim increments ``attempts`` and sets the lease
  owner and expiry. A job that already had ``max_attempts`` claims and lost its worker again fails with the
  reason instead of being claimed.
- **Fencing.** A worker's writes (heartbeat, progress, finish, fail, release) name the job, the worker and
  the attempt number of its claim, and change the row only if all three still match a running job. A worker
  that lost its lease (it stalled, the job was reclaimed) finds its writes refused, so a reclaimed job is
  recorded as finished exactly once even if it was solved twice.
- **Cancel.** A queued job is cancelled at once; a running one gets ``cancel_requested``, which the worker
  sees in its next heartbeat; it stops the search and records the incumbent, and the job ends ``cancelled``
  with its plan readable.
- **Events.** Every status change, progress write and the terminal state append a numbered row to
  ``job_events`` in the same transaction, which the SSE stream reads (and resumes from ``Last-Event-ID``).
- **Webhooks.** The terminal state of a job that carries a callback URL queues its webhook delivery in the
  same transaction, so no finished job loses its webhook. A sender claims a due delivery as a worker claims
  a job (row locked, ``SKIP LOCKED``, a lease, an attempt number that fences its record of the attempt), so
  two senders never send one delivery at once; a sender that dies mid-attempt leaves the delivery to be
  claimed again when its lease expires, and the receiver sees the same ``webhook-id`` again: delivery is
  at least once, duplicates recognisable by the id (docs/design.md §6.7).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import logging
import os
import re
import threading
import time
import uuid
from collections.abc import Callable, Hashable, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import Engine, and_, case, delete, func, or_, text
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlmodel import Session, col, select

from planner.plan import Plan, PlanStatus, conflict_text, has_plan
from service.jobs.db import (
    describe_error,
    is_sqlite,
    is_transient,
    read_session,
    sqlite_file,
    write_session,
)
from service.jobs.keys import DEFAULT_TENANT, OPEN, Principal, Scope, key_hash, new_key
from service.jobs.listen import EVENTS, QUEUE, Listener, notify
from service.jobs.status import JobStatus, check_move
from service.jobs.tables import (
    ApiKey,
    AuditEvent,
    Job,
    JobEvent,
    Trajectory,
    WebhookAttempt,
    WebhookDelivery,
    WorkerRow,
    utcnow,
)

log = logging.getLogger(__name__)

Clock = Callable[[], datetime]


# -- errors the API maps to problems (service.http.errors) ---------------------------------------------------


class StoreError(Exception):
    """Base of the store's expected failures (each maps to one HTTP problem)."""


class JobNotFound(StoreError):
    """No job has this id."""

    def __init__(self, job_id: str) -> None:
        self.job_id = job_id
        super().__init__(f"no job with id {job_id!r}")


class IdempotencyConflict(StoreError):
    """An Idempotency-Key was reused with a different request body, or another callback URL."""

    def __init__(self, key: str, job_id: str, what: str = "a different body") -> None:
        self.key = key
        self.job_id = job_id
        super().__init__(f"Idempotency-Key {key!r} was already used for job {job_id} with {what}")


class QueueFull(StoreError):
    """The queue holds ``queue_max`` jobs already."""

    def __init__(self, depth: int, limit: int) -> None:
        self.depth = depth
        self.limit = limit
        super().__init__(f"the queue is full ({depth} queued jobs, limit {limit})")


class TenantQuotaFull(StoreError):
    """The tenant has ``limit`` queued and running jobs already (issue 16: a per-tenant cap)."""

    def __init__(self, tenant: str, count: int, limit: int) -> None:
        self.tenant = tenant
        self.count = count
        self.limit = limit
        super().__init__(f"tenant {tenant!r} has {count} queued and running jobs (limit {limit})")


class KeyNotFound(StoreError):
    """No API key has this id."""

    def __init__(self, key_id: str) -> None:
        self.key_id = key_id
        super().__init__(f"no API key with id {key_id!r}")


class PlanNotAvailable(StoreError):
    """The job has no plan to show (yet, or ever)."""

    def __init__(self, job_id: str, status: str, reason: str) -> None:
        self.job_id = job_id
        self.status = status
        super().__init__(reason)


class InvalidCursor(StoreError):
    """A pagination cursor that this store did not issue."""


class StoreUnavailable(StoreError):
    """The database is unreachable or busy right now (a retry may succeed; the API answers 503).

    Every database error that :func:`service.jobs.db.is_transient` recognises (a refused or dropped
    connection, a terminated session, SQLite locked past its busy timeout, an exhausted pool) leaves the
    store as this one error, its message one line without SQL or parameters, the driver's error as its
    ``__cause__``. Any other database error is a bug and leaves unchanged.
    """


@contextmanager
def _unavailable_as_store_error() -> Iterator[None]:
    try:
        yield
    except SQLAlchemyError as error:
        if is_transient(error):
            raise StoreUnavailable(describe_error(error)) from error
        raise


# -- values passed in and out ----------------------------------------------------------------------------


@dataclass(frozen=True)
class NewJob:
    """What the API hands the store for a new job (all JSON already serialised)."""

    request: str
    request_hash: str
    options: str
    time_limit_s: float
    encoding: str
    warnings: str = "[]"
    callback_url: str | None = None
    tenant: str = DEFAULT_TENANT
    parent_id: str | None = None
    """The job this one replans (docs/design.md §6.11), in the same tenant."""
    keyed: str | None = None
    """What an Idempotency-Key stands for besides the callback URL (a replan's parent and body), if not
    ``request``: :func:`request_hash` of it and the callback URL is ``request_hash``. Not stored."""


def request_hash(keyed: str, callback_url: str | None) -> str:
    """The hash an Idempotency-Key is checked against: what it stands for, with the callback URL."""
    hashed = keyed if callback_url is None else f"{keyed}\ncallback: {callback_url}"
    return hashlib.sha256(hashed.encode()).hexdigest()


@dataclass(frozen=True)
class Claim:
    """A successful claim: the job to reload and the attempt number that fences this worker's writes."""

    job_id: str
    attempt: int


@dataclass(frozen=True)
class LeaseState:
    """What a worker learns when it heartbeats or polls: does it still hold the job, is cancel asked."""

    held: bool
    cancel_requested: bool


@dataclass(frozen=True)
class Histogram:
    """A cumulative histogram in Prometheus' shape: counts of observations <= each bound, sum and count."""

    bounds: tuple[float, ...]
    cumulative: tuple[int, ...]
    total: float
    count: int


@dataclass(frozen=True)
class WebhookClaim:
    """A sender's claim of one due delivery: what to send where, and the attempt that fences its record."""

    delivery_id: str
    job_id: str
    url: str
    event: str
    attempt: int
    payload: str | None


@dataclass(frozen=True)
class AttemptResult:
    """How one webhook attempt went: a status code if the receiver answered, else the error."""

    started_at: datetime
    duration_s: float
    status_code: int | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.status_code is not None and 200 <= self.status_code < 300


def _dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), sort_keys=True)


_IDLE_LOOK = select(
    select(Job.id).where(col(Job.status) == JobStatus.QUEUED).exists(),
    select(func.min(Job.lease_expires_at)).where(col(Job.status) == JobStatus.RUNNING).scalar_subquery(),
)
"""Whether a job is queued, and the earliest lease of the running ones (a read only): a job is claimable at
``now`` if one is queued or that lease ended before ``now``."""

IDLE_RECHECK_S = 1.0
"""Longest time an idle worker goes without reading the database while nothing says a job was queued (its
SQLite files unchanged, no PostgreSQL notification: :meth:`Store._claimable`), and an event stream or a
waiting submission while nothing says an event was written (:meth:`Store.event_signal`); also how often a
lost PostgreSQL listener is tried again."""

RACY_MTIME_NS = 50_000_000
"""A file changed this recently (50 ms) may change again within the same tick of its filesystem's clock
(coarse on older kernels: a tick of 4-10 ms) and at the same size (the write-ahead log rewritten from its
start after a checkpoint), which its ``stat`` would not show: a look made then is not trusted."""


@dataclass(frozen=True)
class _IdleLook:
    """An idle look that found nothing to claim: what said "nothing changed" just before it (the SQLite
    files' states, the PostgreSQL listener's), the earliest lease then running, and when (``time.monotonic``)
    it was made."""

    signal: Hashable
    lease_ends: datetime | None
    at: float


def _sqlite_files(engine: Engine) -> tuple[str, ...]:
    """The database file of a SQLite engine and its write-ahead log, whose changes say that a commit may have
    happened; none for another database or one that is not a plain file. The path is resolved as SQLite
    resolves it (a symbolic link to its target, next to which the log is), once, against today's directory."""
    path = sqlite_file(engine.url)
    if path is None or path.startswith("file:"):
        return ()
    path = os.path.realpath(path)
    return (path, path + "-wal")


def _file_states(paths: tuple[str, ...]) -> tuple[tuple[int, int, int], ...] | None:
    """Each file's modification time, size and inode, or None if there is nothing to trust: no files to
    watch, one that does not exist (the log is made by the first connection) or cannot be read, or one
    changed within :data:`RACY_MTIME_NS`."""
    if not paths:
        return None
    states: list[tuple[int, int, int]] = []
    now = time.time_ns()
    for path in paths:
        try:
            info = os.stat(path)
        except OSError:
            return None
        if now - info.st_mtime_ns < RACY_MTIME_NS:
            return None
        states.append((info.st_mtime_ns, info.st_size, info.st_ino))
    return tuple(states)


class Store:
    """The job store on one engine. ``clock`` is injectable so tests can expire leases without waiting."""

    def __init__(
        self,
        engine: Engine,
        *,
        max_attempts: int = 3,
        webhook_retry_for_s: float = 86_400.0,
        clock: Clock = utcnow,
    ) -> None:
        self.engine = engine
        self.max_attempts = max_attempts
        self.webhook_retry_for_s = webhook_retry_for_s
        self.clock = clock
        # SQLite has one writer at a time, and a writer that finds the lock taken sleeps in growing steps
        # (its busy handler). Queueing this process's writers on a lock first keeps them from sleeping on
        # each other; other processes still meet the busy timeout.
        self._write_lock: AbstractContextManager[Any] = (
            threading.Lock() if is_sqlite(engine) else nullcontext()
        )
        self._depth_lock = threading.Lock()
        self._depth_cache = 0
        self._depth_at = -1e9
        self._watched = _sqlite_files(engine)
        postgresql = engine.dialect.name == "postgresql"
        # Each opens its connection at its first use only: an API process never listens to the queue, a
        # worker never to the events.
        self._listener = Listener(engine, QUEUE, IDLE_RECHECK_S) if postgresql else None
        self._event_listener = Listener(engine, EVENTS, IDLE_RECHECK_S) if postgresql else None
        self._idle: _IdleLook | None = None

    def close(self) -> None:
        """Release what the store holds beside its engine (the PostgreSQL listeners' connections)."""
        for listener in (self._listener, self._event_listener):
            if listener is not None:
                listener.close()

    def _signal(self, listener: Listener | None) -> Hashable | None:
        """A value that changes whenever a commit may have written what ``listener``'s channel announces, or
        None when nothing says: the PostgreSQL listener's state, else the SQLite files' (:func:`_file_states`:
        every commit writes them, whatever it wrote)."""
        if listener is not None:
            return listener.state()
        return _file_states(self._watched)

    def _changes(self) -> Hashable | None:
        """:meth:`_signal` of the queue: whether a commit may have queued a job."""
        return self._signal(self._listener)

    def event_signal(self) -> Hashable | None:
        """:meth:`_signal` of the jobs' events (their status, progress or end). A poller that remembers it
        just before a read that found nothing new may skip its next reads while it stays the same, for at
        most :data:`IDLE_RECHECK_S` (:class:`service.http.routes.jobs.Polls`: event streams and waiting
        submissions)."""
        return self._signal(self._event_listener)

    def event_signal_missed(self) -> None:
        """A poller's recheck found what no notification announced: on PostgreSQL, listen on a new
        connection (the old one may be dropped without a word and hear nothing); on SQLite, nothing (a
        commit between the ``stat`` and the read is the known race)."""
        if self._event_listener is not None:
            self._event_listener.reopen()

    @contextmanager
    def _write(self) -> Iterator[Session]:
        with _unavailable_as_store_error(), self._write_lock, write_session(self.engine) as session:
            yield session

    @contextmanager
    def _read(self) -> Iterator[Session]:
        with _unavailable_as_store_error(), read_session(self.engine) as session:
            yield session

    # -- submitting and reading ------------------------------------------------------------------------

    def create(
        self,
        new: NewJob,
        idempotency_key: str | None = None,
        queue_max: int | None = None,
        actor: Principal = OPEN,
        tenant_max: int | None = None,
    ) -> tuple[Job, bool]:
        """Persist and enqueue a job of ``new.tenant``; returns ``(job, created)``.

        With an ``idempotency_key`` the tenant already used for the same request hash, the earlier job is
        returned with ``created`` False; with another hash, :class:`IdempotencyConflict` (keys are per
        tenant). Raises :class:`QueueFull` when ``queue_max`` jobs are queued already and
        :class:`TenantQuotaFull` when the tenant has ``tenant_max`` queued and running jobs. A created job
        gets an audit record naming ``actor``; a replan (``new.parent_id``) one more, ``job.replanned``
        on its parent.
        """
        try:
            return self._create(new, idempotency_key, queue_max, actor, tenant_max)
        except IntegrityError:
            # Two first uses of one key raced (possible on PostgreSQL): the loser reads the winner's job.
            if idempotency_key is None:
                raise
            with self._read() as session:
                existing = self._by_key(session, new.tenant, idempotency_key)
            if existing is None:
                raise
            return self._replay(existing, new, idempotency_key), False

    def _create(
        self,
        new: NewJob,
        key: str | None,
        queue_max: int | None,
        actor: Principal,
        tenant_max: int | None,
    ) -> tuple[Job, bool]:
        with self._write() as session:
            if key is not None:
                existing = self._by_key(session, new.tenant, key)
                if existing is not None:
                    return self._replay(existing, new, key), False
            if queue_max is not None:
                depth = self._depth_estimate(session, queue_max)
                if depth >= queue_max:
                    raise QueueFull(depth, queue_max)
            if tenant_max:
                if not is_sqlite(self.engine):
                    # Serialise this tenant's capped submissions, so concurrent ones cannot both pass the
                    # count (SQLite's write transaction serialises them already); released at commit.
                    lock = text("SELECT pg_advisory_xact_lock(hashtext(:tenant))")
                    session.execute(lock, {"tenant": f"catplan-tenant:{new.tenant}"})
                active = self._tenant_active(session, new.tenant)
                if active >= tenant_max:
                    raise TenantQuotaFull(new.tenant, active, tenant_max)
            now = self.clock()
            job = Job(
                id=str(uuid.uuid4()),
                tenant=new.tenant,
                status=JobStatus.QUEUED,
                request=new.request,
                options=new.options,
                time_limit_s=new.time_limit_s,
                encoding=new.encoding,
                warnings=new.warnings,
                created_at=now,
                updated_at=now,
                idempotency_key=key,
                request_hash=new.request_hash,
                callback_url=new.callback_url,
                parent_id=new.parent_id,
            )
            session.add(job)
            self._event(session, job, "status", {"status": JobStatus.QUEUED})
            self._audit(session, "job.created", job.id, job.tenant, actor)
            if new.parent_id is not None:
                self._audit(session, "job.replanned", new.parent_id, job.tenant, actor)
        with self._depth_lock:
            self._depth_cache += 1
        return job, True

    def _depth_estimate(self, session: Session, queue_max: int) -> int:
        """The queue depth for the queue_max check, without counting the queue on every submission.

        Counting queued rows costs time proportional to the queue, so the count is reused for a second,
        plus the jobs this process queued since; near the limit it is counted exactly every time.
        """
        with self._depth_lock:
            fresh = time.monotonic() - self._depth_at < 1.0
            if fresh and self._depth_cache + 1 < queue_max:
                return self._depth_cache
        depth = self._queue_depth(session)
        with self._depth_lock:
            self._depth_cache, self._depth_at = depth, time.monotonic()
        return depth

    @staticmethod
    def _by_key(session: Session, tenant: str, key: str) -> Job | None:
        return session.exec(select(Job).where(Job.tenant == tenant, Job.idempotency_key == key)).first()

    @staticmethod
    def _tenant_active(session: Session, tenant: str) -> int:
        active = col(Job.status).in_([JobStatus.QUEUED, JobStatus.RUNNING])
        query = select(func.count()).select_from(Job).where(Job.tenant == tenant, active)
        return int(session.exec(query).one())

    @staticmethod
    def _replay(existing: Job, new: NewJob, key: str) -> Job:
        if existing.request_hash == new.request_hash:
            return existing
        # The key stands for the body and the callback URL: say which differs ("a different body" alone sent a
        # client whose body was byte for byte the same looking for a difference that was not there).
        keyed = new.request if new.keyed is None else new.keyed
        same_body = request_hash(keyed, existing.callback_url) == existing.request_hash
        differ = [] if same_body else ["a different body"]
        if existing.callback_url and new.callback_url and existing.callback_url != new.callback_url:
            differ.append("another Callback-URL")
        elif existing.callback_url != new.callback_url:  # one of the two requests had none
            given, had = ("a", "none") if new.callback_url else ("no", "one")
            differ.append(f"{given} Callback-URL (the first request had {had})")
        raise IdempotencyConflict(key, existing.id, " and ".join(differ) or "a different body")

    def get(self, job_id: str, tenant: str | None = None) -> Job:
        """The job, or :class:`JobNotFound`; with ``tenant``, another tenant's job is not found either
        (the very same error as an unknown id: nothing tells the two apart)."""
        with self._read() as session:
            job = session.get(Job, job_id)
        if job is None or (tenant is not None and job.tenant != tenant):
            raise JobNotFound(job_id)
        return job

    def list_jobs(
        self,
        statuses: Iterable[str] = (),
        cursor: str | None = None,
        limit: int = 50,
        tenant: str | None = None,
        parent: str | None = None,
    ) -> tuple[list[Job], str | None]:
        """Jobs newest first, optionally only some statuses, one tenant's and the replans of one job
        (``parent``); returns a page and the cursor of the next one."""
        query = select(Job)
        if tenant is not None:
            query = query.where(Job.tenant == tenant)
        if parent is not None:
            query = query.where(Job.parent_id == parent)
        wanted = list(dict.fromkeys(statuses))
        if wanted:
            query = query.where(col(Job.status).in_(wanted))
        if cursor is not None:
            created, last_id = _decode_cursor(cursor)
            query = query.where(
                or_(
                    col(Job.created_at) < created, and_(col(Job.created_at) == created, col(Job.id) < last_id)
                )
            )
        query = query.order_by(col(Job.created_at).desc(), col(Job.id).desc()).limit(limit + 1)
        with self._read() as session:
            rows = list(session.exec(query).all())
        if len(rows) <= limit:
            return rows, None
        page = rows[:limit]
        return page, _encode_cursor(page[-1])

    def trajectories(self, job_id: str) -> list[Trajectory]:
        """The stored per-agent trajectories of a job's plan, in the problem's agent order."""
        with self._read() as session:
            query = (
                select(Trajectory).where(Trajectory.job_id == job_id).order_by(col(Trajectory.agent_index))
            )
            return list(session.exec(query).all())

    def plan_json(self, job_id: str, tenant: str | None = None) -> str:
        """The job's plan (JSON text), or :class:`PlanNotAvailable` saying why there is none."""
        job = self.get(job_id, tenant)
        if job.plan is not None and (has_plan(job.plan_status) or job.plan_status == PlanStatus.INFEASIBLE):
            # An infeasible answer is a result too: its plan names the conflicting required tasks
            # (docs/design.md §10.3).
            return job.plan
        if job.status in (JobStatus.QUEUED, JobStatus.RUNNING):
            reason = f"job {job_id} is {job.status}: its plan is available once it finishes"
        elif job.status == JobStatus.FAILED:
            reason = f"job {job_id} failed without a plan: {job.error}"
        elif job.status == JobStatus.CANCELLED:
            reason = f"job {job_id} was cancelled before the solver found a plan"
        else:
            reason = f"job {job_id} finished without a plan (solver status {job.plan_status})"
        raise PlanNotAvailable(job_id, job.status, reason)

    def events_after(self, job_id: str, seq: int = 0, limit: int = 200) -> list[JobEvent]:
        """The job's events numbered above ``seq``, oldest first."""
        query = (
            select(JobEvent)
            .where(JobEvent.job_id == job_id, col(JobEvent.seq) > seq)
            .order_by(col(JobEvent.seq))
            .limit(limit)
        )
        with self._read() as session:
            return list(session.exec(query).all())

    # -- cancel ------------------------------------------------------------------------------------------

    def cancel(self, job_id: str, actor: Principal = OPEN) -> Job:
        """Cancel a job: a queued one at once, a running one by asking its worker; a finished one is left.

        Returns the job as it is after the call (the caller tells the cases apart by ``status`` and
        ``cancel_requested``). A job outside ``actor``'s tenant is not found unless ``actor`` is an admin;
        a cancel that changes the job gets an audit record.
        """
        with self._write() as session:
            job = self._locked(session, job_id)
            if job is None or (actor.visible_tenant is not None and job.tenant != actor.visible_tenant):
                raise JobNotFound(job_id)
            if job.status == JobStatus.QUEUED:
                self._terminate(session, job, JobStatus.CANCELLED, reason="cancelled before it started")
                self._audit(session, "job.cancelled", job.id, job.tenant, actor)
            elif job.status == JobStatus.RUNNING and not job.cancel_requested:
                job.cancel_requested = True
                job.updated_at = self.clock()
                self._event(session, job, "status", {"status": JobStatus.RUNNING, "cancel_requested": True})
                self._audit(session, "job.cancelled", job.id, job.tenant, actor)
            return job

    # -- API keys and the audit trail (issue 16) ------------------------------------------------------

    def create_key(
        self, name: str, tenant: str, scope: Scope, expires_at: datetime | None = None
    ) -> tuple[ApiKey, str]:
        """A new API key: its row and the key itself, which is stored only as its SHA-256."""
        key_id, key = new_key()
        row = ApiKey(
            id=key_id,
            name=name,
            tenant=tenant,
            scope=scope.value,
            key_hash=key_hash(key),
            created_at=self.clock(),
            expires_at=expires_at,
        )
        with self._write() as session:
            session.add(row)
        return row, key

    def api_keys(self) -> list[ApiKey]:
        """Every API key, newest first (revoked and expired ones included)."""
        with self._read() as session:
            return list(session.exec(select(ApiKey).order_by(col(ApiKey.created_at).desc())).all())

    def key(self, key_id: str) -> ApiKey | None:
        """The key with this id, if any (read from the database on every call: no cache)."""
        with self._read() as session:
            return session.get(ApiKey, key_id)

    def any_keys(self) -> bool:
        """Whether any API key was ever created (revoked ones count: revoking every key does not open the
        service)."""
        with self._read() as session:
            return session.exec(select(ApiKey.id).limit(1)).first() is not None

    def revoke_key(self, key_id: str) -> ApiKey:
        """Revoke a key (at once, on every process: each request reads its key); :class:`KeyNotFound`."""
        with self._write() as session:
            row = session.get(ApiKey, key_id)
            if row is None:
                raise KeyNotFound(key_id)
            if row.revoked_at is None:
                row.revoked_at = self.clock()
                session.add(row)
            return row

    def audit_events(self, limit: int = 100, before: int | None = None) -> list[AuditEvent]:
        """Audit records, newest first; ``before`` an id to page on."""
        query = select(AuditEvent)
        if before is not None:
            query = query.where(col(AuditEvent.id) < before)
        with self._read() as session:
            return list(session.exec(query.order_by(col(AuditEvent.id).desc()).limit(limit)).all())

    def _audit(self, session: Session, action: str, job_id: str, job_tenant: str, actor: Principal) -> None:
        session.add(
            AuditEvent(
                at=self.clock(),
                action=action,
                job_id=job_id,
                job_tenant=job_tenant,
                key_id=actor.key_id,
                key_name=actor.name,
                key_tenant=actor.tenant,
                as_admin=actor.is_admin and actor.tenant != job_tenant,
            )
        )

    # -- the worker's side -------------------------------------------------------------------------------

    def claim_next(self, worker_id: str, lease_s: float) -> Claim | None:
        """Claim the next job for ``worker_id`` with a lease of ``lease_s`` seconds (see module docstring)."""
        if not self._claimable():
            return None  # the common idle case, answered by a read that takes no write lock
        with self._write() as session:
            for _ in range(1000):  # each pass either claims or settles one abandoned job
                now = self.clock()
                job = self._next_candidate(session, now)
                if job is None:
                    return None
                reclaimed = job.status == JobStatus.RUNNING
                if reclaimed and job.cancel_requested:
                    self._terminate(
                        session, job, JobStatus.CANCELLED, reason="cancelled; its worker was lost"
                    )
                    continue
                if reclaimed and job.attempts >= self.max_attempts:
                    self._terminate(
                        session,
                        job,
                        JobStatus.FAILED,
                        reason=(
                            f"abandoned: its worker stopped heartbeating in each of {job.attempts} attempts "
                            f"(max_attempts = {self.max_attempts})"
                        ),
                    )
                    continue
                job.status = check_move(job.id, job.status, JobStatus.RUNNING)
                job.attempts += 1
                job.progress = None  # an earlier attempt's incumbent is not this one's (nor ever the plan)
                job.lease_owner = worker_id
                job.lease_expires_at = now + timedelta(seconds=lease_s)
                job.started_at = job.started_at or now
                job.updated_at = now
                data: dict[str, Any] = {"status": JobStatus.RUNNING, "attempt": job.attempts}
                if reclaimed:
                    data["reclaimed"] = True
                self._event(session, job, "status", data)
                if reclaimed:
                    log.warning("job %s reclaimed by %s (attempt %d)", job.id, worker_id, job.attempts)
                return Claim(job.id, job.attempts)
        return None  # pragma: no cover - a thousand abandoned jobs in one call: the next call goes on

    def _claimable(self) -> bool:
        """Whether a job may be claimable now, answered without the write lock.

        An idle worker asks this every ``worker_poll_s`` (10 ms). It reads the database only when something
        says a job may have been queued since its last look found nothing (:meth:`_changes`), when the
        earliest running lease that look saw has ended since (a lease expires with no write), or once every
        :data:`IDLE_RECHECK_S`. Otherwise it answers False as the last look did.

        - On a SQLite file the signal is the file and its write-ahead log (every commit writes one of them):
          two ``stat`` calls. A commit whose log write came just before the look's ``stat`` but whose
          snapshot came after its read is missed for at most that second; files changed within
          :data:`RACY_MTIME_NS` are not trusted.
        - On PostgreSQL it is the notifications that a commit queueing a job sends
          (:mod:`service.jobs.listen`): a non-blocking read of the listening connection's socket. A commit
          that does not notify (another release's) is seen within the second; a lost listener trusts
          nothing until it is back, and one that the recheck shows to have missed a job is opened again
          (a connection dropped by the network without a word looks alive and hears nothing).

        The read is one statement built once, on a pooled connection, without an ORM session.
        bench/idle_worker.py measures an idle worker's CPU (bench/README.md).
        """
        signal = self._changes()  # before the read: a commit after it changes what it says
        now = self.clock()
        last = self._idle
        # Quiet: nothing but the time since the last read says to read.
        quiet = (
            last is not None and signal == last.signal and (last.lease_ends is None or now <= last.lease_ends)
        )
        if quiet and last is not None and time.monotonic() - last.at < IDLE_RECHECK_S:
            return False
        with _unavailable_as_store_error(), self.engine.connect() as conn:
            row = conn.execute(_IDLE_LOOK).one()
        queued: bool = bool(row[0])
        lease_ends: datetime | None = row[1]
        claimable = queued or (lease_ends is not None and lease_ends < now)
        if quiet and queued and self._listener is not None:
            # The recheck found a job that no notification announced: a writer that does not notify, or a
            # listener that hears nothing though it looks alive (dropped by the network without a word).
            self._listener.reopen()
        self._idle = None
        if signal is not None and not claimable:
            self._idle = _IdleLook(signal, lease_ends, time.monotonic())
        return claimable

    def _next_candidate(self, session: Session, now: datetime) -> Job | None:
        expired = (
            select(Job)
            .where(Job.status == JobStatus.RUNNING, col(Job.lease_expires_at) < now)
            .order_by(col(Job.lease_expires_at))
            .limit(1)
            .with_for_update(skip_locked=True)
        )
        job = session.exec(expired).first()
        if job is not None:
            return job
        for tenant in self._tenants_by_turn(session):
            queued = (
                select(Job)
                .where(Job.status == JobStatus.QUEUED, Job.tenant == tenant)
                .order_by(col(Job.created_at), col(Job.id))
                .limit(1)
                .with_for_update(skip_locked=True)
            )
            job = session.exec(queued).first()
            if job is not None:
                return job
        return None

    @staticmethod
    def _tenants_by_turn(session: Session) -> list[str]:
        """The tenants with queued jobs, the one whose last job started longest ago first (never: first of
        all; ties by their oldest queued job), so workers take jobs round-robin across tenants (issue 16);
        within a tenant, oldest first.

        A few index lookups per tenant with queued work, whatever the queue's length: the tenants are found
        by a skip scan of ``ix_jobs_status_tenant_created`` (:data:`_QUEUED_TENANTS`), a tenant's oldest
        queued job by the same index, its last start (``max(started_at)``) by ``ix_jobs_tenant_started``.
        """
        tenants = [row[0] for row in session.execute(_QUEUED_TENANTS, {"queued": JobStatus.QUEUED.value})]
        if len(tenants) <= 1:
            return tenants
        never = datetime.min.replace(tzinfo=UTC)
        oldest: dict[str, datetime] = {}
        last: dict[str, datetime] = {}
        for tenant in tenants:
            queued = and_(col(Job.status) == JobStatus.QUEUED, col(Job.tenant) == tenant)
            first = select(func.min(Job.created_at)).where(queued)
            oldest[tenant] = _aware(session.exec(first).one()) or never
            query = select(func.max(Job.started_at)).where(Job.tenant == tenant)
            last[tenant] = _aware(session.exec(query).one()) or never
        return sorted(tenants, key=lambda t: (last[t], oldest[t], t))

    def heartbeat(self, job_id: str, worker_id: str, attempt: int, lease_s: float) -> LeaseState:
        """Extend the lease if ``worker_id`` still holds this attempt; say whether cancel was requested."""
        with self._write() as session:
            job = self._fenced(session, job_id, worker_id, attempt)
            if job is None:
                return LeaseState(held=False, cancel_requested=self._cancel_flag(session, job_id))
            now = self.clock()
            job.lease_expires_at = now + timedelta(seconds=lease_s)
            job.updated_at = now
            return LeaseState(held=True, cancel_requested=job.cancel_requested)

    def lease_state(self, job_id: str, worker_id: str, attempt: int) -> LeaseState:
        """Like :meth:`heartbeat` but read-only: the cheap poll a busy worker does between heartbeats."""
        with self._read() as session:
            job = session.get(Job, job_id)
        if job is None:
            return LeaseState(held=False, cancel_requested=False)
        held = job.status == JobStatus.RUNNING and job.lease_owner == worker_id and job.attempts == attempt
        return LeaseState(held=held, cancel_requested=job.cancel_requested)

    def write_progress(self, job_id: str, worker_id: str, attempt: int, progress: dict[str, Any]) -> bool:
        """Record the solver's latest progress (and an SSE event); False if the lease was lost."""
        with self._write() as session:
            job = self._fenced(session, job_id, worker_id, attempt)
            if job is None:
                return False
            job.progress = _dumps(progress)
            job.updated_at = self.clock()
            self._event(session, job, "progress", progress)
            return True

    def finish(
        self,
        job_id: str,
        worker_id: str,
        attempt: int,
        plan: Plan,
        progress: dict[str, Any] | None = None,
        model_cells: int | None = None,
    ) -> JobStatus | None:
        """Record the plan of a finished solve, fenced; returns the job's final status, or None if refused.

        ``progress`` is the solve's last progress report, stored as the job's final progress, and
        ``model_cells`` the model's size (agents x nodes x (horizon + 1)) for ``/metrics``. The job ends
        ``cancelled`` if cancel was requested (its incumbent plan stays readable), else ``succeeded`` when
        the plan has trajectories, else ``failed`` (no plan within the time limit, or required tasks that
        cannot all hold: docs/design.md §10.3).
        """
        with self._write() as session:
            job = self._fenced(session, job_id, worker_id, attempt)
            if job is None:
                return None
            job.plan = plan.model_dump_json()
            if progress is not None:
                final = _dumps(progress)
                if final != job.progress:
                    # The stream ends on the final incumbent even when the solve was over before the
                    # worker's next progress write (a quick solve otherwise left the stream without any).
                    self._event(session, job, "progress", progress)
                job.progress = final
            job.objective = plan.objective
            job.plan_status = plan.status
            job.solve_seconds = plan.solve_seconds
            job.final_gap = plan.gap
            job.model_cells = model_cells
            for index, agent in enumerate(plan.agents):
                session.add(
                    Trajectory(
                        job_id=job.id,
                        agent_index=index,
                        agent_id=agent.id,
                        nodes=_dumps(agent.trajectory),
                        satisfied=agent.satisfied,
                        motion_cost=agent.motion_cost,
                        performance=agent.performance,
                    )
                )
            if job.cancel_requested:
                # Say whether there is a plan to fetch: a cancel before the first one leaves none (GET /plan
                # answers 409), and "the best plan found is kept" sent clients looking for it.
                if plan.agents:
                    kept = "the best plan found is kept"
                elif plan.status == PlanStatus.INFEASIBLE:
                    kept = "the conflict found is kept"  # GET /plan serves it, as for a finished job
                else:
                    kept = "no plan had been found"
                status, reason = JobStatus.CANCELLED, f"cancelled while running; {kept}"
            elif plan.agents:
                status, reason = JobStatus.SUCCEEDED, None
            elif plan.status == PlanStatus.INFEASIBLE:
                # No plan to carry out, as when none was found in time, but proven: say which required tasks
                # conflict (docs/design.md §10.3); the plan resource carries them as `conflict`.
                status = JobStatus.FAILED
                reason = f"{conflict_text(plan.conflict, quote=True)} (solver status infeasible)"
            else:
                status = JobStatus.FAILED
                reason = (
                    f"the solver found no plan within the time limit of {job.time_limit_s:g} s "
                    f"(solver status {plan.status})"
                )
            self._terminate(session, job, status, reason=reason)
            return status

    def fail(self, job_id: str, worker_id: str, attempt: int, error: str) -> bool:
        """Mark the job failed with ``error``, fenced; False if the lease was lost."""
        with self._write() as session:
            job = self._fenced(session, job_id, worker_id, attempt)
            if job is None:
                return False
            self._terminate(session, job, JobStatus.FAILED, reason=error)
            return True

    def release(self, job_id: str, worker_id: str, attempt: int) -> bool:
        """Give a claimed job back to the queue (a worker shutting down), fenced; False if not held.

        The attempt is handed back too (a clean shutdown is not a failed attempt); a job whose cancel was
        requested is cancelled instead of being queued again.
        """
        with self._write() as session:
            job = self._fenced(session, job_id, worker_id, attempt)
            if job is None:
                return False
            if job.cancel_requested:
                self._terminate(
                    session, job, JobStatus.CANCELLED, reason="cancelled while its worker shut down"
                )
                return True
            job.status = check_move(job.id, job.status, JobStatus.QUEUED)
            job.attempts = max(0, job.attempts - 1)
            job.progress = None  # the cut attempt's: the next one starts over
            job.lease_owner = None
            job.lease_expires_at = None
            job.updated_at = self.clock()
            self._event(session, job, "status", {"status": JobStatus.QUEUED, "released": True})
            return True

    def abandon_worker_jobs(self, worker_prefix: str, reason: str) -> list[str]:
        """Settle the running jobs of a worker process the supervisor killed; returns their ids.

        ``worker_prefix`` is ``host:pid:`` of the dead process (its worker ids start so). Each of its jobs
        goes back to the queue at once, the attempt spent, or fails with ``reason`` once it had
        ``max_attempts`` claims; unlike a lapsed lease, nobody waits, and the reason is kept.
        """
        query = (
            select(Job)
            .where(
                Job.status == JobStatus.RUNNING,
                col(Job.lease_owner).startswith(worker_prefix, autoescape=True),
            )
            .with_for_update()
        )
        settled = []
        with self._write() as session:
            for job in session.exec(query).all():
                settled.append(job.id)
                if job.cancel_requested:
                    self._terminate(session, job, JobStatus.CANCELLED, reason=f"cancelled; {reason}")
                elif job.attempts >= self.max_attempts:
                    self._terminate(
                        session,
                        job,
                        JobStatus.FAILED,
                        reason=(
                            f"{reason}, in each of {job.attempts} attempts "
                            f"(max_attempts = {self.max_attempts})"
                        ),
                    )
                else:
                    job.status = check_move(job.id, job.status, JobStatus.QUEUED)
                    job.lease_owner = None
                    job.lease_expires_at = None
                    job.updated_at = self.clock()
                    self._event(session, job, "status", {"status": JobStatus.QUEUED, "reason": reason})
                    log.warning("job %s queued again: %s (attempt %d)", job.id, reason, job.attempts)
        return settled

    # -- webhooks (docs/design.md §6.7) ------------------------------------------------------------------

    def claim_webhook(self, sender_id: str, lease_s: float) -> WebhookClaim | None:
        """Claim the delivery that has been due longest for ``sender_id``, with a lease of ``lease_s``."""
        now = self.clock()
        due = and_(
            col(WebhookDelivery.status) == "pending",
            col(WebhookDelivery.next_attempt_at) <= now,
            or_(
                col(WebhookDelivery.lease_owner).is_(None),
                col(WebhookDelivery.lease_expires_at) < now,
            ),
        )
        with self._read() as session:
            if session.exec(select(WebhookDelivery.id).where(due).limit(1)).first() is None:
                return None  # the idle case, a read without the write lock
        with self._write() as session:
            query = (
                select(WebhookDelivery)
                .where(due)
                .order_by(col(WebhookDelivery.next_attempt_at))
                .limit(1)
                .with_for_update(skip_locked=True)
            )
            row = session.exec(query).first()
            if row is None:
                return None
            row.attempts += 1
            row.lease_owner = sender_id
            row.lease_expires_at = now + timedelta(seconds=lease_s)
            session.add(row)
            return WebhookClaim(row.id, row.job_id, row.url, row.event, row.attempts, row.payload)

    def record_webhook_attempt(
        self,
        claim: WebhookClaim,
        sender_id: str,
        result: AttemptResult,
        payload: str,
        retry_in_s: float | None,
    ) -> str | None:
        """Record one attempt, fenced by the claim; returns the delivery's new status, None if refused.

        A 2xx answer marks it ``delivered``. Otherwise it is due again in ``retry_in_s`` seconds, or
        ``failed`` when that is past its deadline or ``retry_in_s`` is None (no retry). ``payload`` is kept
        from the first recorded attempt on, so every retry sends the same body.
        """
        with self._write() as session:
            row = session.exec(
                select(WebhookDelivery).where(WebhookDelivery.id == claim.delivery_id).with_for_update()
            ).first()
            if (
                row is None
                or row.status != "pending"
                or row.lease_owner != sender_id
                or row.attempts != claim.attempt
            ):
                return None
            session.add(
                WebhookAttempt(
                    delivery_id=row.id,
                    number=claim.attempt,
                    started_at=result.started_at,
                    duration_s=result.duration_s,
                    status_code=result.status_code,
                    error=result.error,
                )
            )
            now = self.clock()
            row.payload = row.payload or payload
            row.lease_owner = None
            row.lease_expires_at = None
            if result.ok:
                row.status, row.finished_at, row.last_error = "delivered", now, None
            else:
                row.last_error = result.error or f"HTTP {result.status_code}"
                retry_at = None if retry_in_s is None else now + timedelta(seconds=retry_in_s)
                if retry_at is None or retry_at > row.deadline_at:
                    row.status, row.finished_at = "failed", now
                else:
                    row.next_attempt_at = retry_at
            session.add(row)
            log.log(
                logging.INFO if row.status != "failed" else logging.WARNING,
                "webhook %s of job %s: attempt %d %s, delivery %s",
                row.id,
                row.job_id,
                claim.attempt,
                "ok" if result.ok else f"failed ({row.last_error})",
                row.status,
            )
            return row.status

    def webhook(self, job_id: str) -> tuple[WebhookDelivery | None, list[WebhookAttempt]]:
        """The job's webhook delivery (None before it finished, or without a callback) and its attempts."""
        return self.webhooks([job_id]).get(job_id, (None, []))

    def webhooks(
        self, job_ids: Sequence[str]
    ) -> dict[str, tuple[WebhookDelivery | None, list[WebhookAttempt]]]:
        """:meth:`webhook` of several jobs in two queries (a page of ``GET /v1/jobs``)."""
        if not job_ids:
            return {}
        with self._read() as session:
            query = select(WebhookDelivery).where(col(WebhookDelivery.job_id).in_(list(job_ids)))
            deliveries = {d.id: d for d in session.exec(query).all()}
            found: dict[str, tuple[WebhookDelivery | None, list[WebhookAttempt]]] = {
                d.job_id: (d, []) for d in deliveries.values()
            }
            if deliveries:
                attempts = session.exec(
                    select(WebhookAttempt)
                    .where(col(WebhookAttempt.delivery_id).in_(list(deliveries)))
                    .order_by(col(WebhookAttempt.delivery_id), col(WebhookAttempt.number))
                ).all()
                for attempt in attempts:
                    found[deliveries[attempt.delivery_id].job_id][1].append(attempt)
            return found

    # -- workers' liveness -------------------------------------------------------------------------------

    def register_worker(self, worker_id: str, hostname: str, pid: int, prune_after_s: float = 3600) -> None:
        """Record a starting worker, and forget workers silent for ``prune_after_s``."""
        now = self.clock()
        with self._write() as session:
            cutoff = now - timedelta(seconds=prune_after_s)
            session.execute(delete(WorkerRow).where(col(WorkerRow.heartbeat_at) < cutoff))
            row = session.get(WorkerRow, worker_id)
            if row is None:
                row = WorkerRow(id=worker_id, hostname=hostname, pid=pid, started_at=now, heartbeat_at=now)
            row.heartbeat_at = now
            session.add(row)

    def touch_worker(self, worker_id: str, job_id: str | None) -> None:
        """A worker's heartbeat: it is alive and solving ``job_id`` (or idle)."""
        with self._write() as session:
            row = session.get(WorkerRow, worker_id)
            if row is not None:
                row.heartbeat_at = self.clock()
                row.job_id = job_id

    def remove_worker(self, worker_id: str) -> None:
        """Forget a worker that exits cleanly."""
        with self._write() as session:
            session.execute(delete(WorkerRow).where(col(WorkerRow.id) == worker_id))

    def live_workers(self, within_s: float) -> int:
        """How many workers sent a heartbeat in the last ``within_s`` seconds."""
        cutoff = self.clock() - timedelta(seconds=within_s)
        with self._read() as session:
            query = select(func.count()).select_from(WorkerRow).where(col(WorkerRow.heartbeat_at) >= cutoff)
            return int(session.exec(query).one())

    # -- metrics -----------------------------------------------------------------------------------------

    def counts(self) -> dict[str, int]:
        """Number of jobs in each status (every status present, zero included)."""
        with self._read() as session:
            query = select(Job.status, func.count()).group_by(col(Job.status))
            found = {status: int(n) for status, n in session.exec(query).all()}
        return {status.value: found.get(status, 0) for status in JobStatus}

    def queue_depth(self) -> int:
        """Number of queued jobs."""
        with self._read() as session:
            return self._queue_depth(session)

    @staticmethod
    def _queue_depth(session: Session) -> int:
        query = select(func.count()).select_from(Job).where(Job.status == JobStatus.QUEUED)
        return int(session.exec(query).one())

    def solve_time_histogram(self, bounds: Sequence[float]) -> Histogram:
        """Solver wall time of finished jobs as a cumulative histogram over ``bounds`` (seconds)."""
        return self._histogram(Job.solve_seconds, bounds)

    def gap_histogram(self, bounds: Sequence[float]) -> Histogram:
        """The optimality gap of finished jobs' plans as a cumulative histogram over ``bounds``."""
        return self._histogram(Job.final_gap, bounds)

    def model_size_histogram(self, bounds: Sequence[float]) -> Histogram:
        """The model size (agents x nodes x (horizon + 1)) of finished jobs over ``bounds``."""
        return self._histogram(Job.model_cells, bounds)

    def webhook_counts(self) -> dict[str, int]:
        """Webhook deliveries by status (pending, delivered, failed; zero included)."""
        with self._read() as session:
            query = select(WebhookDelivery.status, func.count()).group_by(col(WebhookDelivery.status))
            found = {status: int(n) for status, n in session.exec(query).all()}
        return {status: found.get(status, 0) for status in ("pending", "delivered", "failed")}

    def webhook_attempt_counts(self) -> dict[str, int]:
        """Webhook attempts by outcome: ``ok`` (2xx), ``http_error`` (another status), ``error`` (none)."""
        code = col(WebhookAttempt.status_code)
        outcome = case((code.is_(None), "error"), (and_(code >= 200, code < 300), "ok"), else_="http_error")
        with self._read() as session:
            query = select(outcome, func.count()).select_from(WebhookAttempt).group_by(outcome)
            found = {str(kind): int(n) for kind, n in session.exec(query).all()}
        return {kind: found.get(kind, 0) for kind in ("ok", "http_error", "error")}

    def _histogram(self, column: Any, bounds: Sequence[float]) -> Histogram:
        seconds = col(column)
        columns = [func.coalesce(func.sum(case((seconds <= b, 1), else_=0)), 0) for b in bounds]
        query = select(func.count(seconds), func.coalesce(func.sum(seconds), 0.0), *columns).where(
            seconds.is_not(None)
        )
        with self._read() as session:
            row = session.exec(query).one()
        values = tuple(row)
        cumulative = tuple(int(c) for c in values[2:])
        return Histogram(tuple(bounds), cumulative, float(values[1]), int(values[0]))

    # -- helpers -----------------------------------------------------------------------------------------

    @staticmethod
    def _locked(session: Session, job_id: str) -> Job | None:
        return session.exec(select(Job).where(Job.id == job_id).with_for_update()).first()

    def _fenced(self, session: Session, job_id: str, worker_id: str, attempt: int) -> Job | None:
        """The job, locked, if ``worker_id`` holds the lease of ``attempt`` on it; else None."""
        job = self._locked(session, job_id)
        if (
            job is None
            or job.status != JobStatus.RUNNING
            or job.lease_owner != worker_id
            or job.attempts != attempt
        ):
            return None
        return job

    @staticmethod
    def _cancel_flag(session: Session, job_id: str) -> bool:
        flag = session.exec(select(Job.cancel_requested).where(Job.id == job_id)).first()
        return bool(flag)

    def _terminate(self, session: Session, job: Job, status: JobStatus, reason: str | None) -> None:
        if not status.terminal:
            raise ValueError(f"{status} is not a terminal status")
        now = self.clock()
        job.status = check_move(job.id, job.status, status)
        job.finished_at = now
        job.updated_at = now
        job.lease_owner = None
        job.lease_expires_at = None
        if status == JobStatus.FAILED:
            job.error = reason
            job.progress = None  # a failed job has no plan: an attempt's incumbent beside it misled
        data: dict[str, Any] = {"status": status}
        if reason:
            data["reason"] = reason
        self._event(session, job, "status", data)
        final: dict[str, Any] = {
            "status": status,
            "objective": job.objective,
            "plan_status": job.plan_status,
            "error": job.error,
        }
        self._event(session, job, "end", final)
        if job.callback_url:
            session.add(
                WebhookDelivery(
                    id=f"msg_{uuid.uuid4().hex}",
                    job_id=job.id,
                    url=job.callback_url,
                    event=f"job.{status.value}",
                    status="pending",
                    created_at=now,
                    next_attempt_at=now,
                    deadline_at=now + timedelta(seconds=self.webhook_retry_for_s),
                )
            )
        log.info(
            "job %s %s%s", job.id, status, f": {reason}" if reason and status == JobStatus.FAILED else ""
        )

    def _event(self, session: Session, job: Job, kind: str, data: dict[str, Any]) -> None:
        """Append the job's next numbered event (the caller holds the row's lock or the write lock), and on
        PostgreSQL tell the listeners at commit: the events' (:meth:`event_signal`), and the queue's for a
        job queued (:meth:`_claimable`). Every way of queueing a job (a submission, a release, the jobs of a
        lost worker process put back) writes that status event, so none is left out."""
        job.event_seq += 1
        session.add(job)
        session.add(
            JobEvent(job_id=job.id, seq=job.event_seq, type=kind, data=_dumps(data), created_at=self.clock())
        )
        notify(session, EVENTS)
        if kind == "status" and job.status == JobStatus.QUEUED:
            notify(session, QUEUE)


_QUEUED_TENANTS = text(
    """
    WITH RECURSIVE queued_tenants(tenant) AS (
        SELECT MIN(tenant) FROM jobs WHERE status = :queued
        UNION ALL
        SELECT (
            SELECT MIN(j.tenant) FROM jobs j WHERE j.status = :queued AND j.tenant > queued_tenants.tenant
        )
        FROM queued_tenants WHERE queued_tenants.tenant IS NOT NULL
    )
    SELECT tenant FROM queued_tenants WHERE tenant IS NOT NULL
    """
)
"""The tenants with queued jobs, one index probe each (a loose index scan; neither engine skips by itself)."""


def _aware(value: Any) -> datetime | None:
    """A ``max(started_at)`` as read back (SQLite's aggregate skips the column type: naive text)."""
    if value is None:
        return None
    if isinstance(value, str):
        value = datetime.fromisoformat(value)
    assert isinstance(value, datetime)
    return value.replace(tzinfo=UTC) if value.tzinfo is None else value


def _encode_cursor(job: Job) -> str:
    raw = _dumps([job.created_at.isoformat(), job.id]).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _decode_cursor(cursor: str) -> tuple[datetime, str]:
    """The (creation time, job id) of the last job of a page, as :func:`_encode_cursor` wrote them.

    A cursor is the client's text, so anything else is refused here, before it reaches the database: a time
    whose conversion to UTC leaves the calendar (``9999-12-31T23:59:59-14:00`` answered 500), and an id
    that no job can have (a lone surrogate, which the database driver cannot encode, answered 500 too).
    """
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4))
        created_text, job_id = json.loads(raw)
        created = datetime.fromisoformat(created_text)
        if created.tzinfo is None:
            raise ValueError("a cursor's time has a zone")
        created = created.astimezone(UTC)
    except (binascii.Error, ValueError, TypeError, OverflowError) as exc:
        raise InvalidCursor("this cursor was not issued by GET /v1/jobs") from exc
    if not isinstance(job_id, str) or not _JOB_ID.fullmatch(job_id):
        raise InvalidCursor("this cursor was not issued by GET /v1/jobs")
    return created, job_id


_JOB_ID = re.compile(r"[0-9A-Za-z_-]{1,64}")
"""What a job id may be in a cursor: the ids this store makes are UUIDs (hex digits and hyphens)."""
