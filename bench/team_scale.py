"""Team scale: the ``cpsat`` encoding on teams of 3 to 50 agents, beside the first wave's encoding.

Why: fleet-management clients run tens of robots; the paper stops at five. The worlds are
:func:`planner.instances.team_problem` (Figure-3-style grids, one aerial carrier for every two ground agents,
the case-study tasks stretched to the horizon). Two parts, both in one run so that the machine's load hits
every column alike:

1. **solve**: for each (team, grid, horizon) and seed, the default encoding and the first wave's (pairwise
   co-location literals, no relaxed bounds, no groups: the ``pairwise`` setting of ``bench/tune_cpsat.py``)
   each solve with the size's time limit. Reported: relaxed-bound time, build time, model size, time to the
   first plan, time to the proven optimum (or "-"), satisfied tasks, objective, bound and gap.
2. **build**: the model build alone on a 30x30 grid with horizon 30 for 5 to 50 agents (the pairwise one up
   to ``--pairwise-build-max`` agents), to show how the build grows with the team.

Run::

    .venv/bin/python -m bench.team_scale                      # everything (about 25 minutes)
    .venv/bin/python -m bench.team_scale --sizes 6 10 --seeds 2
    .venv/bin/python -m bench.team_scale --no-solve            # the build table only
    .venv/bin/python -m bench.team_scale --sizes 30 --team-tasks --build-agents   # with two team tasks
    .venv/bin/python -m bench.team_scale --sizes 6 --sites 3 --encodings default groups-at-once \
        --build-agents                                       # 3 sites of 6 agents: independent groups

Every plan is re-scored by the reference evaluator (a mismatch raises). Results go to
``bench/results/team_scale.{json,md}`` with the machine, command and date.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass, replace
from typing import Any

from bench.common import machine, rescored, write
from planner.encodings.base import Progress, SolveParams
from planner.encodings.cpsat import DEFAULT_CONFIG, CpsatConfig, SearchStats, solve_with_config
from planner.encodings.cpsat_model import _build
from planner.instances import sites_problem, team_problem, team_tasks_problem
from planner.problem import Problem, load_problem
from planner.solve import workers_for


@dataclass(frozen=True)
class Size:
    agents: int
    grid: int
    horizon: int
    time_limit_s: float


SIZES: dict[int, Size] = {
    3: Size(3, 10, 15, 20),
    6: Size(6, 10, 15, 30),
    10: Size(10, 20, 20, 30),
    15: Size(15, 20, 20, 30),
    20: Size(20, 30, 30, 60),
    30: Size(30, 30, 30, 30),
    50: Size(50, 30, 30, 30),
}
"""The issue's sizes with the time limits its goals name (6 agents: proven within 5 s is the goal, 30 s the
limit here so that a miss still reports its gap)."""

_SOLVER = DEFAULT_CONFIG.solver_parameters

ENCODINGS: dict[str, CpsatConfig] = {
    "default": DEFAULT_CONFIG,
    "pairwise": replace(DEFAULT_CONFIG, helpers="pairwise", relaxed_bounds=False, decompose=False),
    # The neighbourhood search before the team model (issue 10, item 5; off by default), for 10% of the
    # time, for 30%, and alone until its local optimum (then the team model, hinted with its plan).
    # (Both with the team model at every size, so that they stay what they were measured as.)
    "neighbourhoods": replace(DEFAULT_CONFIG, neighbourhoods=True, neighbourhoods_alone_above=None),
    "neighbourhoods-0.3": replace(
        DEFAULT_CONFIG, neighbourhoods=True, neighbourhood_share=0.3, neighbourhoods_alone_above=None
    ),
    "neighbourhoods-only": replace(
        DEFAULT_CONFIG, neighbourhoods=True, neighbourhood_share=1.0, neighbourhood_hint=True
    ),
    # The default with CP-SAT's presolve kept on every model size.
    "presolve": replace(DEFAULT_CONFIG, presolve_max_variables=None),
    # The default with CP-SAT's own list of subsolvers at every worker count (no core-based search).
    "cpsat-portfolio": replace(DEFAULT_CONFIG, portfolio={}),
    # Two full-problem solvers on 2 workers: the core search and default_lp (num_full_subsolvers).
    "two-full": replace(DEFAULT_CONFIG, solver_parameters={**_SOLVER, "num_full_subsolvers": 2}),
    # The default without the bound from the visits tasks imply (cpsat.visit_facts).
    "no-visits": replace(DEFAULT_CONFIG, visit_bounds=False),
    # The default without the decoupled bound at all (no relaxed solves, no visits): what problems with team
    # or required tasks got before 2026-12-22 (cpsat.team_config turned both off for them).
    "no-facts": replace(DEFAULT_CONFIG, relaxed_bounds=False, visit_bounds=False),
    # The default without the relaxed single-agent solves (the visits' facts only, no quick solve first).
    "no-relaxed": replace(DEFAULT_CONFIG, relaxed_bounds=False),
    # The quick first solve's all-satisfied phase with its share of the whole limit instead of 0.2 of the
    # quick solve's 1 s (CpsatConfig.quick_all_satisfied_full; tried 2026-12-22, not kept).
    "quick-full": replace(DEFAULT_CONFIG, quick_all_satisfied_full=True),
    # The quick first solve at every team size, as before 2026-12-24: teams of 6 agents or more now get
    # their relaxed solves first (CpsatConfig.relaxed_first_min_agents).
    "quick-first": replace(DEFAULT_CONFIG, relaxed_first_min_agents=None),
    # The relaxed single-agent solves one after the other, as before 2026-12-24 (CpsatConfig.relaxed_threads).
    "relaxed-one-thread": replace(DEFAULT_CONFIG, relaxed_threads=False),
    # Independent groups on as many threads as the call has workers, each with the workers left to its
    # thread (CpsatConfig.parallel_groups; measured 2026-12-24 and left off).
    "groups-at-once": replace(DEFAULT_CONFIG, parallel_groups=True),
    # A CAT with counted helpers without the (redundant) literal for its label
    # (CpsatConfig.counted_label_literals, measured 2026-12-22 with bench/trees.py and left on).
    "no-label-literals": replace(DEFAULT_CONFIG, counted_label_literals=False),
    # The team model at every size: no neighbourhood search alone for problems too large for it. (Its polish
    # threshold falls past CpsatConfig.team_model_square_from cells since 2026-12-24: team_scale_50_240 ran
    # before, without the polish at 240 s.)
    "team-model": replace(DEFAULT_CONFIG, neighbourhoods_alone_above=None),
    # The neighbourhood search alone at every size (past the relaxed bounds' sizes), never the team model.
    "search-alone": replace(DEFAULT_CONFIG, neighbourhoods_alone_above=0.0),
    # The search-alone and polish thresholds as rates at every size, as before 2026-12-24: no fall past
    # CpsatConfig.team_model_square_from cells (50 agents on 30x30, T = 30 kept the team model from 92 s).
    "rate-alone": replace(DEFAULT_CONFIG, team_model_square_from=None),
    # The neighbourhood search's steps one after the other (each built, then searched on the solve's workers:
    # on 2, as before 2026-12-23), and pipelined with CP-SAT's default search on the step's one worker.
    "sequential-steps": replace(DEFAULT_CONFIG, neighbourhood_pipeline=False),
    "pipeline-plain": replace(DEFAULT_CONFIG, neighbourhood_step_parameters={}),
    # The team model with the whole limit: no neighbourhood search from its plan in the last quarter.
    "no-polish": replace(DEFAULT_CONFIG, polish_above=None),
    # Below the polish's rate, the team model with the whole limit even where at 3/4 of it its plan satisfies
    # fewer than half of the tasks, as before 2026-12-24 (CpsatConfig.polish_unclicked).
    "no-unclicked-polish": replace(DEFAULT_CONFIG, polish_unclicked=False),
    # The neighbourhood search's sizes: up to 5 agents a step (from 2, growing when a pass improves nothing),
    # and 3 from the start (CpsatConfig.neighbourhood_size and neighbourhood_max_size: 2 and 3).
    "max-size-5": replace(DEFAULT_CONFIG, neighbourhood_max_size=5),
    "size-3": replace(DEFAULT_CONFIG, neighbourhood_size=3),
    # CP-SAT search choices for the proof on small teams (6 agents), each beside the default: probing and
    # linearization at level 2, CP-SAT's symmetry detection, lb_tree_search as the full-problem solver, and
    # two full-problem solvers (core beside max_lp, core beside objective_shaving).
    "probing-2": replace(DEFAULT_CONFIG, solver_parameters={**_SOLVER, "cp_model_probing_level": 2}),
    "linearization-2": replace(DEFAULT_CONFIG, solver_parameters={**_SOLVER, "linearization_level": 2}),
    "symmetry-4": replace(DEFAULT_CONFIG, solver_parameters={**_SOLVER, "symmetry_level": 4}),
    "lb-tree": replace(DEFAULT_CONFIG, portfolio={2: "lb_tree_search,core"}),
    "core-max-lp": replace(
        DEFAULT_CONFIG, portfolio={2: "core,max_lp"}, solver_parameters={**_SOLVER, "num_full_subsolvers": 2}
    ),
    "core-shaving": replace(
        DEFAULT_CONFIG,
        portfolio={2: "core,objective_shaving"},
        solver_parameters={**_SOLVER, "num_full_subsolvers": 2},
    ),
}


@dataclass
class Row:
    size: str
    seed: int
    encoding: str
    relaxed_s: float
    build_s: float
    model: str
    first_plan_s: float | None
    optimal_s: float | None
    satisfied: int | None
    agents: int
    objective: int | None
    bound: float | None
    gap: float | None
    status: str
    workers: int
    team_satisfied: str = ""
    """Team tasks satisfied, "k/n" (empty for worlds without team tasks, "-" without a plan)."""


def problem_for(size: Size, seed: int, team_tasks: bool = False, sites: int = 0) -> Problem:
    """The size's world; with ``team_tasks``, bench/team_tasks.py's two team tasks added; with ``sites``,
    that many of the size's worlds side by side that no agent can travel between (``sites_problem``)."""
    if sites:
        return load_problem(sites_problem(sites, size.agents, size.grid, size.horizon, seed))
    make = team_tasks_problem if team_tasks else team_problem
    return load_problem(make(size.agents, size.grid, size.horizon, seed))


