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


@pytest.fixture
def eight_cores(monkeypatch: pytest.MonkeyPatch) -> int:
    """This process's affinity, as the OS would give it on an 8-core machine (any OS, any machine)."""
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)), raising=False)
    return 8


def test_machine_cores_is_the_affinity_at_most_a_containers_quota(tmp_path: Path, eight_cores: int) -> None:
    """A worker's thread ceiling: a container limited to 1.5 CPUs of a bigger machine has 2, not the
    machine's count; no quota (or an unreadable one) leaves the affinity."""
    affinity = eight_cores
    own = tmp_path / "self-cgroup"
    own.write_text("0::/\n")  # a container with its own cgroup namespace: its cgroup is the root
    root = tmp_path / "fs"
    root.mkdir()
    assert machine_cores(root, own) == affinity  # no cgroup files
    (root / "cpu.max").write_text("max 100000\n")
    assert machine_cores(root, own) == affinity
    (root / "cpu.max").write_text("150000 100000\n")
    assert machine_cores(root, own) == 2
    (root / "cpu.max").write_text("50000 100000\n")
    assert machine_cores(root, own) == 1
    for garbage in ("garbage\n", "100000 0\n", "100000\n", ""):
        (root / "cpu.max").write_text(garbage)
        assert machine_cores(root, own) == affinity, garbage
    (root / "cpu.max").unlink()
    (root / "cpu").mkdir()
    (root / "cpu" / "cpu.cfs_quota_us").write_text("100000\n")
    (root / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    assert machine_cores(root, own) == 1  # cgroup v1
    (root / "cpu" / "cpu.cfs_quota_us").write_text("-1\n")  # v1's "no quota"
    assert machine_cores(root, own) == affinity
    assert machine_cores(root, tmp_path / "absent") == affinity  # no /proc/self/cgroup: the mount's root


def test_machine_cores_reads_the_quota_of_the_process_s_own_cgroup_and_those_above(
    tmp_path: Path, eight_cores: int
) -> None:
    """A systemd unit's ``CPUQuota=`` is on its own cgroup, below the mount's root (only the root was read, so
    a worker of a unit held to one CPU ran the machine's count of threads); a quota above it binds too, and a
    level the process cannot see (a container's view of the host's paths) is passed over."""
    own = tmp_path / "self-cgroup"
    root = tmp_path / "fs"
    unit = root / "system.slice" / "catplan.service"
    unit.mkdir(parents=True)
    own.write_text("0::/system.slice/catplan.service\n")
    (root / "cpu.max").write_text("max 100000\n")
    (unit / "cpu.max").write_text("100000 100000\n")
    assert machine_cores(root, own) == 1
    (unit / "cpu.max").write_text("300000 100000\n")
    assert machine_cores(root, own) == 3
    assert machine_cores(root, tmp_path / "absent") == eight_cores  # the unit's cgroup unknown
    (root / "system.slice" / "cpu.max").write_text("100000 100000\n")
    assert machine_cores(root, own) == 1  # the slice's quota binds its units
    own.write_text("0::/docker/0123abcd\n")  # not under this mount: its root's quota stands
    (root / "cpu.max").write_text("100000 100000\n")
    assert machine_cores(root, own) == 1
    # cgroup v1: the cpu controller's own line names the path under its mount.
    v1 = tmp_path / "v1"
    (v1 / "cpu" / "user.slice").mkdir(parents=True)
    (v1 / "cpu" / "user.slice" / "cpu.cfs_quota_us").write_text("50000\n")
    (v1 / "cpu" / "user.slice" / "cpu.cfs_period_us").write_text("100000\n")
    own.write_text("4:memory:/other\n2:cpu,cpuacct:/user.slice\n0::/\n")
    assert machine_cores(v1, own) == 1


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
