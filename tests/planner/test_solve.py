"""planner.solve: options override, solver info, anytime stop and progress, and verification (§4, §5).

docs/design.md §4.3: every plan a solver returns is scored again by the reference evaluator, and a plan whose
objective differs is a bug, never a result; §4.4: solves are anytime (time limit, best plan so far, its
objective, the proven bound and the gap), and a stop ends the search keeping the incumbent.
The first half of this module replaces the encoding by a fake
(monkeypatching ``planner.solve._encoding``) to pin what :func:`planner.solve.solve` does with whatever an
encoding returns; the second half runs the real encodings with stops, tiny time limits and progress callbacks.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import version
from typing import Any

import pytest

import planner.solve as solve_module
from planner.encodings.base import (
    Progress,
    ProgressCallback,
    ProgressThrottle,
    RawSolution,
    SolveParams,
    StopCheck,
    integral_bound,
)
from planner.errors import ProblemError, SolveError, TrajectoryError, VerificationError
from planner.evaluator import evaluate
from planner.instances import figure3_problem, team_problem
from planner.plan import Plan
from planner.problem import Encoding, Options, Problem, load_problem
from planner.solve import resolve_params, solve, workers_for
from tests.conftest import EXPECTED, fixture
from tests.planner.test_evaluator import hold

ORTOOLS_VERSION = version("ortools")

# -- a tiny problem whose scores are worked by hand ----------------------------------------------------------
#
# A 1x3 grid "0,0" - "0,1" - "0,2" (indices 0, 1, 2), T_p = 2. No node carries A, so r0's task holds only
# through collaboration: r1 (carry) standing with it. r1's task is true.
TINY = {
    "environment": {"grid": {"rows": 1, "cols": 3}, "labels": {"A": []}},
    "agents": [
        {"id": "r0", "capabilities": [], "start": "0,0", "task": "F[0,2] <A, {carry,1}>"},
        {"id": "r1", "capabilities": ["carry"], "start": "0,1", "task": "true"},
    ],
}
# r1 steps onto r0's node at t=1. With collaboration on: r0 +M, r1 M - 1. Off: r0 -M, r1 M - 1.
MEET = [[0, 0, 0], [1, 0, 0]]
STAY = [[0, 0, 0], [1, 1, 1]]


def tiny(**options: Any) -> Problem:
    return load_problem({**TINY, "options": options})


@dataclass
class FakeEncoding:
    """Stands in for an encoding: records what it was called with and returns ``raw``."""

    raw: RawSolution
    names: list[str] = field(default_factory=list)
    calls: list[tuple[Problem, SolveParams]] = field(default_factory=list)

    def pick(self, name: Encoding) -> Callable[..., RawSolution]:
        self.names.append(name)
        return self.run

    def run(
        self,
        problem: Problem,
        params: SolveParams,
        on_progress: ProgressCallback | None,
        stop: StopCheck | None,
    ) -> RawSolution:
        self.calls.append((problem, params))
        return self.raw


def install(monkeypatch: pytest.MonkeyPatch, **raw: Any) -> FakeEncoding:
    fields: dict[str, Any] = {"status": "optimal", "bound": None, "solutions": 1, "backend": "fake"}
    fields.update(raw)
    fake = FakeEncoding(RawSolution(**fields))
    monkeypatch.setattr(solve_module, "_encoding", fake.pick)
    return fake


# -- options override and solver info ------------------------------------------------------------------------


def test_options_override_reaches_the_encoding_the_scoring_and_the_plan(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Scored with M = 60 and collaboration off: r0 unsatisfied (-60), r1 one move (60 - 1 = 59): -1. With the
    # problem's own options (M = 50, on) the same trajectories would score 50 + 49 = 99.
    fake = install(monkeypatch, trajectories=MEET, objective=-1, parameters={"knob": 3})
    problem = tiny()
    override = Options(
        encoding="paper", collaboration=False, M=60, random_seed=7, num_workers=3, time_limit_s=5.0
    )
    plan = solve(problem, override)
    assert fake.names == ["paper"]
    [(seen, params)] = fake.calls
    assert seen.options == override
    assert params == SolveParams(time_limit_s=5.0, random_seed=7, num_workers=3, collaboration=False, M=60)
    assert (plan.encoding, plan.collaboration, plan.objective, plan.status) == ("paper", False, -1, "optimal")
    assert [(a.id, a.satisfied, a.motion_cost, a.performance) for a in plan.agents] == [
        ("r0", False, 0, -60),
        ("r1", True, 1, 59),
    ]
    assert [a.trajectory for a in plan.agents] == [["0,0", "0,0", "0,0"], ["0,1", "0,0", "0,0"]]
    assert plan.solver is not None
    assert plan.solver.model_dump() == {
        "backend": "fake",
        "ortools_version": ORTOOLS_VERSION,
        "random_seed": 7,
        "num_workers": 3,
        "time_limit_s": 5.0,
        "parameters": {"knob": 3},
    }


def test_without_options_the_problem_s_own_are_used(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = install(monkeypatch, trajectories=MEET, objective=99)
    plan = solve(tiny(M=50, random_seed=11, time_limit_s=2.5))
    assert fake.names == ["cpsat"]
    [(_, params)] = fake.calls
    assert params == SolveParams(
        time_limit_s=2.5,
        random_seed=11,
        num_workers=solve_module.DEFAULT_NUM_WORKERS,
        collaboration=True,
        M=50,
    )
    assert plan.objective == 99
    assert plan.collaboration is True
    assert [a.assists[0].helpers for a in plan.agents if a.assists] == [["r1"]]


@pytest.mark.parametrize(("encoding", "workers"), [("cpsat", solve_module.DEFAULT_NUM_WORKERS), ("paper", 1)])
def test_default_worker_count_depends_on_the_encoding(
    monkeypatch: pytest.MonkeyPatch, encoding: Encoding, workers: int
) -> None:
    fake = install(monkeypatch, trajectories=STAY, objective=0)
    plan = solve(tiny(encoding=encoding))
    assert fake.calls[0][1].num_workers == workers
    assert plan.solver is not None and plan.solver.num_workers == workers


@pytest.mark.parametrize(
    ("agents", "encoding", "workers"),
    [(1, "cpsat", 1), (5, "cpsat", 1), (6, "cpsat", 2), (50, "cpsat", 2), (6, "paper", 1)],
)
def test_default_worker_count_depends_on_the_team_size(agents: int, encoding: Encoding, workers: int) -> None:
    """Small teams solve on one thread (reproducible for a given seed); larger ones on two, where the
    core-based search is the full-problem solver (bench/README.md, team_scale)."""
    problem = load_problem(team_problem(agents, 10, 15, 0)).with_options(encoding=encoding)
    assert workers_for(problem) == workers
    assert resolve_params(problem, problem.options).num_workers == workers
    # Required tasks are CP-SAT assumptions, which it searches on one thread whatever it is given.
    data = team_problem(agents, 10, 15, 0)
    data["agents"][-1]["required"] = True
    required = load_problem(data).with_options(encoding=encoding)
    assert workers_for(required) == resolve_params(required, required.options).num_workers == 1


def test_an_override_with_m_too_small_is_rejected_before_solving(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = install(monkeypatch, trajectories=STAY, objective=0)
    with pytest.raises(ProblemError) as caught:
        solve(tiny(), Options(M=2))  # T_p = 2: M must exceed it (docs/design.md §3.3)
    assert [issue.path for issue in caught.value.issues] == ["options.M"]
    assert fake.calls == []


# -- what solve() makes of an encoding's answer --------------------------------------------------------------


@pytest.mark.parametrize("status", ["optimal", "feasible"])
def test_a_wrong_objective_raises_verification_error_with_both_numbers(
    monkeypatch: pytest.MonkeyPatch, status: str
) -> None:
    install(monkeypatch, status=status, trajectories=MEET, objective=100, bound=120.0)
    with pytest.raises(VerificationError) as caught:
        solve(tiny())
    assert (caught.value.solver_objective, caught.value.evaluator_objective) == (100, 99)
    assert "solver objective 100" in str(caught.value)
    assert "evaluator objective 99" in str(caught.value)


@pytest.mark.parametrize(
    ("trajectories", "path"),
    [
        ([[0, 2, 2], [1, 1, 1]], "agents[0].trajectory[1]"),  # a jump over "0,1"
        ([[0, 0, 0], [2, 1, 1]], "agents[1].trajectory[0]"),  # r1 does not start at its start node
        ([[0, 0], [1, 1]], "agents[0].trajectory"),  # T_p + 1 = 3 entries expected
    ],
)
def test_a_trajectory_breaking_the_motion_rules_raises_verification_error(
    monkeypatch: pytest.MonkeyPatch, trajectories: list[list[int]], path: str
) -> None:
    install(monkeypatch, trajectories=trajectories, objective=98)
    with pytest.raises(VerificationError) as caught:
        solve(tiny())
    assert caught.value.solver_objective == 98
    assert caught.value.evaluator_objective is None
    assert "motion rules" in str(caught.value)
    assert isinstance(caught.value.__cause__, TrajectoryError)
    assert caught.value.__cause__.path == path


def test_no_trajectory_gives_an_unknown_plan_with_no_agents(monkeypatch: pytest.MonkeyPatch) -> None:
    install(monkeypatch, status="unknown", trajectories=None, objective=None, bound=150.0, solutions=0)
    plan = solve(tiny())
    assert plan.status == "unknown"
    assert (plan.objective, plan.gap, plan.agents, plan.bound) == (None, None, [], 150.0)
    assert (plan.horizon, plan.encoding, plan.collaboration) == (2, "cpsat", True)
    assert plan.solver is not None and plan.solver.backend == "fake"


@pytest.mark.parametrize("status", ["optimal", "feasible"])
def test_an_incumbent_status_without_a_trajectory_is_a_solve_error(
    monkeypatch: pytest.MonkeyPatch, status: str
) -> None:
    install(monkeypatch, status=status, trajectories=None, objective=None)
    with pytest.raises(SolveError, match=f"status {status} without a trajectory") as caught:
        solve(tiny())
    assert not isinstance(caught.value, VerificationError)


def test_a_proven_optimum_s_bound_is_its_objective(monkeypatch: pytest.MonkeyPatch) -> None:
    install(monkeypatch, trajectories=MEET, objective=99, bound=99.4)
    plan = solve(tiny())
    assert (plan.status, plan.objective, plan.bound, plan.gap) == ("optimal", 99, 99.0, 0.0)


def test_a_feasible_plan_without_a_solver_bound_gets_m_per_agent(monkeypatch: pytest.MonkeyPatch) -> None:
    install(monkeypatch, status="feasible", trajectories=STAY, objective=0, bound=None)
    plan = solve(tiny())
    assert (plan.status, plan.objective, plan.bound) == ("feasible", 0, 100.0)  # M = 50 for each of 2 agents
    assert plan.gap == 100.0


def test_a_feasible_plan_carries_the_bound_and_the_gap(monkeypatch: pytest.MonkeyPatch) -> None:
    install(monkeypatch, status="feasible", trajectories=STAY, objective=0, bound=99.0)
    plan = solve(tiny())
    assert (plan.status, plan.objective, plan.bound) == ("feasible", 0, 99.0)
    assert plan.gap == 99.0  # (bound - objective) / max(1, |objective|)


@pytest.mark.parametrize(
    ("bound", "objective", "expected"),
    [
        (198.99999999999997, None, 199.0),  # a rounding error below the integer it stands for (CP-SAT, seen)
        (199.00000000000003, None, 199.0),  # and above
        (199.0, None, 199.0),
        (199.5, None, 199.0),  # no integer objective above 199 is possible
        (-0.5, None, -1.0),
        (-41.0, None, -41.0),
        (198.0, 199, 199.0),  # never below a plan's exact score
        (200.7, 199, 200.0),
        (math.inf, None, None),
        (-math.inf, 5, None),
        (math.nan, None, None),
        (1e30, None, None),
        (-1e30, None, None),
        (9.9e29, None, 9.9e29),
    ],
)
def test_a_solver_bound_is_rounded_down_to_an_integer(
    bound: float, objective: int | None, expected: float | None
) -> None:
    assert integral_bound(bound, objective) == expected


# -- the real encodings: override and solver info ------------------------------------------------------------


def test_collaboration_and_m_override_on_the_case_study() -> None:
    # Collaboration off: the paper's 44 at M = 50 is two ground agents satisfied (3 moves each) and the aerial
    # agent failing at no motion. No plan satisfies the aerial agent without collaboration and that one is the
    # cheapest for the two, whatever M, so with M = 60: 60 + 60 - 60 - 6 = 54.
    problem = load_problem(fixture("case_study_3_agents_cat.json"))
    plan = solve(problem, Options(collaboration=False, M=60, random_seed=3, num_workers=2))
    assert (plan.status, plan.objective, plan.collaboration) == ("optimal", 54, False)
    assert sorted(a.performance for a in plan.agents) == [-60, 57, 57]
    assert plan.solver is not None
    assert (plan.solver.backend, plan.solver.ortools_version) == ("CP-SAT", ORTOOLS_VERSION)
    assert (plan.solver.random_seed, plan.solver.num_workers) == (3, 2)
    assert plan.solver.time_limit_s == 30.0


@pytest.mark.parametrize("encoding", ["cpsat", "paper"])
def test_the_encoding_override_picks_the_solver(encoding: Encoding) -> None:
    # Optimum of TINY worked by hand: r1 steps onto r0's node (one move): 50 + 49 = 99.
    plan = solve(tiny(), Options(encoding=encoding, random_seed=5))
    assert (plan.status, plan.objective, plan.encoding) == ("optimal", 99, encoding)
    assert plan.solver is not None
    assert plan.solver.backend == {"cpsat": "CP-SAT", "paper": "SCIP"}[encoding]
    assert plan.solver.random_seed == 5


# -- the real encodings: anytime behaviour -------------------------------------------------------------------


def crowd(aerial: int, ground: int) -> Problem:
    """The case-study grid and tasks with a bigger team: 4 + 8 agents are far from proven in 20 s."""
    data = fixture("case_study_5_agents_cat.json")
    air, land = data["agents"][0], data["agents"][2]
    data["agents"] = [{**air, "id": f"aerial{i}"} for i in range(aerial)] + [
        {**land, "id": f"ground{i}"} for i in range(ground)
    ]
    return load_problem(data)


def walk_to_goal_lower_bound(problem: Problem) -> int:
    """The score of a hand-made plan, so a lower bound on the optimum: every ground agent walks a dry path to
    Goal "0,3" (3 moves, M - 3), everyone else stays. On crowd(4, 8): 8 * 47 - 4 * 50 = 176."""
    plan = {
        agent.id: hold(["2,2", "2,3", "1,3", "0,3"] if "wheels" in agent.capabilities else ["2,2"])
        for agent in problem.agents
    }
    return evaluate(problem, plan).objective


def assert_consistent(problem: Problem, plan: Plan, lower: int, optimum: int | None = None) -> None:
    """What any anytime answer must satisfy. ``lower`` is a known feasible score, ``optimum`` the true optimum
    if known: the plan is a valid incumbent or unknown with no agents, and its bound is a true upper bound."""
    assert plan.status in ("optimal", "feasible", "unknown"), plan.status  # a plan always exists (all stay)
    if plan.bound is not None:
        assert plan.bound >= (lower if optimum is None else optimum), plan
    if plan.status == "unknown":
        assert (plan.objective, plan.agents, plan.gap) == (None, [], None)
        return
    assert plan.objective is not None
    scored = evaluate(problem, {a.id: a.trajectory for a in plan.agents})
    assert scored.objective == plan.objective
    assert [a.id for a in plan.agents] == [a.id for a in problem.agents]
    if optimum is not None:
        assert plan.objective <= optimum
    if plan.status == "optimal":
        assert plan.bound == plan.objective and plan.gap == 0.0
        if optimum is not None:
            assert plan.objective == optimum
    else:
        # An incumbent always carries a bound: the solver's, or M per agent when it proved none yet.
        assert plan.bound is not None and plan.bound >= plan.objective
        assert plan.gap == pytest.approx((plan.bound - plan.objective) / max(1, abs(plan.objective)))


def test_the_crowd_lower_bound_is_positive() -> None:
    # So a bound of 0 on crowd(4, 8) is provably wrong, which the stop tests below rely on.
    assert walk_to_goal_lower_bound(crowd(4, 8)) == 176


def stop_instance(encoding: Encoding) -> Problem:
    """Instances far from proven within the test's patience: SCIP needs minutes on the 3-agent case study."""
    if encoding == "cpsat":
        return crowd(4, 8)
    return load_problem(fixture("case_study_3_agents_cat.json"))


