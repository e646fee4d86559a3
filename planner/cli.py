"""The planner half of the ``catplan`` command line (docs/design.md §7, contract).

``validate``, ``evaluate``, ``solve``, ``replan`` and ``render`` live here; ``service.cli`` adds ``serve``,
``worker``, ``openapi`` and ``db`` and is the console script, so this module stays free of web and database
code.

Exit codes (the same for every command):

    0  success
    1  internal error (a bug: please report it)
    2  bad input (unreadable file, invalid JSON, a problem or plan that fails validation)
    3  no plan within the time limit (``solve`` only)

Errors go to stderr as plain sentences, never as a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from planner.errors import FormulaSyntaxError, PlannerError, ProblemError, SolveError, TrajectoryError
from planner.plan import AgentPlan, Plan, conflict_text, has_plan
from planner.problem import Problem, decode_json, load_problem, unpaired_surrogates

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_NO_PLAN = 3

log = logging.getLogger("catplan")


class InputError(Exception):
    """A file the user named cannot be read or is not the JSON it should be (exit 2)."""


def _read_json(path: str, what: str) -> Any:
    try:
        text = Path(path).read_text(encoding="utf-8") if path != "-" else sys.stdin.read()
    except OSError as exc:
        raise InputError(f"cannot read {what} {path!r}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} {path!r} is not UTF-8 text") from exc
    try:
        data, repeated = decode_json(text)
    except json.JSONDecodeError as exc:
        raise InputError(
            f"{what} {path!r} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from exc
    except RecursionError as exc:  # Python's decoder recurses per nesting level
        raise InputError(
            f"{what} {path!r} is not valid JSON here: its arrays and objects nest too deeply"
        ) from exc
    if "\\u" in text or path == "-":  # an escape (or stdin read with surrogateescape) makes one
        found = unpaired_surrogates(data)
        if found:
            raise InputError(
                f"{what} {path!r} holds an unpaired UTF-16 surrogate escape: "
                + "; ".join(issue.render() for issue in found)
            )
    if repeated:
        raise InputError(f"{what} {path!r} repeats a key: " + "; ".join(issue.render() for issue in repeated))
    return data


def _with_flags(problem: Problem, changes: dict[str, Any], flags: dict[str, str]) -> Problem:
    """``problem.with_options(**changes)``, each bad value reported under its command-line flag."""
    try:
        return problem.with_options(**changes)
    except ProblemError as exc:
        named = [
            f"{flags.get(issue.path.removeprefix('options.'), issue.path)}: {issue.message}"
            for issue in exc.issues
        ]
        raise InputError("; ".join(named)) from exc


def _writable(path: str, what: str) -> None:
    """Refuse an output path that cannot be written before the work that fills it (a solve may be long)."""
    target = Path(path)
    if target.is_dir():
        raise InputError(f"cannot write {what} {path!r}: it is a directory")
    parent = target.parent
    if not parent.is_dir():
        raise InputError(f"cannot write {what} {path!r}: no directory {str(parent)!r}")
    if not os.access(parent, os.W_OK) or (target.exists() and not os.access(target, os.W_OK)):
        raise InputError(f"cannot write {what} {path!r}: permission denied")


def _write_text(path: str, text: str, what: str) -> None:
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot write {what} {path!r}: {exc.strerror or exc}") from exc


def _load_problem_file(path: str) -> Problem:
    data = _read_json(path, "problem")
    if not isinstance(data, dict):
        raise InputError(f"problem {path!r} must be a JSON object")
    return load_problem(data)


def _warn(problem: Problem) -> None:
    for issue in problem.warnings:
        print(f"warning: {issue.render()}", file=sys.stderr)


def _trajectories_from_plan(data: Any, path: str) -> dict[str, list[str]]:
    """Only ``agents[].id`` and ``agents[].trajectory`` of a plan are read (docs/design.md §7)."""
    if not isinstance(data, dict) or not isinstance(data.get("agents"), list):
        raise InputError(f"plan {path!r} must be a JSON object with an 'agents' list")
    status = data.get("status")
    if not data["agents"] and isinstance(status, str) and not has_plan(status):
        # A solve that ended without a plan (`unknown`, `infeasible`): said so, as replan says it, rather
        # than "no trajectory for agent ..." of the problem's first agent.
        raise InputError(f"plan {path!r} has status {status}: it has no trajectories")
    out: dict[str, list[str]] = {}
    for i, agent in enumerate(data["agents"]):
        if not isinstance(agent, dict):
            raise InputError(f"plan {path!r}: agents[{i}] must be an object")
        agent_id, trajectory = agent.get("id"), agent.get("trajectory")
        if not isinstance(agent_id, str):
            raise InputError(f"plan {path!r}: agents[{i}].id must be a string")
        if not isinstance(trajectory, list) or not all(isinstance(n, str) for n in trajectory):
            raise InputError(f"plan {path!r}: agents[{i}].trajectory must be a list of node ids")
        if agent_id in out:
            raise InputError(f"plan {path!r}: agents[{i}].id {agent_id!r} appears twice")
        out[agent_id] = trajectory
    return out


# ---- commands -------------------------------------------------------------------------------------------


def cmd_validate(args: argparse.Namespace) -> int:
    problem = _load_problem_file(args.problem)
    _warn(problem)
    print(
        f"ok: {_many(len(problem.agents), 'agent')}, {_many(len(problem.nodes), 'node')}, "
        f"planning horizon {problem.horizon}"
        + (f", {_many(len(problem.team_tasks), 'team task')}" if problem.team_tasks else "")
        + (f", {_many(len(problem.warnings), 'warning')}" if problem.warnings else "")
    )
    return EXIT_OK


def _many(count: int, noun: str) -> str:
    """``1 agent``, ``2 agents``."""
    return f"{count} {noun}{'' if count == 1 else 's'}"


def cmd_evaluate(args: argparse.Namespace) -> int:
    from planner.evaluator import evaluate

    problem = _load_problem_file(args.problem)
    trajectories = _trajectories_from_plan(_read_json(args.plan, "plan"), args.plan)
    result = evaluate(problem, trajectories)
    payload = {
        "objective": result.objective,
        "horizon": problem.horizon,
        "agents": [agent.model_dump() for agent in result.agents],
        "team_tasks": [task.model_dump() for task in result.team_tasks],
        "unmet_required": result.unmet_required,
    }
    print(json.dumps(payload, indent=2))
    return EXIT_OK


def _live_progress(enabled: bool) -> tuple[Callable[[Any], None] | None, Callable[[], None]]:
    """A rich status line fed by progress reports, when stderr is a terminal; (callback, close)."""
    if not enabled:
        return None, lambda: None
    from rich.console import Console
    from rich.live import Live
    from rich.text import Text

    from planner.solve import progress_line

    live = Live(Text("solving..."), console=Console(stderr=True), refresh_per_second=8, transient=True)
    live.start()
    lock = threading.Lock()

    def update(progress: Any) -> None:
        with lock:
            live.update(Text(progress_line(progress)))

    return update, live.stop


def cmd_solve(args: argparse.Namespace) -> int:
    from planner.solve import solve

    problem = _load_problem_file(args.problem)
    if not args.json:
        _warn(problem)
    if args.svg:
        _writable(args.svg, "picture")
    changes: dict[str, Any] = {}
    if args.encoding:
        changes["encoding"] = args.encoding
    if args.no_collaboration:
        changes["collaboration"] = False
    if args.time_limit is not None:
        changes["time_limit_s"] = args.time_limit
    if args.workers is not None:
        changes["num_workers"] = args.workers
    if changes:
        problem = _with_flags(problem, changes, _SOLVE_FLAGS)
    on_progress, close = _live_progress(not args.json and sys.stderr.isatty())
    try:
        plan = solve(problem, on_progress=on_progress)
    finally:
        close()
    # The plan first: should the picture still fail to be written, the solve's answer is not lost.
    if args.json:
        print(plan.model_dump_json(indent=2))
    else:
        _report(plan)
    if args.svg:
        from planner.render import render_svg

        _write_text(args.svg, render_svg(problem, plan), "picture")
        if not args.json:
            print(f"picture written to {args.svg}")
    return EXIT_NO_PLAN if plan.objective is None else EXIT_OK


_SOLVE_FLAGS = {"time_limit_s": "--time-limit", "num_workers": "--workers", "encoding": "--encoding"}
"""The options ``solve`` sets from its flags, by option name (for the errors of :func:`_with_flags`)."""


def _read_plan(path: str) -> Plan:
    """A plan file as the plan of docs/design.md §5 (every field checked: replan reads its trajectories)."""
    from pydantic import ValidationError

    from planner.problem import issues_from_validation_error

    try:
        return Plan.model_validate(_read_json(path, "plan"))
    except ValidationError as exc:
        issues = issues_from_validation_error(exc, "plan", Plan)
        raise InputError(f"plan {path!r} is not a plan: " + "; ".join(i.render() for i in issues)) from exc


def _read_observation(args: argparse.Namespace) -> Any:
    """The observation at ``--time``: the ``--observed`` file (its ``time``, if any, must agree) plus the
    ``--depart`` ids (docs/design.md §9.3)."""
    from pydantic import ValidationError

    from planner.problem import issues_from_validation_error
    from planner.replan import Observation

    data: Any = {} if args.observed is None else _read_json(args.observed, "observation")
    if not isinstance(data, dict):
        raise InputError(f"observation {args.observed!r} must be a JSON object")
    given = data.setdefault("time", args.time)
    if not isinstance(given, int) or isinstance(given, bool):
        raise InputError(f"observation {args.observed!r}: 'time' must be an integer, not {given!r}")
    if given != args.time:
        raise InputError(f"observation {args.observed!r} is for time {data['time']}, not --time {args.time}")
    if args.depart:
        departed = data.get("departed", [])
        data["departed"] = [*(departed if isinstance(departed, list) else [departed]), *args.depart]
    try:
        return Observation.model_validate(data)
    except ValidationError as exc:
        raise ProblemError(issues_from_validation_error(exc, "observation", Observation)) from exc


def cmd_replan(args: argparse.Namespace) -> int:
    from planner.replan import replan_problem
    from planner.solve import solve

    data = _read_json(args.problem, "problem")
    if not isinstance(data, dict):
        raise InputError(f"problem {args.problem!r} must be a JSON object")
    parent = _read_plan(args.plan)
    if args.problem_out is not None:
        _writable(args.problem_out, "problem")
    spec = replan_problem(data, parent, _read_observation(args))
    problem = load_problem(spec.problem)
    if args.problem_out is not None:  # the problem the new plan solves: what a later replan of it reads
        text = json.dumps(spec.problem, indent=2, ensure_ascii=False) + "\n"
        _write_text(args.problem_out, text, "problem")
    if not args.json:
        for issue in spec.warnings:  # at the paths of what was observed, as the errors are
            print(f"warning: {issue.render()}", file=sys.stderr)
    if args.time_limit is not None:
        problem = _with_flags(problem, {"time_limit_s": args.time_limit}, _SOLVE_FLAGS)
    plan = solve(problem, warm_start=spec.warm_start)
    if args.json:
        print(plan.model_dump_json(indent=2))
    else:
        print(f"replanned at time {args.time} (times 0..{args.time} are the executed history)")
        _report(plan)
    return EXIT_NO_PLAN if plan.objective is None else EXIT_OK


def _report(plan: Plan) -> None:
    """The readable report: a summary line, the agents table and the time-by-agent trajectory table."""
    from rich.console import Console
    from rich.table import Table

    class _PipeConsole(Console):
        def on_broken_pipe(self) -> None:
            """The reader went away (``catplan solve P | head -1``): write the rest nowhere and let the
            command end with its own exit code (rich's default exits 1 at once, an error that is not ours)."""
            self.quiet = True
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())

    console = _PipeConsole(highlight=False)
    if plan.status == "infeasible":
        console.print(f"status infeasible: {conflict_text(plan.conflict)}")
        return
    if plan.objective is None:
        console.print(f"status {plan.status}: no plan within the time limit ({plan.solve_seconds:.2f} s)")
        return
    gap = "" if plan.gap is None else f", gap {100 * plan.gap:.2f}%"
    bound = "unknown" if plan.bound is None else f"{plan.bound:g}"
    console.print(
        f"status {plan.status}, objective {plan.objective}, bound {bound}{gap}, "
        f"horizon {plan.horizon}, {plan.encoding} in {plan.solve_seconds:.3f} s"
        + ("" if plan.collaboration else " (collaboration off)"),
        soft_wrap=True,  # one line, as a script reading it expects (piped, rich wraps at 80 columns)
    )
    agents = Table(title="Agents")
    for column in ("agent", "satisfied", "motion", "performance", "assists"):
        agents.add_column(column)
    for agent in plan.agents:
        assists = "; ".join(f"t={a.time} {a.cat} by {', '.join(a.helpers)}" for a in agent.assists)
        agents.add_row(
            agent.id,
            "yes" if agent.satisfied else "no",
            str(agent.motion_cost),
            str(agent.performance),
            assists,
        )
    console.print(agents)
    if plan.team_tasks:
        team = Table(title="Team tasks")
        for column in ("team task", "satisfied", "score", "witness"):
            team.add_column(column)
        for task in plan.team_tasks:
            witness = "; ".join(
                f"t={w.time} {w.atom} at {w.node} by {', '.join(w.agents)}" for w in task.witness
            )
            team.add_row(task.id, "yes" if task.satisfied else "no", str(task.score), witness)
        console.print(team)
    steps = Table(title="Trajectories")
    steps.add_column("t", justify="right")
    for agent in plan.agents:
        steps.add_column(agent.id)
    for t in range(plan.horizon + 1):
        steps.add_row(str(t), *(agent.trajectory[t] for agent in plan.agents))
    console.print(steps)


