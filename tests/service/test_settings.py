"""Settings read from the environment, and handed to worker processes unchanged."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from sqlalchemy.engine import make_url

from service.settings import Settings, machine_cores


@pytest.fixture(autouse=True)
def clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in list(os.environ):
        if name.startswith("CATPLAN_") or name == "DATABASE_URL":
            monkeypatch.delenv(name)


def test_defaults(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    settings = Settings()
    assert settings.effective_database_url == f"sqlite:///{tmp_path}/data/catplan.db"
    assert settings.auth_token is None and settings.cors_origins == []
    assert settings.max_time_limit_s >= settings.default_time_limit_s
    assert settings.heartbeat_s < settings.lease_s
    assert settings.max_solver_threads is None  # no cap of the server's own; workers keep to their cores


def test_machine_cores_is_the_affinity_at_most_a_containers_quota(tmp_path: Path) -> None:
    """A worker's thread ceiling: a container limited to 1.5 CPUs of a bigger machine has 2, not the
    machine's count; no quota (or an unreadable one) leaves the affinity."""
    affinity = len(os.sched_getaffinity(0))
    assert machine_cores(tmp_path) == affinity  # no cgroup files
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert machine_cores(tmp_path) == affinity
    (tmp_path / "cpu.max").write_text("150000 100000\n")
    assert machine_cores(tmp_path) == min(affinity, 2)
    (tmp_path / "cpu.max").write_text("50000 100000\n")
    assert machine_cores(tmp_path) == 1
    (tmp_path / "cpu.max").write_text("garbage\n")
    assert machine_cores(tmp_path) == affinity
    (tmp_path / "cpu.max").unlink()
    (tmp_path / "cpu").mkdir()
    (tmp_path / "cpu" / "cpu.cfs_quota_us").write_text("100000\n")
    (tmp_path / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    assert machine_cores(tmp_path) == 1  # cgroup v1
    (tmp_path / "cpu" / "cpu.cfs_quota_us").write_text("-1\n")  # v1's "no quota"
    assert machine_cores(tmp_path) == affinity


def test_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CATPLAN_LEASE_S", "7.5")
    monkeypatch.setenv("CATPLAN_CORS_ORIGINS", "https://a.example, https://b.example")
    monkeypatch.setenv("DATABASE_URL", "postgresql://u:p@db/catplan")
    settings = Settings()
    assert settings.lease_s == 7.5
    assert settings.cors_origins == ["https://a.example", "https://b.example"]
    assert settings.effective_database_url == "postgresql+psycopg://u:p@db/catplan"
    monkeypatch.setenv("CATPLAN_CORS_ORIGINS", '["https://c.example"]')
    assert Settings().cors_origins == ["https://c.example"]


def test_catplan_database_url_wins_over_the_plain_one(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DATABASE_URL", "postgresql://plain/db")
    monkeypatch.setenv("CATPLAN_DATABASE_URL", "sqlite:////tmp/x.db")
    assert Settings().effective_database_url == "sqlite:////tmp/x.db"


def test_invalid_values_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CATPLAN_MAX_ATTEMPTS", "0")
    with pytest.raises(ValueError, match="max_attempts"):
        Settings()


@pytest.mark.parametrize(
    ("url", "accepted"),
    [
        ("sqlite:////tmp/x.db", True),
        ("sqlite+pysqlite:////tmp/x.db", True),
        ("postgresql://u@db/catplan", True),
        ("postgresql+psycopg://u@db/catplan", True),
        ("postgres://u@db/catplan", True),
        # SQLAlchemy knows no "postgres" dialect: only the bare scheme is rewritten to postgresql+psycopg.
        ("postgres+psycopg://u@db/catplan", False),
        ("mysql://u@db/catplan", False),
        ("db/catplan", False),
    ],
)
def test_only_urls_the_store_can_open_are_accepted(
    monkeypatch: pytest.MonkeyPatch, url: str, accepted: bool
) -> None:
    monkeypatch.setenv("CATPLAN_DATABASE_URL", url)
    if accepted:
        make_url(Settings().effective_database_url).get_dialect()
    else:
        with pytest.raises(ValueError, match="must be a sqlite:///PATH or postgresql://USER@HOST/DB URL"):
            Settings()


def test_to_env_round_trips(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    original = Settings(
        data_dir=tmp_path,
        lease_s=3,
        cors_origins=["https://a.example"],
        max_solver_threads=2,
        ready_requires_workers=False,
        auth_token="secret",
        webhook_secret="whsec_c2VjcmV0",
        webhook_allowed_hosts=["hooks.example", "*.fleet.example"],
    )
    env = original.to_env()
    assert "CATPLAN_AUTH_TOKEN" not in env and "CATPLAN_WEBHOOK_SECRET" not in env  # workers need neither
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    copy = Settings()
    secrets = {"auth_token", "webhook_secret", "database_url"}
    assert copy.model_dump(exclude=secrets) == original.model_dump(exclude=secrets)
    assert copy.effective_database_url == original.effective_database_url


def test_limits_reach_the_planner() -> None:
    limits = Settings(max_agents=3, max_nodes=50).limits
    assert limits.max_agents == 3 and limits.max_nodes == 50
