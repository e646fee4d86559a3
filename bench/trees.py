"""Two checkouts side by side: this tree's team-scale build (and the case study) against another tree's.

Why: a change of the model builder is judged by its ratio to the code before it, measured in the same run so
that the machine's load (which moves absolute times by 2x on these shared machines) hits both alike. The
other tree is any checkout of this project, e.g. ``git worktree add /tmp/base HEAD`` made before the change.
Each measurement runs in a fresh process of its tree (no shared caches), the trees alternating pair by pair.

Run::

    git worktree add /tmp/base HEAD            # before the change
    .venv/bin/python -m bench.trees --base /tmp/base --agents --steps 30 50 --pairs 5
    .venv/bin/python -m bench.trees --base /tmp/base --agents --same-models 40
    .venv/bin/python -m bench.trees --base /tmp/base --agents 20 --pairs 5
    .venv/bin/python -m bench.trees --base /tmp/base --agents 5 10 20 --pairs 3 --case-study-runs 10
    .venv/bin/python -m bench.trees --base /tmp/base --agents --solve 6 10 --seeds 5
    .venv/bin/python -m bench.trees --base /tmp/base --agents --search 30 50 --seeds 6 --step-budget 45
    .venv/bin/python -m bench.trees --base /tmp/base --agents --sequence 5 10 20 30 50 --pairs 3

Reported per team size: build CPU and wall time of each tree (median over the pairs), the model's size, and
the ratio this/base of the medians; with ``--case-study-runs N``, each tree's median wall time over N solves
of the paper's 3- and 5-agent case studies per pair; with ``--solve SIZES``, each tree solves
``bench/team_scale.py``'s worlds of those team sizes (its default setting and time limits), seed by seed, the
trees alternating; with ``--sequence SIZES``, the team models of those sizes (30x30, T=30, seed 0) built one
after the other in one process per tree and pair, as a long-lived worker builds its jobs' models; with
``--steps SIZES``, each tree builds the first ``--step-count`` models of the
neighbourhood search's first pass on those teams' 30x30 worlds with horizon 30 (seed ``--first-seed``), every
other agent staying put, as the search builds them (the steps' CPU and wall time in all, the first step's
model); with ``--search SIZES``, the neighbourhood search alone on those worlds (30x30, T=30), stopped after
``--step-budget`` steps: its plan does not depend on the machine's speed, as a time limit's does (each step is
capped in deterministic time), so two searches are compared step for step; with ``--same-models N``, whether
both trees build the same CP-SAT models (a hash of each model's text) for the team worlds of 6, 10 and 20
agents, 10 with team tasks, the case studies, N random small problems and the 50-agent world's first four
neighbourhood steps: a change meant only to build faster must leave them all alike. Results go to
``bench/results/trees{tag}.{json,md}``."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

from bench.common import machine, write

HERE = Path(__file__).resolve().parent.parent

BUILD = """
import json
from bench.team_scale import build_row
print(json.dumps(build_row({agents}, 0, "default")))
"""

SEQUENCE = """
import json
from bench.team_scale import build_row
print(json.dumps([build_row(agents, 0, "default") for agents in {sizes}]))
"""
"""The team models of several sizes built one after the other in one process, as a long-lived worker builds
its jobs' models: what a model left behind by the one before costs (``--sequence``)."""

CASE_STUDY = """
import json, time
from pathlib import Path
from planner.problem import load_problem
from planner.solve import solve
times = {{}}
for name in ("case_study_3_agents.json", "case_study_5_agents.json"):
    problem = load_problem(json.loads(Path("examples", name).read_text()))
    runs = []
    for _ in range({runs}):
        started = time.perf_counter()
        plan = solve(problem, problem.options)
        runs.append(time.perf_counter() - started)
        assert plan.status == "optimal", plan.status
    times[name] = runs
print(json.dumps(times))
"""

ENCODING = """
from planner.encodings import cpsat
try:  # the encoding in modules (since 2026-12-24)
    from planner.encodings import cpsat_model, cpsat_neighbourhoods
except ImportError:  # a tree from before: all of it in planner/encodings/cpsat.py
    cpsat_model = cpsat_neighbourhoods = cpsat
"""
"""The modules the snippets below take the encoding's private names from, in either layout of a tree
(prepended to each script that uses them)."""

