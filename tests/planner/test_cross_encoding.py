"""The two encodings against each other and against the reference evaluator (docs/design.md §4).

docs/design.md §4 asks for two encodings that return the same optimal objective on every instance, and for
every plan to pass the reference evaluator (§4.3, §8.5: "the evaluator is the oracle"). This module checks
both on seeded random instances from :func:`planner.instances.random_small_problem`, counts in the test
that those instances really use every operator, every kind of CAT part and both collaboration settings (so
a change of the generator cannot silently thin the cross-check), and pins the paper's case-study numbers
(``tests/fixtures/case_study_expected.json``) on both encodings.

Sizes are chosen for the paper's MIP (SCIP, one thread): the 48 fast instances take about 10 s with ``paper``
on a busy 2-core machine (the slowest about 2.5 s); 140 more, some with bigger formulas, are marked slow.
"""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from planner.evaluator import evaluate
from planner.formula import Cat, Formula, Implies, Not, children, walk
from planner.instances import random_small_problem
from planner.plan import Plan
from planner.problem import Encoding, Options, Problem, load_problem
from planner.solve import solve
from tests.conftest import EXPECTED, fixture
from tests.planner.seeds import seeds

TIME_LIMIT_S = 120.0
"""Generous per-solve limit: every instance here is proven optimal in seconds; the limit guards a hang."""


@dataclass(frozen=True)
class Family:
    """A range of seeds drawn with one set of :func:`random_small_problem` size parameters."""

    name: str
    seeds: range
    max_side: int
    max_agents: int
    max_horizon: int
    budget: int = 7

    def draw(self, seed: int) -> dict[str, Any]:
        return random_small_problem(
            seed,
            max_side=self.max_side,
            max_agents=self.max_agents,
            max_horizon=self.max_horizon,
            budget=self.budget,
        )


# The brief's range (issue 3 item 8): grids 2x2 to 5x5, 2 to 4 agents, horizons up to 8. SLOW adds more seeds
# and a family of bigger formulas (budget 10: deeper nesting, more CATs per task).
# FAST moves under a soak (tests/planner/seeds.py); SLOW and the monotone pool stay where they are.
FAST = (Family("small", seeds(48), max_side=5, max_agents=4, max_horizon=8),)
SLOW = (
    Family("more", range(1000, 1100), max_side=5, max_agents=4, max_horizon=8),
    Family("deep", range(500, 540), max_side=5, max_agents=4, max_horizon=10, budget=10),
)
MONOTONE_POOL = Family("pool", range(300, 400), max_side=5, max_agents=4, max_horizon=8)
FIXTURE_NAMES = sorted(EXPECTED)


def cases(families: Iterable[Family]) -> list[tuple[str, int]]:
    return [(family.name, seed) for family in families for seed in family.seeds]


def case_id(case: tuple[str, int]) -> str:
    return f"{case[0]}-{case[1]}"


FAMILIES = {family.name: family for family in (*FAST, *SLOW, MONOTONE_POOL)}


@functools.cache
def problem_of(family: str, seed: int) -> Problem:
    return load_problem(FAMILIES[family].draw(seed))


@functools.cache
def fixture_problem(name: str) -> Problem:
    return load_problem(fixture(name))


def solve_with(problem: Problem, encoding: Encoding, collaboration: bool | None = None) -> Plan:
    """Solve with ``encoding`` (and optionally another collaboration setting) through solve()."""
    changes: dict[str, Any] = {"encoding": encoding, "time_limit_s": TIME_LIMIT_S}
    if collaboration is not None:
        changes["collaboration"] = collaboration
    return solve(problem, Options.model_validate({**problem.options.model_dump(), **changes}))


def solved(family: str, seed: int, encoding: Encoding, collaboration: bool | None = None) -> Plan:
    """The plan of one random instance; cached, since several tests below read the same cpsat plans."""
    problem = problem_of(family, seed)
    setting = problem.options.collaboration if collaboration is None else collaboration
    return _solved(family, seed, encoding, setting)


