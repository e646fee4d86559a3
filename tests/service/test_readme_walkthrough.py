"""The README's walk-through runs as written: its shell blocks, in order, in one bash, against a live server.

Every ```sh block of the sections "A walk-through with curl" and then "Replanning" (which goes on from the
walk-through's job) is run by bash (``set -euo pipefail``) in a
scratch directory that has the repository's ``examples`` and ``.venv``, with ``API_URL`` pointing at a real
``serve()`` process (uvicorn and a worker process on SQLite). A ```text block right after a ```sh block is
what that block must print; ``...`` in it stands for anything.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.service.conftest import ServerFactory

SECTIONS = ("## A walk-through with curl", "## Replanning")
END_OF_STEP = "@@ end of step @@"


@dataclass
class Step:
    """One shell block of the walk-through and the output the README shows for it (None: not shown)."""

    command: str
    expected: str | None = None


def walkthrough(readme: str) -> list[Step]:
    """The walk-through's shell blocks, each with the text block that follows it."""
    steps: list[Step] = []
    for heading in SECTIONS:
        section = readme.split(heading + "\n", 1)[1].split("\n## ", 1)[0]
        for language, body in re.findall(r"^```(\w*)\n(.*?)^```$", section, re.M | re.S):
            if language == "sh":
                steps.append(Step(body))
            elif language == "text" and steps and steps[-1].expected is None:
                steps[-1].expected = body
    return steps


def matches(expected: str, actual: str) -> bool:
    """Whether ``actual`` is ``expected`` with each ``...`` standing for any text (ends' whitespace aside)."""
    pattern = ".*?".join(re.escape(part) for part in expected.strip().split("..."))
    return re.fullmatch(pattern, actual.strip(), re.S) is not None


STEPS = walkthrough((ROOT / "README.md").read_text(encoding="utf-8"))


def test_the_walkthrough_is_found_and_shows_outputs() -> None:
    assert len(STEPS) >= 6
    assert sum(step.expected is not None for step in STEPS) >= 6
    assert any("JOB_ID=$(" in step.command for step in STEPS)  # the job id is captured, not typed
    assert any("/replan" in step.command for step in STEPS)  # and the Replanning section's blocks follow


@pytest.mark.parametrize(
    ("expected", "actual", "ok"),
    [
        ("t=8: a\nt=3: b", "t=8: a\nt=3: b\n", True),
        ("t=9: a\nt=3: b", "t=8: a\nt=3: b", False),
        ('{"id": "...", "n": 1}', '{"id": "06868779-c04b", "n": 1}', True),
        ('{"id": "...", "n": 1}', '{"id": "06868779-c04b", "n": 2}', False),
        ("first\n...\nlast", "first\nmiddle\nmore\nlast", True),
    ],
)
def test_the_output_comparison(expected: str, actual: str, ok: bool) -> None:
    assert matches(expected, actual) is ok


@pytest.mark.processes
def test_the_walkthrough_runs_as_written(server_factory: ServerFactory, tmp_path: Path) -> None:
    server = server_factory(workers=1)
    scratch = tmp_path / "clone"
    scratch.mkdir()
    (scratch / "examples").symlink_to(ROOT / "examples")
    (scratch / ".venv").symlink_to(Path(sys.executable).parent.parent)
    script = "set -euo pipefail\n" + "".join(
        f"{step.command}\nprintf '\\n{END_OF_STEP}\\n'\n" for step in STEPS
    )
    # The project's interpreter (3.11) is python3, so the walk-through's Python runs on 3.11.
    env = {**os.environ, "API_URL": server.url, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    done = subprocess.run(
        ["bash", "-c", script], cwd=scratch, env=env, capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, f"stdout:\n{done.stdout}\nstderr:\n{done.stderr}"
    outputs = done.stdout.split(END_OF_STEP)[: len(STEPS)]
    assert len(outputs) == len(STEPS), done.stdout
    for step, output in zip(STEPS, outputs, strict=True):
        if step.expected is not None:
            assert matches(step.expected, output), (
                f"README shows\n{step.expected}\nfor\n{step.command}\nbut it printed\n{output}"
            )