@pytest.mark.parametrize("encoding", ["cpsat", "paper"])
def test_a_stop_that_is_true_at_once_ends_the_search_quickly(encoding: Encoding) -> None:
    problem = stop_instance(encoding).with_options(encoding=encoding, time_limit_s=60.0)
    polled = threading.Event()

    def stop() -> bool:
        polled.set()
        return True

    started = time.perf_counter()
    plan = solve(problem, stop=stop)
    elapsed = time.perf_counter() - started
    assert polled.is_set()
    assert elapsed < 20.0, elapsed  # model building plus one poll, far below the 60 s limit
    assert plan.status != "optimal"
    assert_consistent(problem, plan, walk_to_goal_lower_bound(problem))


def test_a_stop_after_the_first_progress_report_keeps_that_incumbent() -> None:
    problem = crowd(4, 8).with_options(time_limit_s=60.0)
    reports: list[Progress] = []
    started = time.perf_counter()
    plan = solve(problem, on_progress=reports.append, stop=lambda: bool(reports))
    assert time.perf_counter() - started < 30.0
    assert reports and reports[0].objective is not None
    # An incumbent was reported, so the plan has one: at least as good as the first report.
    assert plan.status in ("feasible", "optimal")
    assert plan.objective is not None and plan.objective >= reports[0].objective
    assert_consistent(problem, plan, walk_to_goal_lower_bound(problem))


