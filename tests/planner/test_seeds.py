"""The seed ranges of the checks on random instances, and the soak that moves them (seeds.py beside this)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.planner.seeds import OFFSET_VARIABLE, over_seeds, seeds, soak_offset

ROOT = Path(__file__).resolve().parents[2]

SOAKED_MODULES = {
    "test_cpsat.py",
    "test_cross_encoding.py",
    "test_paper_encoding.py",
    "test_replan_brute_force.py",
    "test_replan_encodings.py",
    "test_team_encodings.py",
    "test_team_replan_encodings.py",
    "test_team_scale.py",
}
"""The modules whose brute-force (or cross-encoding) checks move under a soak."""


@pytest.mark.parametrize(("raw", "offset"), [("", 0), ("  ", 0), ("0", 0), ("1000", 1000), (" 37 ", 37)])
def test_the_offset_is_read_from_the_environment(raw: str, offset: int) -> None:
    assert soak_offset({OFFSET_VARIABLE: raw}) == offset


def test_no_offset_when_the_variable_is_unset() -> None:
    assert soak_offset({}) == 0


@pytest.mark.parametrize("raw", ["abc", "-3", "1.5", "1e3", "10 20"])
def test_an_offset_that_is_not_a_whole_number_of_at_least_0_is_refused(raw: str) -> None:
    message = f"CATPLAN_SOAK_OFFSET must be a whole number of at least 0, not '{raw}'"
    with pytest.raises(ValueError, match=re.escape(message)):
        soak_offset({OFFSET_VARIABLE: raw})


def test_the_ranges_are_the_fixed_ones_without_a_soak(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(OFFSET_VARIABLE, raising=False)
    assert seeds(30) == range(30)
    assert seeds(100, start=1000) == range(1000, 1100)


def test_a_soak_moves_every_range_by_its_offset(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(OFFSET_VARIABLE, "2000")
    assert seeds(30) == range(2000, 2030)
    assert seeds(12, start=500) == range(2500, 2512)
    assert seeds(24)[::2] == range(2000, 2024, 2)


@pytest.mark.parametrize("count", [0, -1])
def test_an_empty_range_is_refused(count: int) -> None:
    with pytest.raises(ValueError, match=f"a seed range needs at least one seed, not {count}"):
        seeds(count)


def test_over_seeds_parametrises_by_seed_and_marks_soak() -> None:
    def check(seed: int) -> None:
        del seed

    decorated = over_seeds(range(3, 6))(check)
    marks = {mark.name: mark for mark in decorated.pytestmark}  # type: ignore[attr-defined]
    assert set(marks) == {"parametrize", "soak"}
    assert marks["parametrize"].args == ("seed", [3, 4, 5])


def collect_soak(offset: str) -> subprocess.CompletedProcess[str]:
    """``pytest --collect-only -m soak`` of tests/planner in a process of its own, with the offset given."""
    environment = {**os.environ, OFFSET_VARIABLE: offset}
    command = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", "soak", "-p", "no:cacheprovider"]
    return subprocess.run(
        [*command, "tests/planner"], cwd=ROOT, env=environment, capture_output=True, text=True, timeout=300
    )


@pytest.mark.processes
def test_a_soak_collects_the_checks_on_moved_seeds_only() -> None:
    """Every check marked soak, in each module that has them, runs on seeds from the offset on; with the
    usual ranges (the longest is 48 seeds), none below it."""
    done = collect_soak("7000")
    assert done.returncode == 0, done.stdout + done.stderr
    ids = [line for line in done.stdout.splitlines() if "::" in line]
    assert len(ids) > 500
    assert {Path(line.split("::")[0]).name for line in ids} == SOAKED_MODULES
    for line in ids:
        parameters = re.search(r"\[(.*)\]$", line)
        assert parameters is not None, line
        seed = int(re.findall(r"\d+", parameters.group(1))[-1])
        assert 7000 <= seed < 7048, line


@pytest.mark.processes
def test_a_soak_with_a_bad_offset_stops_at_collection() -> None:
    done = collect_soak("soon")
    assert done.returncode != 0
    assert "CATPLAN_SOAK_OFFSET must be a whole number of at least 0, not 'soon'" in done.stdout + done.stderr