def solve_row(
    size: Size,
    seed: int,
    encoding: str,
    workers: int | None = None,
    team_tasks: bool = False,
    sites: int = 0,
) -> Row:
    problem = problem_for(size, seed, team_tasks, sites)
    workers = workers_for(problem) if workers is None else workers
    params = SolveParams(
        time_limit_s=size.time_limit_s,
        random_seed=0,
        num_workers=workers,
        collaboration=True,
        M=problem.options.M,
    )
    stats = SearchStats()
    first: list[float] = []
    started = time.perf_counter()

    def on_progress(progress: Progress) -> None:
        if not first:
            first.append(time.perf_counter() - started)

    raw = solve_with_config(problem, params, ENCODINGS[encoding], on_progress, None, stats)
    wall = time.perf_counter() - started
    satisfied = None
    team_satisfied = "-"
    scored = rescored(problem, raw, f"{size}, seed {seed}, {encoding}")
    if scored is not None:
        satisfied = sum(a.satisfied for a in scored.agents)
        team_satisfied = f"{sum(t.satisfied for t in scored.team_tasks)}/{len(scored.team_tasks)}"
        if not first:
            first.append(wall)
    gap = None
    if raw.objective is not None and raw.bound is not None:
        gap = max(0.0, (raw.bound - raw.objective) / max(1.0, abs(raw.objective)))
    return Row(
        size=f"{size.agents} agents {size.grid}x{size.grid} T={size.horizon}"
        + ("" if SIZES.get(size.agents) == size else f" {size.time_limit_s:g} s")
        + (" +2 team tasks" if team_tasks else "")
        + (f" x {sites} sites" if sites else ""),
        seed=seed,
        encoding=encoding,
        relaxed_s=round(stats.relaxed_s, 3),
        build_s=round(stats.build_s, 3),
        model=stats.model.split(", {")[0],
        first_plan_s=round(first[0], 3) if first else None,
        optimal_s=round(wall, 3) if raw.status == "optimal" else None,
        satisfied=satisfied,
        agents=size.agents * max(1, sites),
        objective=raw.objective,
        bound=raw.bound,
        gap=None if gap is None else round(gap, 4),
        status=raw.status,
        workers=workers,
        team_satisfied=team_satisfied if problem.team_tasks else "",
    )


