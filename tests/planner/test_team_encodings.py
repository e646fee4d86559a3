"""Both encodings against brute force on tiny random instances with team tasks and required tasks
(docs/design.md §10).

Brute force scores EVERY group trajectory with the reference evaluator: the optimum is the best objective
among the trajectories that satisfy every required task, and there is none exactly when the answer must be
``infeasible``. A reported conflict must itself be infeasible (no trajectory satisfies all its tasks) and
minimal (dropping any one of its tasks leaves a trajectory that satisfies the rest), again by brute force.
The instances reuse the tiny worlds of ``test_cpsat.py`` (agents' tasks with every operator and CAT shape)
and add random team tasks: counts 0-2, at least and at most, negated labels, agent atoms, every operator.
"""

from __future__ import annotations

import random
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import replace
from functools import cache
from typing import Any

import pytest

from planner.encodings import cpsat
from planner.encodings.base import RawSolution, SolveParams
from planner.encodings.cpsat import (
    DEFAULT_CONFIG,
    AgentFacts,
    SearchStats,
    relaxed_facts,
    solve_with_config,
    visit_facts,
)
from planner.encodings.cpsat_bounds import _merged
from planner.evaluator import Evaluation, evaluate
from planner.formula import (
    AgentAt,
    Always,
    And,
    Count,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Until,
    walk,
)
from planner.plan import Plan
from planner.problem import Encoding, Problem, load_problem
from planner.solve import solve
from planner.syntax import to_text
from tests.planner.seeds import over_seeds, seeds
from tests.planner.test_cpsat import (
    CAPABILITIES,
    LABELS,
    group_trajectories,
    named,
    params_for,
    tiny_problem,
)

MAX_TRAJECTORIES = 1500
"""Tiny worlds only: brute force evaluates every group trajectory (and again per conflict check)."""


def random_team_atom(rng: random.Random, agents: Sequence[str]) -> Formula:
    """Mostly labels and capabilities that occur (Z, carried nowhere, and c3, held by nobody, fold)."""
    label = rng.choice((*LABELS[:2], *LABELS))
    if rng.random() < 0.25:
        return AgentAt(rng.choice(agents), label, rng.random() < 0.3)
    capability = rng.choice((*CAPABILITIES[:2], *CAPABILITIES))
    return Count(capability, label, rng.randint(0, 2), rng.random() < 0.4, rng.random() < 0.3)


