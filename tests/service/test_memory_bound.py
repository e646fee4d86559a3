"""The worker memory bound (``CATPLAN_WORKER_MEMORY_MB``): a job that needs more fails with the reason after
its attempts, while the same server's worker goes on to solve the next job."""

from __future__ import annotations

from typing import Any

import pytest

from planner.encodings.cpsat import DEFAULT_CONFIG, position_cells, team_model_too_large
from planner.instances import team_problem
from planner.problem import load_problem
from service.jobs.db import make_engine
from service.jobs.store import Store
from service.settings import Settings
from tests.service.conftest import Database, ServerFactory, tiny_problem, wait_for
from tests.service.test_store import new_job


def hungry_problem() -> dict[str, Any]:
    """20 agents on a 50 x 50 grid over 98 steps: just inside the size limits, and its model build grows
    past a gigabyte (about 50 MiB/s, measured), far past the 250 MiB bound below. The day-long limit keeps
    it the team model (its 3.4M position cells need 11.4k s: ``cpsat.team_model_too_large``); in less the
    neighbourhood search, with its far smaller models, would replace it."""
    data = team_problem(20, 50, 98, seed=1)
    data["options"] = {"M": 200, "time_limit_s": 86_400}
    return data


@pytest.mark.processes
def test_a_job_over_the_memory_bound_fails_and_the_next_one_succeeds(server_factory: ServerFactory) -> None:
    env = {
        "CATPLAN_WORKER_MEMORY_MB": "250",
        "CATPLAN_MAX_ATTEMPTS": "2",
        "CATPLAN_MAX_BODY_BYTES": "4194304",
        "CATPLAN_MAX_TIME_LIMIT_S": "86400",
    }
    # The team model's build, not the search's small step models (see hungry_problem).
    assert not team_model_too_large(DEFAULT_CONFIG, position_cells(load_problem(hungry_problem())), 86_400)
    server = server_factory(workers=1, env=env)
    with server.client() as client:
        hungry = client.post("/v1/jobs", json=hungry_problem())
        assert hungry.status_code == 202, hungry.text
        small = client.post("/v1/jobs", json=tiny_problem())
        assert small.status_code == 202
        failed = wait_for(client, hungry.json()["id"], lambda j: j["status"] == "failed", timeout=120)
        done = wait_for(client, small.json()["id"], lambda j: j["status"] == "succeeded", timeout=60)
        events = client.get(f"/v1/jobs/{failed['id']}/events").text
    assert failed["attempts"] == 2
    assert "exceeded the memory bound of 250 MiB (CATPLAN_WORKER_MEMORY_MB)" in failed["error"]
    assert "in each of 2 attempts" in failed["error"]
    assert "exceeded the memory bound" in events  # the first kill's requeue event says why
    assert done["objective"] is not None and done["attempts"] == 1
    assert server.process.poll() is None  # the server carries on


def test_the_store_settles_a_killed_workers_job(any_database: Database) -> None:
    """What the supervisor does after the kill: queue the job again, then fail it at max_attempts."""
    engine = make_engine(Settings(database_url=any_database.url))
    try:
        store = Store(engine, max_attempts=2)
        job, _ = store.create(new_job("m"))
        other, _ = store.create(new_job("n"))
        bystander = None
        for attempt in (1, 2):
            claim = store.claim_next(f"host:{100 + attempt}:abc", 10)
            assert claim is not None and claim.job_id == job.id and claim.attempt == attempt
            bystander = bystander or store.claim_next("host:1000:xyz", 10)
            assert store.abandon_worker_jobs(f"host:{100 + attempt}:", "too big") == [job.id]
            assert store.abandon_worker_jobs("host:10:", "prefix of another pid") == []
        settled = store.get(job.id)
        assert (
            settled.status == "failed"
            and settled.error == "too big, in each of 2 attempts (max_attempts = 2)"
        )
        assert bystander is not None and store.get(other.id).status == "running"  # another worker's job
    finally:
        engine.dispose()


