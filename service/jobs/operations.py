"""What the routes do, as plain functions over the store and the planner (thin routes, docs/design.md §8.7).

A submission is validated completely here, with the planner's own :func:`planner.problem.load_problem`
(docs/design.md §2: "nothing invalid reaches a solver"), before it is stored; a worker reloads it from the
store and validates it again, which cannot fail unless the limits changed in between.
"""

from __future__ import annotations

import json
import re
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from planner.errors import Issue, ProblemError, TrajectoryError
from planner.evaluator import Evaluation, evaluate
from planner.plan import Plan, has_plan
from planner.problem import Options, OptionsSpec, ProblemSpec, json_type, load_problem
from planner.render import render_svg
from planner.replan import Observation, replan_problem
from planner.solve import default_workers
from service.jobs.keys import OPEN, Principal
from service.jobs.store import NewJob, PlanNotAvailable, Store, request_hash
from service.jobs.tables import Job
from service.jobs.webhooks import check_callback_url
from service.settings import Settings


def canonical_json(value: Any) -> str:
    """Compact JSON with sorted keys: equal values give equal text (and equal hashes)."""
    return json.dumps(value, separators=(",", ":"), sort_keys=True, ensure_ascii=False)


def effective_options(spec: ProblemSpec, settings: Settings, options: Options) -> Options:
    """The options a job is solved with: the problem's (``options``, M decided), its time limit defaulted
    and capped by the server."""
    given = spec.options.model_fields_set if "options" in spec.model_fields_set else set()
    limit = options.time_limit_s if "time_limit_s" in given else settings.default_time_limit_s
    changes: dict[str, Any] = {"time_limit_s": min(limit, settings.max_time_limit_s)}
    if settings.max_solver_threads is not None:
        # A cap, not a setting: a job that names no thread count keeps the planner's default for its size
        # (planner.solve.default_workers: one for small teams and required tasks, two above), at most the cap.
        required = any(a.required for a in spec.agents) or any(t.required for t in spec.team_tasks)
        threads = options.num_workers or default_workers(len(spec.agents), options.encoding, required)
        changes["num_workers"] = min(threads, settings.max_solver_threads)
    return options.model_copy(update=changes)


def capped_warnings(settings: Settings, options: Options, given: Collection[str]) -> list[Issue]:
    """A warning for each option the request set (``given``: a problem's own options, or a replan request's,
    not those it inherits) that the server's caps lower (:func:`effective_options`): a job asked for 86400 s
    was solved with 300 s and said nothing of it."""
    found: list[Issue] = []
    limit = settings.max_time_limit_s
    if "time_limit_s" in given and options.time_limit_s > limit:
        found.append(
            Issue(
                "options.time_limit_s",
                f"{_seconds(options.time_limit_s)} s is above this server's cap of {_seconds(limit)} s "
                f"(CATPLAN_MAX_TIME_LIMIT_S): the job is solved with {_seconds(limit)} s",
            )
        )
    cap = settings.max_solver_threads
    threads = options.num_workers
    if cap is not None and "num_workers" in given and threads is not None and threads > cap:
        found.append(
            Issue(
                "options.num_workers",
                f"{threads} threads is above this server's cap of {cap} "
                f"(CATPLAN_MAX_SOLVER_THREADS): the job is solved with at most {cap}",
            )
        )
    return found


def _seconds(value: float) -> str:
    """``value`` as short as it reads back the same: 86400 for 86400.0, but 300.0001 in full (``:g`` wrote
    "300.0001 s is above the cap of 300 s" as "300 s is above the cap of 300 s")."""
    short = f"{value:g}"
    return short if float(short) == value else repr(value)


def submit(
    store: Store,
    settings: Settings,
    spec: ProblemSpec,
    idempotency_key: str | None,
    callback_url: str | None = None,
    actor: Principal = OPEN,
) -> tuple[Job, bool]:
    """Validate ``spec`` (raising :class:`ProblemError`) and ``callback_url`` (raising
    :class:`WebhookRefused`), then persist and enqueue the job; ``(job, created)``.

    The callback URL is part of what an Idempotency-Key stands for: the same body with another callback is
    another request. The job belongs to ``actor``'s tenant, and so does its Idempotency-Key.
    """
    return _enqueue(store, settings, spec, idempotency_key, callback_url, actor, actor.tenant)


