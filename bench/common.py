"""What every benchmark records beside its numbers: the machine, the command and the date."""

from __future__ import annotations

import datetime as dt
import importlib.metadata
import json
import os
import platform
import statistics
import sys
from pathlib import Path
from typing import Any

from planner.encodings.base import RawSolution
from planner.evaluator import Evaluation, evaluate
from planner.problem import Problem

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "command": " ".join([".venv/bin/python -m", f"bench.{Path(sys.argv[0]).stem}", *sys.argv[1:]]),
        "cpu": cpu,
        "cores": len(os.sched_getaffinity(0)),
        "python": platform.python_version(),
        "ortools": importlib.metadata.version("ortools"),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def spread(times: list[float]) -> dict[str, float]:
    """Median, quartiles and extremes of a sample of times (seconds).

    The quartiles are "inclusive" (the sample taken as the whole population): the default "exclusive"
    method extrapolates past the extremes on small samples (2 runs of 1.07 and 1.88 s gave q3 = 2.29 s,
    above the max). The results on file from before this change (2026-12-24) used the exclusive one.
    """
    ordered = sorted(times)
    q = statistics.quantiles(ordered, n=4, method="inclusive") if len(ordered) >= 2 else [ordered[0]] * 3
    return {
        "n": len(ordered),
        "median": statistics.median(ordered),
        "q1": q[0],
        "q3": q[2],
        "min": ordered[0],
        "max": ordered[-1],
    }


def write(name: str, payload: dict[str, Any], markdown: str) -> None:
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(payload, indent=2) + "\n")
    header = "\n".join(f"- {k}: {v}" for k, v in payload["machine"].items())
    (RESULTS / f"{name}.md").write_text(f"{markdown}\n\n{header}\n")


def rescored(problem: Problem, raw: RawSolution, what: str) -> Evaluation | None:
    """The reference evaluator's score of ``raw``'s plan (None without one); raises when it disagrees with the
    encoding's objective or the plan breaks a required task (``what`` names the run in the message)."""
    if raw.trajectories is None:
        return None
    scored = evaluate(problem, problem.named(raw.trajectories))
    if scored.objective != raw.objective or scored.unmet_required:
        raise AssertionError(
            f"{what}: objective {raw.objective}, the evaluator says {scored.objective}"
            f" (required tasks broken: {scored.unmet_required})"
        )
    return scored