def build_row(agents: int, seed: int, encoding: str) -> dict[str, Any]:
    problem = load_problem(team_problem(agents, 30, 30, seed))
    params = SolveParams(time_limit_s=600, random_seed=0, num_workers=1, collaboration=True, M=50)
    started, cpu = time.perf_counter(), time.process_time()
    builder, _ = _build(problem, params, ENCODINGS[encoding])
    return {
        "agents": agents,
        "seed": seed,
        "encoding": encoding,
        "build_s": round(time.perf_counter() - started, 3),
        # CPU time of this process: what the build costs, less what other work on the machine takes from it.
        "build_cpu_s": round(time.process_time() - cpu, 3),
        "model": builder.stats().split(", {")[0],
    }


def _fmt(value: float | None, unit: str = "") -> str:
    return "-" if value is None else f"{value:g}{unit}"


def solve_table(rows: list[Row]) -> str:
    lines = [
        "| size | seed | encoding | workers | relaxed | build | model | first plan | proven | satisfied "
        "| objective / bound | gap |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.size} | {r.seed} | {r.encoding} | {r.workers} | {r.relaxed_s:.2f} s | {r.build_s:.2f} s "
            f"| {r.model} | {_fmt(r.first_plan_s, ' s')} | {_fmt(r.optimal_s, ' s')} "
            f"| {_fmt(r.satisfied)}/{r.agents}{f', team {r.team_satisfied}' if r.team_satisfied else ''} "
            f"| {_fmt(r.objective)} / {_fmt(r.bound)} "
            f"| {'-' if r.gap is None else f'{100 * r.gap:.1f}%'} |"
        )
    return "\n".join(lines)