def replan(
    store: Store,
    settings: Settings,
    parent_id: str,
    observation: Observation,
    options: OptionsSpec | None,
    idempotency_key: str | None,
    callback_url: str | None = None,
    actor: Principal = OPEN,
) -> tuple[Job, bool]:
    """Replan job ``parent_id`` from what was observed (docs/design.md §6.11): a new job, linked to its
    parent, whose problem is the parent's with the executed prefix fixed; ``(job, created)``.

    Raises :class:`service.jobs.store.JobNotFound` for an unknown job or one outside ``actor``'s tenant (the
    same error), :class:`service.jobs.store.PlanNotAvailable` while the parent has no plan, and
    :class:`ProblemError` with paths under ``observation`` (or ``options``) for an observation that does
    not fit the parent's problem and plan. ``options`` change the parent's solve options; the time limit is
    the parent's unless given. The new job is in the parent's tenant, and is otherwise submitted as
    :func:`submit` does (idempotency, caps, callback, audit).
    """
    parent = store.get(parent_id, actor.visible_tenant)
    plan = Plan.model_validate_json(store.plan_json(parent_id, actor.visible_tenant))
    if not has_plan(plan.status):  # e.g. proven infeasible (docs/design.md §10.3): nothing was executed
        raise PlanNotAvailable(
            parent.id, parent.status, f"job {parent.id} ended with plan status {plan.status}: it has no plan"
        )
    changes = {"time_limit_s": parent.time_limit_s}
    if options is not None:
        changes.update(options.model_dump(mode="json", exclude_unset=True))
    # The request's options go in before the observation is checked: checked against the parent's, a task
    # stretched past M (with a larger M sent) or a similar name (with allow_similar_names sent) was refused
    # with advice the request had already followed.
    request = json.loads(parent.request)
    request["options"] = {**request.get("options", {}), **changes}
    spec = replan_problem(request, plan, observation)
    problem = ProblemSpec.model_validate(spec.problem)  # replan_problem validated it, options included
    body = {"observation": observation.model_dump(mode="json"), "options": changes}
    keyed = f"replan of {parent.id}: {canonical_json(body)}"
    return _enqueue(
        store,
        settings,
        problem,
        idempotency_key,
        callback_url,
        actor,
        parent.tenant,
        parent_id=parent.id,
        keyed=keyed,
        warnings=spec.warnings,
        asked=set() if options is None else options.model_fields_set,
    )


def _enqueue(
    store: Store,
    settings: Settings,
    spec: ProblemSpec,
    idempotency_key: str | None,
    callback_url: str | None,
    actor: Principal,
    tenant: str,
    parent_id: str | None = None,
    keyed: str | None = None,
    warnings: Sequence[Issue] | None = None,
    asked: Collection[str] | None = None,
) -> tuple[Job, bool]:
    """Validate ``spec`` and store it as a job of ``tenant``; ``keyed`` (default: the problem's canonical
    JSON) is what its Idempotency-Key stands for, with the callback URL. ``warnings`` (default: the
    problem's) are the job's, a replan's at the paths of its request; ``asked`` names the options the request
    set (default: the problem's), of which those the caps lower are warned of too (:func:`capped_warnings`).

    The problem is serialised only once it is valid: too deep a formula is a validation error, not a
    serialiser's."""
    if callback_url is not None:
        check_callback_url(callback_url, settings.webhook_allowed_hosts, settings.webhook_secret)
    problem = load_problem(spec, settings.limits)
    found = problem.warnings if warnings is None else warnings
    request = canonical_json(spec.model_dump(mode="json"))
    options = effective_options(spec, settings, problem.options)
    if asked is None:
        asked = spec.options.model_fields_set if "options" in spec.model_fields_set else set()
    found = [*found, *capped_warnings(settings, problem.options, asked)]
    keyed = request if keyed is None else keyed
    new = NewJob(
        request=request,
        request_hash=request_hash(keyed, callback_url),
        keyed=keyed,
        callback_url=callback_url,
        options=options.model_dump_json(),
        time_limit_s=options.time_limit_s,
        encoding=options.encoding,
        warnings=canonical_json([issue_json(w) for w in found]),
        tenant=tenant,
        parent_id=parent_id,
    )
    return store.create(
        new,
        idempotency_key=idempotency_key,
        queue_max=settings.queue_max,
        actor=actor,
        tenant_max=settings.tenant_max_jobs or None,
    )


