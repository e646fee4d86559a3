"""Replanning during execution (docs/design.md §9): from a plan and an observation, the problem to solve now.

A replan at time k keeps what happened: every agent's nodes at times 0..k become its ``history`` (fixed in
every plan), agents that leave get ``departs = k``, new agents ``joins = k``. :func:`replan_problem` builds
that problem from the parent problem, the parent plan and an :class:`Observation`; its ``warm_start`` is
the parent's trajectories, which :func:`planner.solve.solve` turns into the search's hint and first
incumbent where they are consistent with the history (:func:`warm_trajectories`).

Errors in the observation are :class:`ProblemError` issues whose paths point into the observation
(``observation.history.ground1[3]``, ``observation.joined[0].start``), so a client sees what it sent.
"""

from __future__ import annotations

import re
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from planner.errors import Issue, ProblemError, TrajectoryError
from planner.evaluator import check_trajectories
from planner.plan import Plan, has_plan
from planner.problem import Agent, AgentSpec, JsonInt, Problem, load_problem


class Observation(BaseModel):
    """What was observed at time k of a plan's execution (docs/design.md §9)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    time: JsonInt = Field(ge=0, description="k: the time of the observation; the new plan keeps times 0..k.")
    history: dict[str, list[str]] | None = Field(
        default=None,
        description="Per agent id, its observed node ids at times 0..k (for an agent that joined later, "
        "from its join; for one that departed earlier, up to its departure). Agents not named here (nor in "
        "`positions`) followed the plan up to k.",
        examples=[{"ground1": ["2,2", "2,2", "1,2"]}],
    )
    positions: dict[str, str] | None = Field(
        default=None,
        description="Per agent id, its node at time k, the agent having followed the plan until k - 1.",
        examples=[{"aerial1": "1,1"}],
    )
    departed: list[str] = Field(
        default_factory=list,
        description="Ids of agents that leave the team at k: present at k, absent from k + 1 on.",
        examples=[["aerial2"]],
    )
    joined: list[AgentSpec] = Field(
        default_factory=list,
        description="New agents: each is at its `start` at time k and absent before (`joins` = k).",
    )
    tasks: dict[str, str | dict[str, Any]] | None = Field(
        default=None,
        description="Per agent id, a changed task (still anchored at time 0, judged over 0..T_p).",
    )


@dataclass(frozen=True)
class ReplanSpec:
    """The problem to solve at time k and the parent's trajectories to start the search from."""

    problem: dict[str, Any]
    """The new problem JSON: every agent's history to k, ``departs``/``joins`` filled; valid for compile."""
    warm_start: dict[str, list[str]]
    """Per agent id, the parent plan's trajectory (times 0..T_p), the hint of the new search."""
    warnings: list[Issue] = field(default_factory=list)
    """The new problem's warnings, at the request's paths as its errors are (``observation.joined[0].task``,
    not ``agents[3].task``, an index the client never saw)."""


def replan_problem(problem: Mapping[str, Any], plan: Plan, observation: Observation) -> ReplanSpec:
    """The problem of replanning ``plan`` of ``problem`` after ``observation`` (docs/design.md §9).

    Raises :class:`ProblemError` naming the field path of everything wrong: in the parent problem (its own
    paths), in the plan (``plan...``) or in the observation (``observation...``).
    """
    parent = load_problem(problem)
    errors: list[Issue] = []
    _check_same_execution(parent, plan, errors)
    trajectories = _plan_trajectories(parent, plan, errors) if not errors else {}
    k = observation.time
    _check_time(parent, k, errors)
    _check_ids(parent, observation, errors)
    _check_lengths(parent, observation, errors)
    _check_fixed(parent, observation, errors)
    if errors:
        raise ProblemError(errors)
    raw_agents: list[Any] = list(problem["agents"])
    agents: list[dict[str, Any]] = []
    sources: dict[str, str] = {}
    """Path of a field in the new problem -> the path in the request it came from."""
    departed = set(observation.departed)
    for i, (raw, agent) in enumerate(zip(raw_agents, parent.agents, strict=True)):
        new = dict(raw)
        path = f"agents[{i}]"
        if agent.id in departed:
            new["departs"] = k
            sources[f"{path}.departs"] = f"observation.departed[{observation.departed.index(agent.id)}]"
        if observation.tasks is not None and agent.id in observation.tasks:
            new["task"] = observation.tasks[agent.id]
            sources[f"{path}.task"] = f"observation.tasks.{agent.id}"
        history, source = _history(agent, trajectories[agent.id], parent, observation)
        if history is not None:
            new["history"] = history
            if source is not None:
                sources[f"{path}.history"] = source
        agents.append(new)
    for m, joined in enumerate(observation.joined):
        path = f"agents[{len(agents)}]"
        sources[path] = f"observation.joined[{m}]"
        spec = joined.model_dump(exclude_none=True)
        if not spec.get("required"):
            spec.pop("required", None)  # as the client wrote it: the default is not spelled out
        if joined.joins is not None and joined.joins != k:
            errors.append(
                Issue(f"observation.joined[{m}].joins", f"a joined agent joins at the observation's time {k}")
            )
        spec["joins"] = k
        spec.setdefault("history", [joined.start])
        agents.append(spec)
    if errors:
        raise ProblemError(errors)
    new_problem = {**problem, "agents": agents}
    if observation.joined:
        sources["agents"] = "observation.joined"  # the team's size: too many agents once they joined
    _check_horizon(new_problem, observation, k)
    try:
        loaded = load_problem(new_problem)
    except ProblemError as exc:
        raise ProblemError(
            [_translated(issue, sources) for issue in exc.issues],
            [_translated(issue, sources) for issue in exc.warnings],
        ) from exc
    warnings = [_translated(issue, sources) for issue in loaded.warnings]
    return ReplanSpec(problem=new_problem, warm_start=trajectories, warnings=warnings)


