"""The README stays true where a test can tell: settings, commands, files and make targets it names."""

from __future__ import annotations

import base64
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from service.runtime.remote_cli import CLIENT_ENV
from service.settings import Settings
from tests.conftest import ROOT

README = (ROOT / "README.md").read_text()


@pytest.mark.parametrize("name", sorted(Settings.model_fields))
def test_every_setting_is_documented(name: str) -> None:
    assert f"`CATPLAN_{name.upper()}`" in README


TEST_VARIABLES = {"TEST_POSTGRES_URL", "SOAK_OFFSET"}
"""Variables the tests read (not the service): the README names them under "Running the tests"."""


def test_documented_variables_exist() -> None:
    named = set(re.findall(r"`CATPLAN_([A-Z_]+)`", README))
    client = {name.removeprefix("CATPLAN_") for name in CLIENT_ENV}
    assert named - TEST_VARIABLES - client <= {n.upper() for n in Settings.model_fields}


def test_skip_reasons_name_what_the_readme_explains(monkeypatch: pytest.MonkeyPatch) -> None:
    from tests.browser import conftest as browser
    from tests.service import conftest as service

    monkeypatch.delenv(service.POSTGRES_ENV, raising=False)
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception) as skipped:
        service.postgres_server_url()
    assert service.POSTGRES_ENV in str(skipped.value) and "README" in str(skipped.value)
    assert f"`{service.POSTGRES_ENV}`" in README and "## Running the tests" in README
    monkeypatch.setattr(browser, "CHROMIUM", Path("/nonexistent/chromium"))
    reason = browser.missing_browser()
    assert reason is not None and "tests/browser/install.sh" in reason and "README" in reason
    assert "sudo bash tests/browser/install.sh" in README
    # No skip names a folder outside the repository (written in two pieces so this line does not).
    outside = ".." + "/"
    for path in (ROOT / "tests").rglob("*.py"):
        for line in path.read_text(encoding="utf-8").splitlines():
            assert not ("skip" in line and outside in line), f"{path.relative_to(ROOT)}: {line.strip()}"


@pytest.mark.parametrize("name", CLIENT_ENV)
def test_the_remote_commands_variables_are_documented(name: str) -> None:
    assert f"`{name}`" in README


@pytest.mark.processes
@pytest.mark.parametrize(
    "command",
    [
        *("solve", "evaluate", "validate", "render", "serve", "worker", "openapi"),
        *("submit", "status", "watch", "plan", "cancel", "jobs", "replan"),
    ],
)
def test_documented_commands_exist(command: str) -> None:
    assert f"catplan {command}" in README
    catplan = Path(sys.executable).parent / "catplan"
    done = subprocess.run([str(catplan), command, "--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "usage: catplan " + command in done.stdout


def test_named_files_exist() -> None:
    paths = re.findall(
        r"`((?:planner|service|tests|bench|examples|docs)/[\w./-]+\.(?:py|md|json|png|sh))`", README
    )
    assert len(paths) >= 5, paths
    for path in paths:
        assert (ROOT / path).exists(), path
    for image in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", README):
        assert (ROOT / image).exists(), image


def test_make_targets_exist() -> None:
    makefile = (ROOT / "Makefile").read_text()
    for target in set(re.findall(r"`make (\w+)`", README)):
        assert re.search(rf"^{target}:", makefile, re.M), target


PYTHON_BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)


def test_the_webhook_verifier_accepts_what_the_service_signs_and_nothing_else() -> None:
    from service.jobs.webhooks import sign, signing_key

    (snippet,) = [block for block in PYTHON_BLOCKS if "def verified" in block]
    scope: dict[str, Any] = {}
    exec(compile(snippet, "README.md", "exec"), scope)
    secret = "whsec_" + base64.b64encode(b"a 24-byte test secret!!!").decode()
    body = b'{"id": "job-1", "status": "succeeded"}'
    headers = {"webhook-id": "msg_1", "webhook-timestamp": "1700000000"}
    signature = sign(signing_key(secret), "msg_1", 1700000000, body)
    assert scope["verified"](secret, {**headers, "webhook-signature": signature}, body)
    assert not scope["verified"](secret, {**headers, "webhook-signature": signature}, body + b" ")


@pytest.mark.processes
def test_the_python_example_runs_against_a_live_server(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from tests.service.conftest import start_server

    (example,) = [block for block in PYTHON_BLOCKS if "catplan_client" in block]
    assert len(example.strip().splitlines()) <= 12, "the README promises a short example"
    url = "http://127.0.0.1:8000"
    assert example.count(url) == 1
    server = start_server(tmp_path / "data", workers=1)
    try:
        monkeypatch.chdir(ROOT)
        exec(compile(example.replace(url, server.url), "README.md", "exec"), {})
    finally:
        server.stop()
    printed = capsys.readouterr().out.splitlines()
    assert printed[-1] == "optimal 140 ['aerial1', 'ground1', 'ground2']"
    assert printed[0].startswith("incumbent ")


TEAM_SECTION = README.split("## Team tasks\n", 1)[1].split("\n## ", 1)[0]
"""The README's "Team tasks" section (docs/design.md §10)."""


def test_the_team_tasks_example_is_the_shipped_file_and_its_tree_is_its_text() -> None:
    import json

    from planner.formula_json import formula_from_json
    from planner.syntax import parse

    problem, tree = (json.loads(block) for block in re.findall(r"```json\n(.*?)```", TEAM_SECTION, re.S))
    assert problem == json.loads((ROOT / "examples" / "bridge_inspection.json").read_text())
    (task,) = problem["team_tasks"]
    assert formula_from_json(tree, team=True) == parse(task["task"], team=True)
    assert "no wheeled agent may be on a bridge node until an agent with `inspect` has been on one" in (
        TEAM_SECTION.lower()
    )


@pytest.mark.processes
def test_the_team_tasks_command_prints_what_the_readme_shows() -> None:
    (command,) = re.findall(r"```sh\n(.*?)```", TEAM_SECTION, re.S)
    (shown,) = re.findall(r"```text\n(.*?)```", TEAM_SECTION, re.S)
    env = {"PATH": f"{Path(sys.executable).parent}:/usr/bin:/bin", "COLUMNS": "200"}
    done = subprocess.run(
        ["bash", "-c", command], capture_output=True, text=True, timeout=120, cwd=ROOT, env=env
    )
    assert done.returncode == 0, done.stderr
    printed = done.stdout.splitlines()
    expected = shown.splitlines()
    assert len(printed) == len(expected), printed
    for line, pattern in zip(printed, expected, strict=True):
        assert re.fullmatch(re.escape(pattern).replace(re.escape("..."), r"\d+"), line), (line, pattern)