@functools.cache
def _solved(family: str, seed: int, encoding: Encoding, collaboration: bool) -> Plan:
    return solve_with(problem_of(family, seed), encoding, collaboration)


@functools.cache
def solved_fixture(name: str, encoding: Encoding) -> Plan:
    return solve_with(fixture_problem(name), encoding)


def assert_verified_optimum(problem: Problem, plan: Plan, encoding: str) -> None:
    """The plan is proven optimal and the reference evaluator gives it exactly the plan's scores."""
    assert plan.status == "optimal", plan
    assert plan.encoding == encoding
    assert plan.objective is not None
    assert plan.bound == plan.objective
    assert plan.gap == 0.0
    assert plan.horizon == problem.horizon
    assert [agent.id for agent in plan.agents] == [agent.id for agent in problem.agents]
    scored = evaluate(
        problem, {agent.id: agent.trajectory for agent in plan.agents}, collaboration=plan.collaboration
    )
    assert scored.objective == plan.objective
    assert sum(agent.performance for agent in plan.agents) == plan.objective
    for result, agent in zip(scored.agents, plan.agents, strict=True):
        assert len(agent.trajectory) == problem.horizon + 1
        assert result.model_dump() == agent.model_dump(exclude={"trajectory"})


# -- the instance set really covers the language -------------------------------------------------------------


def polarities(formula: Formula, positive: bool = True) -> Iterator[tuple[Cat, bool]]:
    """Every CAT occurrence with its polarity: ``!`` and the left side of ``->`` flip it (§3.2)."""
    if isinstance(formula, Cat):
        yield formula, positive
    elif isinstance(formula, Not):
        yield from polarities(formula.child, not positive)
    elif isinstance(formula, Implies):
        yield from polarities(formula.left, not positive)
        yield from polarities(formula.right, positive)
    else:
        for child in children(formula):
            yield from polarities(child, positive)


def coverage(problems: Iterable[Problem]) -> Counter[str]:
    """What a set of problems exercises, by name: operators, CAT shapes, team sizes, settings."""
    found: Counter[str] = Counter()
    for problem in problems:
        found[f"collaboration {'on' if problem.options.collaboration else 'off'}"] += 1
        found[f"agents {len(problem.agents)}"] += 1
        assert problem.grid is not None
        found[f"side {min(problem.grid)}"] += 1
        found[f"side {max(problem.grid)}"] += 1
        found[f"horizon {problem.horizon}"] += 1
        for agent in problem.agents:
            for node in walk(agent.task):
                found[type(node).__name__] += 1
                if isinstance(node, Cat):
                    found["negated label"] += node.negated
                    found["al without aug"] += node.aug is None and node.al is not None
                    for kind, part in (("aug", node.aug), ("al", node.al)):
                        if part is not None:
                            found[f"{kind} count {part.count}"] += 1
            found["CAT under negation"] += any(not positive for _, positive in polarities(agent.task))
    return found


OPERATORS = ("TrueF", "FalseF", "Cat", "Not", "And", "Or", "Implies", "Eventually", "Always", "Until")
CAT_SHAPES = (
    "negated label",
    "al without aug",
    *(f"{kind} count {count}" for kind in ("aug", "al") for count in (0, 1, 2)),
    "CAT under negation",
)


@pytest.mark.parametrize("families", [FAST, SLOW], ids=["fast", "slow"])
def test_the_instance_sets_cover_every_operator_cat_shape_and_setting(families: tuple[Family, ...]) -> None:
    found = coverage(problem_of(name, seed) for name, seed in cases(families))
    for name in (*OPERATORS, *CAT_SHAPES):
        assert found[name] >= 3, (name, found)
    assert found["collaboration on"] >= 5, found
    assert found["collaboration off"] >= 5, found
    for agents in (2, 3):
        assert found[f"agents {agents}"] >= 3, found
    assert found["agents 4"] >= 1, found
    assert found["side 2"] >= 1 and found["side 5"] >= 1, found
    assert max(h for h in range(20) if found[f"horizon {h}"]) >= 6, found
    assert len(cases(families)) >= 40