def random_team_formula(rng: random.Random, agents: Sequence[str], budget: int, horizon: int) -> Formula:
    """Any operator over team atoms, horizon at most ``horizon``."""
    if budget <= 1 or rng.random() < 0.2:
        return random_team_atom(rng, agents)
    op = rng.choice(("!", "&", "|", "->", "F", "G", "U", "U"))
    if op == "!":
        return Not(random_team_formula(rng, agents, budget - 1, horizon))
    if op in ("&", "|", "->") or horizon == 0:
        left = random_team_formula(rng, agents, budget // 2, horizon)
        right = random_team_formula(rng, agents, budget - budget // 2 - 1, horizon)
        return And(left, right) if op == "&" else Or(left, right) if op == "|" else Implies(left, right)
    b = rng.randint(0, horizon)
    a = rng.randint(0, b)
    if op == "U":
        left = random_team_formula(rng, agents, budget // 2, horizon - b)
        return Until(a, b, left, random_team_formula(rng, agents, budget - budget // 2 - 1, horizon - b))
    child = random_team_formula(rng, agents, budget - 1, horizon - b)
    return Eventually(a, b, child) if op == "F" else Always(a, b, child)


def team_problem(seed: int) -> Problem:
    """A tiny world of test_cpsat with one or two team tasks; every other seed has required tasks."""
    for attempt in range(20):
        base = tiny_problem(1000 + 37 * seed + attempt)
        if count(base) <= MAX_TRAJECTORIES:
            break
    rng = random.Random(seed)
    ids = [agent.id for agent in base.agents]
    horizon = max(base.horizon, 1)
    team = []
    for t in range(rng.choice((1, 2, 2))):
        task = random_team_formula(rng, ids, rng.randint(2, 6), horizon)
        entry: dict[str, Any] = {
            "id": f"team{t}",
            "task": to_text(task),
            "required": seed % 2 == 1 and t == 0,
        }
        if rng.random() < 0.5:
            entry["weight"] = rng.randint(1, 80)
        team.append(entry)
    agents = [
        {
            "id": a.id,
            "capabilities": sorted(a.capabilities),
            "start": base.nodes[a.start],
            "task": to_text(a.task),
            "required": seed % 4 == 3 and j == 0,
        }
        for j, a in enumerate(base.agents)
    ]
    spec = {"environment": environment_of(base), "agents": agents, "team_tasks": team}
    problem = load_problem(spec)
    if count(problem) > MAX_TRAJECTORIES:  # the team task's horizon grew it: take the agents' horizon
        for entry in team:
            entry["task"] = to_text(random_team_formula(rng, ids, 3, base.horizon))
        problem = load_problem(spec)
    return problem.with_options(
        M=max(base.options.M, problem.horizon + 1), collaboration=base.options.collaboration
    )


def environment_of(problem: Problem) -> dict[str, Any]:
    labels = {label: [problem.nodes[q] for q in sorted(nodes)] for label, nodes in problem.labels.items()}
    if problem.grid is not None:
        rows, cols = problem.grid
        return {"grid": {"rows": rows, "cols": cols}, "labels": labels}
    edges = [
        [problem.nodes[q], problem.nodes[q2]]
        for q, succ in enumerate(problem.successors)
        for q2 in succ
        if q2 != q
    ]
    return {"graph": {"nodes": list(problem.nodes), "edges": edges}, "labels": labels}


def count(problem: Problem) -> int:
    total = 1
    for agent in problem.agents:
        reach: list[tuple[int, ...]] = [(agent.start,)]
        for _ in range(problem.horizon):
            reach = [(*p, nxt) for p in reach for nxt in problem.successors[p[-1]]]
        total *= len(reach)
    return total


def evaluations(problem: Problem) -> list[Evaluation]:
    return [evaluate(problem, named(problem, group)) for group in group_trajectories(problem)]


def satisfiable(scored: Sequence[Evaluation], ids: set[str], problem: Problem) -> bool:
    """Some trajectory satisfies every task in ``ids``."""
    for evaluation in scored:
        held = {r.id for r in evaluation.agents if r.satisfied} | {
            t.id for t in evaluation.team_tasks if t.satisfied
        }
        if ids <= held:
            return True
    return False


SEEDS = seeds(24)


@cache
def case(seed: int) -> tuple[Problem, list[Evaluation]]:
    problem = team_problem(seed)
    return problem, evaluations(problem)


def test_the_instances_cover_the_team_features() -> None:
    seen: Counter[str] = Counter()
    for seed in SEEDS:
        problem, scored = case(seed)
        feasible = any(not e.unmet_required for e in scored)
        if problem.required_ids():
            seen["required, feasible" if feasible else "required, infeasible"] += 1
        for task in problem.team_tasks:
            seen["weight given" if task.weight is not None else "default weight"] += 1
            for node in walk(task.task):
                seen[type(node).__name__] += 1
                if isinstance(node, Count):
                    seen[f"count {node.count}"] += 1
                    seen["at most" if node.at_most else "at least"] += 1
                    seen["negated"] += node.negated
        seen["team task satisfied in some plan"] += any(t.satisfied for e in scored for t in e.team_tasks)
    for feature in (
        "required, feasible",
        "required, infeasible",
        "weight given",
        "default weight",
        "Count",
        "AgentAt",
        "Not",
        "Until",
        "Eventually",
        "Always",
        "count 0",
        "count 1",
        "count 2",
        "at most",
        "at least",
        "negated",
        "team task satisfied in some plan",
    ):
        assert seen[feature] > 0, (feature, seen)


def assert_minimal_conflict(problem: Problem, scored: list[Evaluation], conflict: Sequence[str]) -> None:
    """``conflict`` names required tasks that no trajectory satisfies together, none of them superfluous."""
    assert conflict, conflict
    named_ids = set(conflict)
    assert named_ids <= set(problem.required_ids())
    assert not satisfiable(scored, named_ids, problem)
    for task_id in named_ids:
        assert satisfiable(scored, named_ids - {task_id}, problem), (task_id, conflict)


def check_against_brute_force(problem: Problem, scored: list[Evaluation], plan: Plan) -> None:
    allowed = [e.objective for e in scored if not e.unmet_required]
    if not allowed:
        assert plan.status == "infeasible", plan.status
        assert_minimal_conflict(problem, scored, plan.conflict or [])
        return
    assert plan.status == "optimal", plan.status
    assert plan.objective == max(allowed)
    assert plan.conflict is None
    trajectories = {a.id: a.trajectory for a in plan.agents}
    again = evaluate(problem, trajectories)
    assert again.objective == plan.objective and not again.unmet_required
    assert [t.model_dump() for t in again.team_tasks] == [t.model_dump() for t in plan.team_tasks]


@over_seeds(SEEDS)
def test_cpsat_agrees_with_brute_force(seed: int) -> None:
    problem, scored = case(seed)
    check_against_brute_force(problem, scored, solved(problem, "cpsat"))


@over_seeds([*SEEDS[::2], *SEEDS[1::4]])
def test_paper_agrees_with_brute_force(seed: int) -> None:
    problem, scored = case(seed)
    check_against_brute_force(problem, scored, solved(problem, "paper"))


def solved(problem: Problem, encoding: Encoding) -> Plan:
    return solve(problem.with_options(encoding=encoding, time_limit_s=60, num_workers=1))


# -- required tasks: the conflict named ------------------------------------------------------------------


def two_nodes(team_tasks: list[dict[str, Any]], r1_required: bool = False) -> Problem:
    """Two nodes p -- q (A on q); r0 {c1} starts at p (F[0,2] <A>), r1 {c2} at q (G[0,2] <A>); T_p = 2."""
    return load_problem(
        {
            "environment": {
                "graph": {"nodes": ["p", "q"], "edges": [["p", "q"]], "undirected": True},
                "labels": {"A": ["q"]},
            },
            "agents": [
                {"id": "r0", "capabilities": ["c1"], "start": "p", "task": "F[0,2] <A>"},
                {
                    "id": "r1",
                    "capabilities": ["c2"],
                    "start": "q",
                    "task": "G[0,2] <A>",
                    "required": r1_required,
                },
            ],
            "team_tasks": team_tasks,
        }
    )


STAY: dict[str, Any] = {"id": "stay-on-A", "task": "G[1,2] agent(r0 @ A)"}
LEAVE: dict[str, Any] = {"id": "leave-A", "task": "F[1,2] agent(r0 @ !A)"}
HARMLESS: dict[str, Any] = {"id": "harmless", "task": "count(c1 @ !A) <= 1"}
"""stay-on-A and leave-A can each hold, never both; harmless holds in every plan (only r0 has c1)."""


@pytest.mark.parametrize("encoding", ["cpsat", "paper"])
def test_two_tasks_that_conflict_only_together_are_both_named(encoding: Encoding) -> None:
    tasks = [{**STAY, "required": True}, {**LEAVE, "required": True}, {**HARMLESS, "required": True}]
    plan = solved(two_nodes(tasks, r1_required=True), encoding)
    assert (plan.status, plan.objective, plan.agents, plan.team_tasks) == ("infeasible", None, [], [])
    assert plan.conflict == ["stay-on-A", "leave-A"]


@pytest.mark.parametrize("encoding", ["cpsat", "paper"])
def test_a_required_task_that_never_holds_is_named_alone(encoding: Encoding) -> None:
    # Nobody has c3, so count(c3 @ A) >= 1 holds in no plan; r1's required task and harmless can hold.
    never = {"id": "no-lifter", "task": "F[0,2] count(c3 @ A) >= 1", "required": True}
    plan = solved(two_nodes([{**HARMLESS, "required": True}, never], r1_required=True), encoding)
    assert (plan.status, plan.conflict) == ("infeasible", ["no-lifter"])


@pytest.mark.parametrize("encoding", ["cpsat", "paper"])
def test_a_satisfiable_required_task_changes_the_optimum(encoding: Encoding) -> None:
    # stay-on-A weighs 100. Free: r0 walks to A at t=1 and stays (1 move, 49), r1 stays on A (50),
    # stay-on-A +100, leave-A -50, harmless +50: 199. With leave-A required, the best is r0 = p, p, q (1
    # move, F[0,2] <A> at t=2: 49; off A at t=1): 49 + 50 - 100 + 50 + 50 = 99 (p, q, p scores 98).
    free = [{**STAY, "weight": 100}, LEAVE, HARMLESS]
    assert solved(two_nodes(free), encoding).objective == 199
    plan = solved(two_nodes([{**STAY, "weight": 100}, {**LEAVE, "required": True}, HARMLESS]), encoding)
    assert (plan.status, plan.objective) == ("optimal", 99)
    assert [t.satisfied for t in plan.team_tasks] == [False, True, True]
    assert [a.trajectory for a in plan.agents] == [["p", "p", "q"], ["q", "q", "q"]]


def test_random_team_formulas_print_and_parse_back_in_both_forms() -> None:
    from planner.formula_json import formula_from_json, formula_to_json
    from planner.syntax import parse

    rng = random.Random(7)
    for _ in range(300):
        formula = random_team_formula(rng, ["r0", "r1", "Agent 2"], rng.randint(1, 9), 4)
        assert parse(to_text(formula), team=True) == formula, to_text(formula)
        assert formula_from_json(formula_to_json(formula), team=True) == formula


# -- the decoupled bound beside team and required tasks (docs/design.md §4.1, §10.3) ------------------------


def all_facts(problem: Problem) -> AgentFacts:
    """The relaxed solves' facts and the visits', merged as the solve merges them."""
    params = params_for(problem)
    relaxed = relaxed_facts(problem, params, DEFAULT_CONFIG, time.perf_counter() + 60)
    return _merged(relaxed, visit_facts(problem, params))


@over_seeds(SEEDS)
def test_the_decoupled_bound_holds_beside_team_and_required_tasks(seed: int) -> None:
    """The facts are about each agent's own task in every plan, so team tasks (which only add weight * rho)
    and required tasks (which only remove plans) leave them true: brute force over every group trajectory,
    required tasks met or not. The team bound plus the team tasks' weights is at least every objective."""
    problem, scored = case(seed)
    facts = all_facts(problem)
    for j in range(len(problem.agents)):
        results = [e.agents[j] for e in scored]
        assert facts.upper_bounds.get(j, problem.options.M) >= max(r.performance for r in results), j
        if j in facts.unsatisfiable:
            assert not any(r.satisfied for r in results), j
        floor = facts.motion_floor.get(j, 0)
        assert all(r.motion_cost >= floor for r in results if r.satisfied), j
    weights = sum(problem.team_weight(t) for t in problem.team_tasks)
    bound = facts.team_bound(len(problem.agents), problem.options.M, team_weights=weights)
    assert bound is not None and bound >= max(e.objective for e in scored)


@over_seeds(SEEDS)
def test_cpsat_with_the_relaxed_bounds_first_agrees_with_brute_force(seed: int) -> None:
    """The solve with the relaxed solves before the team model (no quick solve first), so that their facts
    prune and cut the model: the brute-force optimum, or ``infeasible`` with a minimal conflict."""
    problem, scored = case(seed)
    raw = solve_with_config(problem, params_for(problem), replace(DEFAULT_CONFIG, quick_solve_s=0.0))
    allowed = [e.objective for e in scored if not e.unmet_required]
    if not allowed:
        assert raw.status == "infeasible", raw
        assert_minimal_conflict(problem, scored, raw.conflict or [])
        return
    assert (raw.status, raw.objective) == ("optimal", max(allowed))
    assert raw.bound is None or raw.bound >= max(allowed)
    assert raw.trajectories is not None
    again = evaluate(problem, named(problem, raw.trajectories))
    assert again.objective == raw.objective and not again.unmet_required


def test_the_facts_are_exercised_beside_team_tasks() -> None:
    """The instances above reach agents decided unsatisfied and motion floors, with and without required
    tasks, so the two tests above check the pruning and the cuts, not only the bound."""
    seen: Counter[str] = Counter()
    for seed in SEEDS:
        problem, _ = case(seed)
        facts = all_facts(problem)
        kind = "required" if problem.required_ids() else "soft"
        seen[f"unsatisfiable, {kind}"] += len(facts.unsatisfiable)
        # A required agent decided unsatisfiable: the conflict found before any search.
        refuted = [j for j in facts.unsatisfiable if problem.agents[j].required]
        seen["unsatisfiable, the agent required"] += len(refuted)
        seen[f"floor, {kind}"] += sum(1 for f in facts.motion_floor.values() if f > 0)
    features = ("unsatisfiable, required", "unsatisfiable, soft", "floor, required", "floor, soft")
    for feature in (*features, "unsatisfiable, the agent required"):
        assert seen[feature] > 0, (feature, seen)


def lone_carrier(required: bool) -> Problem:
    """r0 {c1} on the 1x3 line, A two moves away; the team task needs two c1 agents on A, which this team
    never has, so it always scores -weight. Required, r0's task cannot hold (reach A, yet stay on B, its
    start, throughout)."""
    return load_problem(
        {
            "environment": {"grid": {"rows": 1, "cols": 3}, "labels": {"A": ["0,2"], "B": ["0,0"]}},
            "agents": [
                {
                    "id": "r0",
                    "capabilities": ["c1"],
                    "start": "0,0",
                    "task": "F[0,3] <A> & G[0,3] <B>" if required else "F[0,3] <A>",
                    "required": required,
                }
            ],
            "team_tasks": [{"id": "pair", "task": "F[0,3] count(c1 @ A) >= 2", "weight": 50}],
        }
    )


def test_the_relaxed_solve_of_an_agent_leaves_the_team_tasks_out() -> None:
    """Worked by hand: r0 reaches A in 2 moves, P_0 = 50 - 2 = 48; the team task never holds (-50). With the
    team task inside r0's relaxed model its optimum would be 48 - 50 = -2 < M - T_p = 47, deciding r0
    unsatisfied and losing the optimum 48 - 50 = -2 (for -50 - 50 = -100)."""
    problem = lone_carrier(required=False)
    facts = relaxed_facts(problem, params_for(problem), DEFAULT_CONFIG, time.perf_counter() + 60)
    assert dict(facts.upper_bounds) == {0: 48.0} and dict(facts.motion_floor) == {0: 2}
    assert not facts.unsatisfiable
    raw = solve_with_config(problem, params_for(problem), replace(DEFAULT_CONFIG, quick_solve_s=0.0))
    assert (raw.status, raw.objective, raw.bound) == ("optimal", -2, -2)


def test_a_required_task_the_facts_refute_is_the_conflict_alone() -> None:
    """r0 must reach A and stay on B throughout, which no trajectory does, though each visit alone is
    possible (the visits see nothing). Its relaxed solve, where the task is not required, proves it
    unsatisfiable (required there, the relaxed model would be infeasible and prove nothing); the team model
    then refutes it without a search: ``infeasible``, conflict ["r0"], and no CP-SAT phase ran."""
    problem = lone_carrier(required=True)
    params = params_for(problem)
    assert not visit_facts(problem, params).unsatisfiable
    assert relaxed_facts(problem, params, DEFAULT_CONFIG, time.perf_counter() + 60).unsatisfiable == {0}
    stats = SearchStats()
    raw = solve_with_config(problem, params, DEFAULT_CONFIG, None, None, stats)
    assert (raw.status, raw.conflict) == ("infeasible", ["r0"])
    assert stats.relaxed_s > 0 and stats.phases == []


def test_required_tasks_get_the_relaxed_solves_first_and_one_solve_with_the_whole_limit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """No quick 1 s solve before the relaxed ones for a problem with required tasks: its one solve shrinks a
    conflict within the whole limit (docs/design.md §10.3), not within the quick solve's second. Without
    required tasks the quick solve comes first (and proves this small problem)."""
    limits: list[float] = []
    real = cpsat._solve_team

    def recording(problem: Problem, params: SolveParams, *args: Any, **kwargs: Any) -> RawSolution:
        limits.append(params.time_limit_s)
        return real(problem, params, *args, **kwargs)

    monkeypatch.setattr(cpsat, "_solve_team", recording)
    for required, expected in ((False, [10.0, 1.0]), (True, None)):
        limits.clear()
        problem = lone_carrier(required=False)
        if required:
            agents = (replace(problem.agents[0], required=True),)
            problem = replace(problem, agents=agents)
        raw = solve_with_config(problem, params_for(problem, time_limit_s=10), DEFAULT_CONFIG)
        assert raw.status == "optimal"
        if expected is not None:
            assert limits == expected
        else:
            assert len(limits) == 2 and limits[0] == 10.0 and 9.0 < limits[1] < 10.0, limits
