"""Problem validation (docs/design.md §2): every error at once, with field paths; warnings for oddities."""

from __future__ import annotations

import copy
import json
from typing import Any

import pytest

from planner.errors import ProblemError
from planner.problem import HINT_CANDIDATES_MAX, Limits, closest, decode_json, load_problem
from tests.conftest import FIXTURES


def base() -> dict[str, Any]:
    return {
        "environment": {"grid": {"rows": 2, "cols": 3}, "labels": {"Goal": ["0,2"], "Water": ["1,1"]}},
        "agents": [
            {"id": "a", "capabilities": ["carry"], "start": "0,0", "task": "F[0,3] <Goal>"},
            {"id": "g", "capabilities": ["wheels"], "start": "1,0", "task": "G[0,3] <!Water, {carry,1}>"},
        ],
    }


def errors_of(data: dict[str, Any], limits: Limits | None = None) -> list[tuple[str, str]]:
    with pytest.raises(ProblemError) as info:
        load_problem(data, limits) if limits else load_problem(data)
    return [(issue.path, issue.message) for issue in info.value.issues]


def test_grid_compiles_with_neighbours_and_self_first() -> None:
    problem = load_problem(base())
    assert problem.nodes == ("0,0", "0,1", "0,2", "1,0", "1,1", "1,2")
    assert problem.grid == (2, 3)
    # "0,1" (index 1): itself first, then up/down/left/right neighbours that exist.
    assert problem.successors[1] == (1, 4, 0, 2)
    assert problem.horizon == 3
    assert problem.carries(2, "Goal") and not problem.carries(2, "Water")
    assert not problem.carries(0, "NoSuchLabel")
    assert [a.start for a in problem.agents] == [0, 3]
    assert problem.options.M == 50 and problem.options.collaboration is True
    assert problem.warnings == ()


def test_graph_edges_directed_and_undirected() -> None:
    data = base()
    data["environment"] = {
        "graph": {"nodes": ["x", "y", "z"], "edges": [["x", "y"], ["y", "z"]]},
        "labels": {},
    }
    data["agents"] = [{"id": "a", "start": "x", "task": "F[0,2] <Goal>"}]
    problem = load_problem(data)
    assert problem.successors == ((0, 1), (1, 2), (2,))
    assert problem.grid is None
    data["environment"]["graph"]["undirected"] = True
    assert load_problem(data).successors == ((0, 1), (1, 0, 2), (2, 1))


def test_every_semantic_error_reported_at_once_with_paths() -> None:
    data = base()
    data["environment"]["labels"]["Goal"].append("9,9")
    data["agents"][1]["id"] = "a"
    data["agents"][1]["start"] = "7,7"
    data["agents"].append({"id": "b", "start": "0,0", "task": "F[0,3] (<Goal>"})
    found = errors_of(data)
    paths = [path for path, _ in found]
    assert paths == ["environment.labels.Goal[1]", "agents[1].id", "agents[1].start", "agents[2].task"]
    assert "unknown node '9,9'" in found[0][1]
    assert "duplicate agent id 'a'" in found[1][1]


def test_formula_error_carries_position_and_snippet() -> None:
    data = base()
    data["agents"][0]["task"] = "F[0,3] <Goal> &"
    with pytest.raises(ProblemError) as info:
        load_problem(data)
    (issue,) = info.value.issues
    assert issue.path == "agents[0].task"
    assert issue.position == len("F[0,3] <Goal> &")
    assert issue.snippet is not None and issue.snippet.splitlines()[1].endswith("^")


def test_unknown_edge_endpoint_and_duplicate_graph_node() -> None:
    data = base()
    data["environment"] = {"graph": {"nodes": ["x", "x", "y"], "edges": [["x", "q"]]}}
    data["agents"] = [{"id": "a", "start": "x", "task": "true"}]
    assert errors_of(data) == [
        ("environment.graph.nodes[1]", "duplicate node id 'x'"),
        ("environment.graph.edges[0][1]", "unknown node 'q'"),
    ]


def test_empty_team() -> None:
    data = base()
    data["agents"] = []
    assert errors_of(data) == [("agents", "the team is empty: give at least one agent")]


@pytest.mark.parametrize(("m", "ok"), [(3, False), (4, True), (50, True)])
def test_m_must_exceed_horizon(m: int, ok: bool) -> None:
    data = base()
    data["options"] = {"M": m}
    if ok:
        assert load_problem(data).options.M == m
    else:
        ((path, message),) = errors_of(data)
        assert path == "options.M" and "T_p = 3" in message