def _check_horizon(new_problem: Mapping[str, Any], observation: Observation, k: int) -> None:
    """Changed tasks that end before k: one error at ``observation.tasks``, not one per agent's history.

    The planning horizon is the tasks' (docs/design.md §3): tasks that all end before the observation's
    time leave no room for the executed prefix, which every agent's history then overran ("history of 7
    nodes ... longer than the horizon", under paths the request never sent).
    """
    if not observation.tasks:
        return
    timeless = {
        **new_problem,
        "agents": [
            {key: value for key, value in agent.items() if key not in ("history", "departs", "joins")}
            for agent in new_problem["agents"]
        ],
    }
    try:
        horizon = load_problem(timeless).horizon
    except ProblemError:
        return  # the problem itself has errors: loading it whole reports them where they are
    if horizon < k:
        raise ProblemError(
            [
                Issue(
                    "observation.tasks",
                    f"with these tasks the planning horizon is T_p = {horizon}, before the observation's "
                    f"time {k}: a replan keeps times 0..{k}, so some task must reach time {k} at least",
                )
            ]
        )


def _check_same_execution(problem: Problem, plan: Plan, errors: list[Issue]) -> None:
    """The plan solved this problem as far as execution goes: both fix times up to the same k.

    A replan's plan read with the problem before that replan (which ``catplan replan`` is given by hand)
    fits its trajectories, but the departures and histories of that replan are in neither: replanning it
    again silently brought a departed agent back (docs/design.md §9.3).
    """
    if plan.executed_until == problem.executed_until:
        return
    this = (
        "this problem has no executed history"
        if problem.executed_until is None
        else f"this problem's history reaches time {problem.executed_until}"
    )
    errors.append(
        Issue(
            "plan.executed_until",
            f"the plan is of a problem executed up to time {plan.executed_until}, but {this}: give the "
            "problem that plan solved (`catplan replan --problem-out FILE` writes it)"
            if plan.executed_until is not None
            else f"the plan is of a problem with no executed history, but {this}",
        )
    )


def _check_lengths(problem: Problem, observation: Observation, errors: list[Issue]) -> None:
    """Each observed history covers the agent's times from its join to k (or to its earlier departure).

    Taken as given, a history of 3 nodes at time 4 fixed times 0..2 and planned 3 and 4 again (the plan said
    ``executed_until: 2``); one such history among plan-given ones was blamed on the others ("agents[1]'s
    history covers times 0..4, but agents[0]'s ends at time k = 2").
    """
    k = observation.time
    known = {agent.id: agent for agent in problem.agents}
    for agent_id, nodes in (observation.history or {}).items():
        agent = known.get(agent_id)
        if agent is None or agent.joins > k:
            continue  # named by _check_ids
        end = k if agent.departs is None or agent.departs >= k else agent.departs
        expected = end - agent.joins + 1
        if len(nodes) == expected:
            continue
        given = f"times {agent.joins}..{agent.joins + len(nodes) - 1}" if nodes else "no time"
        until = f"up to its departure at {end}" if end < k else f"up to the observation's time {k}"
        errors.append(
            Issue(
                f"observation.history.{agent_id}",
                f"{len(nodes)} node{'s' * (len(nodes) != 1)} cover {given}, but a history gives the agent's "
                f"nodes at times {agent.joins}..{end}, {until}: {expected} node{'s' * (expected != 1)}",
            )
        )


