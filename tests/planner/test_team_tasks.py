"""Team tasks and required tasks (docs/design.md §10): syntax, validation and the reference evaluator.

Every expected value is worked by hand in the comment beside it. The bridge world (undirected graph)::

    west -- bridge -- east          Bridge: {bridge}, Goal: {east}, Pad: {pad}
              |
    pad  --  air

    rover {wheels} at west:  F[0,8] <Goal>
    drone {inspect} at pad:  F[6,8] <Pad>
    team task "inspect-first": count(wheels @ Bridge) <= 0 U[0,8] count(inspect @ Bridge) >= 1

T_p = 8 (every task reads up to time 8), M = 50, trajectories have 9 nodes.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from planner.cli import build_parser, run
from planner.errors import FormulaSyntaxError, ProblemError
from planner.evaluator import evaluate
from planner.formula import AgentAt, And, Count
from planner.formula_json import formula_from_json, formula_to_json
from planner.plan import TeamTaskResult, Witness
from planner.problem import Problem, load_problem
from planner.syntax import parse, to_text

INSPECT_FIRST = "count(wheels @ Bridge) <= 0 U[0,8] count(inspect @ Bridge) >= 1"


def bridge_spec(**team_task: Any) -> dict[str, Any]:
    return {
        "environment": {
            "graph": {
                "nodes": ["west", "bridge", "east", "pad", "air"],
                "edges": [["west", "bridge"], ["bridge", "east"], ["pad", "air"], ["air", "bridge"]],
                "undirected": True,
            },
            "labels": {"Bridge": ["bridge"], "Goal": ["east"], "Pad": ["pad"]},
        },
        "agents": [
            {"id": "rover", "capabilities": ["wheels"], "start": "west", "task": "F[0,8] <Goal>"},
            {"id": "drone", "capabilities": ["inspect"], "start": "pad", "task": "F[6,8] <Pad>"},
        ],
        "team_tasks": [{"id": "inspect-first", "task": INSPECT_FIRST, **team_task}],
    }


def bridge(**team_task: Any) -> Problem:
    return load_problem(bridge_spec(**team_task))


def hold(path: Sequence[str], length: int = 9) -> list[str]:
    return [*path, *[path[-1]] * (length - len(path))]


DRONE_INSPECTS = ["pad", "air", "bridge", "air", "pad", "pad", "pad", "pad", "pad"]  # 4 moves, Pad at 4..8


# -- syntax ----------------------------------------------------------------------------------------------


def test_team_atoms_parse_and_print_back() -> None:
    formula = parse(INSPECT_FIRST + ' & G[0,2] agent(drone @ !Water) & count(c @ "Village 1") ≥ 2', team=True)
    assert parse(to_text(formula), team=True) == formula
    assert to_text(formula) == (
        "count(wheels @ Bridge) <= 0 U[0,8] count(inspect @ Bridge) >= 1 & G[0,2] agent(drone @ !Water) "
        '& count(c @ "Village 1") >= 2'
    )
    assert formula_from_json(formula_to_json(formula), team=True) == formula


def test_the_json_tree_form_reads_the_same_team_task() -> None:
    tree = {
        "op": "until",
        "interval": [0, 8],
        "args": [
            {"op": "count", "capability": "wheels", "label": "Bridge", "at_most": 0},
            {"op": "count", "capability": "inspect", "label": "Bridge", "at_least": 1},
        ],
    }
    assert formula_from_json(tree, team=True) == parse(INSPECT_FIRST, team=True)


@pytest.mark.parametrize(
    ("text", "team", "position", "message"),
    [
        ("F[0,2] <Goal>", True, 7, "a CAT <...> is judged for one agent"),
        ("F[0,2] count(a @ B) >= 1", False, 7, "count(...) counts the team"),
        ("agent(r @ B)", False, 0, "agent(...) counts the team"),
        ("count(a @ B) > 1", True, 13, "expected '>=' or '<='"),
        ("count(a B) >= 1", True, 8, "expected '@'"),
        ("count(a @ B) >= x", True, 16, "expected a non-negative integer"),
    ],
)
def test_team_syntax_errors_are_positioned(text: str, team: bool, position: int, message: str) -> None:
    with pytest.raises(FormulaSyntaxError) as caught:
        parse(text, team=team)
    assert caught.value.position == position
    assert message in caught.value.message


def test_count_and_agent_stay_names_inside_a_cat() -> None:
    assert to_text(parse("<count> & <agent, {count,1}>")) == "<count> & <agent, {count,1}>"


# -- validation ------------------------------------------------------------------------------------------


def test_a_problem_reads_its_team_tasks_and_required_flags() -> None:
    spec = bridge_spec(weight=7, required=True)
    spec["agents"][0]["required"] = True
    problem = load_problem(spec)
    (task,) = problem.team_tasks
    assert (task.id, task.weight, task.required) == ("inspect-first", 7, True)
    assert task.task == parse(INSPECT_FIRST, team=True)
    assert [a.required for a in problem.agents] == [True, False]
    assert problem.required_ids() == ["rover", "inspect-first"]
    assert problem.team_weight(task) == 7
    assert problem.horizon == 8


def test_a_team_task_s_horizon_sets_the_planning_horizon() -> None:
    spec = bridge_spec()
    spec["team_tasks"][0]["task"] = "F[0,12] agent(rover @ Goal)"
    assert load_problem(spec).horizon == 12


def errors_of(spec: dict[str, Any]) -> list[tuple[str, str]]:
    with pytest.raises(ProblemError) as caught:
        load_problem(spec)
    return [(issue.path, issue.message) for issue in caught.value.issues]


def test_every_team_task_error_is_reported_with_its_path() -> None:
    spec = bridge_spec()
    spec["team_tasks"] += [
        {"id": "inspect-first", "task": "F[0,2] agent(rovr @ Goal)"},
        {"id": "rover", "task": "true"},
        {"id": "cat", "task": "F[0,2] <Goal>"},
        {"id": "heavy", "task": "true", "weight": 0},
        {"id": "json", "task": {"op": "cat", "label": "Goal"}},
    ]
    spec["agents"][1]["task"] = "count(inspect @ Bridge) >= 1"
    found = errors_of(spec)
    paths = [path for path, _ in found]
    assert paths == [
        "agents[1].task",
        "team_tasks[1].id",
        "team_tasks[1].task",
        "team_tasks[2].id",
        "team_tasks[3].task",
        "team_tasks[4].weight",
        "team_tasks[5].task.op",
    ]
    messages = dict(zip(paths, (message for _, message in found), strict=True))
    assert "duplicate team task id 'inspect-first'" in messages["team_tasks[1].id"]
    assert "unknown agent 'rovr'" in messages["team_tasks[1].task"]
    assert "did you mean 'rover'?" in messages["team_tasks[1].task"]
    assert "also the id of agents[0]" in messages["team_tasks[2].id"]
    assert "judged for one agent" in messages["team_tasks[3].task"]


def test_team_task_names_get_the_usual_warnings() -> None:
    spec = bridge_spec()
    spec["team_tasks"][0]["task"] = "F[0,2] count(lift @ Nowhere) >= 1"
    warnings = [(w.path, w.message) for w in load_problem(spec).warnings]
    assert ("team_tasks[0].task", "label 'Nowhere' is carried by no node: it never holds") in warnings
    assert (
        "team_tasks[0].task",
        "capability 'lift' is held by no agent: count(lift @ ...) is 0 at every node: '>= m' never holds for "
        "m >= 1",
    ) in warnings  # it spoke of {lift,m} parts and limits, which a team atom has not
    spec["team_tasks"][0]["task"] = "G[0,2] agent(drone @ !Nowhere)"
    warnings = [(w.path, w.message) for w in load_problem(spec).warnings]
    assert warnings == [
        ("team_tasks[0].task", "label 'Nowhere' is carried by no node: !Nowhere holds on every node")
    ]


# -- the evaluator: hand-worked cases -----------------------------------------------------------------------


def test_crossing_before_the_inspection_fails_the_team_task() -> None:
    # rover: west, bridge (t=1), east (t=2..8): 2 moves, Goal reached, P = 48. drone stays on Pad: P = 50.
    # No agent with inspect is ever on the bridge, so the until never meets its right side: rho = -1, score
    # -M = -50. Objective 48 + 50 - 50 = 48.
    problem = bridge()
    scored = evaluate(problem, {"rover": hold(["west", "bridge", "east"]), "drone": hold(["pad"])})
    (team,) = scored.team_tasks
    assert (team.satisfied, team.rho, team.weight, team.score, team.witness) == (False, -1, 50, -50, [])
    assert scored.objective == 48


def test_crossing_after_the_inspection_satisfies_it_with_the_inspection_as_witness() -> None:
    # drone on the bridge at t=2 (count(inspect @ Bridge) = 1 there); rover off it at t=0, 1, 2 (count of
    # wheels on the one Bridge node 0), on it at t=3, east at t=4. rover 50-2, drone 50-4, team +50: 144.
    problem = bridge()
    rover = hold(["west", "west", "west", "bridge", "east"])
    scored = evaluate(problem, {"rover": rover, "drone": DRONE_INSPECTS})
    (team,) = scored.team_tasks
    assert (team.satisfied, team.score) == (True, 50)
    assert team.witness == [
        Witness(time=2, atom="count(inspect @ Bridge) >= 1", node="bridge", agents=["drone"])
    ]
    assert scored.objective == 144
    assert scored.unmet_required == []


def test_crossing_with_the_inspector_is_too_early() -> None:
    # The until needs its left side at k' itself (docs/design.md §3.2): at t=2 the drone inspects but the
    # rover is also on the bridge, so k'=2 fails; no inspection later. rover moves 2 (bridge at 2, east at 3).
    problem = bridge()
    rover = hold(["west", "west", "bridge", "east"])
    scored = evaluate(problem, {"rover": rover, "drone": DRONE_INSPECTS})
    assert scored.team_tasks[0].satisfied is False
    assert scored.objective == 48 + 46 - 50


def test_the_weight_and_the_required_flag_are_reported() -> None:
    # weight 7: the unsatisfied task scores -7; objective 48 + 50 - 7 = 91; it is required and unmet.
    problem = bridge(weight=7, required=True)
    scored = evaluate(problem, {"rover": hold(["west", "bridge", "east"]), "drone": hold(["pad"])})
    assert (scored.team_tasks[0].score, scored.team_tasks[0].required) == (-7, True)
    assert scored.objective == 91
    assert scored.unmet_required == ["inspect-first"]


def test_the_default_weight_follows_m() -> None:
    problem = bridge().with_options(M=60)
    scored = evaluate(problem, {"rover": hold(["west", "bridge", "east"]), "drone": hold(["pad"])})
    # rover 60 - 2, drone 60, team -60.
    assert (scored.team_tasks[0].weight, scored.objective) == (60, 58)


def test_an_unmet_required_agent_task_is_reported() -> None:
    spec = bridge_spec()
    spec["agents"][0]["required"] = True
    scored = evaluate(load_problem(spec), {"rover": hold(["west"]), "drone": hold(["pad"])})
    # rover stays at west: Goal never reached. The team task fails too but is not required.
    assert scored.unmet_required == ["rover"]


def standing(starts: Sequence[str], text: str) -> TeamTaskResult:
    """Team task ``text`` scored at time 0 with wheeled agents w0.. standing at ``starts`` on nodes b1, b2
    (Bridge) and x (no label), no edges (T_p = 0)."""
    problem = load_problem(
        {
            "environment": {
                "graph": {"nodes": ["b1", "b2", "x"], "edges": []},
                "labels": {"Bridge": ["b1", "b2"]},
            },
            "agents": [
                {"id": f"w{i}", "capabilities": ["wheels"], "start": start, "task": "true"}
                for i, start in enumerate(starts)
            ],
            "team_tasks": [{"id": "t", "task": text}],
        }
    )
    (team,) = evaluate(problem, {f"w{i}": [start] for i, start in enumerate(starts)}).team_tasks
    return team


def holds(starts: Sequence[str], text: str) -> bool:
    """Whether team task ``text`` holds with the agents standing at ``starts`` (:func:`standing`)."""
    return standing(starts, text).satisfied


@pytest.mark.parametrize(
    ("starts", "text", "expected"),
    [
        # Counted per node: one wheeled agent on b1 and one on b2 is 1 on each, never 2 on one.
        (["b1", "b2", "x"], "count(wheels @ Bridge) >= 2", False),
        (["b1", "b2", "x"], "count(wheels @ Bridge) >= 1", True),
        (["b1", "b2", "x"], "count(wheels @ Bridge) <= 1", True),
        # Both on b1: 2 there.
        (["b1", "b1", "x"], "count(wheels @ Bridge) >= 2", True),
        (["b1", "b1", "x"], "count(wheels @ Bridge) <= 1", False),
        # The negated label: x is the only node without Bridge.
        (["b1", "b1", "x"], "count(wheels @ !Bridge) >= 1", True),
        (["b1", "b1", "b2"], "count(wheels @ !Bridge) >= 1", False),
        (["b1", "b1", "b2"], "count(wheels @ !Bridge) <= 0", True),
        # At least 0 always holds, also for a label no node carries; at most m there holds too (N = 0).
        (["x"], "count(wheels @ Nowhere) >= 0", True),
        (["x"], "count(wheels @ Nowhere) <= 0", True),
        (["x"], "count(wheels @ Nowhere) >= 1", False),
        # A capability nobody has counts 0 everywhere.
        (["b1"], "count(lift @ Bridge) >= 1", False),
        (["b1"], "count(lift @ Bridge) <= 0", True),
        # agent(a @ pi): where that one agent is.
        (["b1", "x"], "agent(w0 @ Bridge)", True),
        (["b1", "x"], "agent(w1 @ Bridge)", False),
        (["b1", "x"], "agent(w1 @ !Bridge)", True),
        # Boolean operators over the atoms.
        (["b1", "x"], "!agent(w1 @ Bridge) & count(wheels @ Bridge) <= 1", True),
        (["b1", "x"], "agent(w1 @ Bridge) | count(wheels @ Bridge) >= 2", False),
    ],
)
def test_team_atoms_hand_worked(starts: list[str], text: str, expected: bool) -> None:
    assert holds(starts, text) is expected


@pytest.mark.parametrize(
    ("text", "node", "agents"),
    [
        # w0 alone on b1 reaches 1 first, in node order; the fullest node (b2, with two) was named instead.
        ("count(wheels @ Bridge) >= 1", "b1", ["w0"]),
        ("count(wheels @ Bridge) >= 2", "b2", ["w1", "w2"]),
    ],
)
def test_a_count_witness_is_the_first_node_reaching_the_count(
    text: str, node: str, agents: list[str]
) -> None:
    team = standing(["b1", "b2", "b2"], text)
    assert team.witness == [Witness(time=0, atom=text, node=node, agents=agents)]


def test_at_most_is_not_at_least_one_more() -> None:
    # The identity docs/design.md §10.1 states, on every placement of three agents on b1, b2, x.
    for starts in itertools.product(["b1", "b2", "x"], repeat=3):
        for m in range(4):
            at_most = holds(starts, f"count(wheels @ Bridge) <= {m}")
            assert at_most is not holds(starts, f"count(wheels @ Bridge) >= {m + 1}")


def test_team_atom_classes() -> None:
    formula = parse("agent(a @ !B) & count(c @ B) <= 3", team=True)
    assert formula == And(AgentAt("a", "B", True), Count("c", "B", 3, at_most=True))


# -- the command line (in-process: planner.cli's run, as the console script calls it) ----------------------


@pytest.fixture
def cli(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> Any:
    monkeypatch.setenv("COLUMNS", "200")  # rich does not wrap the table cells

    def call(*args: str | Path) -> tuple[int, str]:
        code = run(build_parser().parse_args([str(a) for a in args]))
        return code, capsys.readouterr().out

    return call


def write_json(path: Path, data: Any) -> Path:
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


def test_cli_solve_prints_the_team_task_and_evaluate_scores_it(cli: Any, tmp_path: Path) -> None:
    problem_file = write_json(tmp_path / "bridge.json", bridge_spec())
    assert cli("validate", problem_file) == (0, "ok: 2 agents, 5 nodes, planning horizon 8, 1 team task\n")
    code, out = cli("solve", problem_file, "--json")
    assert code == 0
    plan = json.loads(out)
    assert (plan["objective"], plan["conflict"]) == (144, None)
    assert [(t["id"], t["satisfied"]) for t in plan["team_tasks"]] == [("inspect-first", True)]
    code, out = cli("evaluate", problem_file, write_json(tmp_path / "plan.json", plan))
    assert code == 0
    assert json.loads(out)["team_tasks"] == plan["team_tasks"]
    code, table = cli("solve", problem_file)
    assert code == 0
    assert "Team tasks" in table and "count(inspect @ Bridge) >= 1 at bridge by drone" in table


def test_cli_solve_json_prints_an_infeasible_answer_with_its_conflict(cli: Any, tmp_path: Path) -> None:
    spec = bridge_spec(required=True)
    spec["agents"][0]["required"] = True
    spec["team_tasks"].append(
        {"id": "keep-off", "task": "G[0,8] count(wheels @ Bridge) <= 0", "required": True}
    )
    problem_file = write_json(tmp_path / "conflict.json", spec)
    code, out = cli("solve", problem_file, "--json")
    assert code == 3  # no plan (docs/design.md §7, §10.3)
    plan = json.loads(out)
    assert (plan["status"], plan["conflict"], plan["agents"], plan["objective"]) == (
        "infeasible",
        ["rover", "keep-off"],
        [],
        None,
    )
    code, text = cli("solve", problem_file)
    assert code == 3
    assert "status infeasible: the required tasks rover, keep-off cannot all hold together" in text
