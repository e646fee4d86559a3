"""Tests of the paper's MIP (planner.encodings.paper): brute force against the reference evaluator,
per-constraint tests that pin variables (docs/design.md §8.10), the case-study fixtures, the anytime
contract."""

from __future__ import annotations

import dataclasses
import itertools
import json
import random
import threading
import time
from collections import Counter
from typing import Any

import pytest
from ortools.linear_solver import pywraplp

from planner.encodings.base import Progress, RawSolution, SolveParams
from planner.encodings.paper import (
    CatRule,
    PaperModel,
    PartRule,
    RepeatedInterrupt,
    add_cat_parts,
    add_colocation,
    add_costs,
    add_counts,
    add_labels,
    add_max,
    add_min,
    add_node_indices,
    add_task_evaluation,
    add_threshold,
    add_transitions,
    build_model,
    new_model,
    resolve_cat,
    solve_paper,
)
from planner.evaluator import evaluate
from planner.formula import (
    TRUE,
    Always,
    And,
    Cat,
    Eventually,
    FalseF,
    Formula,
    Implies,
    Not,
    Or,
    Part,
    TrueF,
    Until,
    horizon,
    walk,
)
from planner.problem import MAX_WEIGHT, Problem, load_problem
from planner.solve import solve
from tests.conftest import EXAMPLES, EXPECTED
from tests.conftest import fixture as fixture_data
from tests.planner.seeds import over_seeds, seeds

CAT_OPTIMUM = EXPECTED["case_study_3_agents_cat.json"]["objective"]  # 140
NOCAT_OPTIMUM = EXPECTED["case_study_3_agents_nocat.json"]["objective"]  # 44


# ------------------------------------------------------------------------------------------------------
# Helpers
# ------------------------------------------------------------------------------------------------------


def params_for(
    problem: Problem, *, time_limit_s: float = 30.0, collaboration: bool | None = None, num_workers: int = 1
) -> SolveParams:
    collab = problem.options.collaboration if collaboration is None else collaboration
    return SolveParams(
        time_limit_s=time_limit_s,
        random_seed=0,
        num_workers=num_workers,
        collaboration=collab,
        M=problem.options.M,
    )


def make_problem(
    environment: dict[str, Any],
    agents: list[tuple[str, list[str], str, Formula]],
    *,
    M: int = 50,
    collaboration: bool = True,
) -> Problem:
    """A compiled problem whose tasks are given as trees (kept independent of the parser)."""
    spec = {
        "environment": environment,
        "agents": [
            {"id": a, "capabilities": caps, "start": start, "task": "true"} for a, caps, start, _ in agents
        ],
        "options": {"M": M, "collaboration": collaboration},
    }
    base = load_problem(spec)
    compiled = tuple(
        dataclasses.replace(agent, task=task) for agent, (*_, task) in zip(base.agents, agents, strict=True)
    )
    return dataclasses.replace(base, agents=compiled, horizon=max(horizon(a.task) for a in compiled))


def names(problem: Problem, trajectories: list[list[int]]) -> dict[str, list[str]]:
    return problem.named(trajectories)


def all_paths(problem: Problem, start: int) -> list[list[int]]:
    paths = [[start]]
    for _ in range(problem.horizon):
        paths = [[*p, q] for p in paths for q in problem.successors[p[-1]]]
    return paths


def brute_force_optimum(problem: Problem, collaboration: bool) -> int:
    per_agent = [all_paths(problem, agent.start) for agent in problem.agents]
    best = None
    for group in itertools.product(*per_agent):
        value = evaluate(problem, names(problem, list(group)), collaboration=collaboration).objective
        best = value if best is None else max(best, value)
    assert best is not None
    return best


def feasible(pm: PaperModel) -> bool:
    """Solve the (partial) model as it stands; True iff SCIP finds it feasible."""
    code = pm.solver.Solve()
    assert code in (pywraplp.Solver.OPTIMAL, pywraplp.Solver.INFEASIBLE), code
    return bool(code == pywraplp.Solver.OPTIMAL)


def pin(var: Any, value: float) -> None:
    var.SetBounds(value, value)


def assert_consistent(
    problem: Problem, raw: RawSolution, collaboration: bool, optimum: int | None = None
) -> None:
    """The anytime contract: a status never claims more than the solution shows, a bound is a bound."""
    assert raw.backend == "SCIP"
    if optimum is not None:
        assert raw.bound is None or raw.bound >= optimum
        assert raw.objective is None or raw.objective <= optimum
    if raw.status == "unknown":
        assert raw.trajectories is None and raw.objective is None and raw.solutions == 0
        return
    assert raw.status in ("optimal", "feasible")
    assert raw.trajectories is not None and raw.objective is not None
    scored = evaluate(problem, names(problem, raw.trajectories), collaboration=collaboration)
    assert scored.objective == raw.objective
    assert isinstance(raw.objective, int)
    assert raw.bound is not None and raw.bound >= raw.objective
    if raw.status == "optimal":
        assert raw.bound == raw.objective


