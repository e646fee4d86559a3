"""A job's status and the moves between statuses: the one place that defines both.

::

    queued --claim--> running --finish/fail--> succeeded | failed | cancelled
      |                 |  ^
      |                 |  +--claim again (its lease expired: the worker died)
      |                 +--release--> queued            (the worker shut down cleanly)
      +--cancel--> cancelled

A terminal status never changes again. :class:`service.jobs.store.Store` moves a job only through
:func:`check_move`, so a move this table does not list is a bug that fails loudly rather than a job in a
state no client expects. The public schemas (:mod:`service.http.schemas`) use this enum itself, so the
OpenAPI document has one ``JobStatus`` component.
"""

from __future__ import annotations

from enum import StrEnum


class JobStatus(StrEnum):
    """Where a job is in its life: queued, running, then succeeded, failed or cancelled."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def terminal(self) -> bool:
        """Whether the job is done (it has no move left)."""
        return not TRANSITIONS[self]


TRANSITIONS: dict[JobStatus, frozenset[JobStatus]] = {
    JobStatus.QUEUED: frozenset({JobStatus.RUNNING, JobStatus.CANCELLED}),
    JobStatus.RUNNING: frozenset(
        {JobStatus.RUNNING, JobStatus.QUEUED, JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED}
    ),
    JobStatus.SUCCEEDED: frozenset(),
    JobStatus.FAILED: frozenset(),
    JobStatus.CANCELLED: frozenset(),
}
"""The statuses each status may move to (running -> running is a reclaim after the lease expired)."""

TERMINAL_STATUSES = frozenset(status for status in JobStatus if status.terminal)
"""succeeded, failed, cancelled."""


class InvalidTransition(RuntimeError):
    """A move :data:`TRANSITIONS` does not allow: a bug in the store, never a client's mistake."""

    def __init__(self, job_id: str, current: str, target: JobStatus) -> None:
        self.job_id = job_id
        super().__init__(f"job {job_id} cannot move from {current} to {target}")


def check_move(job_id: str, current: str, target: JobStatus) -> JobStatus:
    """``target`` if a job in ``current`` may move there; else :class:`InvalidTransition`."""
    if target not in TRANSITIONS[JobStatus(current)]:
        raise InvalidTransition(job_id, current, target)
    return target
