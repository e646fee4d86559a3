"""The team-scale parts of the ``cpsat`` encoding: counted helpers, relaxed bounds, independent groups, and a
build that honours the time limit and a stop.

Evidence: brute force over every group trajectory on tiny instances (the relaxed per-agent bound is never
below the agent's best performance in any team plan, an agent decided unsatisfiable is unsatisfied in every
team plan, the team bound is never below the optimum, the counting model's optimum equals brute force on
crowded instances with counts up to 2, negated CATs and availability parts); hand-made instances for the
groups; a problem near the size caps for the time limit and the stop.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import random
import subprocess
import sys
import threading
import time
import weakref
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from ortools.sat.python import cp_model, cp_model_helper

from planner.encodings import cpsat, cpsat_bounds, cpsat_model, cpsat_neighbourhoods, cpsat_run
from planner.encodings.base import Progress, RawSolution, SolveParams, gap_of
from planner.encodings.cpsat import (
    DEFAULT_CONFIG,
    AgentFacts,
    BuildInterrupted,
    CpsatConfig,
    SearchStats,
    _polish,
    independent_groups,
    not_clicked,
    position_cells,
    relaxed_facts,
    solve_cpsat,
    solve_with_config,
    team_config,
    team_model_polished,
    team_model_too_large,
    visit_facts,
)
from planner.encodings.cpsat_model import _acyclic, _Builder, _score_of
from planner.encodings.cpsat_neighbourhoods import (
    _helpers_by_distance,
    _improve_by_neighbourhoods,
    _Incumbent,
    _neighbourhoods,
    _start_distances,
    _team_helpers,
    _team_need,
)
from planner.encodings.cpsat_run import _apply
from planner.errors import SolveError
from planner.evaluator import evaluate
from planner.instances import sites_problem, team_problem
from planner.problem import Problem, load_problem
from planner.solve import solve
from tests.planner.seeds import over_seeds, seeds
from tests.planner.test_cpsat import (
    ALTERNATIVES,
    SEEDS,
    brute_force_optimum,
    count_group_trajectories,
    group_trajectories,
    line_problem,
    named,
    params_for,
    paths,
    score,
    tiny_problem,
)
from tests.planner.test_replan_encodings import with_presence

EVERYTHING_OFF = ALTERNATIVES["everything-off"]
"""Every model switch of the encoding the other way round from the defaults."""


def best_per_agent(problem: Problem) -> tuple[list[int], list[bool]]:
    """Over every group trajectory: each agent's best performance P_j, and whether any satisfies it."""
    best = [-(10**9)] * len(problem.agents)
    satisfiable = [False] * len(problem.agents)
    for group in group_trajectories(problem):
        for j, result in enumerate(evaluate(problem, named(problem, group)).agents):
            best[j] = max(best[j], result.performance)
            satisfiable[j] = satisfiable[j] or result.satisfied
    return best, satisfiable


def assert_facts_hold(problem: Problem, facts: AgentFacts) -> None:
    """Brute force over every group trajectory: each UB_j is at least agent j's best performance, an agent
    decided unsatisfiable is unsatisfied in every team plan (pruning it loses nothing), a satisfied agent
    moves at least its floor, and the team bound (if any) is at least the optimum."""
    best, satisfiable = best_per_agent(problem)
    for j in range(len(problem.agents)):
        assert facts.upper_bounds.get(j, problem.options.M) >= best[j], j
        if j in facts.unsatisfiable:
            assert not satisfiable[j], j
        if satisfiable[j]:
            assert problem.options.M - best[j] >= facts.motion_floor.get(j, 0), j
    weights = sum(problem.team_weight(task) for task in problem.team_tasks)
    bound = facts.team_bound(len(problem.agents), problem.options.M, team_weights=weights)
    assert bound is None or bound >= brute_force_optimum(problem)


def reported_objectives(reports: Sequence[Progress]) -> list[int]:
    """Each progress report's objective, in order; every report must carry one."""
    objectives = [r.objective for r in reports if r.objective is not None]
    assert len(objectives) == len(reports), reports
    return objectives


def no_deadline() -> float:
    return time.perf_counter() + 60


@over_seeds(SEEDS)
def test_the_relaxed_bound_of_each_agent_is_never_below_its_best_team_performance(seed: int) -> None:
    problem = tiny_problem(seed)
    params = params_for(problem)
    facts = relaxed_facts(problem, params, DEFAULT_CONFIG, no_deadline())
    assert set(facts.upper_bounds) == set(range(len(problem.agents)))
    assert_facts_hold(problem, facts)


def facts_of(facts: AgentFacts) -> tuple[Any, ...]:
    return (facts.unsatisfiable, dict(facts.motion_floor), dict(facts.upper_bounds), dict(facts.trajectories))


@over_seeds(SEEDS)
def test_the_relaxed_solves_on_two_threads_prove_what_they_prove_one_after_the_other(
    monkeypatch: pytest.MonkeyPatch, seed: int
) -> None:
    """``params.num_workers`` threads run the distinct solves at once; each is the same solve, so the facts
    are the same (and they hold: brute force)."""
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    problem = tiny_problem(seed)
    one = relaxed_facts(problem, params_for(problem, workers=1), DEFAULT_CONFIG, no_deadline())
    two = relaxed_facts(problem, params_for(problem, workers=2), DEFAULT_CONFIG, no_deadline())
    assert facts_of(two) == facts_of(one)
    assert_facts_hold(problem, two)


