"""The remote half of the ``catplan`` command line: a running server's jobs, through :mod:`catplan_client`.

``submit``, ``status``, ``watch``, ``plan``, ``cancel``, ``jobs`` and ``replan JOB_ID`` talk to the server
named by ``--server`` or ``CATPLAN_SERVER`` (default ``http://127.0.0.1:8000``), with the bearer token of
``--token`` or ``CATPLAN_TOKEN``. They keep the exit codes of every other command (docs/design.md §7) and
map the server's answers onto them:

    0  success
    1  internal error, the server cannot be reached, or it failed (5xx, 429 queue full)
    2  bad input: an unreadable or invalid file, or a request the server refused (4xx: an invalid problem,
       an unknown job, a wrong token, a job with no plan yet, a finished job to cancel)
    3  the job ended without succeeding (``submit --wait`` and ``watch``: no plan within its time limit,
       failed or cancelled)

An error answer is printed as ``error: <status> <title>: <detail>`` with one line per field issue.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from planner import cli as planner_cli
from service.jobs.status import JobStatus

if TYPE_CHECKING:
    from catplan_client import Client, JobOut, ProgressOut

# The client library and httpx are imported by the remote commands when they run, not here: every `catplan`
# command builds this parser, and they were a third of a local command's start (`python -X importtime`).
DEFAULT_SERVER = "http://127.0.0.1:8000"
"""``catplan_client.DEFAULT_SERVER``, spelled out so that building the parser needs no client (a test
checks the two agree)."""

SERVER_ENV = "CATPLAN_SERVER"
TOKEN_ENV = "CATPLAN_TOKEN"
CLIENT_ENV = (SERVER_ENV, TOKEN_ENV)
"""The environment variables of the remote commands (the server's own settings are in service/settings.py)."""

EXIT_CODES = (
    "exit codes: 0 ok; 1 internal error, server unreachable or failing (5xx, 429 queue full); 2 bad input:\n"
    "an unreadable or invalid file, or a request the server refused (4xx: invalid problem, unknown job,\n"
    "wrong token, no plan yet); 3 the job ended without succeeding (submit --wait, watch)"
)

EXAMPLES = {
    "submit": "examples:\n  catplan submit examples/case_study_3_agents.json            # prints the job id\n"
    "  catplan submit examples/case_study_3_agents.json --wait     # and, once it finished, the outcome\n"
    "  CATPLAN_SERVER=http://planner.internal:8000 CATPLAN_TOKEN=... catplan submit problem.json",
    "status": "example:\n  catplan status 3f2b8c1e-4d7a-4d8e-9a53-0c6f1b2a7e90",
    "watch": "example:\n  catplan watch 3f2b8c1e-4d7a-4d8e-9a53-0c6f1b2a7e90",
    "plan": "examples:\n  catplan plan JOB_ID                 # the agents and trajectories tables\n"
    "  catplan plan JOB_ID --json > plan.json   # the plan JSON exactly as GET /v1/jobs/{id}/plan serves it\n"
    "  catplan plan JOB_ID --svg plan.svg",
    "cancel": "example:\n  catplan cancel JOB_ID",
    "jobs": "examples:\n  catplan jobs\n  catplan jobs --status running --status queued --limit 100",
    "replan": "two forms, told apart by their arguments:\n"
    "  catplan replan JOB_ID --time K ...               a job on the server (--server, $CATPLAN_SERVER)\n"
    "  catplan replan PROBLEM.json PLAN.json --time K ...   locally, no server\n\n"
    "examples:\n"
    "  catplan replan JOB_ID --time 4 --depart ground2 --wait   # prints the new job's id, then its outcome\n"
    "  catplan replan JOB_ID --time 4 --observed seen.json --wait --json > plan.json\n"
    "  catplan replan problem.json plan.json --time 4 --depart ground2 --json > replanned.json\n\n"
    "--observed FILE holds the observation of docs/design.md §6.11 as JSON (history or positions,\n"
    "departed, joined, tasks); --time and --depart add to it. Without it the agents followed the plan\n"
    "up to K. Remotely, without --wait the new job's id is printed (with --json: the job resource); with\n"
    "--wait its outcome (with --json: only its plan, as GET /v1/jobs/{id}/plan serves it).",
}


REPLAN_HELP = (
    "Replan from what was observed up to time K, keeping the executed prefix: a job on a server\n"
    "(a new job linked to it), or a problem and its plan file (solved here)."
)
REPLAN_SUMMARY = "Plan again at time K: a job on a server (JOB_ID), or a problem and its plan file here."
REPLAN_USAGE = (
    "catplan replan JOB_ID --time K [--observed FILE] [--depart ID ...] [--time-limit S] [--json]\n"
    "                      [--wait] [--idempotency-key KEY] [--server URL] [--token TOKEN] [--timeout S]\n"
    "       catplan replan PROBLEM.json PLAN.json --time K [--observed FILE] [--depart ID ...]\n"
    "                      [--time-limit S] [--json] [--problem-out FILE]"
)


def _client(args: argparse.Namespace) -> Client:
    from catplan_client import Client

    return Client(args.server, token=args.token or None, timeout=args.timeout)


def _remote(func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Run a remote command, turning the server's error answers and network failures into exit codes."""

    @functools.wraps(func)
    def wrapper(args: argparse.Namespace) -> int:
        import httpx

        from catplan_client import CatplanError, RequestError

        try:
            return func(args)
        except RequestError as error:  # an argument the client refused before sending anything
            print(f"error: {error}", file=sys.stderr)
            return planner_cli.EXIT_BAD_INPUT
        except CatplanError as error:
            print(f"error: {error}", file=sys.stderr)
            for issue in error.errors:
                print(f"  {issue.path}: {issue.message}", file=sys.stderr)
                if issue.snippet:
                    print("    " + issue.snippet.replace("\n", "\n    "), file=sys.stderr)
            refused = 400 <= error.status < 500 and error.status != 429
            return planner_cli.EXIT_BAD_INPUT if refused else planner_cli.EXIT_INTERNAL
        except httpx.TransportError as error:
            print(
                f"error: cannot talk to the server at {args.server}: {error or type(error).__name__}",
                file=sys.stderr,
            )
            return planner_cli.EXIT_INTERNAL

    return wrapper


def _outcome(job: JobOut) -> str:
    text = f"job {job.id} {job.status}"
    if job.plan_status is not None:
        text += f": plan {job.plan_status}"
        if job.objective is not None:  # a plan of status unknown has none ("objective None" was printed)
            text += f", objective {job.objective}"
    if job.error:
        text += f" ({job.error})"
    return text


def _exit_of(job: JobOut) -> int:
    return planner_cli.EXIT_OK if job.status == JobStatus.SUCCEEDED else planner_cli.EXIT_NO_PLAN


def _follow(client: Client, job_id: str) -> None:
    """Show the job's events until it ends: the live progress line of ``catplan solve`` on a terminal,
    one line per event on stderr otherwise."""
    from catplan_client import EndEvent, ProgressEvent, StatusEvent

    live = sys.stderr.isatty()
    update, close = planner_cli._live_progress(live)
    try:
        for event in client.events(job_id):
            if isinstance(event, ProgressEvent):
                if update is not None:
                    update(event.progress)
                else:
                    print(_progress_line(event.progress), file=sys.stderr)
            elif isinstance(event, StatusEvent) and not live:
                extra = f" (attempt {event.attempt})" if event.attempt else ""
                print(f"status {event.status}{extra}", file=sys.stderr)
            elif isinstance(event, EndEvent):
                break
    finally:
        close()


def _progress_line(progress: ProgressOut) -> str:
    """The line ``catplan solve`` shows for a progress report."""
    from planner.encodings.base import Progress
    from planner.solve import progress_line

    return progress_line(Progress(**progress.model_dump()))


def _read_problem(path: str) -> Any:
    data = planner_cli._read_json(path, "problem")
    if not isinstance(data, dict):
        raise planner_cli.InputError(f"problem {path!r} must be a JSON object")
    return data


@_remote
def cmd_submit(args: argparse.Namespace) -> int:
    problem = _read_problem(args.problem)
    with _client(args) as client:
        job = client.submit(problem, idempotency_key=args.idempotency_key)
        for issue in job.warnings:
            print(f"warning: {issue.path}: {issue.message}", file=sys.stderr)
        print(job.id, flush=True)
        if not args.wait:
            return planner_cli.EXIT_OK
        _follow(client, job.id)
        job = client.wait_for(job.id)
    print(_outcome(job))
    return _exit_of(job)


@_remote
def cmd_status(args: argparse.Namespace) -> int:
    with _client(args) as client:
        job = client.get(args.job_id)
    if args.json:
        print(job.model_dump_json(indent=2))
        return planner_cli.EXIT_OK
    print(_outcome(job))
    times = [("created", job.created_at), ("started", job.started_at), ("finished", job.finished_at)]
    print("  " + ", ".join(f"{name} {when.isoformat()}" for name, when in times if when is not None))
    print(
        f"  attempts {job.attempts}, encoding {job.encoding}, time limit {job.time_limit_s:g} s"
        + (", cancel requested" if job.cancel_requested else "")
    )
    if job.progress is not None:
        print("  " + _progress_line(job.progress))
    for issue in job.warnings:
        print(f"  warning: {issue.path}: {issue.message}")
    return planner_cli.EXIT_OK


@_remote
def cmd_watch(args: argparse.Namespace) -> int:
    with _client(args) as client:
        _follow(client, args.job_id)
        job = client.get(args.job_id)
        if job.plan_status in ("optimal", "feasible"):
            planner_cli._report(client.plan(job.id))
    print(_outcome(job))
    return _exit_of(job)


@_remote
def cmd_plan(args: argparse.Namespace) -> int:
    with _client(args) as client:
        raw = client.plan_raw(args.job_id)
        svg = client.plan_svg(args.job_id) if args.svg else None
    if svg is not None:
        Path(args.svg).write_text(svg, encoding="utf-8")
    if args.json:
        sys.stdout.buffer.write(raw)  # byte for byte what the API served
        if sys.stdout.isatty():
            sys.stdout.buffer.write(b"\n")
        sys.stdout.flush()
        if svg is not None:
            print(f"picture written to {args.svg}", file=sys.stderr)
        return planner_cli.EXIT_OK
    from planner.plan import Plan

    planner_cli._report(Plan.model_validate_json(raw))
    if svg is not None:
        print(f"picture written to {args.svg}")
    return planner_cli.EXIT_OK


@_remote
def cmd_cancel(args: argparse.Namespace) -> int:
    with _client(args) as client:
        job = client.cancel(args.job_id)
    if job.status == JobStatus.RUNNING:
        print(f"job {job.id} is running: cancel requested, it stops within 2 s keeping its best plan")
    else:
        print(f"job {job.id} {job.status}")
    return planner_cli.EXIT_OK


@_remote
def cmd_jobs(args: argparse.Namespace) -> int:
    with _client(args) as client:
        page = client.list(args.status, limit=args.limit, cursor=args.cursor)
    print(f"{'id':<36}  {'status':<9}  {'created (UTC)':<19}  {'objective':>9}  plan")
    for job in page.items:
        objective = "" if job.objective is None else str(job.objective)
        created = job.created_at.strftime("%Y-%m-%d %H:%M:%S")
        print(f"{job.id:<36}  {job.status:<9}  {created:<19}  {objective:>9}  {job.plan_status or ''}")
    if page.next_cursor is not None:
        print(f"(more: catplan jobs --cursor {page.next_cursor})")
    return planner_cli.EXIT_OK


def _sub(subs: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    parser = planner_cli.add_command(subs, name, help_text, EXAMPLES[name] + "\n\n" + EXIT_CODES)
    parser.add_argument(
        "--server",
        default=os.environ.get(SERVER_ENV) or DEFAULT_SERVER,
        metavar="URL",
        help=f"the catplan server (default: ${SERVER_ENV}, else {DEFAULT_SERVER})",
    )
    parser.add_argument(
        "--token",
        default=os.environ.get(TOKEN_ENV),
        help=f"bearer token, if the server requires one (default: ${TOKEN_ENV})",
    )
    parser.add_argument("--timeout", type=float, default=30.0, metavar="S", help="seconds per request (30)")
    return parser


@_remote
def _replan_remote(args: argparse.Namespace) -> int:
    observation = planner_cli._read_observation(args)  # checked here first, as the local form does
    options = {"time_limit_s": args.time_limit} if args.time_limit is not None else None
    with _client(args) as client:
        job = client.replan(args.job_id, observation, options=options, idempotency_key=args.idempotency_key)
        for issue in job.warnings:
            print(f"warning: {issue.path}: {issue.message}", file=sys.stderr)
        if not args.wait:
            print(job.model_dump_json(indent=2) if args.json else job.id, flush=True)
            return planner_cli.EXIT_OK
        if not args.json:
            print(job.id, flush=True)
        _follow(client, job.id)
        job = client.wait_for(job.id)
        if args.json and job.status == JobStatus.SUCCEEDED:
            sys.stdout.buffer.write(client.plan_raw(job.id))
            sys.stdout.flush()
            return planner_cli.EXIT_OK
    print(_outcome(job), file=sys.stderr if args.json else sys.stdout)
    return _exit_of(job)


def cmd_replan(args: argparse.Namespace) -> int:
    """``catplan replan``: one argument is a job on a server, two are a problem and a plan file (local)."""
    if len(args.target) == 1:
        if args.problem_out is not None:
            raise planner_cli.InputError(
                "--problem-out is for the local form (PROBLEM.json PLAN.json): a replan job's problem is "
                "the server's, and its replans read it there"
            )
        args.job_id = args.target[0]
        if os.path.isfile(args.job_id):
            # A problem file without its plan was sent to the server as a job id ("not a job id", or a 404
            # for "case_study.json"): the two forms are told apart by the number of arguments.
            raise planner_cli.InputError(
                f"{args.job_id!r} is a file: the local form takes a problem and its plan "
                "(catplan replan PROBLEM.json PLAN.json --time K); one argument is a job id on a server"
            )
        args.server = args.server_given or os.environ.get(SERVER_ENV) or DEFAULT_SERVER
        return _replan_remote(args)
    if len(args.target) == 2 and args.server_given is None and not args.wait and args.idempotency_key is None:
        args.problem, args.plan = args.target
        return planner_cli.cmd_replan(args)
    if len(args.target) == 2:
        raise planner_cli.InputError(
            "--server, --wait and --idempotency-key are for a job on a server: catplan replan JOB_ID ..."
        )
    raise planner_cli.InputError(
        "give a job id (catplan replan JOB_ID --time K) or a problem and a plan file "
        "(catplan replan PROBLEM.json PLAN.json --time K)"
    )


def add_replan_command(subs: Any) -> None:
    """``catplan replan`` in both forms: the remote one (``JOB_ID``) and the planner's local one
    (``PROBLEM.json PLAN.json``, :func:`planner.cli.cmd_replan`), which this parser replaces under the same
    name, in the list of commands too. The observation options are the planner's own
    (:func:`planner.cli.add_replan_options`), so its command reads them as its own parser would.
    """
    p = planner_cli._Parser(
        prog="catplan replan",
        usage=REPLAN_USAGE,
        description=REPLAN_HELP,
        epilog=EXAMPLES["replan"] + "\n\n" + EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    planner_cli.replace_command(subs, "replan", p, REPLAN_SUMMARY)
    p.add_argument(
        "target",
        nargs="+",
        metavar="JOB_ID | PROBLEM.json PLAN.json",
        help="a job id on the server, or (local form) the problem file and its plan file",
    )
    planner_cli.add_replan_options(p, json_help="print JSON: the new plan (or, remotely, the job)")
    p.add_argument("--wait", action="store_true", help="(server) follow the new job and print its outcome")
    p.add_argument("--idempotency-key", metavar="KEY", help="(server) the same key and request: the same job")
    p.add_argument(
        "--server",
        dest="server_given",
        metavar="URL",
        help=f"(server) the catplan server (default: ${SERVER_ENV}, else {DEFAULT_SERVER})",
    )
    p.add_argument("--token", default=os.environ.get(TOKEN_ENV), help=f"(server) bearer token (${TOKEN_ENV})")
    p.add_argument(
        "--timeout", type=float, default=30.0, metavar="S", help="(server) seconds per request (30)"
    )
    p.set_defaults(func=cmd_replan)


def add_remote_commands(subs: Any) -> None:
    """Register submit, status, watch, plan, cancel and jobs on an argparse sub-parser group."""
    p = _sub(subs, "submit", "Submit a problem to a server; print the job id (with --wait, the outcome).")
    p.add_argument("problem", help="problem JSON file (docs/design.md §2), or - for stdin")
    p.add_argument("--wait", action="store_true", help="follow the job until it ends and print the outcome")
    p.add_argument("--idempotency-key", metavar="KEY", help="the same key and file give the same job again")
    p.set_defaults(func=cmd_submit)

    p = _sub(subs, "status", "Print a job's status, progress and result summary.")
    p.add_argument("job_id", metavar="ID", help="job id (as printed by submit)")
    p.add_argument("--json", action="store_true", help="print the job resource as JSON")
    p.set_defaults(func=cmd_status)

    p = _sub(subs, "watch", "Follow a job's live progress until it ends, then print its plan.")
    p.add_argument("job_id", metavar="ID", help="job id")
    p.set_defaults(func=cmd_watch)

    p = _sub(subs, "plan", "Print a finished job's plan.")
    p.add_argument("job_id", metavar="ID", help="job id")
    p.add_argument("--json", action="store_true", help="print the plan JSON exactly as the API serves it")
    p.add_argument("--svg", metavar="OUT.svg", help="also write a picture of the plan")
    p.set_defaults(func=cmd_plan)

    p = _sub(subs, "cancel", "Cancel a job: a queued one at once, a running one within 2 s.")
    p.add_argument("job_id", metavar="ID", help="job id")
    p.set_defaults(func=cmd_cancel)

    p = _sub(subs, "jobs", "List a server's jobs, newest first.")
    p.add_argument(
        "--status",
        action="append",
        choices=[s.value for s in JobStatus],
        help="only this status (repeatable)",
    )
    p.add_argument("--limit", type=int, default=20, metavar="N", help="jobs to list (1-200, default 20)")
    p.add_argument("--cursor", help="continue after a previous listing")
    p.set_defaults(func=cmd_jobs)

    add_replan_command(subs)