def test_schema_errors_have_field_paths() -> None:
    data = base()
    data["environment"]["grid"]["rows"] = 0
    data["agents"][0]["capabilities"] = "carry"
    data["options"] = {"encoding": "gurobi", "bogus": 1}
    paths = {path for path, _ in errors_of(data)}
    assert {"environment.grid.rows", "agents[0].capabilities", "options.encoding", "options.bogus"} <= paths


def test_grid_and_graph_together_rejected() -> None:
    data = base()
    data["environment"]["graph"] = {"nodes": ["x"]}
    ((path, message),) = errors_of(data)
    assert path == "environment" and "exactly one of 'grid' or 'graph'" in message


@pytest.mark.parametrize(
    ("mutate", "limits", "path", "fragment"),
    [
        (
            lambda d: d["environment"].update(grid={"rows": 10_000, "cols": 10_000}),
            Limits(),
            "environment.grid",
            "100000000 nodes exceeds the limit 10000",
        ),
        (
            lambda d: d["agents"].extend({"id": f"x{i}", "start": "0,0", "task": "true"} for i in range(3)),
            Limits(max_agents=4),
            "agents",
            "5 agents exceeds the limit 4",
        ),
        (
            lambda d: d["agents"][0].update(task="F[0,1000] <Goal>"),
            Limits(),
            "agents[0].task",
            "task horizon 1000 exceeds the limit 500",
        ),
        (lambda d: d["agents"][0].update(task="!" * 200 + "<Goal>"), Limits(), "agents[0].task", "deep"),
        (
            lambda d: d["agents"][0].update(task="<Goal> & " * 30 + "true"),
            Limits(max_formula_size=20),
            "agents[0].task",
            "more than the limit 20",
        ),
        (
            lambda d: d["agents"][0].update(task="<Goal>" + " " * 20_000),
            Limits(),
            "agents[0].task",
            "characters exceeds the limit",
        ),
        (lambda d: None, Limits(max_cells=10), "(root)", "exceeds the limit 10"),
    ],
)
def test_size_caps(mutate: Any, limits: Limits, path: str, fragment: str) -> None:
    data = base()
    data["options"] = {"M": 2000}
    mutate(data)
    found = errors_of(data, limits)
    assert any(p == path and fragment in m for p, m in found), found


@pytest.mark.parametrize(
    ("task", "expected"),
    [
        ("F[0,3] <Nowhere>", "label 'Nowhere' is carried by no node: it never holds"),
        # "it never holds" was said of the negation too, which always holds.
        ("G[0,3] <!Nowhere>", "label 'Nowhere' is carried by no node: !Nowhere holds on every node"),
        (
            "F[0,3] <Nowhere> | G[0,3] <!Nowhere>",
            "label 'Nowhere' is carried by no node: Nowhere never holds and !Nowhere holds on every node",
        ),
        # A CAT whose helpers exist still holds where they are (docs/design.md §3.2): "never" was wrong.
        (
            "F[0,3] <Nowhere, {carry,1}>",
            "label 'Nowhere' is carried by no node: it never holds by itself; a CAT naming it holds only "
            "where its helpers are",
        ),
    ],
)
def test_an_unused_label_s_warning_says_what_its_atoms_do(task: str, expected: str) -> None:
    data = base()
    data["agents"][1]["task"] = task
    assert [(w.path, w.message) for w in load_problem(data).warnings] == [("agents[1].task", expected)]


def test_a_cat_on_an_unused_label_whose_only_helper_is_its_own_agent_never_holds() -> None:
    data = base()
    data["agents"][0]["task"] = "F[0,3] <Nowhere, {carry,1}>"  # agent a is the only one with carry
    warnings = [(w.path, w.message) for w in load_problem(data).warnings]
    assert warnings == [("agents[0].task", "label 'Nowhere' is carried by no node: it never holds")]


def test_without_collaboration_a_helped_cat_on_an_unused_label_never_holds() -> None:
    data = base()
    data["agents"][1]["task"] = "F[0,3] <Nowhere, {carry,1}>"
    data["options"] = {"collaboration": False}
    warnings = [(w.path, w.message) for w in load_problem(data).warnings]
    assert warnings == [("agents[1].task", "label 'Nowhere' is carried by no node: it never holds")]


