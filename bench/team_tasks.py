"""Team tasks (docs/design.md §10): what they cost, beside the same worlds without them, in one run.

Why: a team task couples agents that an agent's own task leaves apart, and with team or required tasks the
fast encoding turns off the steps whose argument assumes one task per agent (independent groups, idle
freezing, all-satisfied-first; the decoupled bound stays, with the team tasks' weights added). This
measures the price on:

- the README's bridge (``examples/bridge_inspection.json``) and the disaster response with the bridge
  inspection (``examples/disaster_response_inspection.json``);
- random Figure-3-style worlds with two team tasks added (:func:`planner.instances.team_tasks_problem`):
  no wheeled agent on Goal until a carrier has been on Scenic, and at some step two wheeled agents on one
  Goal node (``count(wheels @ Goal) <= 0 U[0,T] count(carry @ Scenic) >= 1``, ``F[0,T] count(wheels @
  Goal) >= 2``).

Each world is solved three ways: ``without`` (its team tasks removed: the paper's objective), ``with`` and
``required`` (the team tasks required). Reported: status, solve time, objective and bound, agents' tasks
and team tasks satisfied, total motion. Each variant is solved once per
``--settings`` entry (``bench/team_scale.py``'s ``ENCODINGS``; ``default`` alone unless given), side by
side, with the parameters :func:`planner.solve.solve` would use; every plan is re-scored by the reference
evaluator (a mismatch raises).

Run::

    .venv/bin/python -m bench.team_tasks                     # about 3 minutes on 2 quiet cores
    .venv/bin/python -m bench.team_tasks --seeds 1 --time-limit 5
    .venv/bin/python -m bench.team_tasks --settings default no-facts --tag _facts

Results go to ``bench/results/team_tasks.{json,md}`` with the machine, command and date.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.common import machine, rescored, write
from bench.team_scale import ENCODINGS
from planner.encodings.cpsat import solve_with_config
from planner.instances import team_tasks_problem
from planner.problem import Problem, load_problem
from planner.solve import resolve_params

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

VARIANTS = ("without", "with", "required")


@dataclass
class Row:
    world: str
    variant: str
    setting: str
    status: str
    seconds: float
    objective: int | None
    bound: float | None
    agents_satisfied: str
    team_satisfied: str
    motion: int | None


def variant(problem: Problem, name: str) -> Problem:
    if name == "without":
        return dataclasses.replace(problem, team_tasks=())
    if name == "required":
        tasks = tuple(dataclasses.replace(t, required=True) for t in problem.team_tasks)
        return dataclasses.replace(problem, team_tasks=tasks)
    return problem


def solved(world: str, name: str, setting: str, problem: Problem) -> Row:
    """Solve ``problem`` with ``setting``'s model choices (``bench/team_scale.py``'s ``ENCODINGS``) and the
    parameters :func:`planner.solve.solve` would use; the plan is re-scored by the reference evaluator (a
    mismatch or a broken required task raises)."""
    params = resolve_params(problem, problem.options)
    started = time.perf_counter()
    raw = solve_with_config(problem, params, ENCODINGS[setting])
    seconds = time.perf_counter() - started
    agents = team = "-"
    motion = None
    bound = raw.bound
    scored = rescored(problem, raw, f"{world}, {name}, {setting}")
    if scored is not None:
        agents = f"{sum(a.satisfied for a in scored.agents)}/{len(scored.agents)}"
        if scored.team_tasks:
            team = f"{sum(t.satisfied for t in scored.team_tasks)}/{len(scored.team_tasks)}"
        motion = sum(a.motion_cost for a in scored.agents)
        if raw.status == "optimal":
            bound = float(scored.objective)
    return Row(world, name, setting, raw.status, seconds, raw.objective, bound, agents, team, motion)


def worlds(seeds: int) -> list[tuple[str, dict[str, Any]]]:
    found = [
        (name, json.loads((EXAMPLES / f"{name}.json").read_text()))
        for name in ("bridge_inspection", "disaster_response_inspection")
    ]
    for n_agents, size, horizon in ((3, 10, 15), (6, 10, 15)):
        for seed in range(seeds):
            found.append(
                (
                    f"{n_agents} agents {size}x{size} T={horizon} seed {seed}",
                    team_tasks_problem(n_agents, size, horizon, seed),
                )
            )
    return found


def _dash(value: object) -> str:
    """A table cell: the value, or "-" where there is none (it printed "None")."""
    return "-" if value is None else str(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=2, help="random worlds per size")
    parser.add_argument("--time-limit", type=float, default=10.0, help="seconds per solve")
    parser.add_argument(
        "--settings",
        nargs="+",
        choices=sorted(ENCODINGS),
        default=["default"],
        help="model settings of bench/team_scale.py to compare, each variant solved once per setting",
    )
    parser.add_argument("--tag", default="", help="suffix of the results file name")
    args = parser.parse_args()
    rows: list[Row] = []
    for world, data in worlds(args.seeds):
        problem = load_problem(data).with_options(time_limit_s=args.time_limit, num_workers=1)
        for name in VARIANTS:
            for setting in args.settings:
                rows.append(solved(world, name, setting, variant(problem, name)))
                print(rows[-1], flush=True)
    header = (
        "| world | variant | setting | status | time | objective / bound | agents | team tasks | motion |\n"
    )
    header += "|---|---|---|---|---|---|---|---|---|\n"
    lines = [
        f"| {r.world} | {r.variant} | {r.setting} | {r.status} | {r.seconds:.2f} s "
        f"| {_dash(r.objective)} / {_dash(r.bound)} | {r.agents_satisfied} | {r.team_satisfied} "
        f"| {r.motion} |"
        for r in rows
    ]
    payload = {
        "machine": machine(),
        "time_limit_s": args.time_limit,
        "settings": args.settings,
        "rows": [dataclasses.asdict(r) for r in rows],
    }
    title = "# Team tasks: with and without, one run\n\n"
    write("team_tasks" + args.tag, payload, title + header + "\n".join(lines))


if __name__ == "__main__":
    main()