# -- the two encodings agree ---------------------------------------------------------------------------------


@pytest.mark.soak
@pytest.mark.parametrize("case", cases(FAST), ids=case_id)
def test_both_encodings_prove_the_same_optimum(case: tuple[str, int]) -> None:
    problem = problem_of(*case)
    cpsat, paper = solved(*case, "cpsat"), solved(*case, "paper")
    assert_verified_optimum(problem, cpsat, "cpsat")
    assert_verified_optimum(problem, paper, "paper")
    assert paper.objective == cpsat.objective
    assert paper.collaboration == cpsat.collaboration == problem.options.collaboration


@pytest.mark.slow
@pytest.mark.parametrize("case", cases(SLOW), ids=case_id)
def test_both_encodings_prove_the_same_optimum_at_full_size(case: tuple[str, int]) -> None:
    problem = problem_of(*case)
    cpsat, paper = solved(*case, "cpsat"), solved(*case, "paper")
    assert_verified_optimum(problem, cpsat, "cpsat")
    assert_verified_optimum(problem, paper, "paper")
    assert paper.objective == cpsat.objective


def test_the_fast_set_relies_on_collaboration_in_many_plans() -> None:
    # Agreement only tests CAT collaboration if optimal plans use it: count plans with assists (§5).
    with_assists = [
        case
        for case in cases(FAST)
        if problem_of(*case).options.collaboration and any(a.assists for a in solved(*case, "cpsat").agents)
    ]
    assert len(with_assists) >= 5, with_assists


# -- collaboration on versus off -----------------------------------------------------------------------------


def monotone(problem: Problem) -> bool:
    """Every CAT occurs positively, so collaboration can only make more of them hold (docs/design.md §3.2)."""
    return all(positive for agent in problem.agents for _, positive in polarities(agent.task))


MONOTONE_CASES = [case for case in cases([MONOTONE_POOL]) if monotone(problem_of(*case))][:30]


def test_the_monotone_pool_is_large_enough() -> None:
    assert len(MONOTONE_CASES) == 30


@pytest.mark.parametrize("case", MONOTONE_CASES, ids=case_id)
def test_collaboration_off_is_never_better_when_every_cat_is_positive(case: tuple[str, int]) -> None:
    # "on" judges a CAT by label OR (aug and al), "off" by the label alone: with every CAT in positive
    # position every trajectory scores at least as well with collaboration on, so the optimum does too.
    problem = problem_of(*case)
    on, off = solved(*case, "cpsat", True), solved(*case, "cpsat", False)
    assert_verified_optimum(problem, on, "cpsat")
    assert_verified_optimum(problem, off, "cpsat")
    assert on.collaboration and not off.collaboration
    assert off.objective is not None and on.objective is not None
    assert off.objective <= on.objective


@pytest.mark.parametrize("agents", [3, 5])
def test_collaboration_off_is_never_better_on_the_case_study(agents: int) -> None:
    cat, nocat = f"case_study_{agents}_agents_cat.json", f"case_study_{agents}_agents_nocat.json"
    # The two fixtures are one problem under the two settings, so their optima compare on and off.
    with_cat, without = fixture(cat), fixture(nocat)
    assert with_cat["options"].pop("collaboration") is True
    assert without["options"].pop("collaboration") is False
    assert with_cat == without
    on, off = solved_fixture(cat, "cpsat"), solved_fixture(nocat, "cpsat")
    assert on.collaboration and not off.collaboration
    assert on.objective is not None and off.objective is not None
    # The paper's case study: collaboration lifts the 3-agent team from 44 to 140, the 5-agent one from 41
    # to 234.
    assert off.objective < on.objective