def test_an_environment_over_the_node_cap_gets_its_error_and_no_label_warnings() -> None:
    data = base()
    data["environment"]["grid"] = {"rows": 101, "cols": 100}
    with pytest.raises(ProblemError) as info:
        load_problem(data)
    assert [issue.path for issue in info.value.issues] == ["environment.grid"]
    assert "exceeds the limit" in info.value.issues[0].message
    assert info.value.warnings == []  # 'Goal' is on node 0,2: "carried by no node" would be false


def test_unused_label_and_missing_capability_are_warnings_not_errors() -> None:
    data = base()
    data["agents"][0]["task"] = "F[0,3] <Nowhere, {teleport,1}>"
    problem = load_problem(data)
    messages = [(w.path, w.message) for w in problem.warnings]
    assert ("agents[0].task", "label 'Nowhere' is carried by no node: it never holds") in messages
    assert any(
        p == "agents[0].task" and "capability 'teleport' is held by no agent" in m for p, m in messages
    )


def test_json_tree_task_accepted() -> None:
    data = base()
    data["agents"][0]["task"] = {
        "op": "eventually",
        "interval": [0, 3],
        "arg": {"op": "cat", "label": "Goal"},
    }
    problem = load_problem(data)
    assert problem.agents[0].task == load_problem(base()).agents[0].task


def test_with_options_revalidates_m() -> None:
    problem = load_problem(base())
    assert problem.with_options(collaboration=False).options.collaboration is False
    with pytest.raises(ProblemError):
        problem.with_options(M=2)


@pytest.mark.parametrize("name", sorted(p.name for p in FIXTURES.glob("case_study_*_agents_*.json")))
def test_fixtures_load(name: str) -> None:
    data = json.loads((FIXTURES / name).read_text())
    problem = load_problem(copy.deepcopy(data))
    assert problem.horizon == 10
    assert problem.warnings == ()


# -- one answer with everything; did-you-mean -----------------------------------------------------------


def test_three_kinds_of_errors_and_the_warnings_in_one_answer() -> None:
    data = base()
    del data["agents"][0]["start"]  # a missing field (the shape)
    data["agents"][1]["task"] = "G[0,3] (<!Water>"  # a formula that does not parse
    data["environment"]["labels"]["Goal"].append("9,9")  # an unknown node
    data["agents"].append({"id": "b", "start": "0,1", "task": "F[0,3] <Nowhere>"})  # a warning
    with pytest.raises(ProblemError) as info:
        load_problem(data)
    assert [issue.path for issue in info.value.issues] == [
        "environment.labels.Goal[1]",
        "agents[0].start",
        "agents[1].task",
    ]
    assert [(w.path, w.message) for w in info.value.warnings] == [
        ("agents[2].task", "label 'Nowhere' is carried by no node: it never holds")
    ]


def _grid_and_graph(d: dict[str, Any]) -> None:
    d["environment"]["graph"] = {"nodes": ["x"]}


def _water_zone_twice(d: dict[str, Any]) -> None:
    """A label declared once as water_zone and used twice as "Water Zone": the spelling used most wins."""
    d["environment"]["labels"]["water_zone"] = ["1,2"]
    d["agents"] += [{"id": f"w{i}", "start": "0,0", "task": 'G[0,3] <!"Water Zone">'} for i in range(2)]


DID_YOU_MEAN = [
    # (what is wrong, field path, message)
    (
        lambda d: d.update(options={"time_limit": 5}),
        "options.time_limit",
        "unknown field 'time_limit': did you mean 'time_limit_s'?",
    ),
    (
        lambda d: d["environment"]["grid"].update(row=2),
        "environment.grid.row",
        "unknown field 'row': did you mean 'rows'?",
    ),
    (
        lambda d: d["agents"][0].update(capabilites=["carry"]),
        "agents[0].capabilites",
        "unknown field 'capabilites': did you mean 'capabilities'?",
    ),
    (lambda d: d.update(agent=[]), "agent", "unknown field 'agent': did you mean 'agents'?"),
    (
        lambda d: d["agents"][0].update(colour="red"),
        "agents[0].colour",
        "unknown field 'colour' (allowed here: id, capabilities, start, task, history, departs, joins, "
        "required)",
    ),
    (
        lambda d: d["agents"][1].update(task="G[0,3] <!Water, {Carry,1}>"),
        "agents[1].task",
        "capability 'Carry' differs only in case or separators from 'carry' (used at "
        "agents[0].capabilities[0]): did you mean 'carry'?",
    ),
    (
        lambda d: d["agents"][0].update(task="F[0,3] <goal>"),
        "agents[0].task",
        "label 'goal' differs only in case or separators from 'Goal' (used at environment.labels.Goal): "
        "did you mean 'Goal'?",
    ),
    (
        _water_zone_twice,
        "environment.labels.water_zone",
        "label 'water_zone' differs only in case or separators from 'Water Zone' (used at "
        "agents[2].task, agents[3].task): did you mean 'Water Zone'?",
    ),
    (lambda d: d["agents"][0].update(start="O,0"), "agents[0].start", "unknown node 'O,0'"),
    (_grid_and_graph, "environment", "give exactly one of 'grid' or 'graph'"),
    (lambda d: d["agents"][0].pop("task"), "agents[0].task", "required field is missing"),
]


