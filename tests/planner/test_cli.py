"""The ``catplan`` console script as a user runs it (docs/design.md §7): real processes, real exit codes.

Every command here runs ``.venv/bin/catplan`` (the installed ``service.runtime.cli:main``) in a subprocess,
so the entry point, argument parsing, exit codes (0 ok, 1 internal, 2 bad input, 3 no plan within the time
limit) and what lands on stdout versus stderr are tested exactly as a shell sees them. Only the small
case-study problems are solved, to keep this module fast.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from planner.instances import figure3_problem, team_problem
from tests.conftest import EXAMPLES, EXPECTED, FIXTURES, ROOT, fixture
from tests.planner.test_evaluator import FIGURE_4

CAT3 = FIXTURES / "case_study_3_agents_cat.json"


def catplan_path() -> Path:
    """The console script installed next to the running interpreter (the project's venv), else on PATH."""
    beside = Path(sys.executable).parent / "catplan"
    if beside.exists():
        return beside
    found = shutil.which("catplan")
    assert found is not None, "the catplan console script is not installed"
    return Path(found)


CATPLAN = catplan_path()


def catplan(
    *args: str | Path, stdin: str | None = None, timeout: float = 60.0
) -> subprocess.CompletedProcess[str]:
    # A wide terminal so rich does not wrap table cells; no colour codes in captured output anyway.
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run(
        [str(CATPLAN), *map(str, args)],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env=env,
        check=False,
    )


def assert_bad_input(result: subprocess.CompletedProcess[str], *fragments: str) -> None:
    """Exit 2, a plain error message naming each fragment on stderr, nothing on stdout, no traceback."""
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    assert "error:" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout
    assert result.stdout == ""
    for fragment in fragments:
        assert fragment in result.stderr, (fragment, result.stderr)


def write_json(path: Path, data: Any) -> Path:
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


# -- validate ---------------------------------------------------------------------------------------------


PROBLEM_FILES = sorted(EXAMPLES.glob("*.json")) + [FIXTURES / name for name in sorted(EXPECTED)]


def test_every_example_and_fixture_is_a_problem_file() -> None:
    assert len(PROBLEM_FILES) >= 8
    assert {p.name for p in FIXTURES.glob("*.json")} == {*EXPECTED, "case_study_expected.json"}


@pytest.mark.parametrize("path", PROBLEM_FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_validate_accepts_every_example_and_fixture(path: Path) -> None:
    result = catplan("validate", path)
    assert result.returncode == 0, result.stderr
    agents = len(json.loads(path.read_text())["agents"])
    assert result.stdout.startswith(f"ok: {agents} agents, ")
    assert "planning horizon 10" in result.stdout
    assert result.stderr == ""


def test_validate_reports_every_error_with_its_path(tmp_path: Path) -> None:
    problem = {
        "environment": {"grid": {"rows": 3, "cols": 3}, "labels": {"A": ["0,0", "9,9"]}},
        "agents": [
            {"id": "r0", "capabilities": [], "start": "5,5", "task": "F[0,3] <A>"},
            {"id": "r0", "capabilities": [], "start": "0,0", "task": "F[0,3] (<A> &"},
        ],
    }
    result = catplan("validate", write_json(tmp_path / "bad.json", problem))
    assert_bad_input(
        result,
        "4 problem errors",
        "environment.labels.A[1]: unknown node '9,9'",
        "agents[0].start: unknown node '5,5'",
        "agents[1].id: duplicate agent id 'r0'",
        "agents[1].task (position 13)",
    )


def test_validate_reports_errors_of_every_kind_and_the_warnings_together(tmp_path: Path) -> None:
    problem = {
        "environment": {"grid": {"rows": 3, "cols": 3}, "labels": {"A": ["0,0"]}},
        "agents": [
            {"id": "r0", "task": "F[0,3] <A>"},
            {"id": "r1", "start": "0,0", "task": "F[0,3] (<A> &"},
            {"id": "r2", "start": "7,7", "task": "F[0,3] <Nowhere>"},
        ],
        "options": {"time_limit": 5},
    }
    result = catplan("validate", write_json(tmp_path / "bad.json", problem))
    assert_bad_input(
        result,
        "4 problem errors",
        "agents[0].start: required field is missing",
        "agents[1].task (position 13)",
        "agents[2].start: unknown node '7,7'",
        "options.time_limit: unknown field 'time_limit': did you mean 'time_limit_s'?",
        "warning: agents[2].task: label 'Nowhere' is carried by no node",
    )
    assert "Value error" not in result.stderr


def test_validate_reports_a_missing_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.json"
    assert_bad_input(catplan("validate", missing), "cannot read problem", str(missing), "No such file")


def test_validate_reports_invalid_json(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{"environment": {"grid": ', encoding="utf-8")
    assert_bad_input(catplan("validate", path), "is not valid JSON", "line 1 column")


@pytest.mark.parametrize("document", ["[1, 2]", '"a problem"', "42", "null"])
def test_validate_reports_json_that_is_not_an_object(tmp_path: Path, document: str) -> None:
    path = tmp_path / "scalar.json"
    path.write_text(document, encoding="utf-8")
    assert_bad_input(catplan("validate", path), "must be a JSON object")


def test_validate_reads_stdin() -> None:
    result = catplan("validate", "-", stdin=CAT3.read_text())
    assert result.returncode == 0 and result.stdout.startswith("ok: 3 agents, 25 nodes")


def test_validate_counts_in_the_singular_where_there_is_one(tmp_path: Path) -> None:
    """It said "1 agents" and "1 warnings"."""
    path = tmp_path / "one.json"
    problem = {
        "environment": {"grid": {"rows": 1, "cols": 1}, "labels": {"Goal": ["0,0"]}},
        "agents": [{"id": "a", "start": "0,0", "task": "F[0,2] <Scenic>"}],
    }
    path.write_text(json.dumps(problem), encoding="utf-8")
    result = catplan("validate", path)
    assert result.returncode == 0, result.stderr
    assert result.stdout == "ok: 1 agent, 1 node, planning horizon 2, 1 warning\n"


# -- evaluate ---------------------------------------------------------------------------------------------


def figure_4_plan() -> dict[str, Any]:
    """The paper's Figure 4 story for the 3-agent case (tests/planner/test_evaluator.py), as plan JSON."""
    return {"agents": [{"id": agent, "trajectory": list(path)} for agent, path in FIGURE_4.items()]}


def test_evaluate_scores_the_figure_4_story(tmp_path: Path) -> None:
    result = catplan("evaluate", CAT3, write_json(tmp_path / "plan.json", figure_4_plan()))
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    scored = json.loads(result.stdout)
    assert scored["objective"] == 140
    assert scored["horizon"] == 10
    assert [(a["id"], a["satisfied"], a["motion_cost"]) for a in scored["agents"]] == [
        ("aerial1", True, 6),
        ("ground1", True, 2),
        ("ground2", True, 2),
    ]


def malformed(change: str) -> dict[str, Any]:
    plan = figure_4_plan()
    agents = plan["agents"]
    if change == "wrong start":
        agents[0]["trajectory"][0] = "2,3"
    elif change == "bad step":
        agents[1]["trajectory"][1] = "0,2"  # "2,2" to "0,2" is two rows at once
    elif change == "missing agent":
        del agents[2]
    elif change == "duplicate agent":
        agents[2]["id"] = "ground1"
    elif change == "short trajectory":
        agents[0]["trajectory"] = agents[0]["trajectory"][:5]
    elif change == "unknown agent":
        agents[0]["id"] = "drone9"
    elif change == "trajectory not a list":
        agents[0]["trajectory"] = "2,2"
    elif change == "no agents list":
        plan = {"agents": {"aerial1": []}}
    return plan


@pytest.mark.parametrize(
    ("change", "fragments"),
    [
        ("wrong start", ["agents[0].trajectory[0]", "starts at '2,3' but agent 'aerial1' starts at '2,2'"]),
        ("bad step", ["agents[1].trajectory[1]", "neither a stay nor along an edge"]),
        ("missing agent", ["no trajectory for agent 'ground2'"]),
        ("duplicate agent", ["agents[2].id", "'ground1' appears twice"]),
        ("short trajectory", ["agents[0].trajectory", "has 5 entries; expected T_p + 1 = 11"]),
        ("unknown agent", ["agents[0].id", "unknown agent id 'drone9'"]),
        ("trajectory not a list", ["agents[0].trajectory must be a list of node ids"]),
        ("no agents list", ["must be a JSON object with an 'agents' list"]),
    ],
)
def test_evaluate_rejects_a_malformed_plan(tmp_path: Path, change: str, fragments: list[str]) -> None:
    result = catplan("evaluate", CAT3, write_json(tmp_path / "plan.json", malformed(change)))
    assert_bad_input(result, *fragments)


# -- solve ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def solved_json() -> subprocess.CompletedProcess[str]:
    return catplan("solve", CAT3, "--json")


def test_solve_json_prints_only_the_plan(solved_json: subprocess.CompletedProcess[str]) -> None:
    assert solved_json.returncode == 0, solved_json.stderr
    assert solved_json.stderr == ""
    plan = json.loads(solved_json.stdout)  # the whole of stdout is one JSON document
    assert (plan["status"], plan["objective"], plan["bound"], plan["gap"]) == ("optimal", 140, 140.0, 0.0)
    assert (plan["encoding"], plan["horizon"], plan["collaboration"]) == ("cpsat", 10, True)
    assert [a["id"] for a in plan["agents"]] == ["aerial1", "ground1", "ground2"]
    assert all(len(a["trajectory"]) == 11 and a["trajectory"][0] == "2,2" for a in plan["agents"])
    assert plan["solver"]["backend"] == "CP-SAT"


def test_solve_json_then_evaluate_gives_the_same_scores(
    tmp_path: Path, solved_json: subprocess.CompletedProcess[str]
) -> None:
    plan = json.loads(solved_json.stdout)
    path = tmp_path / "plan.json"
    path.write_text(solved_json.stdout, encoding="utf-8")
    from_file = catplan("evaluate", CAT3, path)
    from_pipe = catplan("evaluate", CAT3, "-", stdin=solved_json.stdout)  # solve --json | evaluate PROBLEM -
    for result in (from_file, from_pipe):
        assert result.returncode == 0, result.stderr
        scored = json.loads(result.stdout)
        assert scored["objective"] == plan["objective"] == 140
        keys = ("id", "satisfied", "rho", "motion_cost", "performance", "assists")
        assert scored["agents"] == [{k: a[k] for k in keys} for a in plan["agents"]]


def table_rows(text: str, title: str) -> list[list[str]]:
    """The body rows of the rich table titled ``title``, as lists of stripped cells."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip() == title)
    rows = []
    for line in lines[start + 1 :]:
        if line.startswith("└"):
            break
        if line.startswith("│"):
            rows.append([cell.strip() for cell in line.strip().strip("│").split("│")])
    return rows


def test_solve_without_collaboration_prints_a_readable_report_and_writes_an_svg(tmp_path: Path) -> None:
    # The paper's baseline: 44 (two ground agents on Goal by dry paths, 3 moves each; aerial1 fails).
    svg = tmp_path / "plan.svg"
    result = catplan("solve", CAT3, "--no-collaboration", "--svg", svg)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    out = result.stdout
    assert re.search(r"status optimal, objective 44, bound 44\b.*\(collaboration off\)", out), out
    agents = table_rows(out, "Agents")
    assert [row[:2] for row in agents] == [["aerial1", "no"], ["ground1", "yes"], ["ground2", "yes"]]
    assert [int(row[2]) for row in agents] == [0, 3, 3]
    assert [int(row[3]) for row in agents] == [-50, 47, 47]
    assert all(row[4] == "" for row in agents)  # no assists without collaboration
    steps = table_rows(out, "Trajectories")
    assert [row[0] for row in steps] == [str(t) for t in range(11)]
    assert all(row[1] == "2,2" for row in steps)  # aerial1 stays: moving would only cost
    assert steps[0][1:] == ["2,2", "2,2", "2,2"]
    assert all(re.fullmatch(r"[0-4],[0-4]", node) for row in steps for node in row[1:])
    assert f"picture written to {svg}" in out
    picture = svg.read_text(encoding="utf-8")
    assert "<svg" in picture and picture.rstrip().endswith("</svg>")
    assert "aerial1" in picture


def test_paper_encoding_without_collaboration_gives_the_paper_s_44_too() -> None:
    result = catplan("solve", CAT3, "--encoding", "paper", "--no-collaboration", "--json")
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    plan = json.loads(result.stdout)
    assert (plan["status"], plan["objective"], plan["encoding"]) == ("optimal", 44, "paper")
    assert plan["collaboration"] is False
    assert plan["solver"]["backend"] == "SCIP"
    assert sum(a["satisfied"] for a in plan["agents"]) == 2


def test_solve_with_a_tiny_time_limit_on_a_large_instance(tmp_path: Path) -> None:
    # Documented outcome (cpsat as of this writing): the search gets CP-SAT's 0.01 s floor and finds nothing,
    # so the encoding returns its fallback incumbent (everyone stays at the start): exit 0, status
    # "feasible", bound null. Exit 3 (status "unknown", no agents) is the contract for an encoding with no
    # incumbent at all, as the paper encoding answers. Never anything else, in either output mode.
    problem = write_json(tmp_path / "big.json", figure3_problem(50, 0))
    result = catplan("solve", problem, "--time-limit", "0.001", "--json")
    assert "Traceback" not in result.stderr
    plan = json.loads(result.stdout)
    assert plan["solver"]["time_limit_s"] == 0.001
    if result.returncode == 3:
        assert (plan["status"], plan["objective"], plan["agents"]) == ("unknown", None, [])
    else:
        assert result.returncode == 0, result.stderr
        assert plan["status"] in ("feasible", "optimal") and plan["objective"] is not None
    readable = catplan("solve", problem, "--time-limit", "0.001")
    assert readable.returncode in (0, 3)
    if readable.returncode == 3:
        assert "status unknown: no plan within the time limit" in readable.stdout


@pytest.mark.parametrize("json_flag", [True, False], ids=["json", "readable"])
def test_solve_exits_3_when_the_time_limit_leaves_no_plan(json_flag: bool) -> None:
    # The paper encoding needs ~0.2 s to build the 3-agent MIP, leaving SCIP its 0.01 s floor: no incumbent
    # (measured every time), so exit 3. Should SCIP ever find one that fast, exit 0 with a feasible plan.
    args: list[str | Path] = ["solve", CAT3, "--encoding", "paper", "--time-limit", "0.001"]
    if json_flag:
        args.append("--json")
    result = catplan(*args)
    assert result.returncode in (0, 3), result.stderr
    assert "Traceback" not in result.stderr
    if json_flag:
        plan = json.loads(result.stdout)
        if result.returncode == 3:
            assert (plan["status"], plan["objective"], plan["agents"]) == ("unknown", None, [])
        else:
            assert plan["status"] in ("feasible", "optimal") and plan["objective"] is not None
    elif result.returncode == 3:
        assert result.stdout.startswith("status unknown: no plan within the time limit")


def test_render_draws_a_given_plan(tmp_path: Path) -> None:
    svg = tmp_path / "story.svg"
    result = catplan("render", CAT3, write_json(tmp_path / "plan.json", figure_4_plan()), "-o", svg)
    assert result.returncode == 0, result.stderr
    assert "<svg" in svg.read_text(encoding="utf-8")


# -- help and usage errors -----------------------------------------------------------------------------------


COMMANDS = ["validate", "evaluate", "solve", "replan", "render", "serve", "worker", "openapi"]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_s_help_shows_an_example(command: str) -> None:
    result = catplan(command, "--help")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"usage: catplan {command}")
    assert "example" in result.stdout.lower()
    assert f"catplan {command}" in result.stdout.split("example", 1)[1]


def test_top_level_help_lists_every_command_and_the_exit_codes() -> None:
    result = catplan("--help")
    assert result.returncode == 0
    for command in COMMANDS:
        assert command in result.stdout
    assert "exit codes: 0 ok, 1 internal error, 2 bad input, 3 no plan" in result.stdout
    # replan's line names both of its forms (a job on a server, a problem and its plan file), not only the
    # planner's local one that the service's parser replaces.
    (replan,) = [
        line.split(None, 1)[1] for line in result.stdout.splitlines() if line.split()[:1] == ["replan"]
    ]
    assert "a job on a server (JOB_ID)" in replan and "a problem and its plan file" in replan


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["frobnicate"], "invalid choice: 'frobnicate'"),
        ([], "the following arguments are required: COMMAND"),
        (["solve", str(CAT3), "--bogus"], "unrecognized arguments: --bogus"),
        (["solve", str(CAT3), "--encoding", "gurobi"], "invalid choice: 'gurobi'"),
        (["solve", str(CAT3), "--time-limit", "soon"], "invalid float value: 'soon'"),
        (["evaluate", str(CAT3)], "the following arguments are required: plan"),
    ],
)
def test_usage_errors_exit_2_with_the_usage_line(args: list[str], fragment: str) -> None:
    result = catplan(*args)
    assert_bad_input(result, "usage: catplan", fragment)


def test_a_problem_error_in_solve_is_bad_input(tmp_path: Path) -> None:
    data = fixture(CAT3.name)
    data["options"]["M"] = 5  # T_p = 10: M must exceed it
    assert_bad_input(catplan("solve", write_json(tmp_path / "m.json", data)), "options.M", "M = 5")


# -- replan (docs/design.md §9) ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    result = catplan("solve", CAT3, "--json")
    assert result.returncode == 0, result.stderr
    path = tmp_path_factory.mktemp("replan") / "plan.json"
    path.write_text(result.stdout, encoding="utf-8")
    return path


def test_replan_along_the_plan_prints_the_new_plan_with_the_executed_prefix(plan_file: Path) -> None:
    parent = json.loads(plan_file.read_text())
    result = catplan("replan", CAT3, plan_file, "--time", "4", "--json")
    assert result.returncode == 0, result.stderr
    plan = json.loads(result.stdout)
    assert plan["executed_until"] == 4 and plan["objective"] == parent["objective"]
    for old, new in zip(parent["agents"], plan["agents"], strict=True):
        assert new["trajectory"][:5] == old["trajectory"][:5]
    scored = catplan("evaluate", CAT3, write_json(plan_file.parent / "new.json", plan))
    assert json.loads(scored.stdout)["objective"] == plan["objective"]


def test_replan_with_an_observation_and_a_departure(plan_file: Path, tmp_path: Path) -> None:
    parent = json.loads(plan_file.read_text())
    stayed = {a["id"]: a["trajectory"][0] for a in parent["agents"] if a["id"] == "ground1"}
    observed = write_json(tmp_path / "seen.json", {"positions": stayed})
    result = catplan("replan", CAT3, plan_file, "--time", "1", "--observed", observed, "--depart", "ground2")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("replanned at time 1")
    assert re.search(r"ground2 +│ no ", result.stdout), result.stdout
    as_json = json.loads(
        catplan(
            "replan", CAT3, plan_file, "--time", "1", "--observed", observed, "--depart", "ground2", "--json"
        ).stdout
    )
    ground1 = next(a for a in as_json["agents"] if a["id"] == "ground1")
    assert ground1["trajectory"][:2] == [stayed["ground1"]] * 2


def test_replan_warns_at_the_observations_paths(plan_file: Path, tmp_path: Path) -> None:
    """A joined agent's task naming a label no node carries was warned of at ``agents[3].task``."""
    joined = {"id": "g3", "start": "0,0", "task": "F[0,10] <Gaol>"}
    observed = write_json(tmp_path / "seen.json", {"joined": [joined]})
    result = catplan("replan", CAT3, plan_file, "--time", "4", "--observed", observed)
    assert result.returncode == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 1 and warnings[0].startswith("warning: observation.joined[0].task: "), warnings


def test_replan_refuses_a_history_short_of_the_time(plan_file: Path, tmp_path: Path) -> None:
    """A 3-node history with ``--time 4`` was taken as given: the plan said ``executed_until: 2`` while the
    CLI printed "times 0..4 are the executed history"."""
    observed = write_json(tmp_path / "seen.json", {"history": {"ground1": ["2,2", "2,2", "2,2"]}})
    result = catplan("replan", CAT3, plan_file, "--time", "4", "--observed", observed)
    assert_bad_input(result, "observation.history.ground1: 3 nodes cover times 0..2")


def test_a_chain_of_local_replans_reads_the_replanned_problem(plan_file: Path, tmp_path: Path) -> None:
    """The local form printed the new plan only, so a second replan read the original problem with the new
    plan: ground2, departed at 4, was back in the team at 7 and satisfied (objective 140 instead of 40).
    ``--problem-out`` writes the problem the new plan solves; the original one is refused with that plan."""
    first = tmp_path / "first.json"
    replanned = catplan(
        "replan", CAT3, plan_file, "--time", "4", "--depart", "ground2", "--json", "--problem-out", first
    )
    assert replanned.returncode == 0, replanned.stderr
    plan_4 = write_json(tmp_path / "plan4.json", json.loads(replanned.stdout))
    problem_4 = json.loads(first.read_text())
    ground2 = next(a for a in problem_4["agents"] if a["id"] == "ground2")
    assert ground2["departs"] == 4 and len(ground2["history"]) == 5
    again = catplan("replan", first, plan_4, "--time", "7", "--json")
    assert again.returncode == 0, again.stderr
    plan_7 = json.loads(again.stdout)
    assert plan_7["executed_until"] == 7
    assert {a["id"]: a["satisfied"] for a in plan_7["agents"]}["ground2"] is False
    scored = catplan("evaluate", first, write_json(tmp_path / "plan7.json", plan_7))  # still a plan of it
    assert scored.returncode == 0 and json.loads(scored.stdout)["objective"] == plan_7["objective"]
    assert_bad_input(
        catplan("replan", CAT3, plan_4, "--time", "7"), "plan.executed_until", "--problem-out FILE"
    )
    assert_bad_input(  # an output it cannot write is refused before the solve
        catplan("replan", CAT3, plan_file, "--time", "4", "--problem-out", tmp_path / "no" / "p.json"),
        "cannot write problem",
    )


@pytest.mark.parametrize(
    ("extra", "observation", "fragments"),
    [
        (["--time", "11"], None, ["observation.time", "after the horizon"]),
        (
            ["--time", "2", "--depart", "nobody"],
            None,
            ["observation.departed[0]", "unknown agent id 'nobody'"],
        ),
        (  # --depart repeats and adds up, as in the remote form
            ["--time", "2", "--depart", "ground2", "--depart", "nobody"],
            None,
            ["observation.departed[1]", "unknown agent id 'nobody'"],
        ),
        (
            ["--time", "2"],
            {"positions": {"ground1": "4,4"}},
            ["observation.positions.ground1", "neither a stay"],
        ),
        (["--time", "2"], {"time": 3}, ["is for time 3, not --time 2"]),
        (["--time", "2"], {"seen": {}}, ["observation.seen", "unknown field 'seen'"]),
        (["--time", "2"], [], ["must be a JSON object"]),
    ],
)
def test_replan_rejects_a_bad_observation(
    plan_file: Path, tmp_path: Path, extra: list[str], observation: Any, fragments: list[str]
) -> None:
    observed: list[str | Path] = []
    if observation is not None:
        observed = ["--observed", write_json(tmp_path / "seen.json", observation)]
    assert_bad_input(catplan("replan", CAT3, plan_file, *extra, *observed), *fragments)


def test_replan_rejects_a_plan_that_is_not_one(plan_file: Path, tmp_path: Path) -> None:
    plan = json.loads(plan_file.read_text())
    del plan["status"]
    broken = write_json(tmp_path / "broken.json", plan)
    assert_bad_input(
        catplan("replan", CAT3, broken, "--time", "1"), "plan.status", "required field is missing"
    )
    other = fixture(CAT3.name)
    other["agents"][0]["start"] = "0,0"
    assert_bad_input(
        catplan("replan", write_json(tmp_path / "other.json", other), plan_file, "--time", "1"),
        "plan.agents[0].trajectory[0]",
    )
    assert_bad_input(catplan("replan", CAT3, plan_file), "the following arguments are required: --time")


# -- bad input the decoder or the options let through before ---------------------------------------------


def test_json_nested_too_deeply_for_the_decoder_is_bad_input(tmp_path: Path) -> None:
    """Python's JSON decoder recurses per level: 100,000 nested arrays raised a RecursionError (exit 1)."""
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000, encoding="utf-8")
    assert_bad_input(catplan("validate", path), "is not valid JSON here", "nest too deeply")


def surrogate_problem() -> str:
    """The case study with a label named by an escaped lone surrogate (legal JSON text, no legal UTF-8)."""
    data = json.loads(CAT3.read_text(encoding="utf-8"))
    data["environment"]["labels"]["SURROGATE"] = ["0,0"]
    return json.dumps(data).replace("SURROGATE", "\\ud800")


def test_a_lone_surrogate_escape_is_bad_input(tmp_path: Path) -> None:
    path = tmp_path / "surrogate.json"
    path.write_text(surrogate_problem(), encoding="utf-8")
    assert_bad_input(catplan("validate", path), "unpaired UTF-16 surrogate escape", "'\\ud800'")
    assert_bad_input(catplan("validate", "-", stdin=surrogate_problem()), "problem '-'", "surrogate")


def test_a_repeated_key_is_bad_input_naming_where(tmp_path: Path) -> None:
    """The case study with agent 0's task written twice: json.loads keeps the second silently; the CLI stops
    naming the key (the problem file, and a plan file given to evaluate)."""
    text = CAT3.read_text(encoding="utf-8")
    first = json.loads(text)["agents"][0]["task"]
    doubled = text.replace('"task":', f'"task": {json.dumps(first)}, "task":', 1)
    path = tmp_path / "doubled.json"
    path.write_text(doubled, encoding="utf-8")
    said = "agents[0].task: the key 'task' occurs 2 times in one object"
    assert_bad_input(catplan("validate", path), f"problem {str(path)!r} repeats a key: ", said)
    assert_bad_input(catplan("solve", "-", stdin=doubled), "problem '-' repeats a key", said)
    plan = json.dumps(figure_4_plan())
    plan_path = tmp_path / "plan.json"
    repeated = plan.replace('"trajectory":', '"trajectory": [], "trajectory":', 1)
    plan_path.write_text(repeated, encoding="utf-8")
    said = "agents[0].trajectory: the key 'trajectory' occurs 2 times"
    assert_bad_input(catplan("evaluate", CAT3, plan_path), "repeats a key", said)


@pytest.mark.parametrize(
    ("flags", "fragments"),
    [
        (["--time-limit", "0"], ["--time-limit: Input should be greater than 0"]),
        (["--time-limit", "nan"], ["--time-limit: Input should be a finite number"]),
        (["--time-limit", "100000", "--workers", "65"], ["--time-limit: ", "--workers: ", "64"]),
        (["--workers", "0"], ["--workers: Input should be greater than or equal to 1"]),
    ],
)
def test_solve_names_the_flag_of_a_bad_option(flags: list[str], fragments: list[str]) -> None:
    assert_bad_input(catplan("solve", CAT3, *flags), *fragments)


def test_replan_names_the_flag_of_a_bad_time_limit(plan_file: Path) -> None:
    assert_bad_input(
        catplan("replan", CAT3, plan_file, "--time", "2", "--time-limit", "-1"), "--time-limit: "
    )


def test_an_m_or_a_weight_above_the_limit_is_bad_input(tmp_path: Path) -> None:
    data = json.loads(CAT3.read_text(encoding="utf-8"))
    data["options"] = {**data.get("options", {}), "M": 1_000_001}
    data["team_tasks"] = [{"id": "t", "task": "F[0,3] count(carry @ Goal) >= 1", "weight": 10**17}]
    assert_bad_input(
        catplan("validate", write_json(tmp_path / "heavy.json", data)),
        "options.M: Input should be less than or equal to 1000000",
        "team_tasks[0].weight: Input should be less than or equal to 1000000",
    )


@pytest.mark.parametrize("where", ["missing-directory", "directory"])
def test_solve_refuses_a_picture_path_it_cannot_write_before_solving(tmp_path: Path, where: str) -> None:
    target = tmp_path / "nowhere" / "plan.svg" if where == "missing-directory" else tmp_path
    result = catplan("solve", CAT3, "--svg", target)
    assert_bad_input(result, "cannot write picture", str(target))


def test_solve_prints_the_plan_even_when_the_picture_cannot_be_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The path passes the check before the solve and is taken away after it (here, while the picture is
    drawn; in the command's own process, so that the moment is certain): the plan is printed all the same."""
    import planner.render
    from planner.cli import main

    target = tmp_path / "gone" / "plan.svg"
    target.parent.mkdir()
    draw = planner.render.render_svg

    def draw_then_remove(*args: Any, **kwargs: Any) -> str:
        target.parent.rmdir()
        return draw(*args, **kwargs)

    monkeypatch.setattr(planner.render, "render_svg", draw_then_remove)
    code = main(["solve", str(CAT3), "--json", "--svg", str(target), "--time-limit", "5"])
    out, err = capsys.readouterr()
    assert code == 2, err
    assert json.loads(out)["objective"] is not None
    assert "cannot write picture" in err and str(target) in err


def test_render_refuses_an_output_it_cannot_write(tmp_path: Path) -> None:
    plan = write_json(tmp_path / "plan.json", figure_4_plan())
    assert_bad_input(catplan("render", CAT3, plan, "-o", tmp_path), "cannot write picture", "is a directory")
    missing = tmp_path / "no" / "story.svg"
    assert_bad_input(catplan("render", CAT3, plan, "-o", missing), "cannot write picture", "no directory")


@pytest.mark.parametrize("time", ["3", True, 2.0, None])
def test_replan_refuses_an_observation_time_that_is_not_an_integer(
    plan_file: Path, tmp_path: Path, time: Any
) -> None:
    observed = write_json(tmp_path / "seen.json", {"time": time})
    result = catplan("replan", CAT3, plan_file, "--time", "2", "--observed", observed)
    assert_bad_input(result, "'time' must be an integer")


def no_plan_in_time(tmp_path: Path) -> Path:
    """A problem whose model cannot be built in 0.01 s, so that such a limit leaves no plan (exit 3): a
    10-agent team. The case study's model was built in 0.015-0.017 s here (2026-12-25), within the build's
    0.009 s on a fast hour of a CI-like run, which then answered with a plan (exit 0)."""
    return write_json(tmp_path / "team10.json", team_problem(10, 20, 20, seed=0))


@pytest.mark.parametrize(("extra", "code"), [([], 0), (["--time-limit", "0.01"], 3)])
def test_a_reader_that_goes_away_leaves_the_solve_s_own_exit_code(
    tmp_path: Path, extra: list[str], code: int
) -> None:
    """`catplan solve P | head -1`: rich's console exited 1 at the broken pipe, an error that is not ours;
    the command ends as it would have (0 with a plan, 3 without), with nothing on stderr."""
    problem = CAT3 if code == 0 else no_plan_in_time(tmp_path)
    with subprocess.Popen(
        [CATPLAN, "solve", str(problem), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    ) as process:
        assert process.stdout is not None and process.stderr is not None
        process.stdout.close()  # gone before the report is written
        stderr = process.stderr.read().decode()
        assert process.wait(timeout=120) == code, stderr
    assert "Traceback" not in stderr and "error" not in stderr, stderr


def test_the_summary_line_is_one_line_when_piped() -> None:
    done = subprocess.run(
        [CATPLAN, "solve", str(CAT3)], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    first = done.stdout.splitlines()[0]
    assert re.fullmatch(
        r"status optimal, objective 140, bound 140, gap 0\.00%, horizon 10, cpsat in [\d.]+ s", first
    )


@pytest.mark.parametrize("command", ["evaluate", "render"])
def test_a_plan_without_trajectories_is_refused_saying_so(tmp_path: Path, command: str) -> None:
    """A solve's `unknown` plan (no trajectories) was refused with "no trajectory for agent 'aerial1'"."""
    plan = tmp_path / "unknown.json"
    problem = no_plan_in_time(tmp_path)
    solved = catplan("solve", problem, "--time-limit", "0.01", "--json")
    assert solved.returncode == 3, solved.stderr
    plan.write_text(solved.stdout, encoding="utf-8")
    assert json.loads(solved.stdout)["status"] == "unknown"
    extra = ["-o", str(tmp_path / "out.svg")] if command == "render" else []
    assert_bad_input(catplan(command, problem, plan, *extra), "has status unknown: it has no trajectories")
