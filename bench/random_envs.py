"""The paper's Figure 3 experiment: random square grids of growing size, CATs on and off.

For each size (5, 10, 20, 30, 50) and trial (20 each) the same random environment (about 60% Water, 1%
each of Upload, Scenic and Goal, at least one of each; see planner.instances.figure3_problem) is solved
with and without collaboration by `cpsat`. Reports mean individual agent performance, the solve-time
distribution and how many solves were proven optimal, as a table and a PNG plot (needs the `bench`
extra for matplotlib). Usage::

    python -m bench.random_envs [--trials 20] [--sizes 5 10 20 30 50] [--time-limit 60] [--tag _DATE]

Without ``--tag`` the run replaces the committed ``results/random_envs.{md,json,png}`` (the figures
bench/README.md shows); a check run gives a tag and keeps them.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

from bench.common import RESULTS, machine, spread, write
from planner.instances import figure3_problem
from planner.problem import load_problem
from planner.solve import solve


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 20, 30, 50])
    parser.add_argument("--time-limit", type=float, default=60.0)
    parser.add_argument("--tag", default="", help="suffix of the result files (none: replace the committed)")
    args = parser.parse_args()
    results: list[dict[str, Any]] = []
    for size in args.sizes:
        for collaboration in (True, False):
            perfs, times, optimal = [], [], 0
            for trial in range(args.trials):
                data = figure3_problem(size, seed=1000 * size + trial, collaboration=collaboration)
                problem = load_problem(data)
                problem = problem.with_options(time_limit_s=args.time_limit)
                start = time.perf_counter()
                plan = solve(problem)
                times.append(time.perf_counter() - start)
                optimal += plan.status == "optimal"
                assert plan.objective is not None, f"no plan for size {size} trial {trial}"
                perfs.append(plan.objective / len(problem.agents))
            row = {
                "size": size,
                "collaboration": collaboration,
                "mean_performance": round(statistics.mean(perfs), 2),
                "time": spread(times),
                "optimal": optimal,
                "trials": args.trials,
            }
            results.append(row)
            print(
                f"{size}x{size} CATs {'on ' if collaboration else 'off'}: mean performance "
                f"{row['mean_performance']:7.2f}, median {row['time']['median']:.3f} s, "
                f"max {row['time']['max']:.3f} s, {optimal}/{args.trials} optimal",
                flush=True,
            )
    lines = [
        "| grid | CATs | mean performance | median s | q3 s | max s | proven optimal |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        t = r["time"]
        lines.append(
            f"| {r['size']}x{r['size']} | {'on' if r['collaboration'] else 'off'} | "
            f"{r['mean_performance']} | "
            f"{t['median']:.3f} | {t['q3']:.3f} | {t['max']:.3f} | "
            f"{r['optimal']}/{r['trials']} |"
        )
    table = "\n".join(lines)
    print(table)
    write(f"random_envs{args.tag}", {"machine": machine(), "rows": results}, table)
    plot(results, f"random_envs{args.tag}.png")


def plot(results: list[dict[str, Any]], name: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed (pip install '.[bench]'): no plot")
        return
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for collaboration, style in ((True, "o-"), (False, "s--")):
        rows = [r for r in results if r["collaboration"] is collaboration]
        sizes = [r["size"] for r in rows]
        label = "with CATs" if collaboration else "without CATs"
        left.plot(sizes, [r["mean_performance"] for r in rows], style, label=label)
        right.plot(sizes, [r["time"]["median"] for r in rows], style, label=label + " (median)")
    left.set(xlabel="grid side", ylabel="mean individual agent performance", title="Performance")
    right.set(xlabel="grid side", ylabel="solve time (s)", title="cpsat solve time", yscale="log")
    left.legend()
    right.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / name, dpi=120)


if __name__ == "__main__":
    main()