FIVE = "case_study_5_agents_cat.json"


@pytest.mark.parametrize("time_limit", [0.001, 0.5, 1.0, 1.5, 2.0])
def test_short_time_limits_on_the_5_agent_case_never_give_a_wrong_answer(time_limit: float) -> None:
    problem = load_problem(fixture(FIVE)).with_options(time_limit_s=time_limit)
    plan = solve(problem)
    assert_consistent(problem, plan, walk_to_goal_lower_bound(problem), EXPECTED[FIVE]["objective"])


BIG = [("figure3-50", seed) for seed in (0, 1)] + [("crowd", 0)]


def big_problem(kind: str, seed: int) -> Problem:
    return crowd(4, 8) if kind == "crowd" else load_problem(figure3_problem(50, seed))


@pytest.mark.parametrize(("kind", "seed"), BIG)
def test_a_tiny_time_limit_on_a_big_instance_never_gives_a_wrong_status(kind: str, seed: int) -> None:
    problem = big_problem(kind, seed).with_options(time_limit_s=0.001)
    stay = evaluate(problem, {a.id: [problem.nodes[a.start]] * (problem.horizon + 1) for a in problem.agents})
    lower = walk_to_goal_lower_bound(problem) if kind == "crowd" else stay.objective
    plan = solve(problem)
    assert plan.solver is not None and plan.solver.time_limit_s == 0.001
    optimum = None
    if plan.status == "optimal":  # claimed within 1 ms: check the claim against a proper solve
        optimum = solve(problem.with_options(time_limit_s=60.0)).objective
    assert_consistent(problem, plan, lower, optimum)