def summary_table(rows: list[Row]) -> str:
    lines = [
        "| size | encoding | workers | proven | median time to proven | median build | median gap |",
        "|---|---|---|---|---|---|---|",
    ]
    keys = sorted({(r.agents, r.size, r.encoding, r.workers) for r in rows})
    for _, size, encoding, workers in keys:
        mine = [r for r in rows if (r.size, r.encoding, r.workers) == (size, encoding, workers)]
        proven = [r.optimal_s for r in mine if r.optimal_s is not None]
        gaps = [r.gap for r in mine if r.gap is not None]
        median_proven = f"{statistics.median(proven):.2f} s" if len(proven) * 2 > len(mine) else "-"
        median_gap = f"{100 * statistics.median(gaps):.1f}%" if gaps else "-"
        lines.append(
            f"| {size} | {encoding} | {workers} | {len(proven)}/{len(mine)} | {median_proven} "
            f"| {statistics.median(r.build_s for r in mine):.2f} s | {median_gap} |"
        )
    return "\n".join(lines)


def build_table(rows: list[dict[str, Any]]) -> str:
    lines = ["| agents | encoding | build (wall) | build (CPU) | model |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['agents']} | {r['encoding']} | {r['build_s']:.2f} s | {r['build_cpu_s']:.2f} s "
            f"| {r['model']} |"
        )
    return "\n".join(lines)


def _split(setting: str) -> tuple[str, int | None]:
    """``NAME`` or ``NAME:WORKERS`` -> (name, workers or None for the size's default)."""
    name, _, workers = setting.partition(":")
    return name, int(workers) if workers else None


