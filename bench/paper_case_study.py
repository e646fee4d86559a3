"""The paper's case study (its Section VI): the four fixture cases, `cpsat` beside the paper's MIP.

`cpsat` runs 30 times per case (seeds 0..29), as the paper's 30 trials; the `paper` encoding runs fewer
times under a time limit and reports time to optimality or the gap at the limit. The paper's own figures
(Gurobi, 12 threads) are printed beside ours. Usage::

    python -m bench.paper_case_study [--runs 30] [--paper-runs 1] [--paper-limit 120]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from bench.common import machine, spread, write
from planner.problem import load_problem
from planner.solve import solve

FIXTURES = Path(__file__).resolve().parents[1] / "tests" / "fixtures"
CASES = [
    ("case_study_3_agents_cat.json", 46.67, 5.43),
    ("case_study_3_agents_nocat.json", 14.67, 0.41),
    ("case_study_5_agents_cat.json", 46.80, 67.81),
    ("case_study_5_agents_nocat.json", 8.20, None),
]


def run_case(name: str, encoding: str, runs: int, limit: float) -> dict[str, Any]:
    data = json.loads((FIXTURES / name).read_text())
    problem = load_problem(data)
    times, statuses, objectives, gaps = [], [], [], []
    for seed in range(runs):
        timed = problem.with_options(encoding=encoding, random_seed=seed, time_limit_s=limit)
        start = time.perf_counter()
        plan = solve(timed)
        times.append(time.perf_counter() - start)
        statuses.append(str(plan.status))  # its value ("optimal"), not the enum's repr in the tables
        objectives.append(plan.objective)
        gaps.append(plan.gap)
    n_agents = len(problem.agents)
    best = max(o for o in objectives if o is not None) if any(o is not None for o in objectives) else None
    return {
        "case": name,
        "encoding": encoding,
        "time": spread(times),
        "statuses": {s: statuses.count(s) for s in sorted(set(statuses))},
        "objective": best,
        "average_performance": None if best is None else round(best / n_agents, 2),
        "worst_gap": max((g for g in gaps if g is not None), default=None),
        "time_limit_s": limit,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=int, default=30, help="cpsat runs per case")
    parser.add_argument("--paper-runs", type=int, default=1, help="paper-encoding runs per case")
    parser.add_argument("--paper-limit", type=float, default=120.0, help="paper-encoding time limit (s)")
    parser.add_argument("--skip-paper", action="store_true")
    parser.add_argument(
        "--cases",
        nargs="+",
        metavar="FILE",
        choices=[name for name, _, _ in CASES],
        help="only these fixture files",
    )
    parser.add_argument("--tag", default="", help="suffix of the results file name")
    args = parser.parse_args()
    rows: list[tuple[str, float, float | None, dict[str, Any], dict[str, Any] | None]] = []
    for name, paper_perf, paper_time in CASES:
        if args.cases and name not in args.cases:
            continue
        cp = run_case(name, "cpsat", args.runs, 60.0)
        rows.append((name, paper_perf, paper_time, cp, None))
        print(f"{name}: cpsat median {cp['time']['median']:.3f} s {cp['statuses']}", flush=True)
    if not args.skip_paper:
        for i, (name, paper_perf, paper_time, cp, _) in enumerate(rows):
            paper = run_case(name, "paper", args.paper_runs, args.paper_limit)
            rows[i] = (name, paper_perf, paper_time, cp, paper)
            print(f"{name}: paper median {paper['time']['median']:.2f} s {paper['statuses']}", flush=True)
    lines = [
        "| case | avg performance (ours / paper) | cpsat median [q1, q3] s | cpsat statuses | "
        "paper MIP (SCIP) s | paper MIP status, gap | MIP / cpsat | paper's Gurobi s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, paper_perf, paper_time, cp, mip in rows:
        t = cp["time"]
        mip_time = "-" if mip is None else f"{mip['time']['median']:.2f}"
        mip_status = "-" if mip is None else f"{mip['statuses']}, gap {mip['worst_gap']:.3f}"
        ratio = "-" if mip is None else f"{mip['time']['median'] / t['median']:.0f}x"
        if mip is not None and mip["statuses"].get("optimal", 0) < mip["time"]["n"]:
            ratio = ">= " + ratio + " (MIP not proven)"
        lines.append(
            f"| {name} | {cp['average_performance']} / {paper_perf} | {t['median']:.3f} [{t['q1']:.3f}, "
            f"{t['q3']:.3f}] | {cp['statuses']} | {mip_time} | {mip_status} | {ratio} | "
            f"{'-' if paper_time is None else paper_time} |"
        )
    table = "\n".join(lines)
    print(table)
    name = "paper_case_study" + (f"_{args.tag}" if args.tag else "")
    write(name, {"machine": machine(), "rows": [r[3:] for r in rows]}, table)


if __name__ == "__main__":
    main()