def test_progress_reports_are_throttled_and_never_get_worse() -> None:
    # The 5-agent case study: proven in ~2 s after about 8 incumbents, most of them within the first second.
    problem = load_problem(fixture(FIVE))
    reports: list[tuple[float, Any]] = []
    started = time.perf_counter()
    plan = solve(problem, on_progress=lambda p: reports.append((time.perf_counter() - started, p)))
    assert reports
    assert all(isinstance(p, Progress) for _, p in reports)
    progress = [p for _, p in reports]
    objectives = [p.objective for p in progress]
    assert None not in objectives
    assert objectives == sorted(o for o in objectives if o is not None)
    assert [p.elapsed_s for p in progress] == sorted(p.elapsed_s for p in progress)
    counts = [p.solutions for p in progress]
    assert counts == sorted(set(counts)) and counts[0] >= 1
    for p in progress:
        assert p.bound is not None and p.objective is not None and p.bound >= p.objective
    # No more than ~5 per second: reports 0.25 s apart (CP-SAT reporter), the last may flush a held-back one.
    for (before, _), (after, _) in itertools.pairwise(reports[:-1]):
        assert after - before >= 0.2, reports
    span = reports[-1][0] - reports[0][0]
    assert len(reports) <= 5 * span + 2, reports
    assert plan.objective is not None and objectives[-1] is not None
    assert plan.objective >= objectives[-1]
    assert plan.bound is not None and plan.bound <= min(p.bound for p in progress if p.bound is not None)