# ------------------------------------------------------------------------------------------------------
# Random tiny instances, checked by brute force
# ------------------------------------------------------------------------------------------------------

LABELS = ("A", "B", "Z")  # Z is carried by no node
CAPS = ("c1", "c2", "c9")  # c9 is held by no agent


def random_part(rng: random.Random) -> Part:
    count = 0 if rng.random() < 0.2 else rng.randint(1, 2)
    return Part(rng.choice(CAPS[:2]) if rng.random() < 0.9 else CAPS[2], count)


def random_cat(rng: random.Random) -> Cat:
    label = rng.choice(LABELS) if rng.random() < 0.9 else "Z"
    aug = random_part(rng) if rng.random() < 0.85 else None
    al = random_part(rng) if rng.random() < 0.4 else None
    return Cat(label, rng.random() < 0.35, aug, al)


def random_formula(rng: random.Random, budget: int, max_h: int) -> Formula:
    if budget <= 1:
        roll = rng.random()
        return TrueF() if roll < 0.08 else FalseF() if roll < 0.14 else random_cat(rng)
    op = rng.choice(["!", "&", "|", "->", "F", "G", "U", "F", "G", "U"])
    if op == "!":
        return Not(random_formula(rng, budget - 1, max_h))
    if op in ("&", "|", "->"):
        left = random_formula(rng, budget // 2, max_h)
        right = random_formula(rng, budget - budget // 2 - 1, max_h)
        if op == "&":
            return And(left, right)
        return Or(left, right) if op == "|" else Implies(left, right)
    if max_h == 0:
        return random_formula(rng, budget - 1, 0)
    b = rng.randint(0, max_h)
    a = rng.randint(0, b)
    if op == "U":
        return Until(
            a, b, random_formula(rng, budget // 2, max_h - b), random_formula(rng, budget // 2, max_h - b)
        )
    cls = Eventually if op == "F" else Always
    return cls(a, b, random_formula(rng, budget - 1, max_h - b))


ENVIRONMENTS: list[dict[str, Any]] = [
    {"grid": {"rows": 2, "cols": 2}},
    {"graph": {"nodes": ["a", "b", "c"], "edges": [["a", "b"], ["b", "c"]], "undirected": True}},
    {"graph": {"nodes": ["a", "b", "c", "d"], "edges": [["a", "b"], ["b", "c"], ["c", "d"], ["d", "a"]]}},
    {"graph": {"nodes": ["a", "b", "c"], "edges": [["a", "b"], ["a", "c"], ["b", "c"]], "undirected": True}},
]


def random_instance(seed: int) -> tuple[Problem, bool]:
    rng = random.Random(seed)
    while True:
        env = dict(rng.choice(ENVIRONMENTS))
        node_ids = (
            [f"{r},{c}" for r in range(2) for c in range(2)] if "grid" in env else list(env["graph"]["nodes"])
        )
        env["labels"] = {"A": rng.sample(node_ids, rng.randint(1, 2)), "B": rng.sample(node_ids, 1)}
        n_agents = 1 if rng.random() < 0.15 else rng.randint(2, 3)
        max_h = rng.randint(1, 3)
        agents = []
        for i in range(n_agents):
            caps = [c for c in CAPS[:2] if rng.random() < 0.7]
            # Half the agents start together, so that collaboration is often within reach.
            start = node_ids[0] if rng.random() < 0.5 else rng.choice(node_ids)
            agents.append((f"r{i}", caps, start, random_formula(rng, rng.randint(2, 6), max_h)))
        problem = make_problem(env, agents, M=rng.randint(4, 8), collaboration=True)
        size = 1
        for agent in problem.agents:
            size *= len(all_paths(problem, agent.start))
        if 1 <= problem.horizon and size <= 1500:
            return problem, seed % 4 != 3  # collaboration on, or the paper's baseline


SEEDS = seeds(24)


def test_random_instances_cover_every_operator_and_special_case() -> None:
    """The seeded instances below exercise every operator, negated CATs and part counts 0..2."""
    seen: Counter[str] = Counter()
    for seed in SEEDS:
        problem, collaboration = random_instance(seed)
        seen["collaboration" if collaboration else "baseline"] += 1
        seen[f"agents{len(problem.agents)}"] += 1
        for agent in problem.agents:
            for node in walk(agent.task):
                seen[type(node).__name__] += 1
                if isinstance(node, Cat):
                    seen["negated"] += node.negated
                    for part in (node.aug, node.al):
                        if part is not None:
                            seen[f"count{part.count}"] += 1
    needed = ["TrueF", "FalseF", "Cat", "Not", "And", "Or", "Implies", "Eventually", "Always", "Until"]
    needed += ["negated", "count0", "count1", "count2", "collaboration", "baseline", "agents1", "agents2"]
    needed += ["agents3"]
    assert all(seen[key] > 0 for key in needed), seen


@over_seeds(SEEDS)
def test_matches_brute_force_optimum(seed: int) -> None:
    problem, collaboration = random_instance(seed)
    raw = solve_paper(problem, params_for(problem, collaboration=collaboration))
    assert raw.status == "optimal"
    assert_consistent(problem, raw, collaboration)
    assert raw.objective == brute_force_optimum(problem, collaboration)


HAND_PICKED: list[tuple[str, dict[str, Any], list[tuple[str, list[str], str, Formula]], bool, int]] = [
    (
        # Until includes k': the left side must also hold where the right side does. C holds only at c,
        # where the left side (A or B) does not: with k' excluded the agent would walk a -> b -> c for
        # 10 - 2 = 8; as the paper writes U the task cannot hold, and the optimum is to stay: -10.
        "until-inclusive",
        {
            "graph": {"nodes": ["a", "b", "c"], "edges": [["a", "b"], ["b", "c"]], "undirected": True},
            "labels": {"A": ["a"], "B": ["b"], "C": ["c"]},
        },
        [("r", [], "a", Until(0, 2, Or(Cat("A"), Cat("B", aug=Part("c1", 1))), Cat("C")))],
        True,
        -10,
    ),
    (
        # The same walk with the left side holding at c too: satisfied at k' = 2 for 10 - 2 = 8.
        "until-witness",
        {
            "graph": {"nodes": ["a", "b", "c"], "edges": [["a", "b"], ["b", "c"]], "undirected": True},
            "labels": {"A": ["a", "c"], "B": ["b"], "C": ["c"]},
        },
        [("r", [], "a", Until(0, 2, Or(Cat("A"), Cat("B")), Cat("C")))],
        True,
        8,
    ),
    (
        # An al limit at its boundary. x can reach G (at c) in no way but help: h1 brings c1, but while h1
        # and h2 both stand with x, n_c2 = 2 = m_al and the helpers are unavailable. So h2 steps away at
        # k = 1 (cost 1) and x holds there: 10 + 10 + 9 = 29 (30 if n_al <= m_al were allowed).
        "al-boundary",
        {
            "graph": {"nodes": ["a", "b", "c"], "edges": [["a", "b"], ["b", "c"]], "undirected": True},
            "labels": {"G": ["c"]},
        },
        [
            ("x", [], "a", Eventually(0, 1, Cat("G", aug=Part("c1", 1), al=Part("c2", 2)))),
            ("h1", ["c1", "c2"], "a", TRUE),
            ("h2", ["c2"], "a", TRUE),
        ],
        True,
        29,
    ),
    (
        # A negated CAT, an implication and m_aug = 0 (always met). With collaboration <W, {c1,0}> always
        # holds, so p needs the antecedent false: on W at k = 1 and 2 (one move, 9). q's al part has
        # m_al = 0 (never available), so q just stays dry (10): 19.
        "negated-and-zero-count",
        {"grid": {"rows": 2, "cols": 2}, "labels": {"W": ["0,1", "1,0"]}},
        [
            (
                "p",
                ["c1"],
                "0,0",
                Implies(Eventually(1, 2, Cat("W", negated=True)), Not(Cat("W", aug=Part("c1", 0)))),
            ),
            ("q", [], "1,1", Always(0, 2, Cat("W", negated=True, aug=Part("c1", 1), al=Part("c1", 0)))),
        ],
        True,
        19,
    ),
    (
        # Without collaboration m_aug = 0 does not help: p walks to W (9), q is satisfied (10): 19.
        "baseline-ignores-parts",
        {"grid": {"rows": 2, "cols": 2}, "labels": {"W": ["0,1"]}},
        [("p", ["c1"], "0,0", Eventually(0, 2, Cat("W", aug=Part("c1", 0)))), ("q", ["c1"], "0,0", TRUE)],
        False,
        19,
    ),
]


@pytest.mark.parametrize(
    ("name", "env", "agents", "collaboration", "expected"), HAND_PICKED, ids=[h[0] for h in HAND_PICKED]
)
def test_hand_picked_instances_match_brute_force(
    name: str,
    env: dict[str, Any],
    agents: list[tuple[str, list[str], str, Formula]],
    collaboration: bool,
    expected: int,
) -> None:
    """Small cases worked out by hand (M = 10), checked against the brute force as well."""
    problem = make_problem(env, agents, M=10, collaboration=True)
    raw = solve_paper(problem, params_for(problem, collaboration=collaboration))
    assert raw.status == "optimal"
    assert_consistent(problem, raw, collaboration)
    assert raw.objective == expected == brute_force_optimum(problem, collaboration)


# ------------------------------------------------------------------------------------------------------
# The paper's special cases of a CAT part
# ------------------------------------------------------------------------------------------------------

TEAM = {
    "graph": {"nodes": ["a", "b"], "edges": [["a", "b"]], "undirected": True},
    "labels": {"L": ["b"]},
}


def team_problem() -> Problem:
    # Agent 0 holds c1; agents 1 and 2 hold c1 and c2; nobody holds c9.
    return make_problem(
        TEAM, [("j0", ["c1"], "a", TRUE), ("j1", ["c1", "c2"], "a", TRUE), ("j2", ["c1", "c2"], "a", TRUE)]
    )


@pytest.mark.parametrize(
    ("j", "cat", "expected"),
    [
        # m_aug > |I_c|: the paper turns the CAT into <pi, {}, {}>, whatever the al part.
        (0, Cat("L", aug=Part("c1", 4), al=Part("c2", 0)), CatRule(None, None)),
        (0, Cat("L", aug=Part("c9", 1)), CatRule(None, None)),
        # No aug part: the label alone.
        (0, Cat("L", al=Part("c2", 1)), CatRule(None, None)),
        # m_aug = |I_c| = 3 with j in I_c: kept (the inequalities force z_aug = 0).
        (0, Cat("L", aug=Part("c1", 3)), CatRule(PartRule("aug", "c1", 3, (1, 2), None), None)),
        # m = 0: z_aug = 1, z_al = 0.
        (
            1,
            Cat("L", aug=Part("c2", 0), al=Part("c1", 0)),
            CatRule(PartRule("aug", "c2", 0, (2,), True), PartRule("al", "c1", 0, (0, 2), False)),
        ),
        # m_al > |I_c|: al dropped (always available).
        (
            0,
            Cat("L", aug=Part("c2", 1), al=Part("c2", 3)),
            CatRule(PartRule("aug", "c2", 1, (1, 2), None), None),
        ),
        # |I_c \ j| < m_aug <= |I_c|: kept, the inequalities force z_aug = 0.
        (1, Cat("L", aug=Part("c2", 2)), CatRule(PartRule("aug", "c2", 2, (2,), None), None)),
    ],
)
def test_resolve_cat_applies_the_papers_special_cases(j: int, cat: Cat, expected: CatRule) -> None:
    assert resolve_cat(team_problem(), j, cat, collaboration=True) == expected


def test_resolve_cat_sole_holder_divides_by_zero_cases() -> None:
    problem = make_problem(TEAM, [("solo", ["c5"], "a", TRUE), ("other", [], "a", TRUE)])
    rule = resolve_cat(problem, 0, Cat("L", aug=Part("c5", 1), al=Part("c5", 1)), collaboration=True)
    assert rule == CatRule(PartRule("aug", "c5", 1, (), False), PartRule("al", "c5", 1, (), True))


def test_resolve_cat_without_collaboration_is_label_only() -> None:
    rule = resolve_cat(team_problem(), 0, Cat("L", aug=Part("c2", 1)), collaboration=False)
    assert rule == CatRule(None, None)


# ------------------------------------------------------------------------------------------------------
# Per-constraint tests: pin variables, assert feasible or infeasible
# ------------------------------------------------------------------------------------------------------

LINE4 = {"graph": {"nodes": ["n0", "n1", "n2", "n3"], "edges": [["n0", "n1"], ["n1", "n2"], ["n2", "n3"]]}}
COMPLETE4 = {
    "graph": {
        "nodes": ["n0", "n1", "n2", "n3"],
        "edges": [[f"n{a}", f"n{b}"] for a in range(4) for b in range(4) if a != b],
    },
    "labels": {"L": ["n1", "n2"]},
}


def partial(problem: Problem, *steps: Any, collaboration: bool = True) -> PaperModel:
    pm = new_model(problem, params_for(problem, collaboration=collaboration))
    for step in steps:
        step(pm)
    return pm


def test_transitions_start_with_a_self_transition_and_follow_edges() -> None:
    problem = make_problem({**LINE4, "labels": {}}, [("r", [], "n1", Eventually(0, 2, Cat("L")))])
    # MIP-Contraint-1: the only transition at k = 0 is the start's self-transition.
    pm = partial(problem, add_transitions)
    pin(pm.z[0, 0, 0, 0], 1)
    assert not feasible(pm)
    pm = partial(problem, add_transitions)
    pin(pm.z[0, 1, 1, 0], 1)
    assert feasible(pm)
    # MIP-Contraint-3: the transition at k+1 leaves the node reached at k (n1 -> n2 -> n3 is legal) ...
    pm = partial(problem, add_transitions)
    pin(pm.z[0, 1, 2, 1], 1)
    pin(pm.z[0, 2, 3, 2], 1)
    assert feasible(pm)
    # ... but a transition from anywhere else is not, and the edges are directed.
    pm = partial(problem, add_transitions)
    pin(pm.z[0, 2, 3, 1], 1)
    assert not feasible(pm)
    pm = partial(problem, add_transitions)
    assert (0, 1, 0, 1) not in pm.z  # n1 -> n0 is not an edge
    # MIP-Contraint-2: one transition per time step.
    pm = partial(problem, add_transitions)
    pin(pm.z[0, 1, 1, 1], 1)
    pin(pm.z[0, 1, 2, 1], 1)
    assert not feasible(pm)


def test_node_index_is_the_weighted_sum_of_arrivals() -> None:
    problem = make_problem({**LINE4, "labels": {}}, [("r", [], "n1", Eventually(0, 1, TRUE))])
    pm = partial(problem, add_transitions, add_node_indices)
    pin(pm.ind[0, 0], 2)  # ind(q) = q + 1: the start n1 has index 2
    pin(pm.ind[0, 1], 3)
    assert feasible(pm)
    assert pm.z[0, 1, 2, 1].solution_value() == pytest.approx(1)
    pm = partial(problem, add_transitions, add_node_indices)
    pin(pm.ind[0, 1], 1)  # n0 is not reachable from n1 (directed line)
    assert not feasible(pm)


def colocation_problem() -> Problem:
    # Agent 0 reads c1, held by agents 1 and 2, and c2, held by agent 2 only.
    return make_problem(
        COMPLETE4,
        [
            ("j", [], "n0", Eventually(0, 1, Cat("L", aug=Part("c1", 1), al=Part("c2", 1)))),
            ("h1", ["c1"], "n0", TRUE),
            ("h2", ["c1", "c2"], "n3", TRUE),
        ],
    )


@pytest.mark.parametrize(("q_j", "q_h"), list(itertools.product(range(4), repeat=2)))
def test_alpha_is_one_exactly_when_two_agents_share_a_node(q_j: int, q_h: int) -> None:
    """MIP-CAP-Encoding-2 with the exact |.| linearisation, over every pair of nodes (distances 0..N_Q-1)."""
    problem = colocation_problem()
    together = q_j == q_h
    for alpha in (0, 1):
        pm = partial(problem, add_transitions, add_node_indices, add_colocation)
        assert set(pm.alpha) == {(0, j2, k) for j2 in (1, 2) for k in (0, 1)}
        pin(pm.ind[0, 1], q_j + 1)
        pin(pm.ind[2, 1], q_h + 1)
        pin(pm.alpha[0, 2, 1], alpha)
        assert feasible(pm) == (alpha == int(together))
        if alpha == int(together):
            assert pm.dist[0, 2, 1].solution_value() == pytest.approx(abs(q_j - q_h))


def test_distance_cannot_be_overestimated() -> None:
    """d = |diff| exactly: the big-M rows with the sign binary cap d from above as well."""
    problem = colocation_problem()
    pm = partial(problem, add_transitions, add_node_indices, add_colocation)
    pin(pm.ind[0, 1], 2)
    pin(pm.ind[2, 1], 2)
    pm.dist[0, 2, 1].SetBounds(1, 3)  # an over-estimate would free alpha = 0 for co-located agents
    assert not feasible(pm)
    # At k = 0 the starts n0 and n3 are N_Q - 1 = 3 apart: the largest difference is still exact.
    pm = partial(problem, add_transitions, add_node_indices, add_colocation)
    pin(pm.dist[0, 2, 0], 3)
    assert feasible(pm)
    pm = partial(problem, add_transitions, add_node_indices, add_colocation)
    pm.dist[0, 2, 0].SetBounds(0, 2)
    assert not feasible(pm)


def test_count_sums_the_co_located_holders() -> None:
    problem = colocation_problem()
    for claimed in (1, 2):
        pm = partial(problem, add_transitions, add_node_indices, add_colocation, add_counts)
        assert set(pm.n) == {(0, c, k) for c in ("c1", "c2") for k in (0, 1)}
        for j in range(3):
            pin(pm.ind[j, 1], 2)
        pin(pm.n[0, "c1", 1], claimed)  # both holders of c1 are there: n = 2
        assert feasible(pm) == (claimed == 2)
        if claimed == 2:
            assert pm.n[0, "c2", 1].solution_value() == pytest.approx(1)


@pytest.mark.parametrize("others", [1, 2, 3])
@pytest.mark.parametrize("m", [1, 2, 3])
@pytest.mark.parametrize("kind", ["aug", "al"])
def test_threshold_forces_the_cat_part_binary_at_every_count(kind: str, m: int, others: int) -> None:
    """determine-CAT-vars multiplied through: z_aug = [n >= m] and z_al = [n < m] for every n in 0..others."""
    for count in range(others + 1):
        truth = count >= m if kind == "aug" else count < m
        for value in (0, 1):
            solver = pywraplp.Solver.CreateSolver("SCIP")
            n = solver.IntVar(0, others, "n")
            z = solver.BoolVar("z")
            add_threshold(solver, z if kind == "aug" else 1 - z, n, m, others, "t")
            pin(n, count)
            pin(z, value)
            assert (solver.Solve() == pywraplp.Solver.OPTIMAL) == (value == int(truth)), (count, value)


@pytest.mark.parametrize("helpers_there", [0, 1, 2])
def test_cat_part_binaries_in_the_full_chain_at_boundary_counts(helpers_there: int) -> None:
    """z_aug with m_aug = 2 and z_al with m_al = 1, from positions through alpha and n."""
    problem = make_problem(
        COMPLETE4,
        [
            ("j", [], "n0", Eventually(0, 1, Cat("L", aug=Part("c1", 2), al=Part("c1", 1)))),
            ("h1", ["c1"], "n0", TRUE),
            ("h2", ["c1"], "n0", TRUE),
        ],
    )
    pm = partial(problem, add_transitions, add_node_indices, add_colocation, add_counts, add_cat_parts)
    pin(pm.ind[0, 1], 3)
    pin(pm.ind[1, 1], 3 if helpers_there >= 1 else 4)
    pin(pm.ind[2, 1], 3 if helpers_there >= 2 else 1)
    assert feasible(pm)
    assert round(pm.part[0, "aug", "c1", 2, 1].solution_value()) == int(helpers_there >= 2)
    assert round(pm.part[0, "al", "c1", 1, 1].solution_value()) == int(helpers_there < 1)
    pin(pm.part[0, "aug", "c1", 2, 1], 1 - int(helpers_there >= 2))
    assert not feasible(pm)


def test_fixed_parts_where_the_paper_divides_by_zero() -> None:
    problem = make_problem(
        COMPLETE4,
        [
            ("j", ["c1"], "n0", Eventually(0, 1, Cat("L", aug=Part("c1", 1), al=Part("c2", 0)))),
            ("h", ["c2"], "n0", TRUE),
        ],
    )
    pm = partial(problem, add_transitions, add_node_indices, add_colocation, add_counts, add_cat_parts)
    assert pm.alpha == {} and pm.n == {}  # nothing is counted: both parts are constants
    pin(pm.part[0, "aug", "c1", 1, 1], 1)  # j is the only c1 holder: n = 0 < 1
    assert not feasible(pm)
    pm = partial(problem, add_transitions, add_node_indices, add_colocation, add_counts, add_cat_parts)
    pin(pm.part[0, "al", "c2", 0, 0], 1)  # n < 0 never
    assert not feasible(pm)


@pytest.mark.parametrize("negated", [False, True])
def test_label_variable_follows_the_position(negated: bool) -> None:
    problem = make_problem(COMPLETE4, [("r", [], "n0", Eventually(0, 1, Cat("L", negated=negated)))])
    for q in range(4):
        carries = q in (1, 2)
        pm = partial(problem, add_transitions, add_node_indices, add_labels)
        pin(pm.ind[0, 1], q + 1)
        assert feasible(pm)
        assert round(pm.label[0, "L", negated, 1].solution_value()) == int(carries != negated)


@pytest.mark.parametrize("size", [1, 2, 3])
@pytest.mark.parametrize("kind", ["max", "min"])
def test_max_and_min_are_exact_both_ways(kind: str, size: int) -> None:
    for values in itertools.product((0, 1), repeat=size):
        expected = max(values) if kind == "max" else min(values)
        for claimed in (0, 1):
            solver = pywraplp.Solver.CreateSolver("SCIP")
            terms = [solver.BoolVar(f"x{i}") for i in range(size)]
            t = (add_max if kind == "max" else add_min)(solver, terms, "t")
            if size == 1:
                assert t is terms[0]  # max or min of one variable is that variable
                continue
            for var, value in zip(terms, values, strict=True):
                pin(var, value)
            pin(t, claimed)
            assert (solver.Solve() == pywraplp.Solver.OPTIMAL) == (claimed == expected), (values, claimed)


@pytest.mark.parametrize("start", ["n0", "n1"])
def test_negation_flips_truth_and_implication_is_not_a_or_b(start: str) -> None:
    """!L & (L -> false) holds exactly where L does not (n1 carries L, n0 does not)."""
    problem = make_problem(COMPLETE4, [("r", [], start, And(Not(Cat("L")), Implies(Cat("L"), FalseF())))])
    holds = start == "n0"
    for claimed in (0, 1):
        pm = partial(problem, add_transitions, add_node_indices, add_labels, add_task_evaluation)
        pin(pm.satisfied[0], claimed)
        assert feasible(pm) == (claimed == int(holds))


def test_cost_counts_every_move_including_the_last() -> None:
    """J_j counts the moves ending at k = 1..T_p (the paper's eq. individual-cost), not k = 0..T_p-1."""
    problem = make_problem({**LINE4, "labels": {}}, [("r", [], "n0", Eventually(0, 2, TRUE))])
    for claimed in (0, 1):
        pm = partial(problem, add_transitions, add_node_indices, add_costs)
        pin(pm.ind[0, 1], 1)
        pin(pm.ind[0, 2], 2)  # stay, then move at the last step
        pin(pm.cost[0], claimed)
        assert feasible(pm) == (claimed == 1)


# ------------------------------------------------------------------------------------------------------
# The case study
# ------------------------------------------------------------------------------------------------------


def fixture(name: str) -> Problem:
    return load_problem(fixture_data(name))


def test_case_study_without_cats_is_proved_optimal() -> None:
    problem = fixture("case_study_3_agents_nocat.json")
    reports: list[Progress] = []
    raw = solve_paper(problem, params_for(problem, time_limit_s=60), on_progress=reports.append)
    assert raw.status == "optimal"
    assert raw.objective == NOCAT_OPTIMUM
    assert_consistent(problem, raw, collaboration=False, optimum=NOCAT_OPTIMUM)
    assert reports and reports[-1].objective == NOCAT_OPTIMUM and reports[-1].bound == NOCAT_OPTIMUM
    assert reports[-1].gap == 0.0


def test_case_study_with_cats_gives_a_valid_incumbent_and_bound_within_10_s() -> None:
    """SCIP does not prove 140 within 120 s on this machine (300 s measured without a proof), so the test
    checks the anytime answer: an incumbent the evaluator agrees with, no better than 140, and a valid bound.
    (SCIP finds its first incumbent after about 1 s; 10 s keeps the suite's budget.)"""
    problem = fixture("case_study_3_agents_cat.json")
    raw = solve_paper(problem, params_for(problem, time_limit_s=10))
    assert raw.status in ("feasible", "optimal")
    assert_consistent(problem, raw, collaboration=True, optimum=CAT_OPTIMUM)
    assert raw.objective is not None and raw.objective <= CAT_OPTIMUM
    assert raw.bound is not None and raw.bound >= CAT_OPTIMUM


# ------------------------------------------------------------------------------------------------------
# Anytime: stop and time limit
# ------------------------------------------------------------------------------------------------------


class FlipAfter:
    """A stop check that says False for its first ``calls`` polls and True from then on."""

    def __init__(self, calls: int) -> None:
        self.left = calls

    def __call__(self) -> bool:
        self.left -= 1
        return self.left < 0


@pytest.mark.parametrize(("stop_after", "workers"), [(0.0, 1), (1.0, 1), (2.0, 4)])
def test_stop_keeps_the_incumbent_or_reports_unknown_promptly(stop_after: float, workers: int) -> None:
    """Also with num_workers > 1: SCIP stays on one thread, where InterruptSolve is honoured."""
    problem = fixture("case_study_3_agents_cat.json")
    started = time.monotonic()
    raw = solve_paper(
        problem,
        params_for(problem, time_limit_s=60, num_workers=workers),
        stop=lambda: time.monotonic() - started > stop_after,
    )
    elapsed = time.monotonic() - started
    assert raw.status != "optimal"  # SCIP cannot prove 140 in 2 s
    assert_consistent(problem, raw, collaboration=True, optimum=CAT_OPTIMUM)
    assert raw.parameters["stopped"] is True
    assert raw.parameters["num_threads"] == 1 and raw.parameters["num_workers_requested"] == workers
    assert elapsed < stop_after + 5.0  # build (~0.5 s) + polling (0.1 s) + slack for a busy machine


@pytest.mark.parametrize("polls", [1, 2])
def test_stop_right_at_the_start_of_the_solve_is_not_lost(polls: int) -> None:
    """The stop arrives on the watcher's first polls, just as SCIP starts."""
    problem = fixture("case_study_3_agents_cat.json")
    started = time.monotonic()
    raw = solve_paper(problem, params_for(problem, time_limit_s=60), stop=FlipAfter(polls))
    assert time.monotonic() - started < 5.0
    assert raw.parameters["stopped"] is True
    assert_consistent(problem, raw, collaboration=True, optimum=CAT_OPTIMUM)


def test_an_interrupt_sent_before_scip_starts_is_repeated_until_it_lands() -> None:
    """pywraplp drops an InterruptSolve sent before Solve(); RepeatedInterrupt resends it until the end."""
    problem = fixture("case_study_3_agents_cat.json")
    pm = build_model(problem, params_for(problem))
    pm.solver.SetTimeLimit(30_000)
    interrupt = RepeatedInterrupt(pm.solver)
    sender = threading.Thread(target=interrupt)
    sender.start()  # its first InterruptSolve certainly precedes Solve()
    time.sleep(0.02)
    started = time.monotonic()
    try:
        code = pm.solver.Solve()
    finally:
        interrupt.finished.set()
        sender.join()
    assert time.monotonic() - started < 5.0
    assert code in (pywraplp.Solver.ABNORMAL, pywraplp.Solver.FEASIBLE)  # interrupted, not at its limit


def test_tiny_time_limit_is_consistent() -> None:
    problem = fixture("case_study_3_agents_cat.json")
    reports: list[Progress] = []
    raw = solve_paper(problem, params_for(problem, time_limit_s=0.05), on_progress=reports.append)
    assert raw.status in ("unknown", "feasible")
    assert_consistent(problem, raw, collaboration=True, optimum=CAT_OPTIMUM)
    assert len(reports) == 1 and reports[0].objective == raw.objective


def test_collaboration_off_in_params_overrides_the_problem() -> None:
    """params.collaboration = False judges every CAT by its label alone, whatever the problem says."""
    problem = make_problem(
        COMPLETE4,
        [("j", [], "n0", Always(0, 1, Cat("L", aug=Part("c1", 1)))), ("h", ["c1"], "n0", TRUE)],
        M=10,
        collaboration=True,
    )
    helped = solve_paper(problem, params_for(problem, collaboration=True))
    alone = solve_paper(problem, params_for(problem, collaboration=False))
    assert helped.objective == 10 + 10 and alone.objective == -10 + 10  # L never holds at n0 at k = 0
    assert_consistent(problem, alone, collaboration=False)


def long_build_problem() -> Problem:
    """One agent on a 100 x 100 grid with ``G[0,300] F[0,199] <Goal>``: inside the size caps, but building its
    MIP takes minutes and gigabytes (still building after 60 s before the build honoured the limit)."""
    return load_problem(
        {
            "environment": {"grid": {"rows": 100, "cols": 100}, "labels": {"Goal": ["99,99"]}},
            "agents": [{"id": "x", "start": "0,0", "task": "G[0,300] F[0,199] <Goal>"}],
        }
    )


def test_the_time_limit_cuts_a_long_build_short() -> None:
    problem = long_build_problem()
    reports: list[Progress] = []
    started = time.monotonic()
    raw = solve_paper(problem, params_for(problem, time_limit_s=1.0), on_progress=reports.append)
    elapsed = time.monotonic() - started
    assert (raw.status, raw.trajectories, raw.objective, raw.bound) == ("unknown", None, None, None)
    assert raw.parameters["build_interrupted"] is True and raw.parameters["stopped"] is False
    assert len(reports) == 1 and reports[0].objective is None
    assert (
        elapsed < 1.0 + 5.0
    )  # the check runs per agent and time and per formula node; slack for a busy machine


def test_a_stop_during_a_long_build_is_honoured() -> None:
    """A cancelled job's stop reaches the build, not only SCIP's search (the limit here is a minute)."""
    problem = long_build_problem()
    started = time.monotonic()
    raw = solve_paper(
        problem, params_for(problem, time_limit_s=60), stop=lambda: time.monotonic() - started > 0.5
    )
    elapsed = time.monotonic() - started
    assert (raw.status, raw.trajectories) == ("unknown", None)
    assert raw.parameters["build_interrupted"] is True and raw.parameters["stopped"] is True
    assert elapsed < 0.5 + 5.0


def test_the_check_changes_nothing_in_the_model() -> None:
    """A build with a check that never fires has the same variables and constraints as one without."""
    problem = fixture("case_study_3_agents_cat.json")
    calls = [0]

    def count() -> None:
        calls[0] += 1

    plain = build_model(problem, params_for(problem))
    checked = build_model(problem, params_for(problem), check=count)
    assert calls[0] > 100  # it is called in the loops, not once
    assert checked.solver.NumVariables() == plain.solver.NumVariables()
    assert checked.solver.NumConstraints() == plain.solver.NumConstraints()
    assert checked.solver.ExportModelAsLpFormat(False) == plain.solver.ExportModelAsLpFormat(False)


def test_a_large_m_is_still_solved_exactly() -> None:
    """At the largest M the paper MIP proves the same optimum as cpsat. With pywraplp's default relative gap
    (1e-4) SCIP stopped 3 moves short here (2999991 against 2999994) and called that optimal."""
    data = json.loads((EXAMPLES / "bridge_inspection.json").read_text(encoding="utf-8"))
    data["options"] = {**data.get("options", {}), "M": MAX_WEIGHT, "time_limit_s": 60}
    problem = load_problem(data)
    paper = solve(problem, problem.options.model_copy(update={"encoding": "paper"}))
    cpsat = solve(problem, problem.options.model_copy(update={"encoding": "cpsat"}))
    assert (paper.status, cpsat.status) == ("optimal", "optimal")
    assert paper.objective == cpsat.objective
    assert evaluate(problem, {a.id: a.trajectory for a in paper.agents}).objective == paper.objective
