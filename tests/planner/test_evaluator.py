"""The reference evaluator (planner.evaluator) against cases worked by hand from the paper and §3.2 of
docs/design.md.

Every expected value below is derived in the comment next to it, not read off the evaluator. The case-study
problems are the repository's copies of the paper's fixtures (examples/case_study_*.json): a 5x5 grid, row 0
at the top, everybody starting at "2,2", T_p = 10, M = 50::

    row 0:  Scenic  .      Goal   Goal   .
    row 1:  .       .      Water  .      Goal
    row 2:  .       .      @      .      .
    row 3:  .       .      .      .      .
    row 4:  Water   Water  .      .      Upload

    aerial1 {carry}:          F[0,6] (<Scenic> & F[0,4] <Upload, {WiFi,1}>)
    ground1, ground2 {WiFi, wheels}: F[0,10] <Goal> & G[0,10] <!Water, {carry,1}, {wheels,1}>
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from collections.abc import Mapping, Sequence
from typing import Any

import pytest

from planner.errors import PlannerError, TrajectoryError
from planner.evaluator import Evaluation, check_trajectories, evaluate
from planner.plan import AgentResult, Assist
from planner.problem import Problem, load_problem
from tests.conftest import EXAMPLES, EXPECTED

WATER_CAT = "<!Water, {carry,1}, {wheels,1}>"
UPLOAD_CAT = "<Upload, {WiFi,1}>"


def case_study(name: str = "case_study_3_agents.json") -> Problem:
    return load_problem(json.loads((EXAMPLES / name).read_text()))


def hold(path: Sequence[str], length: int = 11) -> list[str]:
    """``path`` followed by staying at its last node until the trajectory has ``length`` entries."""
    return [*path, *[path[-1]] * (length - len(path))]


# The Figure 4 story, built by hand. Moves per agent in brackets.
#   t:            0      1      2      3      4      5      6      7      8      9      10
FIGURE_4 = {
    # [6] over the water node "1,2" at t=1 (carrying ground1) and t=2 (carrying ground2), then on to Scenic
    # "0,0" (3 moves, there at t=5..7), then back to "0,2" (2 moves) where both ground agents wait with WiFi.
    "aerial1": ["2,2", "1,2", "1,2", "0,2", "0,1", "0,0", "0,0", "0,0", "0,1", "0,2", "0,2"],
    # [2] carried over "1,2" at t=1, on Goal "0,2" from t=2.
    "ground1": hold(["2,2", "1,2", "0,2"]),
    # [2] waits one step, carried over "1,2" at t=2, on Goal "0,2" from t=3.
    "ground2": hold(["2,2", "2,2", "1,2", "0,2"]),
}


def result(agent_id: str, satisfied: bool, motion: int, assists: Sequence[Assist] = ()) -> AgentResult:
    """The AgentResult of docs/design.md §3.3: rho = +-1, P = 50 * rho - J (M = 50 in every case)."""
    rho = 1 if satisfied else -1
    return AgentResult(
        id=agent_id,
        satisfied=satisfied,
        rho=rho,
        motion_cost=motion,
        performance=50 * rho - motion,
        assists=list(assists),
    )


# -- the paper's case study ----------------------------------------------------------------------------------


def test_figure_4_story_satisfies_every_task_with_motion_10() -> None:
    evaluation = evaluate(case_study(), FIGURE_4)
    # aerial1: F[0,6] picks the earliest k' in [0,6] where <Scenic> & F[0,4] <Upload,{WiFi,1}> holds: k'=5
    # (at "0,0" from t=5; at t=9 it is in "0,2", not Upload, with ground1 and ground2, both WiFi: n=2 >= 1).
    # F[0,4] from k'=5 looks at [5,9]: earliest hit t=9 (t=8 it is alone in "0,1"). Helpers in agents order.
    # ground1: G[0,10] <!Water,...>: only t=1 is on Water ("1,2"); aerial1 is there (n_carry=1 >= 1) and no
    # other wheeled agent is (ground2 still at "2,2": n_wheels=0 < 1). ground2 likewise at t=2 (ground1 has
    # left for "0,2"). F[0,10] <Goal> holds by label, so it adds nothing.
    assert evaluation == Evaluation(
        agents=[
            result("aerial1", True, 6, [Assist(time=9, cat=UPLOAD_CAT, helpers=["ground1", "ground2"])]),
            result("ground1", True, 2, [Assist(time=1, cat=WATER_CAT, helpers=["aerial1"])]),
            result("ground2", True, 2, [Assist(time=2, cat=WATER_CAT, helpers=["aerial1"])]),
        ],
        # 3 * 50 - (6 + 2 + 2) = 140, the paper's 46.67 average.
        objective=140,
    )
    assert evaluation.objective == EXPECTED["case_study_3_agents_cat.json"]["objective"]


def test_figure_4_story_without_collaboration_fails_every_task() -> None:
    evaluation = evaluate(case_study(), FIGURE_4, collaboration=False)
    # Labels alone: aerial1 never visits Upload "4,4"; each ground agent stands on Water "1,2" once.
    assert evaluation == Evaluation(
        agents=[result("aerial1", False, 6), result("ground1", False, 2), result("ground2", False, 2)],
        objective=-150 - 10,
    )


def test_collaboration_defaults_to_the_problem_option() -> None:
    nocat = case_study("case_study_3_agents_nocat.json")  # "collaboration": false
    assert evaluate(nocat, FIGURE_4).objective == -160
    assert evaluate(nocat, FIGURE_4, collaboration=True).objective == 140
    assert evaluate(case_study(), FIGURE_4).objective == 140


def test_ground_agent_alone_in_water_violates_its_always_task() -> None:
    trajectories = {
        "aerial1": hold(["2,2"]),
        # Straight over the water "1,2" at t=1 with nobody to carry it: n_carry = 0 < 1, and "1,2" is Water.
        "ground1": hold(["2,2", "1,2", "0,2"]),
        # The dry way to Goal "0,3": 3 moves, never on Water.
        "ground2": hold(["2,2", "2,3", "1,3", "0,3"]),
    }
    evaluation = evaluate(case_study(), trajectories)
    assert evaluation.agents == [
        result("aerial1", False, 0),  # never at Scenic
        result("ground1", False, 2),  # G fails at t=1 although Goal is reached at t=2
        result("ground2", True, 3),
    ]
    assert evaluation.objective == -50 + (-52) + 47


def test_one_aerial_agent_cannot_carry_two_ground_agents_at_once() -> None:
    together = {
        "aerial1": hold(["2,2", "1,2"]),
        # Both on Water "1,2" at t=1 with aerial1: for each, n_carry = 1 >= 1 but n_wheels = 1 (the other
        # ground agent), not < 1: the carrier is unavailable, so neither is saved.
        "ground1": hold(["2,2", "1,2", "0,2"]),
        "ground2": hold(["2,2", "1,2", "0,2"]),
    }
    assert [r.satisfied for r in evaluate(case_study(), together).agents] == [False, False, False]
    # One at a time (ground2 waits a step), the same carrier saves both.
    one_by_one = {**together, "aerial1": hold(["2,2", "1,2"]), "ground2": hold(["2,2", "2,2", "1,2", "0,2"])}
    assert [r.satisfied for r in evaluate(case_study(), one_by_one).agents] == [False, True, True]


def test_five_agent_case_two_carriers_share_a_water_node() -> None:
    # Five agents: aerial1, aerial2 {carry}; ground1..3 {WiFi, wheels}. At t=1 ground1 is on "1,2" with both
    # aerial agents: n_carry = 2 >= 1, n_wheels = 0 < 1, so it holds; helpers lists both carriers.
    problem = case_study("case_study_5_agents.json")
    trajectories = {
        "aerial1": hold(["2,2", "1,2"]),
        "aerial2": hold(["2,2", "1,2"]),
        "ground1": hold(["2,2", "1,2", "0,2"]),
        "ground2": hold(["2,2", "2,2", "1,2", "0,2"]),
        "ground3": hold(["2,2", "2,3", "1,3", "0,3"]),
    }
    agents = evaluate(problem, trajectories).agents
    assert agents[2] == result(
        "ground1", True, 2, [Assist(time=1, cat=WATER_CAT, helpers=["aerial1", "aerial2"])]
    )
    assert agents[3] == result(
        "ground2", True, 2, [Assist(time=2, cat=WATER_CAT, helpers=["aerial1", "aerial2"])]
    )
    assert agents[4] == result("ground3", True, 3)


# -- small line worlds for the operators ---------------------------------------------------------------------


def line(
    labels: Mapping[str, list[str]],
    agents: Sequence[tuple[str, list[str], str, str]],
    *,
    nodes: int = 4,
    collaboration: bool = True,
) -> Problem:
    """A path graph n0 - n1 - ... (undirected) with ``labels``; agents are (id, capabilities, start, task)."""
    names = [f"n{i}" for i in range(nodes)]
    return load_problem(
        {
            "environment": {
                "graph": {
                    "nodes": names,
                    "edges": [list(pair) for pair in itertools.pairwise(names)],
                    "undirected": True,
                },
                "labels": dict(labels),
            },
            "agents": [{"id": i, "capabilities": c, "start": s, "task": t} for i, c, s, t in agents],
            "options": {"M": 50, "collaboration": collaboration},
        }
    )


def visits(times: set[int], length: int, *, away: str = "n0", at: str = "n1") -> list[str]:
    """At ``at`` exactly at ``times``, at ``away`` otherwise (the two nodes are neighbours)."""
    return [at if t in times else away for t in range(length)]


# Window edges: A is on n1; a clock agent with task G[0,6] true makes T_p = 6, so times up to 6 exist.
@pytest.mark.parametrize(
    ("task", "times", "expected"),
    [
        ("F[2,4] <A>", {2}, True),  # exactly at k+a counts
        ("F[2,4] <A>", {4}, True),  # exactly at k+b counts
        ("F[2,4] <A>", {3}, True),
        ("F[2,4] <A>", {1}, False),  # one step before the window
        ("F[2,4] <A>", {5}, False),  # one step after it
        ("F[2,4] <A>", {1, 5, 6}, False),
        ("G[2,4] <!A>", {2}, False),  # the first instant of the window is read
        ("G[2,4] <!A>", {4}, False),  # and the last one
        ("G[2,4] <!A>", {1, 5, 6}, True),  # outside it nothing matters
        ("G[2,4] <A>", {2, 3, 4}, True),
        ("G[2,4] <A>", {2, 3}, False),
        ("G[2,4] <A>", {3, 4}, False),
        ("F[0,0] <A>", {1}, False),  # F[0,0] reads time 0 only, where x is on n0
        ("G[0,0] <!A>", {1, 2, 3, 4, 5, 6}, True),
    ],
)
def test_window_edges(task: str, times: set[int], expected: bool) -> None:
    problem = line({"A": ["n1"]}, [("x", [], "n0", task), ("clock", [], "n0", "G[0,6] true")])
    assert problem.horizon == 6
    evaluation = evaluate(problem, {"x": visits(times, 7), "clock": ["n0"] * 7})
    assert evaluation.agents[0].satisfied is expected


# Until, inclusive of k' (docs/design.md §3.2): phi1 must hold at every k'' in [k, k'], k' itself included.
@pytest.mark.parametrize(
    ("labels", "task", "path", "expected"),
    [
        # Walking n0 n1 n2 n3, A on n2 and n3, W on n2. At k'=2 A holds but <!W> fails AT k' itself, so k'=2
        # does not count; every later k' has <!W> false at t=2 inside [0, k']. A strict ("before k'") reading
        # would accept k'=2; the inclusive one rejects the whole until.
        ({"A": ["n2", "n3"], "W": ["n2"]}, "<!W> U[0,4] <A>", ["n0", "n1", "n2", "n3", "n3"], False),
        # Same walk, W nowhere on it: k'=2 is met (<!W> at 0, 1, 2).
        ({"A": ["n2", "n3"], "W": []}, "<!W> U[0,4] <A>", ["n0", "n1", "n2", "n3", "n3"], True),
        # <!W> is needed from k = 0, not from k + a: W on n1 at t=1 breaks it although the window is [2,4].
        ({"A": ["n2"], "W": ["n1"]}, "<!W> U[2,4] <A>", ["n0", "n1", "n2", "n2", "n2"], False),
        # After k' nothing is required of phi1: W on n3 at t=3 comes after k'=2.
        ({"A": ["n2"], "W": ["n3"]}, "<!W> U[0,4] <A>", ["n0", "n1", "n2", "n3", "n3"], True),
        # phi2 only outside the window (t=1 < a=2, then gone): false.
        ({"A": ["n1"], "W": []}, "<!W> U[2,4] <A>", ["n0", "n1", "n0", "n0", "n0"], False),
        # phi2 & phi1 at k'=k=0 (window [0,..]): true at once.
        ({"A": ["n0"], "W": []}, "<!W> U[0,4] <A>", ["n0"] * 5, True),
    ],
)
def test_until_is_inclusive_of_k_prime(
    labels: dict[str, list[str]], task: str, path: list[str], expected: bool
) -> None:
    problem = line(labels, [("x", [], "n0", task)])
    assert evaluate(problem, {"x": path}).agents[0].satisfied is expected


# CATs at time 0 only (horizon 0, trajectories of one node): x has no capabilities, h has c. A is on n1.
@pytest.mark.parametrize(
    ("task", "x_at", "h_at", "expected", "assisted"),
    [
        # Negated label <!A, {c,1}>: off A the label !A holds by itself (no assist) ...
        ("<!A, {c,1}>", "n0", "n0", True, False),
        # ... on A the label !A is false; h in the node gives n_c = 1 >= 1: holds through collaboration.
        ("<!A, {c,1}>", "n1", "n1", True, True),
        ("<!A, {c,1}>", "n1", "n0", False, False),
        ("<!A>", "n1", "n1", False, False),  # no aug part: the label alone decides
        # Negated CAT !<A, {c,1}>: false wherever the CAT holds, by label or by collaboration.
        ("!<A, {c,1}>", "n0", "n0", False, False),
        ("!<A, {c,1}>", "n0", "n1", True, False),  # held false: no assist
        ("!<A, {c,1}>", "n1", "n0", False, False),
        ("!<!A, {c,1}>", "n1", "n1", False, False),
        ("!<!A, {c,1}>", "n1", "n0", True, False),
    ],
)
def test_negated_cats_and_negated_labels(
    task: str, x_at: str, h_at: str, expected: bool, assisted: bool
) -> None:
    problem = line({"A": ["n1"]}, [("x", [], x_at, task), ("h", ["c"], h_at, "true")])
    x = evaluate(problem, {"x": [x_at], "h": [h_at]}).agents[0]
    assert x.satisfied is expected
    assert x.assists == ([Assist(time=0, cat=task, helpers=["h"])] if assisted else [])


# The paper's special cases (Sect. II-C) and count-0 parts. Everybody in n0, which does not carry A, so any
# CAT <A, ...> here can only hold through collaboration. h1, h2 have {c, d}; nobody has z.
@pytest.mark.parametrize(
    ("task", "x_caps", "expected", "helpers"),
    [
        # m_al = 3 > |I_d| = 2: the al part can never bind (n_d = 2 < 3), the carriers are always available.
        ("<A, {c,1}, {d,3}>", [], True, ["h1", "h2"]),
        # m_al = 2: n_d = 2 is not < 2, so the two d agents block each other.
        ("<A, {c,1}, {d,2}>", [], False, None),
        # m_aug = 3 > |I_c| = 2: can never be met.
        ("<A, {c,3}>", [], False, None),
        ("<A, {c,2}>", [], True, ["h1", "h2"]),
        # x's own capabilities do not count: n_j^c counts OTHER agents only (x has c, 2 others have c).
        ("<A, {c,3}>", ["c"], False, None),
        # A capability no agent has: n_z = 0. As aug part {z,1}: never met; as al part {z,1}: never binds.
        ("<A, {z,1}>", [], False, None),
        ("<A, {c,1}, {z,1}>", [], True, ["h1", "h2"]),
        # Count 0: n >= 0 always, so an aug part {z,0} is always met (no helper needed, none listed) ...
        ("<A, {z,0}>", [], True, []),
        # ... and n < 0 never, so an al part {d,0} always makes the carriers unavailable.
        ("<A, {c,1}, {d,0}>", [], False, None),
        # No aug part: the label alone decides, whatever the al part.
        ("<A, {}, {d,3}>", [], False, None),
        ("<A>", [], False, None),
    ],
)
def test_special_cases_of_cat_parts(
    task: str, x_caps: list[str], expected: bool, helpers: list[str] | None
) -> None:
    problem = line(
        {"A": ["n1"]},
        [("x", x_caps, "n0", task), ("h1", ["c", "d"], "n0", "true"), ("h2", ["c", "d"], "n0", "true")],
    )
    x = evaluate(problem, {"x": ["n0"], "h1": ["n0"], "h2": ["n0"]}).agents[0]
    assert x.satisfied is expected
    assert x.assists == ([] if helpers is None else [Assist(time=0, cat=task, helpers=helpers)])
    # With collaboration off every one of these is judged by the label A alone, which n0 does not carry.
    assert evaluate(problem, {"x": ["n0"], "h1": ["n0"], "h2": ["n0"]}, collaboration=False).agents[0] == (
        result("x", False, 0)
    )


def test_collaboration_off_still_honours_labels() -> None:
    problem = line({"A": ["n1"]}, [("x", [], "n1", "<A, {c,1}> & <!B, {c,1}>"), ("h", ["c"], "n1", "true")])
    # On n1: A by label; B is carried nowhere, so !B by label. Both hold without any collaboration.
    assert evaluate(problem, {"x": ["n1"], "h": ["n1"]}, collaboration=False).agents[0] == result(
        "x", True, 0
    )


# -- which CAT instances a satisfied task relies on (the witness rules of planner.evaluator) ----------------


A_C = "<A, {c,1}>"
B_C = "<B, {c,1}>"


@pytest.mark.parametrize(
    ("task", "expected"),
    [
        # x and h both stay in n0, which carries neither A nor B: <A,{c,1}> and <B,{c,1}> hold at every time
        # through h, and only through h.
        (f"{A_C} | {B_C}", [(0, A_C)]),  # Or: the first side that holds, left first
        (f"<A> | {B_C}", [(0, B_C)]),  # the left side fails, so the right one is relied on
        (f"{B_C} & {A_C}", [(0, A_C), (0, B_C)]),  # And: both, sorted by (time, text)
        (f"{A_C} -> {B_C}", [(0, B_C)]),  # Implies with a true left: only the right (the left is negated)
        (f"<A> -> {B_C}", []),  # left false: satisfied vacuously, nothing relied on
        (f"!!{A_C}", []),  # under a negation nothing is collected, even a double one
        (f"F[1,3] {A_C}", [(1, A_C)]),  # F: the earliest time in the window only
        (f"G[0,2] {A_C}", [(0, A_C), (1, A_C), (2, A_C)]),  # G: every time in the window
        # U: the earliest k' in [1,3] is 1; phi2 at k' = 1, phi1 at every k'' in [0, 1].
        (f"{B_C} U[1,3] {A_C}", [(0, B_C), (1, A_C), (1, B_C)]),
        # The same instance reached twice (through G and through F) is listed once.
        (f"G[0,1] {A_C} & F[0,1] {A_C}", [(0, A_C), (1, A_C)]),
        # An unsatisfied task lists nothing, though <A,{c,1}> did hold through collaboration.
        (f"{A_C} & <Z>", []),
        ("true", []),
    ],
)
def test_assists_follow_the_witness_rules(task: str, expected: list[tuple[int, str]]) -> None:
    problem = line({"A": ["n1"], "B": ["n2"]}, [("x", [], "n0", task), ("h", ["c"], "n0", "true")])
    length = problem.horizon + 1
    x = evaluate(problem, {"x": ["n0"] * length, "h": ["n0"] * length}).agents[0]
    assert x.assists == [Assist(time=t, cat=cat, helpers=["h"]) for t, cat in expected]


def test_eventually_witness_is_the_first_time_the_child_holds() -> None:
    # h reaches x's node n0 only at t=2 (n2 -> n1 -> n0), and stays: F[0,3] <A,{c,1}> first holds at t=2.
    problem = line({"A": ["n3"]}, [("x", [], "n0", f"F[0,3] {A_C}"), ("h", ["c"], "n2", "true")])
    x = evaluate(problem, {"x": ["n0"] * 4, "h": ["n2", "n1", "n0", "n0"]}).agents[0]
    assert x == result("x", True, 0, [Assist(time=2, cat=A_C, helpers=["h"])])


# -- the bridge clause of the disaster-response example, as a collaboration-counted cap ---------------------


@pytest.mark.parametrize(("on_bridge", "expected"), [(1, True), (2, True), (3, False)])
def test_bridge_cap_counts_other_wheeled_agents(on_bridge: int, expected: bool) -> None:
    # <!Bridge,{wheels,2}> is false on the Bridge node by label, so there it holds only with >= 2 OTHER
    # wheeled agents: the clause allows at most two wheeled agents on the bridge. "air" has no wheels.
    clause = "!(<Bridge> & <!Bridge, {wheels,2}>)"
    starts = {f"g{i}": "n1" if i < on_bridge else "n0" for i in range(3)} | {"air": "n1"}
    agents = [(f"g{i}", ["wheels"], starts[f"g{i}"], clause) for i in range(3)] + [
        ("air", ["carry"], "n1", "true")
    ]
    evaluation = evaluate(line({"Bridge": ["n1"]}, agents), {a: [s] for a, s in starts.items()})
    satisfied = [r.satisfied for r in evaluation.agents]
    assert satisfied == [expected] * on_bridge + [True] * (3 - on_bridge) + [True]
    assert all(r.assists == [] for r in evaluation.agents)  # relied on being false: no assist


# -- motion, graphs and edges --------------------------------------------------------------------------------


def graph_problem(*, undirected: bool) -> Problem:
    # a -> b -> c, directed unless ``undirected``; Goal on c.
    return load_problem(
        {
            "environment": {
                "graph": {
                    "nodes": ["a", "b", "c"],
                    "edges": [["a", "b"], ["b", "c"]],
                    "undirected": undirected,
                },
                "labels": {"Goal": ["c"]},
            },
            "agents": [{"id": "x", "capabilities": [], "start": "a", "task": "F[0,3] <Goal>"}],
        }
    )


def test_graph_environment_follows_directed_edges() -> None:
    problem = graph_problem(undirected=False)
    assert evaluate(problem, {"x": ["a", "b", "c", "c"]}).agents == [result("x", True, 2)]
    assert evaluate(problem, {"x": ["a", "a", "b", "c"]}).agents == [result("x", True, 2)]
    assert evaluate(problem, {"x": ["a", "a", "a", "a"]}).agents == [result("x", False, 0)]
    with pytest.raises(TrajectoryError) as err:
        evaluate(problem, {"x": ["a", "b", "a", "b"]})  # b -> a is not an edge
    assert (err.value.path, err.value.message) == (
        "agents[0].trajectory[2]",
        "step from 'b' at time 1 to 'a' at time 2 is neither a stay nor along an edge",
    )
    # With "undirected": true the reverse edge exists; every non-stay step costs 1.
    back_and_forth = evaluate(graph_problem(undirected=True), {"x": ["a", "b", "a", "b"]})
    assert back_and_forth.agents == [result("x", False, 3)]
    assert back_and_forth.objective == -53


def test_check_trajectories_returns_indices_in_problem_order() -> None:
    problem = case_study()
    # Given out of order; node "r,c" of a 5x5 grid has index 5r + c.
    positions = check_trajectories(problem, dict(reversed(list(FIGURE_4.items()))))
    assert positions[0] == [12, 7, 7, 2, 1, 0, 0, 0, 1, 2, 2]
    assert positions[1] == [12, 7] + [2] * 9
    assert positions[2] == [12, 12, 7] + [2] * 8
    # (id, trajectory) pairs are accepted too.
    assert check_trajectories(problem, list(FIGURE_4.items())) == positions


def with_change(change: Mapping[str, Any] | None = None, drop: str | None = None) -> dict[str, Any]:
    return {k: v for k, v in {**FIGURE_4, **(change or {})}.items() if k != drop}


@pytest.mark.parametrize(
    ("trajectories", "path", "message"),
    [
        (with_change(drop="ground2"), "agents", "no trajectory for agent 'ground2'"),
        (
            with_change({"rover9": hold(["2,2"])}),
            "agents[3].id",
            "unknown agent id 'rover9'; the problem's agents are 'aerial1', 'ground1', 'ground2'",
        ),
        (
            [*FIGURE_4.items(), ("ground1", FIGURE_4["ground1"])],
            "agents[3].id",
            "duplicate agent id 'ground1' (first at agents[1])",
        ),
        (
            with_change({"ground1": FIGURE_4["ground1"][:10]}),
            "agents[1].trajectory",
            "has 10 entries; expected T_p + 1 = 11 (times 0..10)",
        ),
        (
            with_change({"ground1": [*FIGURE_4["ground1"], "0,2"]}),
            "agents[1].trajectory",
            "has 12 entries; expected T_p + 1 = 11 (times 0..10)",
        ),
        (
            with_change({"ground1": []}),
            "agents[1].trajectory",
            "has 0 entries; expected T_p + 1 = 11 (times 0..10)",
        ),
        (
            with_change({"ground1": "2,2"}),
            "agents[1].trajectory",
            "must be a list of node ids, not a string",
        ),
        (
            with_change({"ground2": hold(["2,2", "2,2", "1,2", "5,5"])}),
            "agents[2].trajectory[3]",
            "unknown node id '5,5'",
        ),
        (
            with_change({"ground2": hold(["2,2", "2,2", "1,2", 7])}),  # type: ignore[list-item]
            "agents[2].trajectory[3]",
            "unknown node id 7",
        ),
        (
            with_change({"ground1": hold(["2,1", "1,1", "0,1", "0,2"])}),
            "agents[1].trajectory[0]",
            "starts at '2,1' but agent 'ground1' starts at '2,2'",
        ),
        (
            with_change({"ground1": hold(["2,2", "1,2", "0,2", "0,4"])}),  # jumps a column
            "agents[1].trajectory[3]",
            "step from '0,2' at time 2 to '0,4' at time 3 is neither a stay nor along an edge",
        ),
        (
            with_change({"aerial1": hold(["2,2", "1,1"])}),  # diagonal
            "agents[0].trajectory[1]",
            "step from '2,2' at time 0 to '1,1' at time 1 is neither a stay nor along an edge",
        ),
        (
            with_change({"aerial1": hold(["2,2", "2,3", "2,4", "2,0"])}),  # no wrap-around on a grid
            "agents[0].trajectory[3]",
            "step from '2,4' at time 2 to '2,0' at time 3 is neither a stay nor along an edge",
        ),
    ],
)
def test_malformed_trajectories_are_rejected(trajectories: Any, path: str, message: str) -> None:
    problem = case_study()
    with pytest.raises(TrajectoryError) as err:
        check_trajectories(problem, trajectories)
    assert (err.value.path, err.value.message) == (path, message)
    assert str(err.value) == f"{path}: {message}"
    with pytest.raises(TrajectoryError) as again:  # evaluate validates first, with the same error
        evaluate(problem, trajectories)
    assert str(again.value) == str(err.value)


# -- robustness of the oracle itself -------------------------------------------------------------------------


def test_reading_past_the_horizon_is_an_explicit_internal_error() -> None:
    # A Problem whose horizon is smaller than its task's (never produced by load_problem) makes the
    # recursion read time 5 of a 4-entry trajectory: reported as a PlannerError, not an IndexError.
    problem = dataclasses.replace(line({"A": ["n1"]}, [("x", [], "n0", "F[5,5] <A>")]), horizon=3)
    with pytest.raises(PlannerError) as err:
        evaluate(problem, {"x": ["n0"] * 4})
    assert err.type is PlannerError
    assert str(err.value) == "internal error: a formula read time 5 outside 0..3"


def test_formula_at_the_depth_limit_and_nested_windows() -> None:
    # 99 negations over <A> (depth 100, the default limit): x is not at A, so an odd count makes it true.
    deep = line({"A": ["n1"]}, [("x", [], "n0", "!" * 99 + "<A>")])
    assert evaluate(deep, {"x": ["n0"]}).agents[0].satisfied is True
    # Eight nested G[0,2] (horizon 16): true iff x never visits A in 0..16; memoised, so this is instant.
    nested = line({"A": ["n1"]}, [("x", [], "n0", "G[0,2] " * 8 + "<!A>")])
    assert evaluate(nested, {"x": ["n0"] * 17}).agents[0].satisfied is True
    assert evaluate(nested, {"x": ["n0"] * 16 + ["n1"]}).agents[0].satisfied is False