@pytest.mark.parametrize(("mutate", "path", "message"), DID_YOU_MEAN)
def test_mistakes_are_named_with_a_did_you_mean(mutate: Any, path: str, message: str) -> None:
    data = base()
    mutate(data)
    found = errors_of(data)
    assert [p for p, _ in found] == [path], found
    assert found[0][1].startswith(message), found[0][1]
    assert not found[0][1].lower().startswith(("value error", "assertion failed"))


def test_a_capability_typo_on_one_agent_is_an_error_not_a_silent_zero() -> None:
    # The issue's case: one ground agent carries 'wifi' where the task and the other agent say 'WiFi'.
    data = json.loads((FIXTURES / "case_study_3_agents_cat.json").read_text())
    data["agents"][1]["capabilities"] = [
        "wifi" if c == "WiFi" else c for c in data["agents"][1]["capabilities"]
    ]
    ((path, message),) = errors_of(data)
    assert path.startswith("agents[1].capabilities[") and "did you mean 'WiFi'?" in message


def test_an_unknown_graph_node_gets_a_did_you_mean() -> None:
    data = base()
    data["environment"] = {"graph": {"nodes": ["depot", "field"], "edges": [["depot", "feild"]]}}
    data["agents"] = [{"id": "a", "start": "depot", "task": "true"}]
    assert errors_of(data) == [
        ("environment.graph.edges[0][1]", "unknown node 'feild': did you mean 'field'?")
    ]


def test_similar_names_are_allowed_when_the_problem_says_so() -> None:
    data = base()
    data["agents"][1]["task"] = "G[0,3] <!Water, {Carry,1}>"
    data["options"] = {"allow_similar_names": True}
    problem = load_problem(data)
    assert problem.agents[1].task != load_problem(base()).agents[1].task
    assert any("'Carry' is held by no agent" in w.message for w in problem.warnings)


def test_a_near_miss_label_warning_suggests_the_label_meant() -> None:
    data = base()
    data["agents"][0]["task"] = "F[0,3] <Gaol>"
    (warning,) = load_problem(data).warnings
    assert warning.message.endswith("(did you mean 'Goal'?)")


# -- M when it is left out ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("task_horizon", "expected_m"), [(3, 50), (49, 50), (50, 51), (60, 61)])
def test_an_omitted_m_is_the_smallest_valid_value_at_least_50(task_horizon: int, expected_m: int) -> None:
    data = base()
    data["agents"][0]["task"] = f"F[0,{task_horizon}] <Goal>"
    problem = load_problem(data)
    assert problem.horizon == task_horizon and problem.options.M == expected_m


def test_an_explicit_m_at_or_below_the_horizon_stays_an_error() -> None:
    data = base()
    data["agents"][0]["task"] = "F[0,60] <Goal>"
    data["options"] = {"M": 50}
    ((path, message),) = errors_of(data)
    assert message == (
        "M = 50 must be larger than the planning horizon T_p = 60 (M must exceed any possible motion cost): "
        "set M to at least 61, or to null for the default, 61, as when a problem leaves M out"
    )
    assert path == "options.M"
    data["options"] = {"M": None}  # as the advice says
    assert load_problem(data).options.M == 61


def test_errors_are_listed_in_the_order_of_the_file() -> None:
    data = base()
    data["options"] = {"time_limit": 5}
    data["agents"][0]["task"] = "F[0,3] <goal>"  # found last (it needs every name), listed with agents[0]
    del data["agents"][1]["start"]
    data["extra"] = 1
    assert [path for path, _ in errors_of(data)] == [
        "extra",
        "agents[0].task",
        "agents[1].start",
        "options.time_limit",
    ]