@dataclass(frozen=True)
class Validation:
    """What :func:`validate` found: every error, the warnings and (if valid) the planning horizon."""

    errors: list[Issue]
    warnings: list[Issue]
    horizon: int | None

    @property
    def valid(self) -> bool:
        return not self.errors


def issue_json(issue: Issue) -> dict[str, Any]:
    """An issue as the JSON object stored with a job and shown by the API (``IssueOut``'s fields)."""
    return {
        "path": issue.path,
        "message": issue.message,
        "position": issue.position,
        "snippet": issue.snippet,
    }


def validate(data: Any, settings: Settings) -> Validation:
    """Check a problem (any parsed JSON value) without solving it: every error and warning found, the
    warnings those a job of it would carry, the server's caps included (:func:`capped_warnings`: a problem
    asking for 86400 s was valid with no word that a job of it gets 300 s)."""
    if not isinstance(data, dict):
        error = Issue(path="(root)", message=f"a problem is a JSON object, not {json_type(data)}")
        return Validation(errors=[error], warnings=[], horizon=None)
    try:
        problem = load_problem(data, settings.limits)
    except ProblemError as exc:
        return Validation(errors=list(exc.issues), warnings=list(exc.warnings), horizon=None)
    given = data.get("options")  # a valid problem's options are an object, or absent
    capped = capped_warnings(settings, problem.options, set(given) if isinstance(given, dict) else set())
    return Validation(errors=[], warnings=[*problem.warnings, *capped], horizon=problem.horizon)


def evaluate_plan(
    spec: ProblemSpec, trajectories: Mapping[str, Sequence[str]], settings: Settings
) -> Evaluation:
    """Score given trajectories with the reference evaluator; errors carry paths into the request body
    (``problem...`` for the problem, ``trajectories.<agent id>[k]`` for the trajectories)."""
    try:
        problem = load_problem(spec, settings.limits)
    except ProblemError as exc:
        raise ProblemError([_under("problem", issue) for issue in exc.issues]) from exc
    try:
        return evaluate(problem, trajectories)
    except TrajectoryError as exc:
        raise TrajectoryError(exc.message, _trajectory_path(exc.path, list(trajectories))) from exc


def _under(prefix: str, issue: Issue) -> Issue:
    path = issue.path
    return replace(
        issue, path=prefix if path == "(root)" else prefix + (path if path.startswith("[") else "." + path)
    )


def _trajectory_path(path: str, ids: list[str]) -> str:
    """The evaluator's ``agents[i]...`` path as a path into this request's ``trajectories`` mapping.

    ``agents[i].id`` and ``agents[i].trajectory`` name the i-th entry of the mapping; ``[k]`` after them
    is the time step.
    """
    match = re.fullmatch(r"agents\[(\d+)\](?:\.id|\.trajectory)?(.*)", path)
    if match is None or int(match.group(1)) >= len(ids):
        return "trajectories"
    return f"trajectories.{ids[int(match.group(1))]}{match.group(2)}"


def plan_svg(store: Store, settings: Settings, job_id: str, tenant: str | None = None) -> str:
    """The job's plan drawn on its problem's environment, as SVG text.

    Raises :class:`service.jobs.store.JobNotFound` (404) or :class:`service.jobs.store.PlanNotAvailable`
    (409, the same problem as ``GET /v1/jobs/{id}/plan``). The problem is compiled again from the stored
    request with the server's limits, as the worker did.
    """
    plan = Plan.model_validate_json(store.plan_json(job_id, tenant))
    if not has_plan(plan.status):  # an infeasible answer (docs/design.md §10.3) has nothing to draw
        job = store.get(job_id, tenant)
        raise PlanNotAvailable(job_id, job.status, f"job {job_id} has no plan to draw ({job.error})")
    problem = load_problem(json.loads(store.get(job_id, tenant).request), settings.limits)
    return render_svg(problem, plan)
