"""Replanning (docs/design.md §9): a warm-started replan beside a cold one, in one run.

Why: issue 14 asks that a replan return a plan at once and a proven one soon, because it starts from the
last plan. For each world the parent plan is solved first; then at k = T/3 and k = 2T/3 one of two events
happens (seeded): a **delay** (a random agent that had moved by k stalls at its last node since that move)
or a **departure** (a random agent leaves at k). Each replan problem (:func:`planner.replan.replan_problem`)
is then solved four ways, back to back so that the machine's load hits them alike:

- warm and cold with a 1 s limit: the issue's goal "a 10-agent replan returns a plan within 1 s with gap at
  most 1%" (objective and gap at the end of the 1 s);
- warm and cold with ``--limit``: time to the first plan (first progress report, build included) and to the
  proven optimum ("-" if not proven), objective and gap. Ratios are cold / warm.

Worlds: the paper's case study (3 and 5 agents, 5x5, T = 10) and :func:`planner.instances.team_problem`
teams of 10 (20x20, T = 20) and 20 agents (30x30, T = 30), the sizes of ``bench/team_scale.py``.

Run::

    .venv/bin/python -m bench.replan                          # everything (about 10 minutes)
    .venv/bin/python -m bench.replan --worlds case3 team10 --limit 10

Every plan is re-scored by the reference evaluator (``planner.solve`` does; a mismatch raises). Results go
to ``bench/results/replan.{json,md}`` with the machine, command and date.
"""

from __future__ import annotations