def test_no_guess_is_offered_among_too_many_candidates() -> None:
    """Each guess compares the name with every candidate: a problem with 40,000 labels and 1,000 unknown ones
    took over a minute to validate."""
    names = [f"Label{i:05d}" for i in range(HINT_CANDIDATES_MAX)]
    assert closest("Label00007x", names) == "Label00007"
    assert closest("Label00007x", [*names, "Other"]) is None


def test_many_unknown_labels_among_many_labels_are_reported_quickly() -> None:
    """Above the cap every label no node carries still gets its warning, only without a guess."""
    data = base()
    data["environment"]["labels"] = {f"Lab{i:05d}": ["0,0"] for i in range(HINT_CANDIDATES_MAX + 1)}
    data["agents"][0]["task"] = " & ".join(f"F[0,3] <Lab{i:05d}x>" for i in range(50))
    problem = load_problem(data)
    unknown = [
        w for w in problem.warnings if w.path == "agents[0].task" and "carried by no node" in w.message
    ]
    assert len(unknown) == 50 and not any("did you mean" in w.message for w in unknown)


@pytest.mark.parametrize(
    ("environment", "expected"),
    [
        (
            {"labels": 5},
            [
                ("environment.labels", "Input should be a valid dictionary"),
                ("environment", "give exactly one of 'grid' or 'graph'"),
            ],
        ),
        (
            {"labels": 5, "grid": {"rows": 2, "cols": 2}, "graph": {"nodes": ["a"], "edges": []}},
            [
                ("environment.labels", "Input should be a valid dictionary"),
                ("environment", "give exactly one of 'grid' or 'graph'"),
            ],
        ),
        ({"labels": {}}, [("environment", "give exactly one of 'grid' or 'graph'")]),  # once, not twice
        (
            {"labels": 5, "grid": {"rows": 2, "cols": 2}},
            [("environment.labels", "Input should be a valid dictionary")],
        ),
    ],
    ids=["bad-labels-no-shape", "bad-labels-two-shapes", "no-shape", "bad-labels-one-shape"],
)
def test_a_missing_or_doubled_shape_is_reported_beside_a_bad_field(
    environment: dict[str, Any], expected: list[tuple[str, str]]
) -> None:
    """The "exactly one shape" check is the model's, which pydantic skips once a field failed: with labels
    invalid it went unreported."""
    data = {"environment": environment, "agents": [{"id": "x", "start": "0,0", "task": "true"}]}
    assert [e for e in errors_of(data) if e[0].startswith("environment")] == expected


def test_a_team_task_with_a_bad_weight_still_has_its_formula_checked() -> None:
    """A bad weight or required flag dropped the whole team task from the checks, so an unknown agent in its
    formula went unreported until the weight was fixed."""
    data = base()
    data["team_tasks"] = [
        {"id": "t", "task": "F[0,2] agent(z @ Goal)", "weight": 0, "required": "maybe"},
        {"id": "a", "task": "F[0,2] count(carry @ Goal) >= 1", "weight": 10**7},
    ]
    assert errors_of(data) == [
        ("team_tasks[0].weight", "Input should be greater than or equal to 1"),
        ("team_tasks[0].required", "Input should be true or false, not a string"),
        ("team_tasks[0].task", "unknown agent 'z' in agent(...)"),
        ("team_tasks[1].weight", "Input should be less than or equal to 1000000"),
        (
            "team_tasks[1].id",
            "team task id 'a' is also the id of agents[0]: a conflict names tasks by id, so they must differ",
        ),
    ]