FIRST_STEPS = """
import dataclasses
from planner.encodings.cpsat import DEFAULT_CONFIG, AgentFacts
# The step models' setting, as _improve_by_neighbourhoods sets it (written out: the base tree may be
# older than any helper that would give it).
STEP_CONFIG = dataclasses.replace(DEFAULT_CONFIG, all_satisfied_first=False, freeze_idle=False, hint=True)
def first_steps(problem, params, count):
    # The first ``count`` neighbourhoods of the search's first pass from everyone staying put, and a function
    # that builds one's model as the search does (the others' paths given, the group hinted).
    n = len(problem.agents)
    start = cpsat_model._problem_start(problem, params)
    reach = cpsat_neighbourhoods._start_distances(problem)
    helpers = cpsat_neighbourhoods._helpers_by_distance(problem, params, reach)
    size = DEFAULT_CONFIG.neighbourhood_size
    groups = cpsat_neighbourhoods._neighbourhoods(problem, helpers, [False] * n, size)[:count]
    def build(group):
        fixed = {i: start[i] for i in range(n) if i not in group}
        hint = {j: start[j] for j in group}
        builder = cpsat_model._Builder(problem, params, STEP_CONFIG, facts=AgentFacts(hint=hint), fixed=fixed)
        builder.build()
        return builder
    return groups, build
"""

STEPS = """
import json, time
from planner.encodings.base import SolveParams
from planner.instances import team_problem
from planner.problem import load_problem
problem = load_problem(team_problem({agents}, 30, 30, {seed}))
params = SolveParams(time_limit_s=30, random_seed=0, num_workers=2, collaboration=True, M=50)
groups, build = first_steps(problem, params, {steps})
cpu, wall = time.process_time(), time.perf_counter()
sizes = [build(group).stats().split(", {{")[0] for group in groups]
print(json.dumps({{
    "build_cpu_s": time.process_time() - cpu, "build_s": time.perf_counter() - wall, "model": sizes[0],
    "steps": len(groups),
}}))
"""

MODELS = """
import dataclasses, hashlib, json
from pathlib import Path
from planner.encodings.base import SolveParams
from planner.encodings.cpsat import DEFAULT_CONFIG
from planner.instances import random_small_problem, team_problem, team_tasks_problem
from planner.problem import load_problem
def digest(model):
    return hashlib.sha256(str(model.proto).encode()).hexdigest()[:16]
params = SolveParams(time_limit_s=600, random_seed=0, num_workers=1, collaboration=True, M=50)
worlds = {{f"team_problem({{n}}, {{g}}, {{t}}, 0)": team_problem(n, g, t, 0)
          for n, g, t in ((6, 10, 15), (10, 20, 20), (20, 30, 30))}}
worlds["team_tasks_problem(10, 20, 20, 0)"] = team_tasks_problem(10, 20, 20, 0)
for name in ("case_study_3_agents", "case_study_5_agents"):
    worlds[name] = json.loads(Path("planner", "examples", name + ".json").read_text())
worlds.update({{f"random_small_problem({{seed}})": random_small_problem(seed) for seed in range({small})}})
digests = {{}}
for name, data in worlds.items():
    problem = load_problem(data)
    own = dataclasses.replace(params, collaboration=problem.options.collaboration, M=problem.options.M)
    digests[name] = digest(cpsat_model._build(problem, own, DEFAULT_CONFIG)[0].model)
groups, build = first_steps(load_problem(team_problem(50, 30, 30, 1)), params, 4)
for group in groups:
    digests[f"50-agent step {{group}}"] = digest(build(group).model)
print(json.dumps(digests))
"""

SOLVE = """
import dataclasses, json
from bench.team_scale import SIZES, solve_row
print(json.dumps(dataclasses.asdict(solve_row(SIZES[{agents}], {seed}, "default"))))
"""


SEARCH = """
import json, time
from planner.encodings.base import SolveParams
from planner.instances import team_problem
from planner.problem import load_problem
# The search alone, stopped after its {budget}th step model: each step's search is capped in deterministic
# time, so the plan is a function of the code and the world, whatever the machine's speed.
built = [0]
build = cpsat_model._Builder.build
def counted(self):
    if 0 < len(self.frozen) < len(self.problem.agents):  # a step's model: some agents' paths given
        built[0] += 1
        if built[0] > {budget}:
            raise cpsat.BuildInterrupted("step budget spent")
    return build(self)
cpsat_model._Builder.build = counted
problem = load_problem(team_problem({agents}, 30, 30, {seed}))
params = SolveParams(time_limit_s=3600, random_seed=0, num_workers=2, collaboration=True, M=50)
started = time.perf_counter()
best = cpsat_neighbourhoods._improve_by_neighbourhoods(
    problem, params, cpsat.DEFAULT_CONFIG, started + 3600, None, lambda incumbent: None
)
print(json.dumps({{
    "agents": {agents}, "seed": {seed}, "steps": best.steps, "objective": best.objective,
    "satisfied": sum(best.satisfied), "wall_s": round(time.perf_counter() - started, 1),
}}))
"""


