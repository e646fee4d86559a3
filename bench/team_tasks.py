"""Team tasks (docs/design.md §10): what they cost, beside the same worlds without them, in one run.

Why: a team task couples agents that an agent's own task leaves apart, and with team or required tasks the
fast encoding turns off the steps whose argument assumes one task per agent (independent groups, the
decoupled bound, idle freezing, all-satisfied-first). This measures the price on:

- the README's bridge (``examples/bridge_inspection.json``) and the disaster response with the bridge
  inspection (``examples/disaster_response_inspection.json``);
- random Figure-3-style worlds (:func:`planner.instances.team_problem`) with two team tasks added: no
  wheeled agent on Goal until a carrier has been on Scenic, and at some step two wheeled agents on one Goal
  node (``count(wheels @ Goal) <= 0 U[0,T] count(carry @ Scenic) >= 1``, ``F[0,T] count(wheels @ Goal) >=
  2``).

Each world is solved three ways: ``without`` (its team tasks removed: the paper's objective), ``with`` and
``required`` (the team tasks required). Reported: status, solve time, objective and bound, agents' tasks
and team tasks satisfied, total motion. Every plan is re-scored by the reference evaluator inside
:func:`planner.solve.solve` (a mismatch raises).

Run::

    .venv/bin/python -m bench.team_tasks                     # about 3 minutes on 2 quiet cores
    .venv/bin/python -m bench.team_tasks --seeds 1 --time-limit 5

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

from bench.common import machine, write
from planner.instances import team_problem
from planner.plan import Plan
from planner.problem import Problem, load_problem
from planner.solve import solve

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

VARIANTS = ("without", "with", "required")


@dataclass
class Row:
    world: str
    variant: str
    status: str
    seconds: float
    objective: int | None
    bound: float | None
    agents_satisfied: str
    team_satisfied: str
    motion: int | None


def random_world(n_agents: int, size: int, horizon: int, seed: int) -> dict[str, Any]:
    data = team_problem(n_agents, size, horizon, seed)
    data["team_tasks"] = [
        {
            "id": "scenic-first",
            "task": f"count(wheels @ Goal) <= 0 U[0,{horizon}] count(carry @ Scenic) >= 1",
        },
        {"id": "meet-at-goal", "task": f"F[0,{horizon}] count(wheels @ Goal) >= 2"},
    ]
    return data


def variant(problem: Problem, name: str) -> Problem:
    if name == "without":
        return dataclasses.replace(problem, team_tasks=())
    if name == "required":
        tasks = tuple(dataclasses.replace(t, required=True) for t in problem.team_tasks)
        return dataclasses.replace(problem, team_tasks=tasks)
    return problem


def row(world: str, name: str, plan: Plan, seconds: float) -> Row:
    agents = f"{sum(a.satisfied for a in plan.agents)}/{len(plan.agents)}" if plan.agents else "-"
    team = f"{sum(t.satisfied for t in plan.team_tasks)}/{len(plan.team_tasks)}" if plan.team_tasks else "-"
    motion = sum(a.motion_cost for a in plan.agents) if plan.agents else None
    return Row(world, name, plan.status, seconds, plan.objective, plan.bound, agents, team, motion)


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
                    random_world(n_agents, size, horizon, seed),
                )
            )
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=2, help="random worlds per size")
    parser.add_argument("--time-limit", type=float, default=10.0, help="seconds per solve")
    args = parser.parse_args()
    rows: list[Row] = []
    for world, data in worlds(args.seeds):
        problem = load_problem(data).with_options(time_limit_s=args.time_limit, num_workers=1)
        for name in VARIANTS:
            started = time.perf_counter()
            plan = solve(variant(problem, name))
            rows.append(row(world, name, plan, time.perf_counter() - started))
            print(rows[-1], flush=True)
    header = "| world | variant | status | time | objective / bound | agents | team tasks | motion |\n"
    header += "|---|---|---|---|---|---|---|---|\n"
    lines = [
        f"| {r.world} | {r.variant} | {r.status} | {r.seconds:.2f} s | {r.objective} / {r.bound} | "
        f"{r.agents_satisfied} | {r.team_satisfied} | {r.motion} |"
        for r in rows
    ]
    payload = {
        "machine": machine(),
        "time_limit_s": args.time_limit,
        "rows": [dataclasses.asdict(r) for r in rows],
    }
    write("team_tasks", payload, "# Team tasks: with and without, one run\n\n" + header + "\n".join(lines))


if __name__ == "__main__":
    main()