def report(objective: int) -> Progress:
    return Progress(objective, 100.0, None, 0.0, objective)


def test_the_throttle_sends_the_first_report_at_once_and_then_one_per_interval() -> None:
    """Clock 0 (sent), 0.1 (held), 0.2 (held, replacing it), 0.3 (due: sent, the held one dropped), 0.4
    (held), then flush: the held one is sent; a second flush sends nothing."""
    now = [0.0]
    sent: list[int | None] = []
    throttle = ProgressThrottle(lambda p: sent.append(p.objective), 0.25, clock=lambda: now[0])
    for t, objective in [(0.0, 1), (0.1, 2), (0.2, 3), (0.3, 4), (0.4, 5)]:
        now[0] = t
        throttle(report(objective))
    assert sent == [1, 4]
    throttle.flush()
    throttle.flush()
    assert sent == [1, 4, 5]


def test_the_throttle_spaces_reports_from_a_flush_and_sends_nothing_when_nothing_is_held() -> None:
    now = [0.0]
    sent: list[int | None] = []
    throttle = ProgressThrottle(lambda p: sent.append(p.objective), 0.25, clock=lambda: now[0])
    throttle.flush()
    assert sent == []
    throttle(report(1))
    now[0] = 0.1
    throttle(report(2))
    now[0] = 0.2
    throttle.flush()  # sent at 0.2: the next report is due at 0.45
    now[0] = 0.4
    throttle(report(3))
    now[0] = 0.5
    throttle(report(4))
    assert sent == [1, 2, 4]


