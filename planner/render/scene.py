"""What a picture shows, computed once from a problem and a plan before anything is drawn.

A :class:`Scene` holds the inputs every part of the drawing reads: the trajectories as node indices, each
agent's style, the labels and their fills, the node layout, whether time text fits, the collaboration
events with their reference tags, the title and the tasks as text. The drawing (:mod:`.picture`), the
legend (:mod:`.legend`) and the text (:mod:`.describe`) only read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from planner.errors import TrajectoryError
from planner.plan import AgentPlan, Assist, Plan
from planner.problem import Problem
from planner.render.layout import MIN_TIME_CELL, TIME_TEXT_MAX_SIDE, Layout, graph_layout, grid_layout
from planner.render.style import AGENT_COLOURS, AGENT_DASHES, AgentStyle, is_aerial, label_styles
from planner.syntax import to_text


class AssistRef(NamedTuple):
    """One collaboration event with its reference tag ("A1", ...) and the node where it happened."""

    tag: str
    agent: AgentPlan
    assist: Assist
    node: int | None


@dataclass(frozen=True)
class Scene:
    """The computed inputs of one picture (see the module docstring)."""

    problem: Problem
    plan: Plan
    paths: list[list[int]]
    agents: list[AgentStyle]
    label_names: list[str]
    label_styles: dict[str, tuple[str, str, str]]
    layout: Layout
    show_times: bool
    assists: list[AssistRef]
    title: str
    tasks: dict[str, str]
    absent: list[frozenset[int]]
    """Per plan agent, the times it is absent (before its join, after its departure: docs/design.md §9),
    where its trajectory holds padding that means nowhere. Empty for an agent present throughout."""

    @classmethod
    def build(cls, problem: Problem, plan: Plan, title: str | None) -> Scene:
        """The scene of ``plan`` on ``problem``; :class:`TrajectoryError` for a node the problem lacks."""
        paths = _trajectories(problem, plan)
        caps = {a.id: tuple(sorted(a.capabilities)) for a in problem.agents}
        agents = [
            AgentStyle(
                index=i,
                id=a.id,
                colour=AGENT_COLOURS[i % len(AGENT_COLOURS)],
                dash=AGENT_DASHES[i % len(AGENT_DASHES)],
                aerial=is_aerial(a.id, caps.get(a.id, ())),
                capabilities=caps.get(a.id, ()),
            )
            for i, a in enumerate(plan.agents)
        ]
        names = list(problem.labels)
        layout = grid_layout(problem) if problem.grid is not None else graph_layout(problem)
        side = (
            max(problem.grid) if problem.grid is not None else math.isqrt(max(1, len(problem.nodes) - 1)) + 1
        )
        return cls(
            problem=problem,
            plan=plan,
            paths=paths,
            agents=agents,
            label_names=names,
            label_styles=label_styles(names),
            layout=layout,
            show_times=side <= TIME_TEXT_MAX_SIDE and layout.cell >= MIN_TIME_CELL,
            assists=_assists(plan, paths),
            title=title if title is not None else _default_title(plan),
            tasks={a.id: to_text(a.task) for a in problem.agents},
            absent=_absences(problem, plan),
        )


def _trajectories(problem: Problem, plan: Plan) -> list[list[int]]:
    """Node indices per plan agent; a node the problem does not know is the caller's error."""
    out = []
    for i, agent in enumerate(plan.agents):
        nodes = []
        for t, name in enumerate(agent.trajectory):
            index = problem.index.get(name)
            if index is None:
                raise TrajectoryError(f"unknown node {name!r}", f"agents[{i}].trajectory[{t}]")
            nodes.append(index)
        out.append(nodes)
    return out


def _absences(problem: Problem, plan: Plan) -> list[frozenset[int]]:
    """The times each plan agent is absent, from the problem's joins and departures."""
    agents = {agent.id: agent for agent in problem.agents}
    out = []
    for agent_plan in plan.agents:
        agent = agents.get(agent_plan.id)
        times = range(len(agent_plan.trajectory))
        out.append(frozenset() if agent is None else frozenset(t for t in times if not agent.present(t)))
    return out


def _assists(plan: Plan, paths: list[list[int]]) -> list[AssistRef]:
    """Every assist with a reference tag ("A1"...), the agent helped and the node where it happened."""
    found = []
    for i, agent in enumerate(plan.agents):
        for assist in agent.assists:
            path = paths[i]
            node = path[assist.time] if 0 <= assist.time < len(path) else None
            found.append((assist.time, i, agent, assist, node))
    found.sort(key=lambda item: (item[0], item[1], item[3].cat))
    return [
        AssistRef(f"A{n + 1}", agent, assist, node) for n, (_, _, agent, assist, node) in enumerate(found)
    ]


def _default_title(plan: Plan) -> str:
    n = len(plan.agents)
    objective = "no objective" if plan.objective is None else f"objective {plan.objective}"
    return f"Plan for {n} agent{'s' if n != 1 else ''}: {plan.status}, {objective}"