def test_the_relaxed_solves_of_a_team_run_on_as_many_threads_as_it_has_workers(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A 6-agent world: with 2 workers (and 2 cores) its six distinct solves run on two pool threads, two
    at a time, and give the facts one thread gives; with 1 worker, or 1 core, they run on the caller's
    thread. The time cap per solve is lifted, so that no solve is cut short by the other's load."""
    problem = load_problem(team_problem(6, 10, 15, seed=4))
    config = replace(DEFAULT_CONFIG, relaxed_agent_s=20.0)
    running: list[int] = [0]
    seen: list[tuple[str, int]] = []
    lock = threading.Lock()
    real = cpsat_bounds._solve_relaxed

    def recording(*args: Any) -> tuple[float | None, list[int] | None]:
        with lock:
            running[0] += 1
            seen.append((threading.current_thread().name, running[0]))
        try:
            time.sleep(0.05)  # long enough for the other thread to start its own
            return real(*args)
        finally:
            with lock:
                running[0] -= 1

    monkeypatch.setattr(cpsat_bounds, "_solve_relaxed", recording)
    results = {}
    for workers, cores in ((1, 2), (2, 1), (2, 2)):
        monkeypatch.setattr(os, "cpu_count", lambda cores=cores: cores)
        seen.clear()
        facts = relaxed_facts(
            problem, params_for(problem, workers=workers), config, time.perf_counter() + 120
        )
        results[workers, cores] = facts_of(facts)
        names = {name for name, _ in seen}
        assert len(seen) == 6, seen
        if (workers, cores) == (2, 2):
            assert names and all(name.startswith("catplan-relaxed") for name in names), names
            assert max(count for _, count in seen) == 2, seen
        else:
            assert names == {threading.current_thread().name}, names
            assert max(count for _, count in seen) == 1, seen
    assert results[2, 2] == results[1, 2] == results[2, 1]
    assert len(results[2, 2][2]) == 6  # every agent got its bound
    # Switched off, one thread whatever the workers and cores.
    seen.clear()
    off = replace(config, relaxed_threads=False)
    facts = relaxed_facts(problem, params_for(problem, workers=2), off, time.perf_counter() + 120)
    assert {name for name, _ in seen} == {threading.current_thread().name}
    assert facts_of(facts) == results[2, 2]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_spent_relaxed_budget_leaves_no_facts_and_a_stop_interrupts_the_relaxed_solves(
    monkeypatch: pytest.MonkeyPatch, workers: int
) -> None:
    """A budget already spent: every solve gives up at once and no fact is claimed (the team search then goes
    on without them). A stop: :class:`BuildInterrupted`, on one thread as on two, within a moment."""
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    problem = load_problem(team_problem(6, 10, 15, seed=0))
    params = params_for(problem, workers=workers)
    spent = relaxed_facts(problem, params, DEFAULT_CONFIG, time.perf_counter() - 1)
    assert facts_of(spent) == (frozenset(), {}, {}, {})
    started = time.perf_counter()
    with pytest.raises(BuildInterrupted):
        relaxed_facts(problem, params, DEFAULT_CONFIG, no_deadline(), stop=lambda: True)
    assert time.perf_counter() - started < 2
    # The solves not yet started when the stop is seen are dropped, not run: of the six distinct solves,
    # at most one a thread, begun before the stop was polled (each held here for 0.5 s), gets to its solve.
    calls: list[int] = []
    real = cpsat_bounds._solve_relaxed

    def slow(*args: Any) -> tuple[float | None, list[int] | None]:
        calls.append(1)
        time.sleep(0.5)
        return real(*args)

    monkeypatch.setattr(cpsat_bounds, "_solve_relaxed", slow)
    with pytest.raises(BuildInterrupted):
        relaxed_facts(problem, params, DEFAULT_CONFIG, no_deadline(), stop=lambda: True)
    assert len(calls) <= workers, calls


def visit_floors(problem: Problem) -> tuple[dict[int, int], frozenset[int], float | None]:
    facts = visit_facts(problem, params_for(problem))
    return (
        dict(facts.motion_floor),
        facts.unsatisfiable,
        facts.team_bound(len(problem.agents), 50, team_weights=0),
    )


def test_visits_worked_by_hand() -> None:
    """On the 1x3 line (A only on "0,2", index 2), one agent from "0,0" unless said."""

    Facts = tuple[dict[int, int], frozenset[int], float | None]

    def facts(
        task: str, caps: Sequence[str] = (), helper: Sequence[str] | None = None, start: str = "0,0"
    ) -> Facts:
        tasks, capabilities, starts = [task], [list(caps)], [start]
        if helper is not None:
            tasks, capabilities, starts = [task, "true"], [list(caps), list(helper)], [start, "0,0"]
        return visit_floors(line_problem(tasks, capabilities, starts))

    assert facts("F[0,3] <A>") == ({0: 2}, frozenset(), 48.0)  # two moves to A: UB 50 - 2
    assert facts("F[0,1] <A>")[1] == {0}  # A is two moves away: never in time
    assert facts("G[0,2] <A>")[1] == {0}  # G needs A at time 0
    assert facts("G[0,2] <A>", start="0,2") == ({}, frozenset(), None)  # nothing to prove: no bound
    assert facts("F[1,3] <!A>") == ({}, frozenset(), None)  # "0,0" is off A already
    assert facts("F[0,3] <A> & F[0,3] <!A>")[0] == {0: 2}  # the larger floor of a conjunction
    assert facts("F[0,3] <A> | F[0,3] <B>") == ({}, frozenset(), None)  # a disjunction implies nothing
    assert facts("!G[0,3] <!A>")[0] == {0: 2}  # not always off A: eventually on A
    assert facts("!F[0,3] <!A>")[1] == {0}  # always on A, from time 0
    assert facts("!(F[0,3] <A> -> false)")[0] == {0: 2}  # a negated implication keeps its premise
    assert facts("<A> U[0,3] <A>")[1] == {0}  # the left side holds at time 0
    assert facts("true U[1,3] <A>")[0] == {0: 2}
    assert facts("false")[1] == {0} and facts("!true")[1] == {0}
    # A CAT that collaboration may satisfy implies nothing; one asking for more helpers than exist does.
    assert facts("F[0,3] <A, {c,1}>", helper=["c"]) == ({}, frozenset(), None)
    assert facts("F[0,1] <A>", helper=[])[2] == -50 + 50  # unsatisfied: at most -M, the helper at most M
    assert facts("F[0,3] <A, {c,1}>", helper=[])[0] == {0: 2}
    assert facts("F[0,3] <A, {c,2}>", helper=["c"])[0] == {0: 2}
    assert facts("F[0,3] <A, {c,1}, {d,0}>", helper=["c"])[0] == {0: 2}  # fewer than 0: never available
    off = line_problem(["F[0,3] <A, {c,1}>", "true"], [[], ["c"]], collaboration=False)
    assert visit_floors(off)[0] == {0: 2}


def test_visits_of_a_replanned_agent_start_from_its_anchor() -> None:
    problem = line_problem(["F[0,3] <A>", "F[0,3] <A>", "F[0,3] <A>"], [[], [], []])
    moved = dataclasses.replace(problem.agents[0], history=(0, 1))  # at "0,1" at time 1
    late = dataclasses.replace(
        problem.agents[1], history=(0, 0, 0)
    )  # at "0,0" at 2: A is 2 moves, 1 step left
    gone = dataclasses.replace(problem.agents[2], departs=2)  # absent from time 3: no facts
    floors, unsat, _ = visit_floors(dataclasses.replace(problem, agents=(moved, late, gone)))
    assert floors == {0: 1} and unsat == {1}
    joining = dataclasses.replace(problem.agents[0], joins=1)
    assert visit_floors(dataclasses.replace(problem, agents=(joining,)))[:2] == ({}, frozenset())
    # A visit made in the executed prefix needs nothing more; one whose window has passed cannot be made.
    there = dataclasses.replace(problem.agents[0], history=(0, 1, 2, 1))
    assert visit_floors(dataclasses.replace(problem, agents=(there,)))[:2] == ({}, frozenset())
    window = line_problem(["F[0,1] <A> & F[0,3] true"], [[]])
    missed = dataclasses.replace(window.agents[0], history=(0, 1, 1))
    assert visit_floors(dataclasses.replace(window, agents=(missed,)))[1] == {0}


VISIT_SEEDS = seeds(40)
"""The seeds of :func:`visit_problem` the visit facts are checked on."""


def visit_problem(seed: int) -> Problem:
    """One or two agents on a 1x4 line or a 2x3 grid with a single A node and two B nodes, tasks built from
    the shapes the visits read (windows, negation, until, conjunction, CATs with and without helpers), so
    that motion floors arise (the tiny instances, labelled densely, rarely have one)."""
    rng = random.Random(seed)
    rows, cols = rng.choice(((1, 4), (2, 3)))
    nodes = [f"{r},{c}" for r in range(rows) for c in range(cols)]
    shapes = [
        "F[{a},{b}] <A>",
        "G[0,{b}] <!B>",
        "!G[{a},{b}] <!A>",
        "<!B> U[{a},{b}] <A>",
        "F[{a},{b}] (<B> & F[0,1] <A, {{c,1}}>)",
        "F[{a},{b}] <A, {{c,2}}>",
        "!F[0,{b}] <A>",
    ]

    def task() -> str:
        chosen = [rng.choice(shapes) for _ in range(rng.choice((1, 2)))]
        parts = [shape.format(a=(a := rng.randint(0, 1)), b=rng.randint(a, 2)) for shape in chosen]
        return " & ".join(f"({p})" for p in parts)

    for _ in range(20):
        n = rng.choice((1, 2))
        agents = [
            {
                "id": f"r{i}",
                "capabilities": ["c"] if rng.random() < 0.5 else [],
                "start": rng.choice(nodes),
                "task": task(),
            }
            for i in range(n)
        ]
        labels = {"A": rng.sample(nodes, 1), "B": rng.sample(nodes, 2)}
        data: dict[str, Any] = {
            "environment": {"grid": {"rows": rows, "cols": cols}, "labels": labels},
            "agents": agents,
            "options": {"collaboration": rng.random() < 0.8},
        }
        problem = load_problem(data)
        if count_group_trajectories(problem) <= 3000:
            return problem
    raise AssertionError("no small enough instance drawn")


@pytest.mark.soak
@pytest.mark.parametrize(
    ("make", "seed"), [(tiny_problem, s) for s in SEEDS] + [(visit_problem, s) for s in VISIT_SEEDS]
)
def test_the_visit_facts_hold_in_every_team_plan(make: Callable[[int], Problem], seed: int) -> None:
    problem = make(seed)
    assert_facts_hold(problem, visit_facts(problem, params_for(problem)))
    # With the visit facts alone (no relaxed solves) the model still proves the brute-force optimum.
    raw = solve_with_config(problem, params_for(problem), replace(DEFAULT_CONFIG, relaxed_bounds=False))
    assert (raw.status, raw.objective) == ("optimal", brute_force_optimum(problem))


def test_team_tasks_add_their_weights_to_the_visit_bound() -> None:
    """The visit facts bound the agents' performances only; a team task adds its own term (weight * rho), so
    the team bound adds its weight: without it the bound would fall below the optimum (48 against 48 + 50).
    The neighbourhood search alone reports the visits' bound with the weight, and its plan reaching it is
    proven (with M per agent instead, 100, it would not be)."""
    data = {
        "environment": {"grid": {"rows": 1, "cols": 3}, "labels": {"A": ["0,2"]}},
        "agents": [{"id": "r0", "capabilities": [], "start": "0,0", "task": "F[0,3] <A>"}],
        "team_tasks": [{"id": "t", "task": "F[0,3] agent(r0 @ A)"}],
    }
    problem = load_problem(data)
    facts = visit_facts(problem, params_for(problem))
    assert facts.team_bound(1, 50, team_weights=0) == 48  # the agents' part alone
    assert facts.team_bound(1, 50, team_weights=50) == 48 + 50
    raw = solve_cpsat(problem, params_for(problem))
    assert (raw.status, raw.objective) == ("optimal", 98)
    assert raw.bound is None or raw.bound >= 98
    search = replace(DEFAULT_CONFIG, relaxed_bounds=False, neighbourhoods_alone_above=0.0)
    stats = SearchStats()
    reports: list[Progress] = []
    raw = solve_with_config(problem, params_for(problem), search, reports.append, None, stats)
    assert stats.phases[0] == "neighbourhoods-alone"
    assert (raw.status, raw.objective, raw.bound) == ("optimal", 98, 98)
    assert reports and all(r.bound == 98 for r in reports)  # the bound with the search's progress too


def test_the_visit_facts_are_exercised() -> None:
    """The instances reach every kind of fact: floors, unsatisfiable agents, and agents with neither."""
    floors = unsat = plain = 0
    for seed in VISIT_SEEDS:
        problem = visit_problem(seed)
        facts = visit_facts(problem, params_for(problem))
        floors += len(facts.motion_floor)
        unsat += len(facts.unsatisfiable)
        plain += len(problem.agents) - len(facts.upper_bounds)
    assert floors >= 8 and unsat >= 5 and plain >= 5, (floors, unsat, plain)


def test_an_agent_that_needs_a_helper_nobody_has_is_decided_unsatisfied() -> None:
    # r0 needs two c1 helpers at A; only one other agent has c1: no team plan satisfies it.
    problem = load_problem(
        {
            "environment": {"grid": {"rows": 1, "cols": 3}, "labels": {"A": ["0,2"]}},
            "agents": [
                {"id": "r0", "capabilities": [], "start": "0,0", "task": "F[0,2] <B, {c1,2}>"},
                {"id": "r1", "capabilities": ["c1"], "start": "0,0", "task": "F[0,2] <A>"},
            ],
        }
    )
    facts = relaxed_facts(problem, params_for(problem), DEFAULT_CONFIG, no_deadline())
    assert facts.unsatisfiable == {0}
    assert facts.motion_floor == {1: 2}  # r1 must walk two steps to A
    raw = solve_cpsat(problem, params_for(problem))
    assert (raw.status, raw.objective) == ("optimal", -50 + 48)


CROWDED_SEEDS = seeds(12)
"""The seeds of :func:`crowded_problem` the brute-force tests below run on."""


def crowded_problem(seed: int) -> Problem:
    """Three agents (horizon 1-2) or four (horizon 1) on a 1x3 line or a 2x2 grid, CAT parts with counts
    1-2, negation and availability parts: the counts the counting model thresholds on reach 2 and 3 here."""
    rng = random.Random(seed)
    rows, cols = rng.choice(((1, 3), (2, 2)))
    nodes = [f"{r},{c}" for r in range(rows) for c in range(cols)]
    n_agents = rng.choice((3, 4))
    caps = [sorted(c for c in ("c1", "c2") if rng.random() < 0.7) for _ in range(n_agents)]

    def cat() -> str:
        parts = [f"{{{rng.choice(('c1', 'c2'))},{rng.randint(1, 2)}}}"]
        if rng.random() < 0.6:
            parts.append(f"{{{rng.choice(('c1', 'c2'))},{rng.randint(1, 2)}}}")
        return f"<{'!' if rng.random() < 0.4 else ''}{rng.choice(('A', 'B'))}, {', '.join(parts)}>"

    def task() -> str:
        shape = rng.choice(("F[0,{h}] {c}", "G[0,{h}] {c}", "!F[0,{h}] {c}", "{c} U[0,{h}] {c2}"))
        return shape.format(h=1 if n_agents == 4 else rng.randint(1, 2), c=cat(), c2=cat())

    for _ in range(20):
        agents = [
            {"id": f"r{i}", "capabilities": caps[i], "start": rng.choice(nodes), "task": task()}
            for i in range(n_agents)
        ]
        labels = {"A": rng.sample(nodes, 1), "B": rng.sample(nodes, 2)}
        data: dict[str, Any] = {
            "environment": {"grid": {"rows": rows, "cols": cols}, "labels": labels},
            "agents": agents,
        }
        problem = load_problem(data)
        if count_group_trajectories(problem) <= 4000:
            return problem
    raise AssertionError("no small enough instance drawn")


@over_seeds(CROWDED_SEEDS)
def test_the_counting_model_equals_brute_force_on_crowded_instances(seed: int) -> None:
    problem = crowded_problem(seed)
    best = brute_force_optimum(problem)
    for config in (DEFAULT_CONFIG, replace(DEFAULT_CONFIG, relaxed_bounds=False, polarity=False)):
        raw = solve_with_config(problem, params_for(problem), config)
        assert (raw.status, raw.objective, raw.bound) == ("optimal", best, best), config
        assert raw.trajectories is not None and score(problem, raw.trajectories) == best


def test_a_bound_a_rounding_error_below_the_optimum_is_reported_as_the_optimum() -> None:
    """Found by a soak of 12.6k brute-force comparisons (2026-12-24): on this instance, with every model
    switch off, CP-SAT's best_objective_bound was 198.99999999999997 for the optimum 199. Every objective
    value is an integer, so the bound and every progress report's bound are rounded down to one
    (``base.integral_bound``)."""
    problem = crowded_problem(3280)
    reports: list[Progress] = []
    raw = solve_with_config(problem, params_for(problem), EVERYTHING_OFF, reports.append)
    assert (raw.status, raw.objective) == ("optimal", brute_force_optimum(problem))
    assert raw.bound is not None and raw.bound == raw.objective
    assert reports and all(r.bound is None or float(r.bound).is_integer() for r in reports), reports


def test_a_counted_cat_builds_its_label_literal_only_when_asked() -> None:
    """The counting form reads a CAT's label node by node (a constant True where the node decides it), so a
    literal for the label is redundant; ``counted_label_literals`` (on: measured to help the 20-agent search)
    decides whether it is built. The ground agents' ``<!Water, {carry,1}, {wheels,1}>`` and the aerial
    agents' ``<Upload, {WiFi,1}>`` have helpers; the ground agents' ``<Goal>`` (no helpers) gets literals
    either way (here Scenic never has two nodes within an aerial agent's reach, so it is always a position
    literal or a constant), and the pairwise form, which reads the label literal, builds all three."""
    problem = load_problem(team_problem(6, 20, 10, 0))  # 4 nodes each of Goal, Scenic, Upload

    def labelled(config: CpsatConfig) -> set[str]:
        builder = _Builder(problem, params_for(problem), config)
        builder.build()
        return {key[2] for key in builder.memo if isinstance(key, tuple) and key[0] == "label"}

    assert labelled(DEFAULT_CONFIG) == {"Goal", "Water", "Upload"}
    assert labelled(replace(DEFAULT_CONFIG, counted_label_literals=False)) == {"Goal"}
    assert labelled(replace(DEFAULT_CONFIG, helpers="pairwise")) == {"Goal", "Water", "Upload"}


def test_a_node_s_holders_are_the_time_table_s_entry_for_that_node() -> None:
    """What a CAT's threshold reads (``_holders_at_node``, looked up agent by agent) and what a team count
    reads (``_holders_at``, the whole time's table) are two views of the same positions: for every
    capability, time and node they agree, the agents in order, and an agent whose path is given counts as
    there for certain where it stands."""
    problem = load_problem(team_problem(6, 10, 8, 0))
    builder = _Builder(problem, params_for(problem), DEFAULT_CONFIG, frozen=frozenset({0, 1}))
    builder.build()
    capabilities = sorted({c for agent in problem.agents for c in agent.capabilities})
    sure_seen = free_seen = 0
    for capability in capabilities:
        for k in range(problem.horizon + 1):
            sure, free = builder._holders_at(capability, k)
            for q in range(len(problem.successors)):
                got = builder._holders_at_node(capability, q, k)
                assert got == (sure.get(q, 0), free.get(q, [])), (capability, q, k)
                sure_seen += got[0]
                free_seen += len(got[1])
    assert len(capabilities) == 3 and sure_seen > 0 and free_seen > 0


def test_the_direct_clause_call_adds_what_add_bool_or_adds() -> None:
    direct, usual = cp_model.CpModel(), cp_model.CpModel()
    for model, add in ((direct, cpsat_model._bool_or_adder(direct)), (usual, usual.add_bool_or)):
        a, b, c = (model.new_bool_var(name) for name in "abc")
        add([a, b.Not(), c])
        add([a.Not()])
        add([])
    assert len(direct.proto.constraints) == 3
    assert str(direct.proto) == str(usual.proto)


@pytest.fixture
def fresh_probe() -> Iterator[None]:
    """The direct clause call is probed once a process: probe again, and forget what a test made it see."""
    cpsat_model._direct_bool_or.cache_clear()
    yield
    cpsat_model._direct_bool_or.cache_clear()


def test_this_release_gets_the_direct_clause_call(fresh_probe: None) -> None:
    model = cp_model.CpModel()
    assert cpsat_model._bool_or_adder(model) != model.add_bool_or


def test_a_release_without_the_direct_clause_call_gets_add_bool_or(
    fresh_probe: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cpsat_model, "cp_model_helper", SimpleNamespace())  # no BoolArgumentConstraint
    model = cp_model.CpModel()
    add = cpsat_model._bool_or_adder(model)
    assert add == model.add_bool_or
    add([model.new_bool_var("a"), model.new_bool_var("b")])
    assert str(model.proto.constraints[0]).startswith("bool_or")


@pytest.mark.parametrize("kind", ["not a kind", "bool_and"])
def test_a_direct_clause_call_that_does_not_add_the_clause_gets_add_bool_or(
    kind: str, fresh_probe: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A later release may keep the private method and change what it takes (here: a kind it rejects) or
    does (here: a kind that adds a conjunction)."""
    real = cp_model_helper.BoolArgumentConstraint
    other = SimpleNamespace(bool_or=getattr(real, kind, 12345))
    monkeypatch.setattr(cpsat_model, "cp_model_helper", SimpleNamespace(BoolArgumentConstraint=other))
    model = cp_model.CpModel()
    assert cpsat_model._bool_or_adder(model) == model.add_bool_or


def test_a_model_without_the_pre_pep8_aliases_still_builds_and_solves() -> None:
    model = _acyclic(cp_model.CpModel())
    assert not [name for name in vars(model) if name[:1].isupper()]
    a, b = model.new_bool_var("a"), model.new_bool_var("b")
    model.add_bool_or([a, b])
    model.maximize(a + b)
    clone = _acyclic(model.clone())
    solver = cp_model.CpSolver()
    assert solver.solve(clone) == cp_model.OPTIMAL and solver.objective_value == 2


@pytest.fixture
def models_made(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[weakref.ref[cp_model.CpModel]]]:
    """A weak reference to every CP-SAT model made while the test runs, the cyclic collector switched off:
    a model still alive at the end is held by a reference cycle (or by something that still holds it)."""
    made: list[weakref.ref[cp_model.CpModel]] = []
    init = cp_model.CpModel.__init__

    def recording(self: cp_model.CpModel, *args: Any, **kwargs: Any) -> None:
        init(self, *args, **kwargs)
        made.append(weakref.ref(self))

    monkeypatch.setattr(cp_model.CpModel, "__init__", recording)
    cpsat_model._direct_bool_or()  # probed once a process, outside what the test counts
    gc.collect()
    gc.disable()
    try:
        yield made
    finally:
        gc.enable()


def test_the_models_of_a_solve_are_freed_when_it_returns(
    models_made: list[weakref.ref[cp_model.CpModel]],
) -> None:
    """OR-Tools 9.15 makes every model a reference cycle (its pre-PEP 8 aliases), which kept a dropped model
    until a full collection; the planner's models have them removed (``cpsat_model._acyclic``), so a solve's
    models (here the relaxed ones and the team model; a neighbourhood step's comes from the same builder) are
    freed as soon as they are dropped."""
    problem = load_problem(team_problem(6, 6, 6, 0))
    plan = solve(problem, problem.options.model_copy(update={"time_limit_s": 20, "num_workers": 1}))
    assert plan.status == "optimal"
    assert len(models_made) >= 4  # relaxed models (one per agent) and the team model
    assert [ref for ref in models_made if ref() is not None] == []


def test_the_clones_of_a_conflict_search_are_freed_too(
    models_made: list[weakref.ref[cp_model.CpModel]],
) -> None:
    """The conflict of required tasks is narrowed on clones of the team model (``cpsat_run._conflict``)."""
    from tests.planner.test_team_encodings import HARMLESS, LEAVE, STAY, two_nodes

    tasks = [{**STAY, "required": True}, {**LEAVE, "required": True}, {**HARMLESS, "required": True}]
    problem = two_nodes(tasks, r1_required=True)
    plan = solve(problem, problem.options.model_copy(update={"num_workers": 1}))
    assert (plan.status, plan.conflict) == ("infeasible", ["stay-on-A", "leave-A"])
    assert len(models_made) >= 3
    assert [ref for ref in models_made if ref() is not None] == []


def test_the_all_satisfied_copy_is_freed_too(models_made: list[weakref.ref[cp_model.CpModel]]) -> None:
    problem = load_problem(team_problem(3, 4, 4, 0))
    builder = _Builder(problem, params_for(problem), DEFAULT_CONFIG)
    builder.build()
    copy = builder.all_satisfied_model()
    assert len(copy.proto.constraints) == len(builder.model.proto.constraints)
    del builder, copy
    assert len(models_made) == 2
    assert [ref for ref in models_made if ref() is not None] == []


@over_seeds(CROWDED_SEEDS)
def test_the_counting_model_without_label_literals_equals_brute_force(seed: int) -> None:
    problem = crowded_problem(seed)
    raw = solve_with_config(
        problem, params_for(problem), replace(DEFAULT_CONFIG, counted_label_literals=False)
    )
    best = brute_force_optimum(problem)
    assert (raw.status, raw.objective, raw.bound) == ("optimal", best, best)
    assert raw.trajectories is not None and score(problem, raw.trajectories) == best


@over_seeds(CROWDED_SEEDS)
def test_two_workers_with_the_core_search_equal_brute_force(seed: int) -> None:
    """With 2 workers the portfolio asks for CP-SAT's core-based search as the full-problem solver (CP-SAT
    drops it on some of these tiny models and runs ``default_lp``, listed second); the core search reads the
    objective's literals as assumptions, so the one-directional reification must still give the exact
    optimum and bound (the polarity argument of ``_Builder``). The case-study test below runs it for real."""
    problem = crowded_problem(seed) if seed % 2 else tiny_problem(seed)
    best = brute_force_optimum(problem)
    raw = solve_with_config(problem, params_for(problem, workers=2), DEFAULT_CONFIG)
    assert raw.parameters["subsolvers"] == "core,default_lp"
    assert (raw.status, raw.objective, raw.bound) == ("optimal", best, best)
    assert raw.trajectories is not None and score(problem, raw.trajectories) == best


def test_the_portfolio_is_set_only_for_the_worker_counts_it_names() -> None:
    problem = crowded_problem(1)
    assert "subsolvers" not in solve_with_config(problem, params_for(problem), DEFAULT_CONFIG).parameters
    three = solve_with_config(problem, params_for(problem, workers=3), DEFAULT_CONFIG)
    assert "subsolvers" not in three.parameters
    own = replace(DEFAULT_CONFIG, portfolio={})
    assert "subsolvers" not in solve_with_config(problem, params_for(problem, workers=2), own).parameters
    # Set by hand, a repeated field takes its values comma-separated, spaces allowed.
    mine = replace(DEFAULT_CONFIG, solver_parameters={"subsolvers": "no_lp, max_lp"})
    raw = solve_with_config(problem, params_for(problem, workers=2), mine)
    assert raw.parameters["subsolvers"] == "no_lp, max_lp"
    assert raw.status == "optimal"


def test_repeated_parameters_reach_cp_sat_one_value_at_a_time() -> None:
    solver = cp_model.CpSolver()
    _apply(solver, {"subsolvers": "core, default_lp", "ignore_subsolvers": "fj", "num_workers": 2})
    assert list(solver.parameters.subsolvers) == ["core", "default_lp"]
    assert list(solver.parameters.ignore_subsolvers) == ["fj"]
    assert solver.parameters.num_workers == 2
    with pytest.raises(SolveError, match="no_such_field"):
        _apply(solver, {"no_such_field": "a,b"})


def two_far_pairs(collaboration: bool = True) -> Problem:
    """Two carrier/walker pairs at both ends of a 1x12 line with horizon 3: the pairs can never meet."""
    water = [f"0,{c}" for c in (2, 9)]
    walker = "F[0,3] <Goal> & G[0,3] <!Water, {carry,1}>"
    return load_problem(
        {
            "environment": {
                "grid": {"rows": 1, "cols": 12},
                "labels": {"Water": water, "Goal": ["0,3", "0,8"]},
            },
            "agents": [
                {"id": "carrier1", "capabilities": ["carry"], "start": "0,1", "task": "F[0,3] <Goal>"},
                {"id": "walker1", "capabilities": [], "start": "0,1", "task": walker},
                {"id": "carrier2", "capabilities": ["carry"], "start": "0,10", "task": "F[0,3] <Goal>"},
                {"id": "walker2", "capabilities": [], "start": "0,10", "task": walker},
            ],
            "options": {"collaboration": collaboration},
        }
    )


def test_agents_that_can_never_meet_form_independent_groups() -> None:
    problem = two_far_pairs()
    assert independent_groups(problem, params_for(problem)) == [[0, 1], [2, 3]]
    without = two_far_pairs(collaboration=False)
    assert independent_groups(without, params_for(without)) == [[0], [1], [2], [3]]


def test_groups_solved_apart_give_the_team_optimum() -> None:
    problem = two_far_pairs()
    apart = solve_cpsat(problem, params_for(problem))
    together = solve_with_config(problem, params_for(problem), replace(DEFAULT_CONFIG, decompose=False))
    assert apart.parameters["groups"] == 2
    assert (apart.status, apart.objective, apart.bound) == ("optimal", together.objective, together.objective)
    assert apart.trajectories is not None and score(problem, apart.trajectories) == apart.objective
    # Each carrier flies its walker over the water cell to the goal beyond it: 4 agents * (50 - 2 moves).
    assert apart.objective == 4 * 48


def test_progress_of_groups_solved_apart_reports_whole_team_objectives() -> None:
    problem = two_far_pairs()
    progress: list[Progress] = []
    raw = solve_cpsat(problem, params_for(problem), progress.append)
    reports = [p.objective for p in progress]
    assert reports and all(r is not None for r in reports)
    # The first report is of the first group's first plan beside the second group staying put.
    stay = score(problem, [[agent.start] * (problem.horizon + 1) for agent in problem.agents])
    assert all(r is not None and stay <= r <= (raw.objective or 0) for r in reports)
    # The call's clock and solutions, not each group's own (which start again with the second group).
    elapsed = [p.elapsed_s for p in progress]
    solutions = [p.solutions for p in progress]
    assert elapsed == sorted(elapsed) and solutions == sorted(solutions)
    assert solutions[-1] >= 2  # at least one plan of each group


def test_sites_are_the_team_worlds_side_by_side_and_apart() -> None:
    data = sites_problem(2, 3, 4, 5, 7)
    problem = load_problem(data)
    sites = [load_problem(team_problem(3, 4, 5, 7 * 1000 + site)) for site in range(2)]
    assert [agent.id for agent in problem.agents] == [
        f"s{site}/{agent.id}" for site, world in enumerate(sites) for agent in world.agents
    ]
    assert len(problem.successors) == sum(len(world.successors) for world in sites)
    assert independent_groups(problem, params_for(problem)) == [[0, 1, 2], [3, 4, 5]]
    # Each site plans as its own world: the fleet's optimum is the sum of the sites' optima.
    fleet = solve_cpsat(problem, params_for(problem))
    alone = [solve_cpsat(world, params_for(world)) for world in sites]
    assert fleet.status == "optimal" and all(a.status == "optimal" for a in alone)
    assert fleet.objective == sum(a.objective or 0 for a in alone)
    with pytest.raises(ValueError, match="at least one site"):
        sites_problem(0, 3, 4, 5, 7)


AT_ONCE = replace(DEFAULT_CONFIG, parallel_groups=True)
"""Independent groups on as many threads as the call has workers (measured, and off by default)."""


def test_groups_at_once_give_what_one_after_the_other_gives() -> None:
    """At once, 2 workers are 2 threads (at most the cores and the groups) of 1 worker each; one after the
    other (the default), each group gets both. The call's workers are its thread budget either way."""
    cores = os.cpu_count() or 1
    for problem in (two_far_pairs(), load_problem(sites_problem(3, 3, 4, 5, 1))):
        groups = len(independent_groups(problem, params_for(problem)))
        params = params_for(problem, workers=2)
        together = solve_with_config(problem, params, AT_ONCE)
        apart = solve_with_config(problem, params, DEFAULT_CONFIG)
        threads = min(2, cores, groups)
        assert (together.parameters["group_threads"], together.parameters["group_workers"]) == (
            threads,
            2 // threads,
        )
        assert (apart.parameters["group_threads"], apart.parameters["group_workers"]) == (1, 2)
        assert together.parameters["num_workers"] == apart.parameters["num_workers"] == 2
        assert together.status == apart.status == "optimal"
        assert together.objective == apart.objective
        assert together.trajectories is not None
        assert score(problem, together.trajectories) == together.objective
        one = solve_with_config(problem, params_for(problem, workers=1), AT_ONCE)
        assert one.parameters["group_threads"] == 1  # a budget of one thread
        assert one.objective == together.objective


def record_group_solves(
    monkeypatch: pytest.MonkeyPatch, hold_s: float, fail_first: bool = False
) -> list[dict[str, Any]]:
    """Replace the team solve of each group by one that holds ``hold_s`` (polling its stop) and answers
    nothing (so the group stays put), recording its time limit, workers, start and end (and a phase
    ``fake`` in its statistics); the first group's raises after 0.1 s with ``fail_first``."""
    calls: list[dict[str, Any]] = []

    def fake(
        sub: Problem, params: SolveParams, config: CpsatConfig, on_progress: Any, stop: Any, stats: Any
    ) -> RawSolution:
        call = {"limit": params.time_limit_s, "workers": params.num_workers, "start": time.perf_counter()}
        calls.append(call)
        stats.phases.append("fake")
        first = sub.agents[0].id.startswith("s0/")
        while time.perf_counter() - call["start"] < hold_s and not (stop is not None and stop()):
            if fail_first and first and time.perf_counter() - call["start"] > 0.1:
                raise SolveError("a group's solve failed")
            time.sleep(0.01)
        call["end"] = time.perf_counter()
        call["stopped"] = stop is not None and stop()
        return RawSolution("unknown", None, None, None, 0, "cpsat", {"num_workers": params.num_workers})

    monkeypatch.setattr(cpsat, "_solve_team", fake)
    return calls


def test_two_threads_solve_two_groups_at_once_and_share_the_time_by_the_agents_left(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    problem = load_problem(sites_problem(3, 3, 4, 5, 1))
    calls = record_group_solves(monkeypatch, hold_s=0.3)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)  # two cores, two workers: two threads of one
    started = time.perf_counter()
    raw = solve_with_config(problem, params_for(problem, time_limit_s=9.0, workers=2), AT_ONCE)
    assert raw.parameters["group_threads"] == 2
    assert raw.trajectories is not None and raw.status == "feasible"
    assert raw.objective == score(problem, raw.trajectories)  # everyone stays put
    first, second, third = sorted(calls, key=lambda call: call["start"])
    assert first["start"] < second["start"] < first["end"]  # the first two at once
    assert third["start"] >= min(first["end"], second["end"]) - 0.01  # the third when a thread is free
    # About 9 s left: the first with 2 threads free and 3 of the 9 agents (9 * 2 * 3 / 9), the second with 1
    # free and 3 of the 6 left (9 * 1 * 3 / 6), the third all that is left when it starts (3 of 3).
    assert first["limit"] == pytest.approx(6.0, abs=0.1)
    assert second["limit"] == pytest.approx(4.5, abs=0.1)
    assert third["limit"] == pytest.approx(started + 9.0 - third["start"], abs=0.1)
    assert {call["workers"] for call in calls} == {1}


def test_one_after_the_other_each_group_gets_its_share_and_all_the_workers(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    problem = load_problem(sites_problem(3, 3, 4, 5, 1))
    calls = record_group_solves(monkeypatch, hold_s=0.1)
    started = time.perf_counter()
    raw = solve_with_config(problem, params_for(problem, time_limit_s=9.0, workers=2), DEFAULT_CONFIG)
    assert raw.parameters["group_threads"] == 1
    first, second, third = calls
    assert first["end"] <= second["start"] and second["end"] <= third["start"]
    left = [started + 9.0 - call["start"] for call in calls]  # what was left as each started
    assert first["limit"] == pytest.approx(left[0] * 3 / 9, abs=0.05)
    assert second["limit"] == pytest.approx(left[1] * 3 / 6, abs=0.05)
    assert third["limit"] == pytest.approx(left[2], abs=0.05)
    assert {call["workers"] for call in calls} == {2}


def test_a_failing_group_stops_the_others_and_its_error_reaches_the_caller(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    problem = load_problem(sites_problem(3, 3, 4, 5, 1))
    calls = record_group_solves(monkeypatch, hold_s=20.0, fail_first=True)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    stats = SearchStats()
    started = time.perf_counter()
    with pytest.raises(SolveError, match="a group's solve failed"):
        solve_with_config(
            problem, params_for(problem, time_limit_s=30.0, workers=2), AT_ONCE, None, None, stats
        )
    assert time.perf_counter() - started < 2.0
    # The second group, running, saw its stop; the third, not started yet, was never started.
    others = [call for call in calls if "stopped" in call]
    assert len(calls) == 2 and len(others) == 1 and others[0]["stopped"]
    assert stats.phases == ["fake", "fake"]  # what the groups did reaches the caller's statistics even so


def test_progress_of_groups_on_two_threads_reports_whole_team_objectives(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    problem = load_problem(sites_problem(2, 3, 4, 5, 1))
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    progress: list[Progress] = []
    stats = SearchStats()
    raw = solve_with_config(problem, params_for(problem, workers=2), AT_ONCE, progress.append, None, stats)
    reports = [p.objective for p in progress]
    stay = score(problem, [[agent.start] * (problem.horizon + 1) for agent in problem.agents])
    objectives = [r for r in reports if r is not None]
    assert objectives and len(objectives) == len(reports)
    assert all(stay <= r <= (raw.objective or 0) for r in objectives)
    assert objectives == sorted(objectives)  # each group's reports rise, and so does their sum
    assert [p.solutions for p in progress] == sorted(p.solutions for p in progress)
    assert [p.elapsed_s for p in progress] == sorted(p.elapsed_s for p in progress)
    assert raw.status == "optimal" and objectives[-1] == raw.objective
    assert raw.parameters["group_threads"] == 2
    # Both groups' phases are in the call's statistics.
    assert sum(phase.startswith(("full", "quick")) for phase in stats.phases) >= 2


# -- good plans early: the neighbourhood search (models with some agents' paths given) -----------------------


def sample_groups(problem: Problem, rng: random.Random, count: int) -> list[list[list[int]]]:
    """``count`` random group trajectories (each agent a random path along the motion rule)."""
    every = [paths(problem, agent.start) for agent in problem.agents]
    return [[list(rng.choice(options)) for options in every] for _ in range(count)]


def given_paths_score(problem: Problem, group: list[list[int]]) -> tuple[int, list[bool]]:
    """The objective and each agent's satisfaction of the model in which every path is given (constants in
    the model, the neighbourhood search's ``fixed``): every task folds, and the solve only adds them up."""
    builder = _Builder(problem, params_for(problem), DEFAULT_CONFIG, fixed=dict(enumerate(group)))
    builder.build()
    assert all(isinstance(sat, bool) for sat in [*builder.sat, *builder.team_sat])
    solver = cp_model.CpSolver()
    assert solver.solve(builder.model) == cp_model.OPTIMAL
    return round(solver.objective_value), [sat is True for sat in builder.sat]


@over_seeds(SEEDS)
def test_a_model_with_every_path_given_scores_like_the_evaluator(seed: int) -> None:
    problem = tiny_problem(seed)
    for group in sample_groups(problem, random.Random(seed), 8):
        objective, satisfied = given_paths_score(problem, group)
        scored = evaluate(problem, named(problem, group))
        assert objective == scored.objective, (seed, group)
        assert satisfied == [a.satisfied for a in scored.agents], (seed, group)


@over_seeds(seeds(12))
def test_a_model_with_every_path_given_scores_team_tasks_like_the_evaluator(seed: int) -> None:
    from tests.planner.test_team_encodings import team_problem as with_team_tasks

    problem = with_team_tasks(seed)
    assert problem.team_tasks
    for group in sample_groups(problem, random.Random(seed), 6):
        objective, satisfied = given_paths_score(problem, group)
        scored = evaluate(problem, named(problem, group))
        assert objective == scored.objective, (seed, group)
        assert satisfied == [a.satisfied for a in scored.agents], (seed, group)


TEAM_SEEDS = [seed for seed in SEEDS if len(tiny_problem(seed).agents) >= 2]
"""The seeds whose tiny problem has an agent to hold fixed beside the free one."""


def test_most_tiny_problems_have_a_team() -> None:
    assert len(TEAM_SEEDS) >= 20


@over_seeds(TEAM_SEEDS)
def test_a_step_with_the_other_paths_given_finds_the_best_path_of_the_free_agent(seed: int) -> None:
    """The neighbourhood step's model: the last agent free, the others on random paths; its optimum is the
    best team objective over the free agent's paths alone (brute force), the others' tasks included."""
    problem = tiny_problem(seed)
    free = len(problem.agents) - 1
    (given,) = sample_groups(problem, random.Random(seed), 1)
    fixed = {i: given[i] for i in range(free)}
    builder = _Builder(problem, params_for(problem), DEFAULT_CONFIG, fixed=fixed)
    variables = builder.build()
    solver = cp_model.CpSolver()
    solver.parameters.num_workers = 1
    assert solver.solve(builder.model) == cp_model.OPTIMAL
    best = max(
        score(problem, [*given[:free], list(path)]) for path in paths(problem, problem.agents[free].start)
    )
    assert round(solver.objective_value) == best, seed
    found = variables.extract(solver)
    assert found[:free] == given[:free]  # the given paths stay as given
    assert score(problem, found) == best


def stranded_team(
    idle: int = 6, history: dict[str, list[str]] | None = None, team_tasks: list[dict[str, Any]] | None = None
) -> Problem:
    """A ground agent whose goal lies across two Water nodes, a carrier beside it that wants the goal too, and
    ``idle`` carriers on nodes of their own whose tasks hold at their start: only re-planning the ground agent
    and the carrier together satisfies the ground agent. ``history``: executed prefixes (a replan)."""
    line = ["a", "w1", "w2", "g"] + [f"far{i}" for i in range(idle)]
    edges = [["a", "w1"], ["w1", "w2"], ["w2", "g"]]
    agents: list[dict[str, Any]] = [
        {
            "id": "ground",
            "capabilities": ["wheels"],
            "start": "a",
            "task": "F[0,5] <Goal> & G[0,5] <!Water, {carry,1}, {wheels,1}>",
        },
        {"id": "carrier", "capabilities": ["carry"], "start": "a", "task": "F[0,5] <Goal>"},
    ]
    agents += [
        {"id": f"idle{i}", "capabilities": ["carry"], "start": f"far{i}", "task": "G[0,5] <Dry>"}
        for i in range(idle)
    ]
    for agent in agents:
        if history is not None and agent["id"] in history:
            agent["history"] = history[agent["id"]]
    dry = ["a", "g"] + [f"far{i}" for i in range(idle)]
    return load_problem(
        {
            "environment": {
                "graph": {"nodes": line, "edges": edges},
                "labels": {"Water": ["w1", "w2"], "Goal": ["g"], "Dry": dry},
            },
            "agents": agents,
            "team_tasks": team_tasks or [],
            "options": {"M": 50},
        }
    )


def test_the_neighbourhood_search_satisfies_a_task_that_needs_a_helper_to_move() -> None:
    """Evidence for item 5 of issue 10 on a case small enough for brute force over the agents that matter."""
    problem = stranded_team()
    params = params_for(problem)
    reports: list[_Incumbent] = []
    best = _improve_by_neighbourhoods(
        problem, params, DEFAULT_CONFIG, time.perf_counter() + 20, None, lambda i: reports.append(i)
    )
    scored = evaluate(problem, named(problem, best.trajectories))
    assert scored.objective == best.objective
    assert [a.satisfied for a in scored.agents] == best.satisfied
    # Staying put satisfies only the idle agents; one step re-planning the ground agent with the carrier
    # (its nearest helper) carries it over the water, and the carrier reaches the goal too.
    assert best.satisfied == [True] * len(problem.agents)
    assert best.objective == brute_force_optimum_of(problem), best.trajectories
    assert [r.objective for r in reports] == sorted({r.objective for r in reports})  # strictly better each
    assert reports and reports[-1].objective == best.objective


def test_a_step_model_too_big_for_the_time_left_is_not_searched(monkeypatch: pytest.MonkeyPatch) -> None:
    """A step model above ``SOLVE_MARGIN_FROM_VARIABLES`` keeps the team model's margin per variable before
    the deadline; where that margin is more than the time left, CP-SAT is not started (a step model at the
    caps overran 4 and 6 s limits by 2.3 and 3.4 s). The threshold is lowered here to 10 variables, below
    the tiny world's step models: at 30 s a variable no step is searched within the 20 s given, at 1e-9 s
    every one is."""
    problem = stranded_team()
    params = params_for(problem)
    monkeypatch.setattr(cpsat_run, "SOLVE_MARGIN_FROM_VARIABLES", 10)
    solves: list[int] = []
    real = cp_model.CpSolver.solve

    def counted(self: cp_model.CpSolver, model: cp_model.CpModel, *rest: Any) -> Any:
        solves.append(len(model.proto.variables))
        return real(self, model, *rest)

    monkeypatch.setattr(cp_model.CpSolver, "solve", counted)
    for per_variable, searched in ((30.0, False), (1e-9, True)):
        monkeypatch.setattr(cpsat_run, "SOLVE_MARGIN_S_PER_VARIABLE", per_variable)
        solves.clear()
        best = _improve_by_neighbourhoods(
            problem, params, DEFAULT_CONFIG, time.perf_counter() + 20, None, lambda i: None
        )
        big = [variables for variables in solves if variables > 10]  # steps whose cells did not all fold
        assert bool(big) == searched, (per_variable, solves)
        stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
        assert (best.trajectories == stay) != searched  # searched, the steps carry the ground agent over
        assert best.steps > 0


def shared_carrier() -> Problem:
    """Two ground agents on either side of one carrier, each with its goal across one Water node: ``g1`` west
    over ``w1`` to ``G1``, ``g2`` east over ``w2`` to ``G2``, all three starting on ``a``. The carrier can
    take both across, one after the other (hand-worked optimum: each ground agent moves twice, the carrier
    ``a -> w1 -> a -> w2`` three times: 3 * 50 - 7 = 143; edges are directed, the goals dead ends). The
    search's first two neighbourhoods, (g1, carrier) and (g2, carrier), both need the carrier."""
    ground = "F[0,5] <{goal}> & G[0,5] <!Water, {{carry,1}}>"
    return load_problem(
        {
            "environment": {
                "graph": {
                    "nodes": ["G1", "w1", "a", "w2", "G2"],
                    "edges": [["a", "w1"], ["w1", "a"], ["w1", "G1"], ["a", "w2"], ["w2", "a"], ["w2", "G2"]],
                },
                "labels": {"Water": ["w1", "w2"], "Goal1": ["G1"], "Goal2": ["G2"]},
            },
            "agents": [
                {"id": "g1", "capabilities": ["wheels"], "start": "a", "task": ground.format(goal="Goal1")},
                {"id": "g2", "capabilities": ["wheels"], "start": "a", "task": ground.format(goal="Goal2")},
                {"id": "carrier", "capabilities": ["carry"], "start": "a", "task": "G[0,5] <!Lava>"},
            ],
            "options": {"M": 50},
        }
    )


def crowded_crossing(negated: bool = False) -> Problem:
    """A ground agent whose goal lies across two Water nodes, with a second ground agent and a carrier on its
    start: the second one is as near and comes first by index, but it has no ``carry``, so it can only crowd
    the carrier (the availability part ``{wheels,1}``). The others' tasks hold where they stand: the carrier's
    ``F[0,5] <Home>`` at time 0, the second ground agent's ``G[0,5] <Home>`` while it stays. Hand-worked
    optimum: the ground agent crosses with the carrier beside it on w1 and w2 (3 and 2 moves), the second one
    stays: 3 * 50 - 5 = 145. ``negated``: the ground agent's CAT negated instead (the second ground agent can
    then only help, by crowding, and the carrier only hinder)."""
    cat = "<!Water, {carry,1}, {wheels,1}>"
    task = f"F[0,5] <Goal> & G[0,5] {'!' if negated else ''}{cat}"
    return load_problem(
        {
            "environment": {
                "graph": {"nodes": ["a", "w1", "w2", "g"], "edges": [["a", "w1"], ["w1", "w2"], ["w2", "g"]]},
                "labels": {"Water": ["w1", "w2"], "Goal": ["g"], "Home": ["a"]},
            },
            "agents": [
                {"id": "ground", "capabilities": ["wheels"], "start": "a", "task": task},
                {"id": "ground2", "capabilities": ["wheels"], "start": "a", "task": "G[0,5] <Home>"},
                {"id": "carrier", "capabilities": ["carry"], "start": "a", "task": "F[0,5] <Home>"},
            ],
            "options": {"M": 50},
        }
    )


def test_an_agent_s_helpers_that_can_help_come_before_those_that_can_only_crowd_it() -> None:
    problem = crowded_crossing()
    params = params_for(problem)
    reach = _start_distances(problem)
    # All three start on a: by distance and index the second ground agent would come first.
    assert _helpers_by_distance(problem, params, reach)[0] == [2, 1]
    # Negated, the CAT holds where the carrier is NOT there or the node is crowded: the order flips.
    negated = crowded_crossing(negated=True)
    assert _helpers_by_distance(negated, params_for(negated), _start_distances(negated))[0] == [1, 2]
    # Neither other agent's task reads a capability: they have no helpers.
    assert _helpers_by_distance(problem, params, reach)[1:] == [[], []]
    # Without collaboration no CAT counts helpers.
    alone = dataclasses.replace(params, collaboration=False)
    assert _helpers_by_distance(problem, alone, reach) == [[], [], []]


def test_a_neighbourhood_of_two_pairs_a_stranded_agent_with_its_carrier() -> None:
    """With neighbourhoods of at most two agents, the ground agent is re-planned with the carrier, not with
    the nearer-by-index ground agent that cannot carry it: the search reaches the brute-force optimum."""
    problem = crowded_crossing()
    params = params_for(problem)
    config = replace(DEFAULT_CONFIG, neighbourhood_size=2, neighbourhood_max_size=2)
    best = _improve_by_neighbourhoods(problem, params, config, time.perf_counter() + 20, None, lambda i: None)
    assert best.satisfied == [True, True, True]
    assert best.objective == evaluate(problem, named(problem, best.trajectories)).objective
    # Brute force over the ground agent's and the carrier's paths; the second ground agent stays (its task
    # holds there, and moving it can only cost moves and crowd the carrier).
    stay = problem.agents[1].stay_path(problem.horizon)
    optimum = max(
        score(problem, [list(g), stay, list(c)])
        for g in paths(problem, problem.agents[0].start)
        for c in paths(problem, problem.agents[2].start)
    )
    assert best.objective == optimum == 3 * 50 - 5


def busy_carrier() -> Problem:
    """Two ground agents, each with its own goal across one Water node (``g1``: a1 -> w1 -> G1, ``g2``: a2 ->
    v1 -> G2), and two carriers that can each reach both Water nodes but serve only one (edges go one way):
    ``c1`` on h, first by index, ``c2`` on b. Neither ground agent can reach a carrier's start, so both
    carriers rank alike by distance, c1 first. The carriers' tasks hold where they start. Hand-worked
    optimum: both ground agents cross (2 moves each), each with a carrier beside it (1 move each): 4 * 50 - 6
    = 194. Why no plan beats it: a plan with a task failing scores at most 3 * 50 - 50 = 100; with all
    holding, each ground agent moves at least twice and each needs a carrier on its Water node, which is one
    move from either carrier's start; a carrier there cannot reach the other Water node."""
    ground = "F[0,5] <{goal}> & G[0,5] <!Water, {{carry,1}}, {{wheels,1}}>"
    return load_problem(
        {
            "environment": {
                "graph": {
                    "nodes": ["a1", "w1", "G1", "a2", "v1", "G2", "h", "b"],
                    "edges": [
                        ["a1", "w1"],
                        ["w1", "G1"],
                        ["a2", "v1"],
                        ["v1", "G2"],
                        ["h", "w1"],
                        ["h", "v1"],
                        ["b", "w1"],
                        ["b", "v1"],
                    ],
                },
                "labels": {"Water": ["w1", "v1"], "Goal1": ["G1"], "Goal2": ["G2"], "Home": ["h", "b"]},
            },
            "agents": [
                {"id": "g1", "capabilities": ["wheels"], "start": "a1", "task": ground.format(goal="Goal1")},
                {"id": "g2", "capabilities": ["wheels"], "start": "a2", "task": ground.format(goal="Goal2")},
                {"id": "c1", "capabilities": ["carry"], "start": "h", "task": "F[0,5] <Home>"},
                {"id": "c2", "capabilities": ["carry"], "start": "b", "task": "F[0,5] <Home>"},
            ],
            "options": {"M": 50},
        }
    )


def test_a_pass_rotates_an_unsatisfied_agent_s_helpers() -> None:
    problem = busy_carrier()
    helpers = _helpers_by_distance(problem, params_for(problem), _start_distances(problem))
    # The carriers, c1 first (a tie by distance); the other ground agent shares no node with either.
    assert helpers == [[2, 3], [2, 3], [], []]
    satisfied = [True, False, True, True]

    def passes(rotation: int, size: int = 2) -> list[tuple[int, ...]]:
        return _neighbourhoods(problem, helpers, satisfied, size, rotation=rotation)

    # The unsatisfied g2 first, with its first helper, then the next one pass after pass, wrapping around;
    # the satisfied agents keep their first (the carriers' tasks read nobody: alone).
    assert passes(0) == [(1, 2), (0, 2), (2,), (3,)]
    assert passes(1) == [(1, 3), (0, 2), (2,), (3,)]
    assert passes(2) == passes(0)
    # At size 3 the window of two helpers holds both.
    assert passes(0, 3) == passes(1, 3) == [(1, 2, 3), (0, 2, 3), (2,), (3,)]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_second_pass_pairs_the_agent_left_behind_with_its_next_carrier(workers: int) -> None:
    """Neighbourhoods of at most two agents: the first pass gives c1 to one ground agent; re-planning the
    other with c1 again cannot gain (c1 would leave the first), so the second pass pairs it with c2. The
    search reaches the optimum (:func:`busy_carrier`)."""
    problem = busy_carrier()
    config = replace(DEFAULT_CONFIG, neighbourhood_size=2, neighbourhood_max_size=2)
    params = params_for(problem, workers=workers)
    best = _improve_by_neighbourhoods(problem, params, config, time.perf_counter() + 20, None, lambda i: None)
    assert best.satisfied == [True] * 4
    assert best.objective == evaluate(problem, named(problem, best.trajectories)).objective == 4 * 50 - 6


@pytest.mark.parametrize("pipeline", [True, False])
def test_the_neighbourhood_search_shares_a_helper_between_two_steps(
    pipeline: bool, caplog: pytest.LogCaptureFixture
) -> None:
    """Pipelined, the second step is built before the first one's answer (so from the start) and its answer
    is scored in the incumbent the first step left, where it takes the carrier from g1; the search still
    ends at the optimum, and every incumbent it reports carries the evaluator's score of its plan."""
    problem = shared_carrier()
    config = replace(DEFAULT_CONFIG, neighbourhood_pipeline=pipeline)
    params = params_for(problem, workers=2)
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    start = _score_of(problem, params, stay)[0]
    assert start == 50 - 2 * 50  # the carrier's task holds, both ground agents' fail
    reports: list[_Incumbent] = []
    caplog.set_level("DEBUG", logger="planner.encodings.cpsat")
    best = _improve_by_neighbourhoods(
        problem, params, config, time.perf_counter() + 20, None, lambda i: reports.append(i)
    )
    assert best.objective == 143 and best.satisfied == [True, True, True]
    for report in reports:
        assert report.objective == _score_of(problem, params, report.trajectories)[0]
    assert [r.objective for r in reports] == sorted({r.objective for r in reports})
    # Which incumbent each step was built from: pipelined, the second step's is still the start.
    bases = [
        int(r.message.rsplit("(base ", 1)[1].rstrip(")")) for r in caplog.records if "(base " in r.message
    ]
    assert len(bases) == best.steps >= 3
    assert bases[0] == start
    assert (bases[1] == start) == pipeline
    # The same search on one thread (no pipeline whatever the config) takes the sequential steps.
    one = _improve_by_neighbourhoods(
        problem, params_for(problem), config, time.perf_counter() + 20, None, lambda i: None
    )
    assert one.objective == 143


def test_the_pipelined_neighbourhood_search_takes_the_same_steps_on_every_run() -> None:
    """Each step's search is capped in deterministic time and built from an incumbent the timing does not
    choose, so two runs give the same plan, step count and reports."""
    problem = load_problem(team_problem(6, 6, 8, seed=2))
    params = params_for(problem, workers=2)
    runs = []
    for _ in range(2):
        reports: list[_Incumbent] = []
        best = _improve_by_neighbourhoods(
            problem, params, DEFAULT_CONFIG, time.perf_counter() + 60, None, reports.append
        )
        runs.append((best.trajectories, best.steps, [r.objective for r in reports]))
        assert best.objective == evaluate(problem, named(problem, best.trajectories)).objective
    assert runs[0] == runs[1]
    assert runs[0][2], "the search improved on staying put"


def test_a_failing_build_stops_the_running_step_search_and_leaves_no_thread(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """An error while the next model is built (here the second build) propagates; the search running beside
    it is told to stop and joined, so no step thread outlives the call."""
    problem = load_problem(team_problem(20, 30, 30, seed=1))
    calls = [0]
    build = _Builder.build

    def failing(self: _Builder) -> Any:
        calls[0] += 1
        if calls[0] == 2:
            raise RuntimeError("the second build fails")
        return build(self)

    monkeypatch.setattr(_Builder, "build", failing)
    stops: list[cp_model.CpSolver] = []
    stop_search = cp_model.CpSolver.stop_search

    def recorded(self: cp_model.CpSolver) -> None:
        stops.append(self)
        stop_search(self)

    monkeypatch.setattr(cp_model.CpSolver, "stop_search", recorded)
    # A long step search: without the stop, the call would wait for its whole 30 s cap.
    config = replace(DEFAULT_CONFIG, neighbourhood_solve_det=1e6, neighbourhood_solve_s=30.0)
    started = time.perf_counter()
    with pytest.raises(RuntimeError, match="the second build fails"):
        _improve_by_neighbourhoods(
            problem, params_for(problem, workers=2), config, time.perf_counter() + 60, None, lambda i: None
        )
    assert calls[0] == 2 and len(stops) == 1  # the first step's search, stopped
    assert time.perf_counter() - started < 10
    assert not [t for t in threading.enumerate() if t.name.startswith("catplan-step")]


def test_a_stop_ends_the_pipelined_search_with_the_incumbent() -> None:
    """A stop while a step searches in the pipeline's thread: the call returns its incumbent soon after,
    with the evaluator's score, and leaves no step thread."""
    problem = load_problem(team_problem(20, 30, 30, seed=1))
    reports: list[_Incumbent] = []
    stopped: list[float] = []

    def stop() -> bool:
        if reports and not stopped:
            stopped.append(time.perf_counter())
        return bool(reports)

    best = _improve_by_neighbourhoods(
        problem,
        params_for(problem, workers=2),
        DEFAULT_CONFIG,
        time.perf_counter() + 120,
        stop,
        reports.append,
    )
    assert stopped and time.perf_counter() - stopped[0] < 3
    assert (
        best.objective
        == reports[-1].objective
        == evaluate(problem, named(problem, best.trajectories)).objective
    )
    assert not [t for t in threading.enumerate() if t.name.startswith("catplan-step")]


def brute_force_optimum_of(problem: Problem) -> int:
    """The optimum of :func:`stranded_team`: the idle agents stay put (their tasks hold), so brute force over
    the first two agents' paths suffices."""
    stay = [[agent.start] * (problem.horizon + 1) for agent in problem.agents[2:]]
    return max(
        score(problem, [list(g), list(c), *stay])
        for g in paths(problem, problem.agents[0].start)
        for c in paths(problem, problem.agents[1].start)
    )


def test_the_worlds_of_a_long_horizon_are_valid_problems() -> None:
    """M must exceed the horizon: the generator's M = 50 made every world of a horizon of 50 or more invalid
    (the size caps' worlds, T = 98, among them); M is then the least valid value, and stays 50 below."""
    assert load_problem(team_problem(3, 10, 15, 0)).options.M == 50
    assert load_problem(team_problem(3, 10, 49, 0)).options.M == 50
    assert load_problem(team_problem(3, 10, 50, 0)).options.M == 51
    assert load_problem(team_problem(20, 50, 98, 0)).options.M == 99
    assert load_problem(sites_problem(2, 3, 10, 60, 0)).options.M == 61  # the sites' worlds alike


def big_problem() -> Problem:
    """20 agents on 50x50 with horizon 98: the cell cap the API accepts (4.95M of 5M position cells)."""
    data = team_problem(20, 50, 98, seed=1)
    data["options"]["M"] = 200
    return load_problem(data)


AT_THE_CAPS = {
    # 3.4M position cells: over the threshold at these limits, so the neighbourhood search's first step is
    # what is being built when the limit or the stop comes.
    "neighbourhood step": DEFAULT_CONFIG,
    "team model": replace(DEFAULT_CONFIG, neighbourhoods_alone_above=None),
}


@pytest.mark.slow
@pytest.mark.parametrize("building", AT_THE_CAPS)
@pytest.mark.timing
def test_a_problem_at_the_caps_stops_within_its_time_limit(building: str) -> None:
    problem = big_problem()
    started = time.perf_counter()
    raw = solve_with_config(problem, params_for(problem, time_limit_s=3.0), AT_THE_CAPS[building])
    elapsed = time.perf_counter() - started
    assert elapsed < 3.0 * 1.1 + 0.5, elapsed
    assert raw.status in ("unknown", "feasible")


@pytest.mark.slow
@pytest.mark.parametrize("building", AT_THE_CAPS)
@pytest.mark.timing
def test_a_stop_during_the_build_at_the_caps_is_honoured_at_once(building: str) -> None:
    problem = big_problem()
    started = time.perf_counter()
    stop_at = started + 1.0
    raw = solve_with_config(
        problem,
        params_for(problem, time_limit_s=120),
        AT_THE_CAPS[building],
        None,
        lambda: time.perf_counter() > stop_at,
    )
    assert time.perf_counter() - stop_at < 0.5
    assert (raw.status, raw.trajectories) == ("unknown", None)


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.timing
def test_the_cli_at_the_caps_ends_within_its_time_limit(tmp_path: Path) -> None:
    data = team_problem(20, 50, 98, seed=1)
    data["options"]["M"] = 200
    problem_file = tmp_path / "caps.json"
    problem_file.write_text(json.dumps(data))
    started = time.perf_counter()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "service.runtime.cli",
            "solve",
            str(problem_file),
            "--time-limit",
            "3",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    wall = time.perf_counter() - started
    assert done.returncode in (0, 3), done.stderr
    plan = json.loads(done.stdout)
    # The neighbourhood search's first step's model took 3.6 s to build here (2026-12-24): no plan within
    # the limit is exit code 3 with the plan JSON saying why; a faster machine may build it in time.
    if done.returncode == 3:
        assert (plan["status"], plan["agents"]) == ("unknown", []), done.stderr
    else:
        assert (done.returncode, plan["status"], len(plan["agents"])) == (0, "feasible", 20), done.stderr
    assert plan["solve_seconds"] < 3.0 * 1.1, plan["solve_seconds"]
    # Beyond the solve: the interpreter's start and the imports (OR-Tools), a few seconds on a loaded machine.
    assert wall < 3.0 + 8.0, wall


def test_the_search_of_a_big_model_is_handed_a_deadline_a_margin_per_variable_before_the_limit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """CP-SAT overruns its own time limit on big models by seconds (``SOLVE_MARGIN_S_PER_VARIABLE``), so
    the team model's search is handed the limit less that margin, not just 95% of it. (The margin starts at
    150k variables; lowered here so that a model that builds in a second shows it.)"""
    monkeypatch.setattr(cpsat_run, "SOLVE_MARGIN_FROM_VARIABLES", 10_000)
    problem = load_problem(team_problem(10, 20, 20, seed=0))
    config = replace(DEFAULT_CONFIG, decompose=False, relaxed_bounds=False, neighbourhoods_alone_above=None)
    seen: list[tuple[int, float]] = []
    real = cpsat_run._solve

    def spy(phase: str, model: cp_model.CpModel, parameters: Any, deadline: float, *rest: Any) -> Any:
        seen.append((len(model.proto.variables), deadline))
        return real(phase, model, parameters, deadline, *rest)

    monkeypatch.setattr(cpsat, "_solve", spy)
    started = time.perf_counter()
    raw = solve_with_config(problem, params_for(problem, time_limit_s=5, workers=2), config)
    assert raw.trajectories is not None and seen
    for variables, deadline in seen:
        margin = cpsat_run.SOLVE_MARGIN_S_PER_VARIABLE * variables
        # The solve's clock starts a little after ``started`` (the routing): 0.2 s of slack for it, less than
        # the margin exceeds the 5% share (0.25 s), so that 95% of the limit would fail the test.
        assert margin - 0.05 * 5 > 0.2, variables
        assert deadline - started <= 5 - margin + 0.2, (variables, deadline - started)


def test_the_search_deadline_keeps_the_share_on_small_models_and_the_margin_on_big_ones() -> None:
    share = cpsat.SOLVE_SHARE
    assert cpsat_run.SOLVE_MARGIN_FROM_VARIABLES == 150_000
    # The case study's 1-2k variables, and a quick 1 s solve of 8k: 95% of the limit, no margin.
    assert cpsat._search_deadline(100.0, 1.0, 8_336) == 100.0 + share * 1.0
    assert cpsat._search_deadline(100.0, 30.0, 150_000) == 100.0 + share * 30.0
    # 20 agents (270k variables) in 60 s: 4.05 s of margin; 50 agents (600k) in 30 s: 9 s.
    assert cpsat._search_deadline(100.0, 60.0, 270_000) == pytest.approx(100.0 + 60.0 - 4.05)
    assert cpsat._search_deadline(100.0, 30.0, 600_000) == pytest.approx(100.0 + 30.0 - 9.0)
    # Where the margin is below the 5% share, the share.
    assert cpsat._search_deadline(100.0, 200.0, 200_000) == 100.0 + share * 200.0


def test_a_big_team_starts_with_the_neighbourhood_search_and_reports_monotone_progress() -> None:
    problem = stranded_team()
    assert len(problem.agents) >= DEFAULT_CONFIG.neighbourhood_min_agents
    # One team model (no groups, no relaxed bounds), with the optional neighbourhood search first.
    config = replace(DEFAULT_CONFIG, decompose=False, relaxed_bounds=False, neighbourhoods=True)
    reports: list[Progress] = []
    stats = SearchStats()
    raw = solve_with_config(
        problem, params_for(problem, time_limit_s=10), config, reports.append, None, stats
    )
    assert stats.phases[0].startswith("neighbourhoods:") and stats.phases[0] != "neighbourhoods:0"
    assert raw.trajectories is not None and raw.objective == score(problem, raw.trajectories)
    assert raw.objective == brute_force_optimum_of(problem)
    objectives = reported_objectives(reports)
    assert objectives == sorted(objectives) and len(set(objectives)) == len(objectives)
    assert objectives[-1] == raw.objective
    # Every report has a bound from the search's first on (the visits'; they had none until the team
    # model's), never rising, never below the optimum, and the answer's is no higher than the last.
    assert all(r.bound is not None for r in reports), reports
    bounds = [r.bound for r in reports if r.bound is not None]
    assert bounds == sorted(bounds, reverse=True), bounds
    assert all(r.gap == gap_of(r.objective, r.bound) for r in reports)
    assert raw.bound is not None and bounds[-1] >= raw.bound >= raw.objective
    facts = visit_facts(problem, params_for(problem))
    visits = facts.team_bound(len(problem.agents), problem.options.M, team_weights=0)
    assert bounds[0] == visits
    without = solve_with_config(
        problem,
        params_for(problem, time_limit_s=10),
        replace(config, neighbourhoods=False),
        None,
        None,
        stats,
    )
    assert without.objective == raw.objective  # the same optimum, found by the team model alone


# -- the team model's unproven plan polished by the neighbourhood search ------------------------------------


def test_polish_improves_an_unproven_answer_and_reports_it_with_the_answers_bound() -> None:
    problem = stranded_team()
    params = params_for(problem)
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    answer = RawSolution("feasible", stay, score(problem, stay), 1000.0, 3, "cpsat", {"num_workers": 1})
    reports: list[Progress] = []
    stats = SearchStats()
    started = time.perf_counter()
    better = _polish(
        problem, params, DEFAULT_CONFIG, started + 20, None, answer, reports.append, started, stats
    )
    assert better.trajectories is not None and better.objective == score(problem, better.trajectories)
    assert (
        answer.objective is not None
        and better.objective == brute_force_optimum_of(problem) > answer.objective
    )
    # The team model's bound and parameters stay; the search's improvements add to its solutions.
    assert better.status == "feasible" and better.bound == 1000.0 and better.parameters == answer.parameters
    (phase,) = stats.phases
    found = int(phase.removeprefix("polish:"))
    assert found >= 1 and better.solutions == 3 + found
    objectives = reported_objectives(reports)
    assert objectives == sorted(set(objectives))
    assert objectives[0] > answer.objective
    assert objectives[-1] == better.objective and all(r.bound == 1000.0 for r in reports)
    assert [r.solutions for r in reports] == list(range(4, 4 + len(reports)))
    # A stop after the first improvement: the search ends there, with that plan.
    reports = []
    stopped = _polish(
        problem,
        params,
        DEFAULT_CONFIG,
        time.perf_counter() + 20,
        lambda: bool(reports),
        answer,
        reports.append,
        started,
        SearchStats(),
    )
    assert len(reports) == 1 and stopped.objective == reports[0].objective
    assert stopped.objective is not None and stopped.objective > answer.objective
    # A bound the polished plan reaches proves it.
    tight = replace(answer, bound=float(brute_force_optimum_of(problem)))
    assert (
        _polish(
            problem, params, DEFAULT_CONFIG, time.perf_counter() + 20, None, tight, None, started, stats
        ).status
        == "optimal"
    )


def test_polish_returns_the_answer_as_it_is_when_proven_without_a_plan_late_or_stopped() -> None:
    problem = stranded_team()
    params = params_for(problem)
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    feasible = RawSolution("feasible", stay, score(problem, stay), None, 1, "cpsat")
    stats = SearchStats()
    now = time.perf_counter()
    for answer, deadline, stop in [
        (replace(feasible, status="optimal"), now + 20, None),
        (RawSolution("unknown", None, None, None, 0, "cpsat"), now + 20, None),
        (feasible, now - 1, None),  # the time is up
        (feasible, now + 20, lambda: True),  # a stop came
    ]:
        assert _polish(problem, params, DEFAULT_CONFIG, deadline, stop, answer, None, now, stats) is answer
    assert stats.phases == []


def test_the_team_model_leaves_the_end_of_the_limit_to_the_search_above_the_threshold_only() -> None:
    """``polish_share`` 1 leaves the team model's search no time at all, so the answer above the threshold is
    the search's from everyone staying put (the brute-force optimum); at the threshold the team model
    proves the optimum itself and nothing is polished."""
    problem = stranded_team()
    params = params_for(problem, time_limit_s=10)
    per_second = position_cells(problem) / params.time_limit_s
    config = replace(DEFAULT_CONFIG, decompose=False, relaxed_bounds=False, polish_share=1.0)
    reports: list[Progress] = []
    stats = SearchStats()
    raw = solve_with_config(
        problem, params, replace(config, polish_above=per_second / 2), reports.append, None, stats
    )
    assert not any(phase.startswith("full:") for phase in stats.phases), stats.phases
    assert stats.phases[-1].startswith("polish:") and stats.phases[-1] != "polish:0"
    assert raw.trajectories is not None and raw.objective == score(problem, raw.trajectories)
    assert raw.objective == brute_force_optimum_of(problem)
    objectives = reported_objectives(reports)
    assert objectives == sorted(set(objectives))
    assert objectives[-1] == raw.objective
    stats = SearchStats()
    raw = solve_with_config(problem, params, replace(config, polish_above=per_second), None, None, stats)
    assert not any(phase.startswith("polish") for phase in stats.phases), stats.phases
    assert raw.status == "optimal" and raw.objective == brute_force_optimum_of(problem)
    # A problem small enough for the relaxed bounds: never polished, whatever the threshold (its first solve
    # has a 1 s limit, which the threshold is not meant for).
    stats = SearchStats()
    small = replace(DEFAULT_CONFIG, polish_share=1.0, polish_above=0.001)
    raw = solve_with_config(problem, params, small, None, None, stats)
    assert not any(phase.startswith("polish") for phase in stats.phases), stats.phases
    assert raw.status == "optimal" and raw.objective == brute_force_optimum_of(problem)


def record_search_starts(monkeypatch: pytest.MonkeyPatch) -> list[list[list[int]]]:
    """The start plan of every neighbourhood search the solve runs, recorded as it is called."""
    starts: list[list[list[int]]] = []
    real_search = cpsat_neighbourhoods._improve_by_neighbourhoods

    def recording_start(*args: Any) -> Any:
        starts.append([list(path) for path in args[6]])
        return real_search(*args)

    monkeypatch.setattr(cpsat, "_improve_by_neighbourhoods", recording_start)
    return starts


def test_an_unproven_team_plan_is_polished(monkeypatch: pytest.MonkeyPatch) -> None:
    """The team model's search stopped at its first solution (CP-SAT's ``stop_after_first_solution`` on its
    full phase only; the steps of the search keep theirs), so its plan is unproven: the search goes on from
    it to the brute-force optimum."""
    real = cpsat_run._solve

    def first_solution_only(phase: str, model: cp_model.CpModel, parameters: Any, *rest: Any) -> Any:
        if phase == "full":
            parameters = {**parameters, "stop_after_first_solution": True}
        return real(phase, model, parameters, *rest)

    monkeypatch.setattr(cpsat, "_solve", first_solution_only)
    starts = record_search_starts(monkeypatch)
    team_plans: list[list[list[int]]] = []
    real_extract = cpsat_model._Variables.extract

    def recording_plan(self: Any, solver: cp_model.CpSolver) -> list[list[int]]:
        plan: list[list[int]] = real_extract(self, solver)
        team_plans.append(plan)
        return plan

    monkeypatch.setattr(cpsat_model._Variables, "extract", recording_plan)
    problem = stranded_team()
    params = params_for(problem, time_limit_s=10)
    per_second = position_cells(problem) / params.time_limit_s
    config = replace(
        DEFAULT_CONFIG,
        decompose=False,
        relaxed_bounds=False,
        all_satisfied_first=False,
        polish_above=per_second / 2,
    )
    reports: list[Progress] = []
    stats = SearchStats()
    raw = solve_with_config(problem, params, config, reports.append, None, stats)
    assert stats.phases[0] == "full:FEASIBLE" and stats.phases[-1].startswith("polish:"), stats.phases
    assert raw.trajectories is not None and raw.objective == score(problem, raw.trajectories)
    assert raw.objective == brute_force_optimum_of(problem)
    # The search started from the team model's plan (the first extracted: the full phase's), and progress
    # rose strictly across the switch, with bounds that never rose.
    assert starts and starts[0] == team_plans[0]
    objectives = reported_objectives(reports)
    assert len(objectives) >= 2 and objectives == sorted(set(objectives))
    assert objectives[-1] == raw.objective
    bounds = [r.bound for r in reports if r.bound is not None]
    assert bounds == sorted(bounds, reverse=True)


def test_a_replan_whose_team_model_found_nothing_is_polished_from_its_warm_start(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """No time for the team model's search (``polish_share`` 1): the search starts from the replan's warm
    start, not from everyone staying put, and the answer is never below it."""
    problem = stranded_team()
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    best = max(
        ([list(g), list(c), *stay[2:]] for g in paths(problem, 0) for c in paths(problem, 0)),
        key=lambda plan: score(problem, plan),
    )
    params = replace(params_for(problem, time_limit_s=10), warm_start=dict(enumerate(best)))
    starts = record_search_starts(monkeypatch)
    per_second = position_cells(problem) / params.time_limit_s
    config = replace(
        DEFAULT_CONFIG, decompose=False, relaxed_bounds=False, polish_share=1.0, polish_above=per_second / 2
    )
    stats = SearchStats()
    raw = solve_with_config(problem, params, config, None, None, stats)
    assert not any(phase.startswith("full:") for phase in stats.phases), stats.phases
    assert starts == [best]
    assert raw.trajectories is not None and raw.objective == score(problem, raw.trajectories)
    assert raw.objective == score(problem, best) == brute_force_optimum_of(problem)
    # The stay-put answer it replaced carries the visits' bound, which the warm start's optimum reaches.
    assert raw.bound is not None and raw.bound >= raw.objective


# -- problems too large for the team model: the neighbourhood search alone ----------------------------------


def built_cells(problem: Problem) -> int:
    """The position cells the team model's builder creates: every node an agent may be at, at every time the
    plan decides (after its anchor, while present), constants of a single node included."""
    config = replace(DEFAULT_CONFIG, freeze_idle=False)
    builder = _Builder(problem, params_for(problem), config)
    builder.build()
    return sum(
        len(builder.x[j][k])
        for j, agent in enumerate(problem.agents)
        for k in range(agent.anchor[0] + 1, problem.horizon + 1)
        if agent.present(k)
    )


def test_position_cells_worked_by_hand() -> None:
    # The 1x3 line from "0,0" over T = 4: 2 nodes within reach at time 1, all 3 from time 2: 2 + 3 + 3 + 3.
    problem = line_problem(["F[0,4] <A>"], [[]])
    assert problem.horizon == 4
    assert position_cells(problem) == 11
    # A history to time 2 (anchor "0,1" at 2): times 3 and 4, both with every node within one move.
    replanned = dataclasses.replace(
        problem, agents=(dataclasses.replace(problem.agents[0], history=(0, 0, 1)),)
    )
    assert position_cells(replanned) == 3 + 3
    # Departing at 3: only time 3 is decided.
    gone = dataclasses.replace(
        problem, agents=(dataclasses.replace(problem.agents[0], history=(0, 0, 1), departs=3),)
    )
    assert position_cells(gone) == 3


@over_seeds(SEEDS)
def test_position_cells_are_what_the_builder_creates(seed: int) -> None:
    problem = tiny_problem(seed)
    assert position_cells(problem) == built_cells(problem)
    replanned = with_presence(problem, seed)
    assert position_cells(replanned) == built_cells(replanned)


TEAM_PHASES = ("all_satisfied:", "full:")
"""The phases the team model's solves record in ``SearchStats.phases``."""


def test_the_search_first_with_the_whole_limit_is_followed_by_the_team_model() -> None:
    """``neighbourhoods`` with ``neighbourhood_share`` 1 (bench/team_scale.py's ``neighbourhoods-only``) on a
    problem the size leaves to the team model: the search alone first, then the team model in what is left,
    the only way the team model follows the search alone."""
    problem = stranded_team()
    config = replace(
        DEFAULT_CONFIG,
        decompose=False,
        relaxed_bounds=False,
        neighbourhoods=True,
        neighbourhood_share=1.0,
        neighbourhood_hint=True,
    )
    stats = SearchStats()
    raw = solve_with_config(problem, params_for(problem, time_limit_s=10), config, None, None, stats)
    assert "neighbourhoods-alone" not in stats.phases
    assert stats.phases[0].startswith("neighbourhoods:") and stats.phases[0] != "neighbourhoods:0"
    assert [phase for phase in stats.phases[1:] if phase.startswith(TEAM_PHASES)], stats.phases
    assert raw.trajectories is not None and raw.objective == score(problem, raw.trajectories)
    assert raw.status == "optimal" and raw.objective == brute_force_optimum_of(problem)


def test_a_team_too_large_for_its_time_limit_is_planned_by_the_neighbourhood_search_alone() -> None:
    problem = stranded_team()
    params = params_for(problem, time_limit_s=10)
    assert position_cells(problem) > 10 * 1.0  # over a threshold of 1 cell a second
    config = replace(DEFAULT_CONFIG, decompose=False, relaxed_bounds=False, neighbourhoods_alone_above=1.0)
    reports: list[Progress] = []
    stats = SearchStats()
    raw = solve_with_config(problem, params, config, reports.append, None, stats)
    assert stats.phases[0] == "neighbourhoods-alone"
    assert stats.phases[1].startswith("neighbourhoods:") and stats.phases[1] != "neighbourhoods:0"
    # No team model after it: the limit left is shorter than the one found too short for it.
    assert not [phase for phase in stats.phases if phase.startswith(TEAM_PHASES)], stats.phases
    assert raw.trajectories is not None and raw.objective == score(problem, raw.trajectories)
    assert raw.objective == brute_force_optimum_of(problem)
    assert raw.bound is not None and raw.bound >= raw.objective
    objectives = reported_objectives(reports)
    assert objectives == sorted(objectives) and objectives[-1] == raw.objective
    # Under the threshold (the default's 6000 a second here), the team model alone, as before.
    stats = SearchStats()
    raw = solve_with_config(
        problem, params, replace(config, neighbourhoods_alone_above=6000.0), None, None, stats
    )
    assert "neighbourhoods-alone" not in stats.phases and raw.objective == brute_force_optimum_of(problem)


def test_team_model_too_large_worked_by_hand() -> None:
    linear = replace(DEFAULT_CONFIG, neighbourhoods_alone_above=100.0, team_model_square_from=None)
    assert not team_model_too_large(linear, 1000, 10.0) and team_model_too_large(linear, 1000, 9.9)
    # Past 500 cells the rate falls as 500 / cells: 1000 cells need 1000 / 100 * 1000 / 500 = 20 s.
    square = replace(linear, team_model_square_from=500.0)
    assert not team_model_too_large(square, 1000, 20.0) and team_model_too_large(square, 1000, 19.9)
    # 2000 cells need 2000 / 100 * 2000 / 500 = 80 s: four times as long for twice the cells.
    assert not team_model_too_large(square, 2000, 80.0) and team_model_too_large(square, 2000, 79.9)
    # Up to 500 cells, the rate as it is.
    assert not team_model_too_large(square, 500, 5.0) and team_model_too_large(square, 500, 4.9)
    # No rate: never too large, whatever the size; a rate of 0: always.
    assert not team_model_too_large(replace(square, neighbourhoods_alone_above=None), 10**9, 1.0)
    assert team_model_too_large(replace(square, neighbourhoods_alone_above=0.0), 1, 1e9)
    # The polish's rate falls alike: 100 a second past 500 cells, 1000 cells polished up to 20 s.
    polish = replace(square, polish_above=100.0)
    assert team_model_polished(polish, 1000, 19.9) and not team_model_polished(polish, 1000, 20.0)
    assert not team_model_polished(replace(polish, polish_above=None), 10**9, 1.0)


def test_a_team_past_the_square_threshold_needs_a_longer_limit_for_the_team_model() -> None:
    """With a limit the rate alone lets the team model have, a problem past ``team_model_square_from`` cells
    gets the search alone; without that threshold the same problem and limit keep the team model. (A 0.01 s
    limit counts as 1 s, and neither answer is awaited: the choice is the first phase.)"""
    problem = stranded_team(team_tasks=[GOAL_TASK])
    cells = position_cells(problem)
    params = params_for(problem, time_limit_s=0.01)
    rate = replace(DEFAULT_CONFIG, relaxed_bounds=False, neighbourhoods_alone_above=float(cells))
    for square_from, alone in ((None, False), (float(cells), False), (cells / 2, True)):
        config = replace(rate, team_model_square_from=square_from)
        assert team_model_too_large(config, cells, 1.0) == alone
        stats = SearchStats()
        solve_with_config(problem, params, config, None, None, stats)
        assert (stats.phases[:1] == ["neighbourhoods-alone"]) == alone, (square_from, stats.phases)


def test_the_default_thresholds_on_the_measured_worlds() -> None:
    """What the defaults choose on the worlds measured side by side (30x30, T = 30, seeds 0 and 1;
    bench/README.md, 2026-12-24): 20 agents keep the team model in 60 s, polished; 30 agents keep it in 120 s
    but not in 60 s (even there); 50 agents get the search alone in 120, 150 and 240 s, where the team model
    did worse (or, on one seed in 240 s, even)."""
    for seed in (0, 1):
        cells = {n: position_cells(load_problem(team_problem(n, 30, 30, seed))) for n in (20, 30, 50)}
        assert not team_model_too_large(DEFAULT_CONFIG, cells[20], 60.0)
        assert team_model_polished(DEFAULT_CONFIG, cells[20], 60.0)
        assert not team_model_too_large(DEFAULT_CONFIG, cells[30], 120.0)
        assert team_model_too_large(DEFAULT_CONFIG, cells[30], 60.0)
        for seconds in (120.0, 150.0, 240.0):
            assert team_model_too_large(DEFAULT_CONFIG, cells[50], seconds), (seed, seconds)
        # The rate alone gave 50 agents the team model from 89-92 s on (533k-548k cells at 6000 a second).
        rate_alone = replace(DEFAULT_CONFIG, team_model_square_from=None)
        assert not team_model_too_large(rate_alone, cells[50], 120.0)


def test_a_team_model_hands_over_to_the_polish_only_where_it_has_not_clicked() -> None:
    """``not_clicked(satisfied, room, possible, M)``: fewer than half of the tasks that can hold, and a bound
    at least M above the incumbent (or none yet)."""
    assert not_clicked(0, None, 10, 50)  # nothing found yet
    assert not_clicked(1, 926, 10, 50)  # the 10-agent world of the review at 30 s: -481 against 445
    assert not_clicked(4, 50, 10, 50) and not_clicked(2, None, 5, 50)
    assert not not_clicked(5, 926, 10, 50)  # half: the team model keeps its limit
    assert not not_clicked(3, None, 5, 50)
    assert not not_clicked(1, 49, 10, 50)  # within M of its bound: near its proof
    assert not not_clicked(0, None, 0, 50)  # no task can hold: nothing to hand over for


def test_the_reporter_keeps_the_bound_it_is_told_between_solutions() -> None:
    """The hand-over reads the incumbent's standing with CP-SAT's current bound: a search that tightened its
    bound to within M of its plan after its last solution is near its proof, not unclicked."""
    reporter = cpsat_run._ProgressReporter(None, time.perf_counter())
    assert reporter.standing() == (0, None)
    reporter.on_bound(900.5)
    assert reporter.standing() == (0, None)  # no incumbent yet
    reporter._satisfied, reporter._objective = 3, 100  # as on_solution_callback sets them, under its lock
    assert reporter.standing() == (3, 800)
    reporter.on_bound(130.2)
    assert reporter.standing() == (3, 30)
    reporter.on_bound(400.0)  # never looser than it was
    assert reporter.standing() == (3, 30)
    reporter.forget_bound()
    assert reporter.standing() == (3, None)


class _Told(cpsat_run._ProgressReporter):
    """A reporter told its solution's values instead of reading them from a running CP-SAT search."""

    def __init__(self, tasks: list[Any], true: set[int], objective: float, bound: float) -> None:
        super().__init__(None, time.perf_counter(), tasks)
        self.true, self.told_objective, self.told_bound = true, objective, bound

    @property
    def objective_value(self) -> float:
        return self.told_objective

    @property
    def best_objective_bound(self) -> float:
        return self.told_bound

    def boolean_value(self, lit: Any) -> bool:
        return lit.index in self.true


def test_the_reporter_counts_the_incumbents_satisfied_tasks_and_keeps_a_known_bound() -> None:
    """A solution's standing counts the tasks decided true before the search (``True``) and the literals the
    solution sets, not those decided false; a solution that comes without a bound keeps the bound CP-SAT
    reported before it (it dropped it, and the hand-over then read "no bound" as room to spare)."""
    model = cp_model.CpModel()
    x, y, z = (model.new_bool_var(name) for name in "xyz")
    reporter = _Told([x, True, y, False, z], {x.index, z.index}, objective=100.0, bound=float("inf"))
    reporter.on_bound(150.0)
    reporter.on_solution_callback()
    assert reporter.standing() == (3, 50)
    reporter.true, reporter.told_bound = {y.index}, 120.0
    reporter.on_solution_callback()
    assert (reporter.standing(), reporter.solutions) == ((2, 20), 2)


@pytest.mark.slow
def test_a_team_model_that_has_not_clicked_hands_the_rest_to_the_polish(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Past ``relaxed_max_cells``, below the polish's rate, a team model's search that from ``1 -
    polish_share`` of the limit on satisfies fewer than half of the tasks is cut and polished, and is not
    asked before that time. At half of 6 s this model (31.5k position cells, 84k cells of agents x nodes x
    times) has not clicked (its first plan took 3-5 s at 30 s limits in bench/README.md; at 4 s of 8 s a
    review saw it satisfy none of its tasks); without ``polish_unclicked`` the search keeps its limit."""
    problem = load_problem(team_problem(10, 20, 20, seed=0))
    params = params_for(problem, time_limit_s=6, workers=2)
    table = len(problem.agents) * len(problem.nodes) * (problem.horizon + 1)
    assert table > DEFAULT_CONFIG.relaxed_max_cells  # no relaxed solves: the team model with no facts
    cells = position_cells(problem)
    config = replace(DEFAULT_CONFIG, polish_share=0.5, polish_above=cells)  # polish_above: under its rate
    assert not team_model_polished(config, cells, params.time_limit_s)
    asked: list[float] = []
    original = cpsat.not_clicked

    def recording(*standing: Any) -> bool:
        asked.append(time.perf_counter())
        return original(*standing)

    monkeypatch.setattr(cpsat, "not_clicked", recording)
    stats = SearchStats()
    started = time.perf_counter()
    raw = solve_with_config(problem, params, config, None, None, stats)
    monkeypatch.undo()
    assert asked and min(asked) >= started + 0.5 * params.time_limit_s, (started, asked)
    assert stats.phases[0].startswith("full:") and stats.phases[1:2] == ["handed-over"], stats.phases
    assert stats.phases[2].startswith("polish:"), stats.phases
    assert raw.trajectories is not None and raw.objective == score(problem, raw.trajectories)
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    assert raw.objective > score(problem, stay)  # the polish improved on the start
    stats = SearchStats()
    short = replace(params, time_limit_s=4)
    raw = solve_with_config(problem, short, replace(config, polish_unclicked=False), None, None, stats)
    assert not any(phase in ("handed-over",) or phase.startswith("polish:") for phase in stats.phases)
    assert raw.trajectories is None or raw.objective == score(problem, raw.trajectories)


def test_the_polish_threshold_falls_with_the_size_as_the_search_alone_s_does(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A team model past ``team_model_square_from`` cells is handed to the polish at a limit where the rate
    alone leaves it the whole limit (the polish itself recorded, not run: this small problem is proven)."""
    handed: list[str] = []

    def recording_polish(problem: Problem, params: SolveParams, config: Any, *rest: Any) -> RawSolution:
        answer: RawSolution = rest[2]  # (deadline, stop, answer, ...)
        handed.append(answer.status)
        return answer

    monkeypatch.setattr(cpsat, "_polish", recording_polish)
    problem = stranded_team(team_tasks=[GOAL_TASK])
    cells = position_cells(problem)
    params = params_for(problem, time_limit_s=3)
    # 3 s at cells / 2 a second: under the polish rate as it is, over it halved past cells / 2.
    base = replace(
        DEFAULT_CONFIG, relaxed_bounds=False, neighbourhoods_alone_above=None, polish_above=cells / 2
    )
    for square_from, polished in ((None, False), (float(cells), False), (cells / 2, True)):
        handed.clear()
        config = replace(base, team_model_square_from=square_from)
        raw = solve_with_config(problem, params, config)
        assert raw.trajectories is not None and raw.objective == score(problem, raw.trajectories)
        assert handed == (["optimal"] if polished else []), (square_from, handed)


@pytest.mark.slow
def test_twenty_agents_in_eight_seconds_get_the_search_s_plan_and_the_visits_bound() -> None:
    """20 agents, 30x30, T = 30 (216k position cells, a team model of 770k constraints that takes 5-13 s to
    build here) with an 8 s limit: the search alone improves on everyone staying put; the team model does
    not fit the 10% of the time the search leaves and is not tried, so the bound is the visits' one."""
    problem = load_problem(team_problem(20, 30, 30, seed=0))
    params = params_for(problem, time_limit_s=8, workers=2)
    above = DEFAULT_CONFIG.neighbourhoods_alone_above
    assert above is not None and position_cells(problem) > above * 8
    stats = SearchStats()
    raw = solve_with_config(problem, params, DEFAULT_CONFIG, None, None, stats)
    assert "neighbourhoods-alone" in stats.phases
    assert raw.status == "feasible" and raw.trajectories is not None
    scored = evaluate(problem, named(problem, raw.trajectories))
    assert (
        raw.objective
        == scored.objective
        > _score_of(problem, params, [a.stay_path(30) for a in problem.agents])[0]
    )
    assert raw.bound == visit_facts(problem, params).team_bound(len(problem.agents), params.M, team_weights=0)


GOAL_TASK = {"id": "goal", "task": "F[0,5] count(wheels @ Goal) >= 1"}


@pytest.mark.parametrize("kind", ["required agent", "required team task"])
def test_required_tasks_keep_the_team_model_whatever_the_size(kind: str) -> None:
    if kind == "required agent":
        problem = stranded_team()
        problem = dataclasses.replace(
            problem, agents=(dataclasses.replace(problem.agents[0], required=True), *problem.agents[1:])
        )
    else:
        problem = stranded_team(team_tasks=[{**GOAL_TASK, "required": True}])
    params = params_for(problem, time_limit_s=5)
    config = replace(DEFAULT_CONFIG, relaxed_bounds=False, neighbourhoods_alone_above=1.0)
    stats = SearchStats()
    raw = solve_with_config(problem, params, config, None, None, stats)
    assert "neighbourhoods-alone" not in stats.phases and stats.phases
    assert raw.trajectories is not None
    scored = evaluate(problem, named(problem, raw.trajectories))
    assert raw.objective == scored.objective and scored.agents[0].satisfied
    assert not scored.unmet_required and all(t.satisfied for t in scored.team_tasks)
    # Nor the neighbourhood search before the team model, where a caller asks for it: a step with the
    # others fixed may find no plan that keeps a required task.
    assert not team_config(problem, replace(DEFAULT_CONFIG, neighbourhoods=True)).neighbourhoods
    soft = stranded_team(team_tasks=[GOAL_TASK])
    assert team_config(soft, replace(DEFAULT_CONFIG, neighbourhoods=True)).neighbourhoods
    # Nor the search from the team model's unproven plan at the end of the limit, for the same reason.
    assert team_config(problem, DEFAULT_CONFIG).polish_above is None
    assert team_config(soft, DEFAULT_CONFIG).polish_above == DEFAULT_CONFIG.polish_above
    # The decoupled bound stays on with team and required tasks alike (docs/design.md §4.1).
    for kept in (team_config(problem, DEFAULT_CONFIG), team_config(soft, DEFAULT_CONFIG)):
        assert kept.relaxed_bounds and kept.visit_bounds


def test_a_small_problem_keeps_the_team_model_however_short_its_limit() -> None:
    """The threshold counts a limit under a second as one: a problem of at most 6000 position cells builds
    in a few tenths of a second (here one with a team task and without the relaxed bounds, whose quick
    solve would keep the team model anyway). Over the threshold, the same problem gets the search alone."""
    problem = stranded_team(team_tasks=[GOAL_TASK])
    above = DEFAULT_CONFIG.neighbourhoods_alone_above
    assert above is not None and above * 0.01 < position_cells(problem) < above
    config = replace(DEFAULT_CONFIG, relaxed_bounds=False)
    stats = SearchStats()
    solve_with_config(problem, params_for(problem, time_limit_s=0.01), config, None, None, stats)
    assert "neighbourhoods-alone" not in stats.phases, stats.phases
    stats = SearchStats()
    lower = replace(config, neighbourhoods_alone_above=position_cells(problem) / 2)
    solve_with_config(problem, params_for(problem, time_limit_s=0.01), lower, None, None, stats)
    assert stats.phases[0] == "neighbourhoods-alone", stats.phases


def test_a_large_problem_with_a_team_task_is_planned_by_the_search_alone() -> None:
    """A team task that is not required: over the threshold, the search alone, with a bound that counts the
    team task's weight (the visits' bound plus the weight, under n * M + weight) and the brute-force optimum
    (the team task holds once the ground agent reaches the goal). The two moving agents move no more than
    their visits need, so the plan reaches that bound and is proven (with M per agent it was not)."""
    problem = stranded_team(team_tasks=[GOAL_TASK])
    params = params_for(problem, time_limit_s=10)
    config = replace(DEFAULT_CONFIG, relaxed_bounds=False, neighbourhoods_alone_above=1.0)
    stats = SearchStats()
    raw = solve_with_config(problem, params, config, None, None, stats)
    assert stats.phases[0] == "neighbourhoods-alone", stats.phases
    assert raw.trajectories is not None
    scored = evaluate(problem, named(problem, raw.trajectories))
    assert raw.objective == scored.objective == brute_force_optimum_of(problem)
    assert scored.team_tasks[0].satisfied and all(a.satisfied for a in scored.agents)
    weight = problem.team_weight(problem.team_tasks[0])
    visits = visit_facts(problem, params).team_bound(len(problem.agents), params.M, team_weights=weight)
    assert raw.bound == visits and visits is not None and visits < len(problem.agents) * params.M + weight
    assert (raw.status, raw.objective) == ("optimal", raw.bound)


def meeting_problem(idle: int = 6, wheeled: int = 2, weight: int | None = 30) -> Problem:
    """``wheeled`` agents each two moves from the Goal on a spoke of its own (the edges lead towards it),
    ``idle`` carriers on nodes of their own; every agent's task holds where it stands and reads no
    capability, and the team task (of ``weight``, None: M) wants all the wheeled agents on the Goal at once.
    Only re-planning them together satisfies it, and no agent's task names another as a helper."""
    line = ["g"] + [f"{side}{i}" for i in range(wheeled) for side in ("s", "m")]
    line += [f"far{i}" for i in range(idle)]
    edges = [[f"s{i}", f"m{i}"] for i in range(wheeled)] + [[f"m{i}", "g"] for i in range(wheeled)]
    agents: list[dict[str, Any]] = [
        {"id": f"w{i}", "capabilities": ["wheels"], "start": f"s{i}", "task": "G[0,4] <Dry>"}
        for i in range(wheeled)
    ]
    agents += [
        {"id": f"idle{i}", "capabilities": ["carry"], "start": f"far{i}", "task": "G[0,4] <Dry>"}
        for i in range(idle)
    ]
    return load_problem(
        {
            "environment": {
                "graph": {"nodes": line, "edges": edges},
                "labels": {"Goal": ["g"], "Dry": line},
            },
            "agents": agents,
            "team_tasks": [
                {"id": "meet", "task": f"F[0,4] count(wheels @ Goal) >= {wheeled}"}
                | ({} if weight is None else {"weight": weight})
            ],
            "options": {"M": 50},
        }
    )


def test_the_team_helpers_of_a_count_are_the_agents_with_its_capability_nearest_its_label() -> None:
    problem = meeting_problem()
    # Both wheeled agents are two moves from the goal (ties by index); the carriers are not counted.
    assert _team_helpers(problem, _start_distances(problem)) == [[0, 1]]
    two = stranded_team(
        team_tasks=[{"id": "t", "task": "F[0,5] (count(carry @ Goal) >= 1 & agent(ground @ Goal))"}]
    )
    # carry: the carrier (3 moves from g) before the idle carriers (no path to g: ranked last, by index);
    # interleaved with the agent atom's only agent, the ground agent.
    assert _team_helpers(two, _start_distances(two)) == [[1, 0, 2, 3, 4, 5, 6, 7]]


def test_the_neighbourhood_search_re_plans_the_agents_a_team_task_counts_together() -> None:
    problem = meeting_problem()
    params = params_for(problem)
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    assert not evaluate(problem, named(problem, stay)).team_tasks[0].satisfied
    best = _improve_by_neighbourhoods(
        problem, params, DEFAULT_CONFIG, time.perf_counter() + 20, None, lambda i: None
    )
    scored = evaluate(problem, named(problem, best.trajectories))
    assert best.objective == scored.objective and best.team_satisfied == [True]
    assert scored.team_tasks[0].satisfied
    # Brute force over the two wheeled agents' paths (the others stay: their tasks hold, nothing reads them).
    rest = stay[2:]
    optimum = max(
        score(problem, [list(left), list(right), *rest])
        for left in paths(problem, problem.agents[0].start)
        for right in paths(problem, problem.agents[1].start)
    )
    assert best.objective == optimum == len(problem.agents) * 50 + 30 - 4  # two moves each
    # Without the team task's neighbourhoods each agent is re-planned alone (it has no helpers), and one
    # agent on the goal alone counts 1 of the 2: nothing improves on staying put.
    assert _neighbourhoods(problem, [[] for _ in problem.agents], best.satisfied, 2) == [
        (j,) for j in range(len(problem.agents))
    ]


def test_a_team_task_s_neighbourhood_holds_as_many_agents_as_its_counts_need() -> None:
    problem = meeting_problem(wheeled=3)
    (task,) = problem.team_tasks
    assert _team_need(task) == 3
    stranded = stranded_team(
        team_tasks=[
            {
                "id": "t",
                "task": "count(wheels @ Goal) <= 0 U[0,5] (count(carry @ Goal) >= 2 | agent(ground @ Goal))",
            }
        ]
    )
    assert _team_need(stranded.team_tasks[0]) == 2 + 1  # the at-most count needs nobody
    helpers: list[list[int]] = [[] for _ in problem.agents]
    satisfied = [True] * len(problem.agents)
    # At size 2 the team task's group still has its 3 wheeled agents (then each agent alone).
    assert _neighbourhoods(
        problem, helpers, satisfied, 2, _team_helpers(problem, _start_distances(problem)), [False]
    )[0] == (0, 1, 2)
    # The first step re-plans all three together and satisfies it: the first improvement is step 1's (the
    # incumbent's step count goes on growing after the report, so it is copied there).
    reports: list[tuple[int, list[bool]]] = []
    best = _improve_by_neighbourhoods(
        problem,
        params_for(problem),
        DEFAULT_CONFIG,
        time.perf_counter() + 20,
        None,
        lambda i: reports.append((i.steps, list(i.team_satisfied))),
    )
    assert reports and reports[0] == (1, [True])
    assert best.objective == evaluate(problem, named(problem, best.trajectories)).objective
    assert best.objective == len(problem.agents) * 50 + 30 - 6  # two moves each


def test_a_team_task_without_a_weight_is_scored_with_the_solve_s_m_everywhere() -> None:
    """The builder, the evaluator's exact objectives and the search's bound all weigh a team task without a
    weight by the solve's M, also when a caller's SolveParams has another M than the problem's options."""
    problem = meeting_problem(weight=None)
    params = replace(params_for(problem), M=80)
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    assert _score_of(problem, params, stay)[0] == len(problem.agents) * 80 - 80
    config = replace(DEFAULT_CONFIG, relaxed_bounds=False, decompose=False)
    raw = solve_with_config(problem, params, replace(config, neighbourhoods_alone_above=None))
    assert raw.status == "optimal" and raw.trajectories is not None
    assert (
        raw.objective == _score_of(problem, params, raw.trajectories)[0] == len(problem.agents) * 80 + 80 - 4
    )
    alone = solve_with_config(problem, params, replace(config, neighbourhoods_alone_above=1.0))
    assert alone.objective == raw.objective and alone.bound == len(problem.agents) * 80 + 80


def recorded_team_solves(monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, bool]]:
    """Each ``cpsat._solve_team`` call from now on, as (its time limit, whether it has relaxed facts). The
    quick first solve's answer (the second call, without facts) is reported unproven, so the solve after
    it runs on any machine."""
    calls: list[tuple[float, bool]] = []
    real = cpsat._solve_team

    def recording(
        problem: Problem,
        params: SolveParams,
        config: CpsatConfig,
        on_progress: Any,
        stop: Any,
        stats: SearchStats,
        facts: AgentFacts | None = None,
    ) -> RawSolution:
        calls.append((params.time_limit_s, facts is not None))
        quick_one = len(calls) == 2 and facts is None  # counted before the call: the outer one ends last
        answer = real(problem, params, config, on_progress, stop, stats, facts)
        return replace(answer, status="feasible", bound=None) if quick_one else answer

    monkeypatch.setattr(cpsat, "_solve_team", recording)
    return calls


@pytest.mark.parametrize("relaxed_first", [False, True])
def test_the_quick_first_solve_of_a_small_problem_does_not_count_as_its_time_limit(
    monkeypatch: pytest.MonkeyPatch, relaxed_first: bool
) -> None:
    """A small problem (relaxed bounds on) is first solved for 1 s (``quick_solve_s``): its cells per second
    of that 1 s are over the threshold, of its whole limit not, so the team model solves it throughout, and
    after the quick solve come the relaxed ones and a second solve with their facts. So does the one solve
    after the relaxed ones that a team of 8 gets by default (``relaxed_first_min_agents``).

    The solves are counted as calls, not as CP-SAT phases: on a slow machine the quick solve's build does not
    fit in its 1 s and it ends with no phase (under eight busy loops here; a slow CI machine took 1.19 s for
    it, against 0.12-0.19 s here on 2026-12-24). The quick answer is reported unproven, as it is here, so
    that the second solve follows on any machine. The limits leave that second solve time after the relaxed
    ones."""
    calls = recorded_team_solves(monkeypatch)
    problem = load_problem(team_problem(8, 10, 15, seed=0))
    above = DEFAULT_CONFIG.neighbourhoods_alone_above
    assert above is not None and 3 * above > position_cells(problem) > above
    least = DEFAULT_CONFIG.relaxed_first_min_agents
    assert least is not None and len(problem.agents) >= least
    config = DEFAULT_CONFIG if relaxed_first else replace(DEFAULT_CONFIG, relaxed_first_min_agents=None)
    stats = SearchStats()
    limit = 3.0 if relaxed_first else 6.0
    raw = solve_with_config(problem, params_for(problem, time_limit_s=limit), config, None, None, stats)
    assert "neighbourhoods-alone" not in stats.phases and stats.phases[-1].startswith("full:"), stats.phases
    assert calls[0] == (limit, False), calls  # the solve itself, which escalates
    if relaxed_first:
        assert len(calls) == 2 and calls[1][1] and calls[1][0] < limit, calls
    else:
        assert calls[1] == (1.0, False) and len(calls) == 3 and calls[2][1], calls
    assert stats.relaxed_s > 0
    assert raw.trajectories is not None


@pytest.mark.parametrize(("agents", "quick"), [(5, True), (6, False)])
def test_teams_of_relaxed_first_min_agents_get_their_relaxed_solves_before_any_team_solve(
    monkeypatch: pytest.MonkeyPatch, agents: int, quick: bool
) -> None:
    """Below ``relaxed_first_min_agents`` (6) a small problem is solved for 1 s without the relaxed bounds,
    then (that quick answer reported unproven here) once more with their facts; from 6 agents on the relaxed
    solves come first and then one solve, with their facts. Both find the same optimum."""
    assert DEFAULT_CONFIG.relaxed_first_min_agents == 6
    calls = recorded_team_solves(monkeypatch)
    problem = line_problem(["F[0,4] <A>"] * agents, [[]] * agents)
    stats = SearchStats()
    config = replace(DEFAULT_CONFIG, decompose=False)
    raw = solve_with_config(problem, params_for(problem, time_limit_s=10), config, None, None, stats)
    assert calls[0] == (10, False)  # the solve itself, which escalates (a small problem)
    if quick:
        assert calls[1] == (1.0, False) and len(calls) == 3 and calls[2][1], calls
    else:
        assert len(calls) == 2 and calls[1][1] and calls[1][0] < 10, calls
    assert stats.relaxed_s > 0
    assert (raw.status, raw.objective) == ("optimal", agents * (50 - 2))


@pytest.mark.parametrize(
    ("limit", "full", "share"), [(10.0, True, 1.0), (3.0, True, 0.6), (1.0, True, 0.2), (10.0, False, 0.2)]
)
def test_the_quick_solve_s_all_satisfied_phase_keeps_the_time_it_has_in_the_whole_solve(
    monkeypatch: pytest.MonkeyPatch, limit: float, full: bool, share: float
) -> None:
    """With ``quick_all_satisfied_full`` the quick first solve (1 s) gives its all-satisfied phase
    ``all_satisfied_share`` of the WHOLE limit (0.2 x 10 s = 2 s, capped by the quick solve's 1 s; 0.2 x 3 s
    = 0.6 s; 0.2 s of a 1 s limit), not of its own 1 s; off (the default), 0.2 of the 1 s. The solves after
    it keep the configured share (the quick solve's answer is reported unproven, so that one follows)."""
    calls: list[tuple[float, float]] = []
    real = cpsat._solve_team

    def recording(
        problem: Problem, params: SolveParams, config: CpsatConfig, *args: Any, **kwargs: Any
    ) -> RawSolution:
        calls.append((params.time_limit_s, config.all_satisfied_share))
        answer = real(problem, params, config, *args, **kwargs)
        return replace(answer, status="feasible") if len(calls) == 2 else answer

    monkeypatch.setattr(cpsat, "_solve_team", recording)
    problem = line_problem(["F[0,4] <A>", "F[0,4] <A>"], [[], []])
    config = replace(DEFAULT_CONFIG, decompose=False, quick_all_satisfied_full=full)
    solve_with_config(problem, params_for(problem, time_limit_s=limit), config)
    assert calls[0] == (limit, 0.2)  # the solve itself, which escalates (a small problem)
    assert calls[1][0] == min(1.0, limit) and calls[1][1] == pytest.approx(share)  # the quick solve
    assert len(calls) == 3 and calls[2][1] == 0.2, calls  # the solve after the relaxed ones


def test_the_quick_solve_s_plan_reaching_the_second_solve_s_bound_is_reported_optimal(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The quick solve finds the optimum without proving it; the second solve (after the relaxed ones)
    proves the bound but stops at a worse plan: the answer is the quick plan, optimal, at that bound."""
    problem = line_problem(["F[0,4] <A>", "F[0,4] <A>"], [[], []])
    best = solve_with_config(problem, params_for(problem), replace(DEFAULT_CONFIG, decompose=False))
    assert best.status == "optimal" and best.objective is not None and best.trajectories is not None
    stay = [list(path) for path in cpsat_model._problem_start(problem, params_for(problem))]
    answers = iter(
        [
            replace(best, status="feasible", bound=best.objective + 50.0, solutions=1),
            replace(best, status="feasible", trajectories=stay, objective=score(problem, stay), solutions=2),
        ]
    )
    monkeypatch.setattr(cpsat, "_solve_team", lambda *args, **kwargs: next(answers))
    raw = cpsat._solve_escalating(
        problem, params_for(problem), replace(DEFAULT_CONFIG, decompose=False), None, None, SearchStats()
    )
    assert (raw.status, raw.objective, raw.bound, raw.solutions) == ("optimal", best.objective, best.bound, 3)
    assert raw.trajectories == best.trajectories


def test_a_search_alone_that_improves_nothing_answers_with_its_start() -> None:
    """Both agents' tasks hold where they stand: the steps find nothing better, and the team model, on a
    threshold of 1 cell a second, does not fit the time left; the answer is everyone staying put, scored."""
    problem = line_problem(["G[0,3] !<A>", "G[0,3] !<A>"], [[], []], M=10)
    params = params_for(problem, time_limit_s=5)
    config = replace(DEFAULT_CONFIG, relaxed_bounds=False, decompose=False, neighbourhoods_alone_above=1.0)
    stats = SearchStats()
    raw = solve_with_config(problem, params, config, None, None, stats)
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    assert stats.phases == ["neighbourhoods-alone", "neighbourhoods:0"]
    assert raw.trajectories == stay and raw.objective == score(problem, stay) == 20
    # The bound (M per agent: no visits are implied) equals the plan's objective: proven.
    assert (raw.status, raw.bound) == ("optimal", 20.0)


@pytest.mark.parametrize("workers", [1, 2])  # the steps one after the other, and pipelined
def test_the_neighbourhood_search_of_a_replan_keeps_the_history_and_starts_from_the_warm_start(
    workers: int,
) -> None:
    problem = stranded_team(history={"ground": ["a", "a"], "carrier": ["a", "a"]})
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    params = replace(params_for(problem, workers=workers), warm_start=dict(enumerate(stay)))
    reports: list[_Incumbent] = []
    best = _improve_by_neighbourhoods(
        problem, params, DEFAULT_CONFIG, time.perf_counter() + 20, None, lambda i: reports.append(i)
    )
    assert [path[:2] for path in best.trajectories[:2]] == [[0, 0], [0, 0]]  # node "a" at times 0 and 1
    assert evaluate(problem, named(problem, best.trajectories)).objective == best.objective
    assert best.satisfied == [True] * len(problem.agents)  # the goal is still reachable from time 1
    assert reports and reports[0].objective > _score_of(problem, params, stay)[0]