def cmd_render(args: argparse.Namespace) -> int:
    from planner.evaluator import evaluate
    from planner.render import render_svg

    _writable(args.output, "picture")
    problem = _load_problem_file(args.problem)
    data = _read_json(args.plan, "plan")
    trajectories = _trajectories_from_plan(data, args.plan)
    scored = evaluate(problem, trajectories)
    status = data.get("status") if data.get("status") in ("optimal", "feasible") else "feasible"
    plan = Plan(
        status=status,
        objective=scored.objective,
        bound=None,
        gap=None,
        horizon=problem.horizon,
        encoding=str(data.get("encoding", "given")),
        solve_seconds=0.0,
        agents=[AgentPlan(trajectory=trajectories[r.id], **r.model_dump()) for r in scored.agents],
        team_tasks=scored.team_tasks,
        collaboration=problem.options.collaboration,
    )
    _write_text(args.output, render_svg(problem, plan), "picture")
    print(f"picture written to {args.output}", file=sys.stderr)
    return EXIT_OK


# ---- parser and entry point ----------------------------------------------------------------------------

EXAMPLES = {
    "validate": "example:\n  catplan validate examples/case_study_3_agents.json",
    "evaluate": "example:\n  catplan solve examples/case_study_3_agents.json --json > plan.json\n"
    "  catplan evaluate examples/case_study_3_agents.json plan.json",
    "solve": "examples:\n  catplan solve examples/case_study_3_agents.json\n"
    "  catplan solve examples/case_study_5_agents.json --json --time-limit 10 > plan.json\n"
    "  catplan solve examples/case_study_3_agents.json --encoding paper --no-collaboration --svg plan.svg",
    "render": "example:\n  catplan render examples/case_study_3_agents.json plan.json -o plan.svg",
    "replan": "examples:\n  catplan solve examples/case_study_3_agents.json --json > plan.json\n"
    "  catplan replan examples/case_study_3_agents.json plan.json --time 3 --depart ground2\n"
    "  catplan replan examples/case_study_3_agents.json plan.json --time 3 --observed seen.json --json\n"
    'seen.json is an observation (docs/design.md §9.3), e.g. {"positions": {"ground1": "2,2"}}',
}