@pytest.mark.processes
def test_a_bound_below_an_idle_workers_size_backs_off_and_says_why(
    tmp_path: Any, caplog: pytest.LogCaptureFixture
) -> None:
    """A bound under what an idle worker takes killed each new worker within seconds, holding no job, and
    restarted it at once (the kill counted as a job's fault): a new worker every 3 s, forever, with every
    job failing. Now such a kill backs off as a crash does, and the log says the setting is the cause.
    The "worker" here is a process that only takes 120 MiB and waits."""
    import logging
    import sys
    import time

    from service.jobs.migrations import prepare_database
    from service.runtime.supervisor import MIN_BACKOFF_S, Supervisor

    settings = Settings(data_dir=tmp_path, worker_memory_mb=50)
    prepare_database(settings)  # the kills are settled in its database (no job: nothing to settle)
    hog = [sys.executable, "-c", "import time; hold = b'x' * (120 * 2**20); time.sleep(120)"]
    supervisor = Supervisor(settings, 1, command=hog)
    slot = supervisor._slots[0]
    caplog.set_level(logging.WARNING, logger="service.runtime.supervisor")
    supervisor.start()
    try:
        deadline = time.monotonic() + 60
        while len(slot.history) < 4 and time.monotonic() < deadline:
            supervisor.poll()
            time.sleep(0.05)
        backoff = slot.backoff
    finally:
        supervisor.stop(2.0)
    assert len(slot.history) >= 4, slot.history  # killed and restarted three times
    assert backoff >= 4 * MIN_BACKOFF_S, backoff  # doubled at each kill, not reset to the minimum
    below = [r.getMessage() for r in caplog.records if "below an idle worker's size" in r.getMessage()]
    assert len(below) >= 3 and "memory bound of 50 MiB" in below[0], below


@pytest.mark.processes
def test_a_poll_while_a_memory_kill_is_settled_waits_for_its_verdict(tmp_path: Any) -> None:
    """The watchdog kills a worker, then asks the database whether it held a job; a poll of the supervisor
    in between took the kill for a job's fault and reset the back-off to the minimum (in CI: 0.5 s after the
    third of three idle kills, where 2 s was due). Here the database's answer is held back while the poll
    runs: the poll leaves the slot alone, and the verdict (no job, seconds old) doubles the back-off."""
    import sys
    import threading
    import time

    from service.runtime.supervisor import MIN_BACKOFF_S, Supervisor, resident_bytes

    settings = Settings(data_dir=tmp_path, worker_memory_mb=50)
    hog = [sys.executable, "-c", "import time; hold = b'x' * (120 * 2**20); time.sleep(120)"]
    supervisor = Supervisor(settings, 1, command=hog)
    slot = supervisor._slots[0]
    asked, answer = threading.Event(), threading.Event()

    def settle(pid: int, reason: str) -> list[str]:
        asked.set()
        assert answer.wait(30)
        return []  # it held no job

    supervisor._settle = settle  # type: ignore[method-assign]
    supervisor._spawn(slot)  # no watchdog thread: this test calls check_memory itself
    try:
        killed = slot.process
        assert killed is not None
        deadline = time.monotonic() + 30
        while (resident_bytes(killed.pid) or 0) <= 50 * 2**20 and time.monotonic() < deadline:
            time.sleep(0.05)
        watchdog = threading.Thread(target=supervisor.check_memory)
        watchdog.start()
        assert asked.wait(30)
        assert killed.poll() is not None  # killed, its fault not yet known
        supervisor.poll()
        assert slot.process is killed and slot.backoff == MIN_BACKOFF_S  # left alone
        answer.set()
        watchdog.join(30)
        supervisor.poll()
        assert slot.process is None and slot.backoff == 2 * MIN_BACKOFF_S  # backs off, as after a crash
        assert slot.history == [killed.pid]
    finally:
        answer.set()
        supervisor.stop(2.0)