def run_in(tree: Path, script: str) -> Any:
    """Run ``script`` with ``tree`` as working directory and import root; its last output line is JSON."""
    command = [sys.executable, "-c", script]
    environment = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(command, cwd=tree, env=environment, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{tree}: the measurement failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def commit_of(tree: Path) -> str:
    """The tree's commit, ``-dirty`` when it has uncommitted changes (``git describe``)."""
    done = subprocess.run(
        ["git", "-C", str(tree), "describe", "--always", "--dirty"], capture_output=True, text=True
    )
    return done.stdout.strip() or "unknown"


def _solved_cell(row: dict[str, Any]) -> str:
    optimal = "-" if row["optimal_s"] is None else f"{row['optimal_s']:.2f} s"
    tasks = "-" if row["satisfied"] is None else f"{row['satisfied']}/{row['agents']}"
    return f"{row['status']}, {optimal}, {row['objective']} / {row['bound']}, {tasks}"


def _build_line(what: str, rows: dict[str, list[dict[str, Any]]]) -> str:
    """One table row: each tree's median CPU and wall time over its measurements, their ratios, the models."""
    cpu = {name: statistics.median(r["build_cpu_s"] for r in rows[name]) for name in rows}
    wall = {name: statistics.median(r["build_s"] for r in rows[name]) for name in rows}
    return (
        f"| {what} | {cpu['this']:.2f} s / {wall['this']:.2f} s | {cpu['base']:.2f} s / "
        f"{wall['base']:.2f} s | {cpu['this'] / cpu['base']:.2f} | {wall['this'] / wall['base']:.2f} | "
        f"{rows['this'][0]['model']}; {rows['base'][0]['model']} |"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--base", type=Path, required=True, help="the other checkout")
    parser.add_argument("--agents", nargs="*", type=int, default=[20], help="team sizes to build")
    parser.add_argument("--pairs", type=int, default=3, help="alternating pairs per measurement")
    parser.add_argument("--case-study-runs", type=int, default=0, help="case-study solves per tree and pair")
    parser.add_argument("--solve", nargs="*", type=int, default=[], help="team sizes to solve (team_scale)")
    parser.add_argument(
        "--sequence", nargs="*", type=int, default=[], help="team sizes built one after another, one process"
    )
    parser.add_argument("--steps", nargs="*", type=int, default=[], help="team sizes of the step builds")
    parser.add_argument("--step-count", type=int, default=12, help="step models per measurement")
    parser.add_argument("--same-models", type=int, default=None, help="compare models (N small ones)")
    parser.add_argument("--search", nargs="*", type=int, default=[], help="team sizes of the search alone")
    parser.add_argument("--step-budget", type=int, default=45, help="steps of the search alone")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per solved size")
    parser.add_argument("--first-seed", type=int, default=0, help="the first seed (then the next ones)")
    parser.add_argument("--tag", default="", help="suffix of the result files")
    args = parser.parse_args(argv)
    base = args.base.resolve()
    if not (base / "planner" / "encodings" / "cpsat.py").is_file():
        parser.error(f"{base} is not a checkout of this project")
    trees = {"this": HERE, "base": base}
    commits = {name: commit_of(tree) for name, tree in trees.items()}
    builds: dict[int, dict[str, list[dict[str, Any]]]] = {}
    for agents in args.agents:
        builds[agents] = {"this": [], "base": []}
        for _ in range(args.pairs):
            for name, tree in trees.items():
                builds[agents][name].append(run_in(tree, BUILD.format(agents=agents)))
    sequence: dict[int, dict[str, list[dict[str, Any]]]] = {}
    for agents in args.sequence:
        sequence[agents] = {"this": [], "base": []}
    if args.sequence:
        script = SEQUENCE.format(sizes=list(args.sequence))
        for _ in range(args.pairs):
            for name, tree in trees.items():
                for row in run_in(tree, script):
                    sequence[row["agents"]][name].append(row)
    steps: dict[int, dict[str, list[dict[str, Any]]]] = {}
    for agents in args.steps:
        steps[agents] = {"this": [], "base": []}
        script = (
            ENCODING + FIRST_STEPS + STEPS.format(agents=agents, seed=args.first_seed, steps=args.step_count)
        )
        for _ in range(args.pairs):
            for name, tree in trees.items():
                steps[agents][name].append(run_in(tree, script))
    models: dict[str, dict[str, str]] = {}
    if args.same_models is not None:
        script = ENCODING + FIRST_STEPS + MODELS.format(small=args.same_models)
        models = {name: run_in(tree, script) for name, tree in trees.items()}
    solves: dict[str, dict[str, list[float]]] = {"this": {}, "base": {}}
    if args.case_study_runs:
        for _ in range(args.pairs):
            for name, tree in trees.items():
                for case, runs in run_in(tree, CASE_STUDY.format(runs=args.case_study_runs)).items():
                    solves[name].setdefault(case, []).extend(runs)

    solved: dict[int, dict[str, list[dict[str, Any]]]] = {}
    for agents in args.solve:
        solved[agents] = {"this": [], "base": []}
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            for name, tree in trees.items():
                solved[agents][name].append(run_in(tree, SOLVE.format(agents=agents, seed=seed)))

    searched: dict[int, dict[str, list[dict[str, Any]]]] = {}
    for agents in args.search:
        searched[agents] = {"this": [], "base": []}
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            for name, tree in trees.items():
                script = ENCODING + SEARCH.format(agents=agents, seed=seed, budget=args.step_budget)
                searched[agents][name].append(run_in(tree, script))

    lines = [
        "# This tree against a base tree (bench/trees.py)",
        "",
        f"This tree: {commits['this']}; base: {commits['base']}. Builds and case studies: medians over"
        f" {args.pairs} alternating pairs, each in a fresh process.",
    ]
    if builds:
        lines += [
            "",
            "| agents (30x30, T=30) | this: CPU / wall | base: CPU / wall | CPU ratio | wall ratio "
            "| model (this; base) |",
            "|---|---|---|---|---|---|",
        ]
    for agents, rows in builds.items():
        lines.append(_build_line(str(agents), rows))
    if sequence:
        sizes = ", ".join(str(n) for n in args.sequence)
        lines += [
            "",
            f"| built one after the other in one process ({sizes} agents, 30x30, T=30) | this: CPU / wall "
            "| base: CPU / wall | CPU ratio | wall ratio | model (this; base) |",
            "|---|---|---|---|---|---|",
        ]
    for agents, rows in sequence.items():
        lines.append(_build_line(f"{agents} agents", rows))
    if steps:
        lines += [
            "",
            f"| neighbourhood steps (first {args.step_count} of the first pass, seed {args.first_seed}) "
            "| this: CPU / wall | base: CPU / wall | CPU ratio | wall ratio "
            "| first step's model (this; base) |",
            "|---|---|---|---|---|---|",
        ]
    for agents, rows in steps.items():
        lines.append(_build_line(f"{agents} agents, 30x30, T=30", rows))
    if models:
        differ = [name for name, digest in models["this"].items() if models["base"].get(name) != digest]
        lines += [
            "",
            f"Models compared: {len(models['this'])}; the same in both trees:"
            f" {len(models['this']) - len(differ)}"
            + (f"; different: {', '.join(differ)}." if differ else "."),
        ]
    if args.case_study_runs:
        lines += ["", "| case study | this: median s | base: median s | ratio |", "|---|---|---|---|"]
        for case in solves["this"]:
            mine, theirs = (statistics.median(solves[name][case]) for name in ("this", "base"))
            lines.append(f"| {case} | {mine:.3f} | {theirs:.3f} | {mine / theirs:.2f} |")
    if solved:
        lines += [
            "",
            "| team | seed | this: status, time to optimum, objective / bound, tasks | base: the same |",
            "|---|---|---|---|",
        ]
        for by_tree in solved.values():
            for this, other in zip(by_tree["this"], by_tree["base"], strict=True):
                cells = [_solved_cell(r) for r in (this, other)]
                lines.append(f"| {this['size']} | {this['seed']} | {cells[0]} | {cells[1]} |")
    if searched:
        lines += [
            "",
            f"| team (30x30, T=30) | seed | this: objective, tasks ({args.step_budget} steps, wall s) "
            "| base: the same |",
            "|---|---|---|---|",
        ]
        for agents, by_tree in searched.items():
            for this, other in zip(by_tree["this"], by_tree["base"], strict=True):
                cells = [
                    f"{r['objective']}, {r['satisfied']}/{agents} ({r['wall_s']} s)" for r in (this, other)
                ]
                lines.append(f"| {agents} agents | {this['seed']} | {cells[0]} | {cells[1]} |")
    payload = {
        "machine": machine(),
        "base": str(base),
        "commits": commits,
        "builds": builds,
        "steps": steps,
        "models": models,
        "case_study": solves,
        "solves": solved,
        "searches": searched,
        "sequence": sequence,
    }
    write(f"trees{args.tag}", payload, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