@pytest.mark.soak
@pytest.mark.parametrize("case", cases(FAST), ids=case_id)
def test_each_setting_s_optimum_dominates_the_other_setting_s_plan(case: tuple[str, int]) -> None:
    # Holds for every instance (negations included): the optimum under one setting is at least the score,
    # under that setting, of the plan that is optimal under the other.
    problem = problem_of(*case)
    on, off = solved(*case, "cpsat", True), solved(*case, "cpsat", False)
    for best, other, setting in ((on, off, True), (off, on, False)):
        rescored = evaluate(problem, {a.id: a.trajectory for a in other.agents}, collaboration=setting)
        assert best.objective is not None
        assert rescored.objective <= best.objective


@pytest.mark.parametrize("encoding", ["cpsat", "paper"])
def test_collaboration_can_hurt_when_a_cat_is_negated(encoding: Encoding) -> None:
    # Why the monotonicity test above needs positive CATs. r0 must never satisfy <A,{carry,1}> (no node
    # carries A); with collaboration on, the carrier r1 standing with it at time 0 makes the CAT hold, so
    # G[0,1] fails whatever the plan (-50, r1's trivial task +50: 0); judged by the label alone r0 succeeds at
    # no motion (+50 + 50 = 100).
    problem = load_problem(
        {
            "environment": {"grid": {"rows": 1, "cols": 2}, "labels": {"A": []}},
            "agents": [
                {"id": "r0", "capabilities": [], "start": "0,0", "task": "G[0,1] !<A, {carry,1}>"},
                {"id": "r1", "capabilities": ["carry"], "start": "0,0", "task": "true"},
            ],
        }
    )
    on, off = solve_with(problem, encoding, True), solve_with(problem, encoding, False)
    assert_verified_optimum(problem, on, encoding)
    assert_verified_optimum(problem, off, encoding)
    assert (on.objective, off.objective) == (0, 100)


# -- the paper's case study ----------------------------------------------------------------------------------


def assert_expected(name: str, plan: Plan) -> None:
    expected = EXPECTED[name]
    assert plan.objective == expected["objective"]
    assert sum(agent.satisfied for agent in plan.agents) == expected["satisfied"]
    assert sum(agent.motion_cost for agent in plan.agents) == expected["total_motion"]
    assert plan.objective is not None
    assert round(plan.objective / len(plan.agents), 2) == expected["average_performance"]


@pytest.mark.parametrize("name", FIXTURE_NAMES)
def test_cpsat_reproduces_the_case_study_numbers(name: str) -> None:
    problem = fixture_problem(name)
    plan = solved_fixture(name, "cpsat")
    assert_verified_optimum(problem, plan, "cpsat")
    assert_expected(name, plan)


def test_paper_reproduces_the_3_agent_case_without_collaboration() -> None:
    name = "case_study_3_agents_nocat.json"
    plan = solved_fixture(name, "paper")
    assert_verified_optimum(fixture_problem(name), plan, "paper")
    assert_expected(name, plan)


PAPER_CAT_TIME_LIMIT_S = 20.0
"""SCIP does not prove the 3-agent CAT case within 150 s (measured on a busy 2-core machine: at a 150 s
limit the incumbent is 140 but the dual bound is stuck at 142), so this test checks the anytime answer."""


@pytest.mark.slow
def test_paper_brackets_the_3_agent_case_with_collaboration() -> None:
    name = "case_study_3_agents_cat.json"
    problem = fixture_problem(name)
    plan = solve(
        problem,
        problem.options.model_copy(update={"encoding": "paper", "time_limit_s": PAPER_CAT_TIME_LIMIT_S}),
    )
    assert plan.encoding == "paper"
    assert plan.status in ("feasible", "optimal")
    assert plan.objective is not None and plan.bound is not None
    # The incumbent never beats the true optimum (140) and the proven bound never cuts it off.
    assert plan.objective <= EXPECTED[name]["objective"] <= plan.bound
    if plan.status == "optimal":
        assert_verified_optimum(problem, plan, "paper")
    else:
        scored = evaluate(problem, {a.id: a.trajectory for a in plan.agents})
        assert scored.objective == plan.objective
        assert plan.gap is not None and plan.gap > 0
        assert plan.gap == pytest.approx((plan.bound - plan.objective) / max(1, abs(plan.objective)))