def _check_fixed(problem: Problem, observation: Observation, errors: list[Issue]) -> None:
    """What the observation says of a time the problem's own history fixes agrees with that history: those
    times were executed already (a replan of a replan keeps its parent's past). One issue per agent, at the
    first time that disagrees."""
    known = {agent.id: agent for agent in problem.agents}
    for agent_id, nodes in (observation.history or {}).items():
        agent = known.get(agent_id)
        if agent is None:
            continue  # an unknown id, which _check_ids names
        for i, name in enumerate(nodes):
            issue = _against_history(problem, agent, agent.joins + i, name)
            if issue is not None:
                errors.append(Issue(f"observation.history.{agent_id}[{i}]", issue))
                break
    for agent_id, name in (observation.positions or {}).items():
        agent = known.get(agent_id)
        issue = None if agent is None else _against_history(problem, agent, observation.time, name)
        if issue is not None:
            errors.append(Issue(f"observation.positions.{agent_id}", issue))


def _against_history(problem: Problem, agent: Agent, t: int, name: str) -> str | None:
    """Why node ``name`` at time ``t`` contradicts the agent's executed history, or None if it does not."""
    if not agent.history:
        return None  # only the start is fixed, which the new history's own check names
    fixed = agent.fixed(t)
    if fixed is None or problem.nodes[fixed] == name:
        return None
    return (
        f"time {t} was executed already: the problem's history has {agent.id!r} at "
        f"{problem.nodes[fixed]!r} then, not {name!r}"
    )


def _plan_trajectories(problem: Problem, plan: Plan, errors: list[Issue]) -> dict[str, list[str]]:
    """The plan's trajectories by agent id, checked against the problem (errors under ``plan``)."""
    if not has_plan(plan.status):
        errors.append(Issue("plan", f"the plan has status {plan.status!s}: it has no trajectories"))
        return {}
    pairs = [(entry.id, entry.trajectory) for entry in plan.agents]
    try:
        check_trajectories(problem, pairs)
    except TrajectoryError as exc:
        errors.append(Issue(f"plan.{exc.path}" if exc.path else "plan", exc.message))
        return {}
    return {entry.id: list(entry.trajectory) for entry in plan.agents}


def _check_time(problem: Problem, k: int, errors: list[Issue]) -> None:
    if k > problem.horizon:
        errors.append(
            Issue("observation.time", f"time {k} is after the horizon: times run 0..T_p = {problem.horizon}")
        )
    done = problem.executed_until
    if done is not None and k < done:
        errors.append(
            Issue("observation.time", f"time {k} is before the problem's own history, which reaches {done}")
        )


def _check_ids(problem: Problem, observation: Observation, errors: list[Issue]) -> None:
    """Every id the observation names is an agent of the problem (a joined one a new id), named once."""
    known = {agent.id: agent for agent in problem.agents}
    k = observation.time
    for field_name in ("history", "positions", "tasks"):
        for agent_id in getattr(observation, field_name) or {}:
            if agent_id not in known:
                errors.append(Issue(f"observation.{field_name}.{agent_id}", _unknown(agent_id, known)))
    for agent_id in (observation.positions or {}).keys() & (observation.history or {}).keys():
        errors.append(
            Issue(f"observation.positions.{agent_id}", "give either a history or a position, not both")
        )
    seen: set[str] = set()
    for i, agent_id in enumerate(observation.departed):
        path = f"observation.departed[{i}]"
        agent = known.get(agent_id)
        if agent is None:
            errors.append(Issue(path, _unknown(agent_id, known)))
        elif agent_id in seen:
            errors.append(Issue(path, f"agent {agent_id!r} is named twice"))
        elif not agent.present(k):
            errors.append(Issue(path, f"agent {agent_id!r} is not in the team at time {k}"))
        seen.add(agent_id)
    for agent_id, _ in (observation.positions or {}).items():
        agent = known.get(agent_id)
        if agent is not None and not agent.present(k):
            errors.append(
                Issue(
                    f"observation.positions.{agent_id}", f"agent {agent_id!r} is not in the team at time {k}"
                )
            )
    for agent_id in observation.history or {}:
        agent = known.get(agent_id)
        if agent is not None and agent.joins > k:
            errors.append(
                Issue(
                    f"observation.history.{agent_id}", f"agent {agent_id!r} joins at {agent.joins}, after {k}"
                )
            )
    new_ids: set[str] = set()
    team_ids = {task.id for task in problem.team_tasks}
    for m, joined in enumerate(observation.joined):
        if joined.id in known or joined.id in new_ids:
            errors.append(Issue(f"observation.joined[{m}].id", f"agent id {joined.id!r} is taken"))
        elif joined.id in team_ids:
            # Found by the new problem's check, it was named at team_tasks[t].id against agents[n], an index
            # the request never sent.
            errors.append(
                Issue(
                    f"observation.joined[{m}].id",
                    f"agent id {joined.id!r} is taken by a team task: a conflict names tasks by id, so "
                    "they must differ",
                )
            )
        new_ids.add(joined.id)