class _Parser(argparse.ArgumentParser):
    """argparse that exits with 2 and a one-line message, as every other bad input does."""

    def error(self, message: str) -> NoReturn:
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"error: {message}\n")


def add_command(subs: Any, name: str, help_text: str, epilog: str | None) -> argparse.ArgumentParser:
    """One sub-command whose --help shows ``help_text`` and, below the options, ``epilog`` (its example)."""
    parser: argparse.ArgumentParser = subs.add_parser(
        name,
        help=help_text,
        description=help_text,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    return parser


def replace_command(subs: Any, name: str, parser: argparse.ArgumentParser, help_text: str) -> None:
    """Make ``parser`` the sub-command ``name`` in place of the one registered, listed with ``help_text``.

    argparse cannot register a name twice: ``choices`` is the sub-command action's name -> parser map, and
    the top-level ``--help`` lists the help of the name's entry in its (private) ``_choices_actions``.
    """
    subs.choices[name] = parser
    (listed,) = [action for action in subs._choices_actions if action.dest == name]
    listed.help = help_text


def _sub(subs: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    return add_command(subs, name, help_text, EXAMPLES.get(name))


def add_replan_options(p: argparse.ArgumentParser, json_help: str) -> None:
    """The observation options of ``replan`` (``--time``, ``--observed``, ``--depart``, ``--time-limit``,
    ``--json``), read by :func:`cmd_replan`; the service's ``replan``, which also takes a job on a server,
    declares them with this too."""
    p.add_argument("--time", type=int, required=True, metavar="K", help="the time of the observation")
    p.add_argument(
        "--observed",
        metavar="FILE",
        help="observation JSON (history, positions, departed, joined, tasks); without it the agents "
        "followed the plan up to K",
    )
    p.add_argument(
        "--depart",
        nargs="+",
        action="extend",
        default=[],
        metavar="ID",
        help="agents that leave the team at K",
    )
    p.add_argument("--time-limit", type=float, metavar="S", help="solver time limit in seconds")
    p.add_argument("--json", action="store_true", help=json_help)
    p.add_argument(
        "--problem-out",
        metavar="FILE",
        help="(local) also write the replanned problem, with the executed history: the problem a later "
        "replan of the new plan reads",
    )


def add_planner_commands(subs: Any) -> None:
    """Register validate, evaluate, solve, replan and render on an argparse sub-parser group."""
    p = _sub(subs, "validate", "Check a problem file; print warnings; exit 2 with every error.")
    p.add_argument("problem", help="problem JSON file (docs/design.md §2), or - for stdin")
    p.set_defaults(func=cmd_validate)

    p = _sub(subs, "evaluate", "Score a plan's trajectories with the reference semantics; prints JSON.")
    p.add_argument("problem", help="problem JSON file")
    p.add_argument("plan", help="plan JSON file (only agents[].id and agents[].trajectory are read)")
    p.set_defaults(func=cmd_evaluate)

    p = _sub(subs, "solve", "Plan the whole team at once and print the plan.")
    p.add_argument("problem", help="problem JSON file")
    p.add_argument(
        "--encoding", choices=["cpsat", "paper"], help="solver encoding (default: the problem's, cpsat)"
    )
    p.add_argument("--no-collaboration", action="store_true", help="judge every CAT by its label alone")
    p.add_argument("--time-limit", type=float, metavar="S", help="solver time limit in seconds")
    p.add_argument("--workers", type=int, metavar="N", help="solver threads")
    p.add_argument("--json", action="store_true", help="print only the plan JSON (docs/design.md §5)")
    p.add_argument("--svg", metavar="OUT.svg", help="also write a picture of the plan")
    p.set_defaults(func=cmd_solve)

    p = _sub(subs, "replan", "Plan again at time K, keeping what was executed up to K (a warm start).")
    p.add_argument("problem", help="problem JSON file the plan was made for")
    p.add_argument("plan", help="plan JSON file (as solve --json writes it)")
    add_replan_options(p, json_help="print only the new plan JSON, executed prefix included")
    p.set_defaults(func=cmd_replan)

    p = _sub(subs, "render", "Draw a plan as SVG.")
    p.add_argument("problem", help="problem JSON file")
    p.add_argument("plan", help="plan JSON file")
    p.add_argument("-o", "--output", required=True, metavar="OUT.svg", help="where to write the SVG")
    p.set_defaults(func=cmd_render)


def build_parser(extra: Callable[[Any], None] | None = None) -> argparse.ArgumentParser:
    parser = _Parser(
        prog="catplan",
        description="Plan heterogeneous robot teams with CAT-MTL tasks (capability augmentation).",
        epilog="exit codes: 0 ok, 1 internal error, 2 bad input, 3 no plan (none in time, or required "
        "tasks that cannot all hold)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    subs = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    add_planner_commands(subs)
    if extra is not None:
        extra(subs)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run a parsed command, mapping every failure to its exit code and a message on stderr."""
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        code: int = args.func(args)
        return code
    except (InputError, ProblemError, FormulaSyntaxError, TrajectoryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        for issue in exc.warnings if isinstance(exc, ProblemError) else ():
            print(f"warning: {issue.render()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SolveError as exc:
        print(f"internal error: {exc}", file=sys.stderr)
        return EXIT_INTERNAL
    except PlannerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INTERNAL
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`catplan openapi | head`): not an error of ours. Point stdout at devnull so
        # the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except Exception as exc:  # the last line of defence: never a traceback on the terminal
        log.debug("internal error", exc_info=True)
        print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_INTERNAL


def main(argv: Sequence[str] | None = None, extra: Callable[[Any], None] | None = None) -> int:
    args = build_parser(extra).parse_args(argv)
    return run(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
