"""Keys across API processes (issue 16): a key revoked through one API process is refused by another one
on the same database within a second (keys are read from the database on every request), on SQLite."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.service.conftest import start_server, tiny_problem

TOKEN = "proc-token-51aa"


@pytest.mark.processes
def test_a_revoked_key_is_refused_by_a_second_api_process_within_a_second(tmp_path: Path) -> None:
    data = tmp_path / "data"
    first = start_server(data, workers=0, token=TOKEN, env={"CATPLAN_READY_REQUIRES_WORKERS": "false"})
    second = start_server(data, workers=0, token=TOKEN, env={"CATPLAN_READY_REQUIRES_WORKERS": "false"})
    try:
        with first.client() as admin_one, second.client(auth=False) as other:
            created = admin_one.post("/v1/keys", json={"name": "ci", "tenant": "a", "scope": "submit"})
            assert created.status_code == 201, created.text
            key, key_id = created.json()["key"], created.json()["id"]
            auth = {"Authorization": f"Bearer {key}"}
            job = other.post("/v1/jobs", json=tiny_problem(), headers=auth)
            assert job.status_code == 202, job.text  # the second process knows the key at once
            assert other.get("/v1/jobs", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
            assert admin_one.delete(f"/v1/keys/{key_id}").status_code == 200
            revoked_at = time.monotonic()
            while other.get("/v1/jobs", headers=auth).status_code != 401:
                assert time.monotonic() - revoked_at < 1.0, "the second process still accepts the key"
                time.sleep(0.02)
            assert time.monotonic() - revoked_at < 1.0
    finally:
        first.stop()
        second.stop()
