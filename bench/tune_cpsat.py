"""Parameter study for the ``cpsat`` encoding: model choices and CP-SAT parameters side by side.

Why: docs/design.md §4.1 asks for a CP-SAT model built for speed with measured search parameters, and the
machine this runs on is small (2 cores) and shared, so settings must be compared in the same run, on the
same instances, with repetitions. Each setting solves every instance ``--reps`` times to proven optimality
(or the time limit) and the table reports medians of wall time (build + solve), CP-SAT's deterministic
time (insensitive to machine load) and conflicts, plus the ratio of median wall time to the first setting.

Run::

    .venv/bin/python -m bench.tune_cpsat                     # every setting, every instance, 5 reps
    .venv/bin/python -m bench.tune_cpsat --reps 3 --settings default w2 w2-own
    .venv/bin/python -m bench.tune_cpsat --list

Instances: the paper's case study (``tests/fixtures``: 3 and 5 agents, with and without
collaboration) and the paper's Figure 3 random environments (:func:`planner.instances.figure3_problem`:
~60% Water, at least one Upload, Scenic and Goal, one aerial and two ground agents at random starts).
Targets (median wall time to proven optimality): 3-agent case <= 0.1 s, 5-agent case <= 0.3 s, 50x50
random <= 1 s.

Measured (``--reps 3``, all settings, on the shared 2-core machine at load average 4-8, so wall times are
2-5x CP-SAT's deterministic time; the deterministic column is the fairer comparison). Default = 1 worker,
every model choice on, ``linearization_level 1``, ``cp_model_probing_level 0``:

=============  ==============  ==============  =========================================================
instance       default wall    default det.    what else was measured (deterministic time vs default)
=============  ==============  ==============  =========================================================
case3          0.41 s          0.21            w2 1.8x, w4 2.1x, w8 3x; no symmetry breaking 39x;
                                               single phase 3.7x; no polarity 1.6x; no distance cuts
                                               4.5x; no hint 2.9x; probing 2 2.4x; lin0 38x; lin2 >20 s;
                                               core 0.85x; forward 3.4x; both-ways 1.4x; no presolve 1.2x
case5          0.7-1.3 s       0.27            w2 2.9x, w4 5x, w8 7x; no symmetry > 20 s; single phase
                                               2x; no polarity 1.7x; no distance 9x; probing 2 1.1x;
                                               lin0 / lin2 > 20 s; core 1.5x; no presolve 3.5x
case*-nocat    0.17-0.25 s     0.05-0.09       all within 2x except no symmetry (8x, > 20 s) and lin0/2
rand20 / 50    0.15-0.83 s     0.01-0.83       probing 2 (CP-SAT's default) 1.8-45x slower; w2..w8 up to
                                               4x slower; forward transitions up to 22x; the other
                                               switches within ~1.5x; no presolve sometimes faster
=============  ==============  ==============  =========================================================

(The w2-w8 figures above are of CP-SAT's own subsolver lists, today's "w2-own". Since 2026-12-21 two workers
run the core-based search as their full-problem solver, ``CpsatConfig.portfolio``: "w2" proved case3 in 0.14 s
and case5 in 0.35 s median against 0.55 s and 0.68 s for one worker, ``--reps 5 --settings default no-visits
w2 w2-own``, load 1.7; bench/README.md says why small teams keep one worker anyway.)

"relaxed-first" (the relaxed bounds before any solve, no quick 1 s solve; ``--reps 5 --settings default
relaxed-first``, 2026-12-23, load 1.5): case3 and case5 1.08-1.10x the default's wall time, the nocat cases
1.34x, the random worlds 1.02-2.55x. So these small teams keep the quick solve; teams of 6 agents or more,
where it rarely proves, skip it (``CpsatConfig.relaxed_first_min_agents``, bench/README.md).

So: 1 worker (the portfolio of 2+ workers on 2 cores spends its time on subsolvers that do not help the
proof; on a hard 7x7 6-agent instance w4 sometimes finds better incumbents in a few seconds, w8 does not);
symmetry breaking by performance is the single biggest win; then the distance cuts, the all-satisfied first
phase, polarity and the hint. Reached: 50x50 well under 1 s; the 5-agent case about 0.3 s and the 3-agent
case about 0.2 s of deterministic time (targets 0.3 s / 0.1 s): the 3-agent target is not met.
Also measured and dropped: a lexicographic order of interchangeable agents' node indices and an order of
their final nodes (both slower than the performance order, alone or as its tie-break), a decision strategy
(sat first, then stay), Manhattan-distance cuts between any two times on grids (3-8x slower), per-agent
motion lower bounds J_j >= LB_j * sat_j (slower).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from planner.encodings.base import SolveParams
from planner.encodings.cpsat import DEFAULT_CONFIG, CpsatConfig, ParamValue, SearchStats, solve_with_config
from planner.evaluator import evaluate
from planner.instances import figure3_problem
from planner.problem import Problem, load_problem

FIXTURES = Path(os.environ.get("CATPLAN_FIXTURES", Path(__file__).resolve().parents[1] / "tests/fixtures"))


def _fixture(name: str) -> Callable[[], Problem]:
    return lambda: load_problem(json.loads((FIXTURES / f"{name}.json").read_text()))


def _random(size: int, seed: int) -> Callable[[], Problem]:
    return lambda: load_problem(figure3_problem(size, seed))


INSTANCES: dict[str, Callable[[], Problem]] = {
    "case3": _fixture("case_study_3_agents_cat"),
    "case3-nocat": _fixture("case_study_3_agents_nocat"),
    "case5": _fixture("case_study_5_agents_cat"),
    "case5-nocat": _fixture("case_study_5_agents_nocat"),
    "rand20-s1": _random(20, 1),
    "rand20-s7": _random(20, 7),
    "rand50-s2": _random(50, 2),
    "rand50-s5": _random(50, 5),
}


@dataclass(frozen=True)
class Setting:
    """One column of the study: a model configuration and a number of CP-SAT workers."""

    config: CpsatConfig
    workers: int


def _params(**changes: ParamValue) -> CpsatConfig:
    parameters = {**DEFAULT_CONFIG.solver_parameters, **changes}
    return replace(DEFAULT_CONFIG, solver_parameters=parameters)


SETTINGS: dict[str, Setting] = {
    "default": Setting(DEFAULT_CONFIG, 1),
    # The first wave's encoding: pairwise co-location, no relaxed bounds, no groups.
    "pairwise": Setting(
        replace(DEFAULT_CONFIG, helpers="pairwise", relaxed_bounds=False, decompose=False), 1
    ),
    "no-relaxed": Setting(replace(DEFAULT_CONFIG, relaxed_bounds=False), 1),
    "relaxed-hint": Setting(replace(DEFAULT_CONFIG, hint_relaxed=True), 1),
    "no-groups": Setting(replace(DEFAULT_CONFIG, decompose=False), 1),
    "pairwise-relaxed": Setting(replace(DEFAULT_CONFIG, helpers="pairwise"), 1),
    "quick0.3": Setting(replace(DEFAULT_CONFIG, quick_solve_s=0.3), 1),
    "relaxed-first": Setting(replace(DEFAULT_CONFIG, quick_solve_s=0.0), 1),
    "no-visits": Setting(replace(DEFAULT_CONFIG, visit_bounds=False), 1),
    # 2 workers: the core-based search as the full-problem solver, CP-SAT's heuristics on the second thread
    # (CpsatConfig.portfolio); "w2-own" is CP-SAT's own choice (default_lp), what "w2" meant before the
    # portfolio (the docstring's w2 figures are of that one).
    "w2": Setting(DEFAULT_CONFIG, 2),
    "w2-own": Setting(replace(DEFAULT_CONFIG, portfolio={}), 2),
    "w4": Setting(DEFAULT_CONFIG, 4),
    "w8": Setting(DEFAULT_CONFIG, 8),
    "single-phase": Setting(replace(DEFAULT_CONFIG, all_satisfied_first=False), 1),
    "no-polarity": Setting(replace(DEFAULT_CONFIG, polarity=False), 1),
    "no-symmetry": Setting(replace(DEFAULT_CONFIG, symmetry="none"), 1),
    "no-distance": Setting(replace(DEFAULT_CONFIG, distance_bounds=False), 1),
    "forward": Setting(replace(DEFAULT_CONFIG, transitions="forward"), 1),
    "both-ways": Setting(replace(DEFAULT_CONFIG, transitions="both"), 1),
    "no-hint": Setting(replace(DEFAULT_CONFIG, hint=False), 1),
    "lin0": Setting(_params(linearization_level=0), 1),
    "lin2": Setting(_params(linearization_level=2), 1),
    "probe2": Setting(_params(cp_model_probing_level=2), 1),
    "probe1": Setting(_params(cp_model_probing_level=1), 1),
    "no-presolve": Setting(_params(cp_model_presolve=False), 1),
    "symmetry0": Setting(_params(symmetry_level=0), 1),
    "core": Setting(_params(optimize_with_core=True), 1),
}


@dataclass
class Sample:
    wall_s: float
    deterministic_s: float
    conflicts: int
    optimal: bool


def run_once(problem: Problem, setting: Setting, seed: int, time_limit_s: float) -> Sample:
    """Solve once; check the plan against the reference evaluator (a mismatch is a bug: raise)."""
    params = SolveParams(
        time_limit_s=time_limit_s,
        random_seed=seed,
        num_workers=setting.workers,
        collaboration=problem.options.collaboration,
        M=problem.options.M,
    )
    stats = SearchStats()
    started = time.perf_counter()
    raw = solve_with_config(problem, params, setting.config, stats=stats)
    wall = time.perf_counter() - started
    if raw.trajectories is not None:
        named = {
            a.id: [problem.nodes[q] for q in t] for a, t in zip(problem.agents, raw.trajectories, strict=True)
        }
        scored = evaluate(problem, named).objective
        if scored != raw.objective:
            raise AssertionError(f"objective {raw.objective} but the evaluator says {scored}")
    return Sample(wall, stats.deterministic_s, stats.conflicts, raw.status == "optimal")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--reps", type=int, default=5, help="repetitions per (instance, setting)")
    parser.add_argument("--settings", nargs="*", default=None, help="setting names (first is the baseline)")
    parser.add_argument("--instances", nargs="*", default=None, help="instance names")
    parser.add_argument("--time-limit", type=float, default=20.0, help="seconds per solve")
    parser.add_argument("--list", action="store_true", help="list settings and instances, then exit")
    args = parser.parse_args(argv)
    if args.list:
        print("settings: ", " ".join(SETTINGS))
        print("instances:", " ".join(INSTANCES))
        return
    settings = args.settings or list(SETTINGS)
    instances = args.instances or list(INSTANCES)
    unknown = [n for n in settings if n not in SETTINGS] + [n for n in instances if n not in INSTANCES]
    if unknown:
        parser.error(f"unknown names: {', '.join(unknown)} (see --list)")
    print(f"{args.reps} reps, time limit {args.time_limit} s, load average {os.getloadavg()[0]:.1f}")
    print(
        f"{'instance':<13}{'setting':<14}{'wall med':>10}{'ratio':>7}{'det med':>9}{'confl':>8}{'optimal':>9}"
    )
    for name in instances:
        problem = INSTANCES[name]()
        baseline: float | None = None
        for setting_name in settings:
            # Interleave repetitions across seeds so load spikes hit every setting alike.
            samples = [
                run_once(problem, SETTINGS[setting_name], seed, args.time_limit) for seed in range(args.reps)
            ]
            wall = statistics.median(s.wall_s for s in samples)
            baseline = wall if baseline is None else baseline
            det = statistics.median(s.deterministic_s for s in samples)
            conflicts = statistics.median(s.conflicts for s in samples)
            optimal = sum(s.optimal for s in samples)
            print(
                f"{name:<13}{setting_name:<14}{wall:>10.3f}{wall / baseline:>7.2f}{det:>9.3f}"
                f"{conflicts:>8.0f}{optimal:>6}/{len(samples)}",
                flush=True,
            )


if __name__ == "__main__":
    main()