import argparse
import json
import random
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from bench.common import machine, write
from planner.encodings.base import Progress
from planner.instances import team_problem
from planner.plan import Plan
from planner.problem import load_problem
from planner.replan import Observation, replan_problem
from planner.solve import solve

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _example(name: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((EXAMPLES / name).read_text())
    return data


WORLDS = {
    "case3": lambda: _example("case_study_3_agents.json"),
    "case5": lambda: _example("case_study_5_agents.json"),
    "team10": lambda: team_problem(10, 20, 20, 1),
    "team20": lambda: team_problem(20, 30, 30, 1),
}


@dataclass
class Run:
    world: str
    k: int
    event: str
    mode: str
    """``warm`` or ``cold``, with the limit: ``warm 1s``, ``cold 20s``."""
    first_plan_s: float | None
    optimal_s: float | None
    objective: int | None
    bound: float | None
    gap: float | None
    status: str


def timed_solve(
    data: dict[str, Any], limit: float, warm: dict[str, list[str]] | None
) -> tuple[Plan, float | None]:
    """The plan, and the time of its first progress report (the warm start itself when nothing came)."""
    problem = load_problem(data)
    first: list[float] = []
    started = time.perf_counter()

    def on_progress(progress: Progress) -> None:
        if not first:
            first.append(time.perf_counter() - started)

    plan = solve(problem, problem.options.model_copy(update={"time_limit_s": limit}), on_progress, None, warm)
    if not first and plan.objective is not None:
        first.append(plan.solve_seconds)
    return plan, (round(first[0], 3) if first else None)


def event_observation(parent: Plan, k: int, event: str, rng: random.Random) -> Observation:
    """The observation at k: one agent delayed (stalled since its last move up to k) or departed."""
    paths = {a.id: a.trajectory for a in parent.agents}
    if event == "departure":
        return Observation(time=k, departed=[rng.choice(sorted(paths))])
    moved = {
        agent: max(t for t in range(1, k + 1) if path[t] != path[t - 1])
        for agent, path in paths.items()
        if any(path[t] != path[t - 1] for t in range(1, k + 1))
    }
    if not moved:
        return Observation(time=k)  # nobody had moved yet: nothing to delay
    agent = rng.choice(sorted(moved))
    t = moved[agent]
    return Observation(time=k, history={agent: [*paths[agent][:t], *[paths[agent][t - 1]] * (k - t + 1)]})


def run_world(name: str, limit: float, parent_limit: float, seed: int) -> list[Run]:
    data = WORLDS[name]()
    parent, _ = timed_solve(data, parent_limit, None)
    if parent.objective is None:
        raise SystemExit(f"{name}: the parent solve found no plan in {parent_limit} s")
    horizon = parent.horizon
    rng = random.Random(seed)
    runs = [
        Run(
            name,
            0,
            "parent",
            f"cold {parent_limit:g}s",
            None,
            _proven(parent),
            parent.objective,
            parent.bound,
            parent.gap,
            str(parent.status),
        )
    ]
    for k in (horizon // 3, 2 * horizon // 3):
        for event in ("delay", "departure"):
            observation = event_observation(parent, k, event, rng)
            spec = replan_problem(data, parent, observation)
            label = event + _who(observation)
            for mode_limit in (1.0, limit):
                for mode, warm in (("warm", spec.warm_start), ("cold", None)):
                    plan, first = timed_solve(spec.problem, mode_limit, warm)
                    runs.append(
                        Run(
                            name,
                            k,
                            label,
                            f"{mode} {mode_limit:g}s",
                            first,
                            _proven(plan),
                            plan.objective,
                            plan.bound,
                            None if plan.gap is None else round(plan.gap, 4),
                            str(plan.status),
                        )
                    )
    return runs


def _proven(plan: Plan) -> float | None:
    return plan.solve_seconds if str(plan.status) == "optimal" else None


def _who(observation: Observation) -> str:
    named = observation.departed or sorted(observation.history or {})
    return f" ({', '.join(named)})" if named else " (none moved)"


def _fmt(value: float | None, unit: str = "") -> str:
    return "-" if value is None else f"{value:g}{unit}"


def _ratio(cold: float | None, warm: float | None) -> str:
    if cold is None or warm is None:
        return "-"
    return f"{cold / max(warm, 1e-3):.1f}x"


def table(runs: list[Run], limit: float) -> str:
    lines = [
        "| world | k | event | warm 1 s: objective, gap | cold 1 s: objective, gap "
        f"| first plan warm / cold (ratio) | proven warm / cold (ratio), limit {limit:g} s "
        f"| objective warm / cold at {limit:g} s | gap warm / cold |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    by = {(r.world, r.k, r.event, r.mode): r for r in runs}
    for r in runs:
        if r.event == "parent":
            lines.append(
                f"| {r.world} | parent | solved cold, {r.mode} | | | | {_fmt(r.optimal_s, ' s')} "
                f"| {_fmt(r.objective)} (bound {_fmt(r.bound)}) | {_gap(r.gap)} |"
            )
            continue
        if r.mode != "warm 1s":
            continue
        key = (r.world, r.k, r.event)
        cold1, warm, cold = (
            by[(*key, "cold 1s")],
            by[(*key, f"warm {limit:g}s")],
            by[(*key, f"cold {limit:g}s")],
        )
        lines.append(
            f"| {r.world} | {r.k} | {r.event} | {_fmt(r.objective)}, {_gap(r.gap)} "
            f"| {_fmt(cold1.objective)}, {_gap(cold1.gap)} "
            f"| {_fmt(warm.first_plan_s, ' s')} / {_fmt(cold.first_plan_s, ' s')} "
            f"({_ratio(cold.first_plan_s, warm.first_plan_s)}) "
            f"| {_fmt(warm.optimal_s, ' s')} / {_fmt(cold.optimal_s, ' s')} "
            f"({_ratio(cold.optimal_s, warm.optimal_s)}) "
            f"| {_fmt(warm.objective)} / {_fmt(cold.objective)} | {_gap(warm.gap)} / {_gap(cold.gap)} |"
        )
    return "\n".join(lines)


def _gap(gap: float | None) -> str:
    return "-" if gap is None else f"{100 * gap:.1f}%"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--worlds", nargs="+", choices=sorted(WORLDS), default=list(WORLDS))
    parser.add_argument("--limit", type=float, default=20.0, help="time limit of the long solves (s)")
    parser.add_argument("--parent-limit", type=float, default=30.0, help="time limit of the parent solve (s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the events")
    parser.add_argument("--tag", default="", help="suffix of the result files")
    args = parser.parse_args()
    info = machine()
    runs: list[Run] = []
    for world in args.worlds:
        runs.extend(run_world(world, args.limit, args.parent_limit, args.seed))
        print(table(runs, args.limit), flush=True)
    info["load_average_1min_end"] = machine()["load_average_1min"]
    payload = {"machine": info, "limit_s": args.limit, "runs": [asdict(r) for r in runs]}
    write(f"replan{args.tag}", payload, "# Replanning: warm start beside cold\n\n" + table(runs, args.limit))


if __name__ == "__main__":
    main()