def test_a_solve_made_of_two_solves_keeps_the_interval_across_their_seam(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """An encoding whose two phases each report at once (as two CP-SAT reporters do): the caller of solve()
    still gets them an interval apart, and the last one at the end."""
    problem = load_problem(fixture("case_study_3_agents_nocat.json"))
    real = solve_module._encoding(problem.options.encoding)

    def two_phases(
        problem: Problem, params: SolveParams, on_progress: ProgressCallback | None, stop: StopCheck | None
    ) -> RawSolution:
        raw = real(problem, params, None, stop)
        assert on_progress is not None and raw.objective is not None
        for solutions in (1, 2):  # the first phase's report, then at once the second's
            on_progress(Progress(raw.objective - 3 + solutions, raw.bound, None, 0.1 * solutions, solutions))
        during.append(len(received))
        return raw

    monkeypatch.setattr(solve_module, "_encoding", lambda name: two_phases)
    received: list[tuple[float, int]] = []
    during: list[int] = []
    plan = solve(problem, on_progress=lambda p: received.append((time.perf_counter(), p.solutions)))
    assert during == [1]  # the second report was held back while the solve went on
    assert [solutions for _, solutions in received] == [1, 2]  # and sent at its end
    assert plan.objective is not None


def test_the_paper_encoding_reports_its_final_incumbent() -> None:
    problem = load_problem(fixture("case_study_3_agents_nocat.json")).with_options(encoding="paper")
    reports: list[Progress] = []
    plan = solve(problem, on_progress=reports.append)
    assert reports and all(isinstance(p, Progress) for p in reports)
    assert plan.status == "optimal"
    assert reports[-1].objective == plan.objective == EXPECTED["case_study_3_agents_nocat.json"]["objective"]
    objectives = [p.objective for p in reports]
    assert objectives == sorted(o for o in objectives if o is not None)  # none missing, never worse