def _at(data: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    """``data`` with ``value`` set at the dotted ``path`` (digits index a list)."""
    *parents, last = path.split(".")
    node: Any = data
    for key in parents:
        node = node[int(key)] if key.isdigit() else node.setdefault(key, {})
    node[int(last) if last.isdigit() else last] = value
    return data


SCALARS = [
    ("environment.grid.rows", "integer", 2),
    ("agents.0.departs", "integer", 3),
    ("agents.1.joins", "integer", 1),
    ("agents.0.required", "boolean", True),
    ("team_tasks.0.weight", "integer", 10),
    ("team_tasks.0.required", "boolean", False),
    ("options.M", "integer", 50),
    ("options.collaboration", "boolean", True),
    ("options.time_limit_s", "number", 5),
    ("options.random_seed", "integer", 0),
    ("options.num_workers", "integer", 1),
    ("options.allow_similar_names", "boolean", False),
]
"""Every number and boolean of the problem format: its path, JSON type and a valid value."""

MISTYPED = {
    "integer": [("5", "a string"), (True, "a boolean"), (False, "a boolean")],
    "number": [("5", "a string"), (True, "a boolean")],
    "boolean": [
        ("true", "a string"),
        ("no", "a string"),
        (1, "a number"),
        (0, "a number"),
        (0.0, "a number"),
    ],
}
EXPECTED = {"integer": "an integer", "number": "a number", "boolean": "true or false"}


def with_team_task(data: dict[str, Any]) -> dict[str, Any]:
    data["team_tasks"] = [{"id": "t", "task": "F[0,3] count(carry @ Goal) >= 1"}]
    return data


@pytest.mark.parametrize(("path", "kind", "valid"), SCALARS)
def test_a_number_or_boolean_of_the_wrong_json_type_is_refused(path: str, kind: str, valid: Any) -> None:
    """Pydantic alone reads ``"5"`` as 5, ``true`` as 1 and ``"no"``, ``0`` as false: a quoted or mistyped
    value was solved as something nobody wrote (``"M": true`` was M = 1). The formula trees already refused
    such values; now the whole format does, each with its path and the type it got."""
    loaded = load_problem(_at(with_team_task(base()), path, valid))
    assert loaded.agents  # the valid value is accepted where the wrong types are refused
    for value, got in MISTYPED[kind]:
        dotted = ".".join(f"[{key}]" if key.isdigit() else key for key in path.split(".")).replace(".[", "[")
        assert errors_of(_at(with_team_task(base()), path, value)) == [
            (dotted, f"Input should be {EXPECTED[kind]}, not {got}")
        ], (path, value)


def test_integral_numbers_stay_integers_and_fractions_stay_refused() -> None:
    """A JSON number with no fractional part is an integer (JSON Schema's reading: ``5.0`` is 5), an integer
    is a number, and a fraction where an integer is asked stays an error."""
    data = base()
    data["options"] = {"M": 60.0, "time_limit_s": 7, "random_seed": 3.0}
    options = load_problem(data).options
    assert (options.M, options.time_limit_s, options.random_seed) == (60, 7.0, 3)
    assert isinstance(options.M, int) and isinstance(options.time_limit_s, float)
    data["options"] = {"M": 60.5}
    assert errors_of(data) == [
        ("options.M", "Input should be a valid integer, got a number with a fractional part")
    ]


def repeated(path: str, key: str, times: int = 2) -> tuple[str, str]:
    return (
        path,
        f"the key {key!r} occurs {times} times in one object, and JSON does not say which one counts: "
        "keep one",
    )


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('{"a": 1, "b": 2}', []),
        ('[{"a": 1}, {"a": 2}]', []),  # the same key in two objects is no repeat
        ('{"a": 1, "a": 2}', [repeated("a", "a")]),
        ('{"a": 1, "b": {"x": 1, "x": 2, "x": 3}, "a": 2}', [repeated("a", "a"), repeated("b.x", "x", 3)]),
        # In document order, inside lists too; a repeated key whose values are objects is read into as well.
        (
            '{"agents": [{"id": "g"}, {"id": "u", "task": "F <A>", "task": "F <B>"}], '
            '"positions": {"g": "0,0", "g": "0,1"}}',
            [repeated("agents[1].task", "task"), repeated("positions.g", "g")],
        ),
        ('{"e": {"l": {"G": [1], "G": [2]}}, "e": {}}', [repeated("e", "e")]),  # the first e is not read
    ],
)
def test_decode_json_names_each_repeated_key_at_its_path(text: str, expected: list[tuple[str, str]]) -> None:
    data, issues = decode_json(text)
    assert data == json.loads(text)  # the value as the standard decoder gives it (the last one counts)
    assert [(issue.path, issue.message) for issue in issues] == expected


def test_decode_json_names_at_most_ten_repeats_and_raises_as_json_loads() -> None:
    text = "[" + ", ".join(f'{{"k{i}": 1, "k{i}": 2}}' for i in range(25)) + "]"
    data, issues = decode_json(text.encode())  # bytes too, as the API reads them
    assert len(data) == 25 and [issue.path for issue in issues] == [f"[{i}].k{i}" for i in range(10)]
    with pytest.raises(json.JSONDecodeError):
        decode_json('{"a": 1,')