def _unknown(agent_id: str, known: Mapping[str, object]) -> str:
    return f"unknown agent id {agent_id!r}; the problem's agents are {', '.join(map(repr, known))}"


def _history(
    agent: Any, trajectory: Sequence[str], problem: Problem, observation: Observation
) -> tuple[list[str] | None, str | None]:
    """The agent's history at the observation's time and the request path it came from (None: the plan)."""
    k = observation.time
    if agent.joins > k:
        return None, None  # not in the team yet: nothing was executed
    end = k if agent.departs is None or agent.departs >= k else agent.departs
    if observation.history is not None and agent.id in observation.history:
        return list(observation.history[agent.id]), f"observation.history.{agent.id}"
    followed = list(trajectory[agent.joins : end + 1])
    if observation.positions is not None and agent.id in observation.positions:
        return [*followed[:-1], observation.positions[agent.id]], f"observation.positions.{agent.id}"
    return followed, None


_AGENT_PATH = re.compile(r"^(agents\[\d+\])(\.(\w+))?(.*)$")


def _translated(issue: Issue, sources: Mapping[str, str]) -> Issue:
    """An issue of the new problem with its path, and the paths its message names, moved to where the
    request gave those fields (a similar-name error listed ``agents[3].capabilities[0]``, a joined agent)."""
    message = _IN_MESSAGE.sub(lambda found: _translated_path(found.group(0), sources), issue.message)
    return Issue(_translated_path(issue.path, sources), message, issue.position, issue.snippet)


_IN_MESSAGE = re.compile(r"agents\[\d+\](?:\.\w+|\[\d+\])*")
"""An agent's field path as a message names it: ``agents[3].capabilities[0]``."""


def _translated_path(path: str, sources: Mapping[str, str]) -> str:
    """``path`` of the new problem where the request gave it (unchanged where the parent problem did)."""
    if path in sources:  # a whole-team issue (``agents``), or a joined agent
        return sources[path]
    match = _AGENT_PATH.match(path)
    if match is None:
        return path
    agent, _, name, rest = match.groups()
    field_path = f"{agent}.{name}" if name else agent
    if field_path in sources:
        source = sources[field_path]
        if source.startswith("observation.positions."):
            rest = ""  # the position is the history's last entry: the path names the position itself
        return source + rest
    if agent in sources:
        return sources[agent] + path[len(agent) :]
    return path


def warm_trajectories(problem: Problem, warm_start: Mapping[str, Sequence[str]]) -> dict[int, list[int]]:
    """The warm start made consistent with the problem (docs/design.md §9): per agent position, a trajectory.

    Each agent follows its history (fixed times), is padded where absent, and otherwise heads for the warm
    start's node at each time: that node where it is one step away, else the neighbour closest to it, so a
    delayed agent catches up with its old plan. Agents without a warm start (joined ones) stay put after
    their last fixed position (:meth:`planner.problem.Agent.stay_path`). Every trajectory returned obeys
    the motion rule.
    """
    found: dict[int, list[int]] = {}
    distances: dict[int, dict[int, int]] = {}
    for j, agent in enumerate(problem.agents):
        names = warm_start.get(agent.id)
        if names is None or len(names) != problem.horizon + 1:
            found[j] = agent.stay_path(problem.horizon)
            continue
        target = [problem.index.get(name, -1) for name in names]
        path: list[int] = []
        for t in range(problem.horizon + 1):
            fixed = agent.fixed(t)
            if fixed is not None:
                path.append(fixed)
            elif not agent.present(t):
                path.append(path[-1] if path else agent.start)
            elif target[t] < 0:
                path.append(path[-1])
            else:
                path.append(_toward(problem, path[-1], target[t], distances))
        found[j] = path
    return found


def _toward(problem: Problem, here: int, goal: int, cache: dict[int, dict[int, int]]) -> int:
    """The successor of ``here`` closest to ``goal`` (``goal`` itself when adjacent; staying on a tie)."""
    if goal in problem.successors[here]:
        return goal
    if goal not in cache:
        cache[goal] = _distances_to(problem, goal)
    dist = cache[goal]
    far = len(problem.nodes) + 1
    return min(problem.successors[here], key=lambda q: dist.get(q, far))


def _distances_to(problem: Problem, goal: int) -> dict[int, int]:
    """BFS distances to ``goal`` against the edges (how many moves each node needs to reach it)."""
    predecessors: dict[int, list[int]] = {}
    for q, succ in enumerate(problem.successors):
        for nxt in succ:
            predecessors.setdefault(nxt, []).append(q)
    dist = {goal: 0}
    queue = deque([goal])
    while queue:
        q = queue.popleft()
        for before in predecessors.get(q, ()):
            if before not in dist:
                dist[before] = dist[q] + 1
                queue.append(before)
    return dist