def _setting(text: str) -> str:
    """argparse type of one ``--encodings`` entry: a known name, optionally ``:WORKERS`` (a positive int)."""
    name, _, workers = text.partition(":")
    if name not in ENCODINGS:
        raise argparse.ArgumentTypeError(f"unknown setting {name!r}; known: {', '.join(ENCODINGS)}")
    if workers and (not workers.isdigit() or int(workers) < 1):
        raise argparse.ArgumentTypeError(f"workers in {text!r} must be a positive integer")
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sizes", nargs="*", type=int, default=list(SIZES), help="team sizes to solve")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per size")
    parser.add_argument("--first-seed", type=int, default=0, help="the first seed (then the next ones)")
    parser.add_argument(
        "--encodings",
        nargs="*",
        type=_setting,
        default=["default", "pairwise"],
        help=f"settings to compare, each NAME or NAME:WORKERS (names: {', '.join(ENCODINGS)})",
    )
    parser.add_argument("--pairwise-max", type=int, default=20, help="largest team the pairwise one solves")
    parser.add_argument("--build-agents", nargs="*", type=int, default=[5, 10, 20, 30, 40, 50])
    parser.add_argument("--pairwise-build-max", type=int, default=20)
    parser.add_argument("--no-solve", action="store_true", help="only the build table")
    parser.add_argument(
        "--workers", nargs="*", type=int, default=None, help="CP-SAT workers to compare (default: by size)"
    )
    parser.add_argument("--tag", default="", help="suffix of the result files")
    parser.add_argument(
        "--time-limit", type=float, default=None, help="seconds for every size (default: each size's own)"
    )
    parser.add_argument(
        "--horizon", type=int, default=None, help="the horizon of every size (default: each size's own)"
    )
    parser.add_argument(
        "--team-tasks",
        action="store_true",
        help="add bench/team_tasks.py's two team tasks to every world (soft, weight M)",
    )
    parser.add_argument(
        "--sites",
        type=int,
        default=0,
        help="solve that many worlds of each size side by side, apart (planner.instances.sites_problem)",
    )
    args = parser.parse_args(argv)
    if args.horizon is not None and args.horizon < 1:
        parser.error(f"--horizon must be at least 1, not {args.horizon}")
    unknown = [s for s in args.sizes if s not in SIZES]
    if unknown:
        parser.error(f"unknown sizes {unknown}; known: {list(SIZES)}")

    rows: list[Row] = []
    if not args.no_solve:
        for n in args.sizes:
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                for setting in args.encodings:
                    encoding, fixed_workers = _split(setting)
                    if encoding == "pairwise" and n > args.pairwise_max:
                        continue
                    size = (
                        SIZES[n]
                        if args.time_limit is None
                        else replace(SIZES[n], time_limit_s=args.time_limit)
                    )
                    if args.horizon is not None:
                        size = replace(size, horizon=args.horizon)
                    for workers in [fixed_workers] if fixed_workers else args.workers or [None]:
                        row = solve_row(size, seed, encoding, workers, args.team_tasks, args.sites)
                        rows.append(row)
                        print(solve_table([row]).splitlines()[-1], flush=True)
    builds: list[dict[str, Any]] = []
    for n in args.build_agents:
        for encoding in dict.fromkeys(_split(setting)[0] for setting in args.encodings):
            if encoding == "pairwise" and n > args.pairwise_build_max:
                continue
            builds.append(build_row(n, 0, encoding))
            print(builds[-1], flush=True)

    markdown = "\n\n".join(
        part
        for part in (
            "# Team scale (bench/team_scale.py)",
            "## Summary" if rows else "",
            summary_table(rows) if rows else "",
            "## Every run" if rows else "",
            solve_table(rows) if rows else "",
            "## Model build on 30x30, T = 30",
            build_table(builds),
        )
        if part
    )
    payload = {
        "machine": machine(),
        "solve": [r.__dict__ for r in rows],
        "build": builds,
    }
    write(f"team_scale{args.tag}", payload, markdown)
    print(markdown)


if __name__ == "__main__":
    main()
