"""The picture's words: the one-line summary, the text panel below the map, and the ``<desc>`` text.

The ``<desc>`` is the text alternative for readers who cannot see the picture: the environment, every
agent's route and result, the objective and every collaboration event, in sentences.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from planner.formula import cats
from planner.plan import AgentPlan, Assist, TeamTaskResult
from planner.render.scene import Scene
from planner.render.svg import MAX_TEXT_CHARS, clip, num

MAX_PANEL_LINES = 40
MAX_DESC_STEPS = 40

PanelKind = Literal["heading", "agent", "task", "note", "assist", "team"]


@dataclass(frozen=True)
class PanelLine:
    """One line of the panel below the map; ``agent`` (an index into the plan's agents) for kind agent."""

    text: str
    kind: PanelKind
    agent: int | None = None


def summary(scene: Scene) -> str:
    """The plan in one line: status, objective, bound, horizon, tasks satisfied, encoding."""
    plan = scene.plan
    done = sum(1 for a in plan.agents if a.satisfied)
    parts = [f"status {plan.status}"]
    if plan.objective is not None:
        parts.append(f"objective {plan.objective}")
    if plan.bound is not None:
        parts.append(f"bound {num(plan.bound)}")
    parts.append(f"horizon T_p = {plan.horizon}")
    parts.append(f"{done} of {len(plan.agents)} tasks satisfied")
    parts.append(f"encoding {plan.encoding}")
    if not plan.collaboration:
        parts.append("collaboration off")
    return " · ".join(parts)


def route_text(scene: Scene, path: Sequence[int]) -> str:
    """A trajectory as words: "2,2 (t 0) → 1,2 (t 1-2) → ..." (stays are folded into one entry)."""
    steps: list[str] = []
    t = 0
    while t < len(path):
        end = t
        while end + 1 < len(path) and path[end + 1] == path[t]:
            end += 1
        when = str(t) if end == t else f"{t}-{end}"
        steps.append(f"{scene.problem.nodes[path[t]]} (t {when})")
        t = end + 1
    if len(steps) > MAX_DESC_STEPS:
        steps = [*steps[: MAX_DESC_STEPS - 1], f"… {len(steps) - MAX_DESC_STEPS + 1} more", steps[-1]]
    return " → ".join(steps) if steps else "no trajectory"


def agent_line(agent_plan: AgentPlan) -> str:
    """One agent's result in words."""
    verdict = "satisfied" if agent_plan.satisfied else "NOT satisfied"
    line = (
        f"{agent_plan.id}: task {verdict}, {agent_plan.motion_cost} move"
        f"{'s' if agent_plan.motion_cost != 1 else ''}, performance {agent_plan.performance}"
    )
    return line


def assist_line(scene: Scene, tag: str, agent_plan: AgentPlan, assist: Assist, node: int | None) -> str:
    """One collaboration event in words, with its reference tag."""
    where = f" at {scene.problem.nodes[node]}" if node is not None else ""
    helpers = ", ".join(assist.helpers) or "no one"
    return f"{tag}  t = {assist.time}{where}: {helpers} helped {agent_plan.id} with {assist.cat}"


def team_lines(task: TeamTaskResult) -> list[str]:
    """A team task's result and its witness in words (docs/design.md §10.4): "inspect-first: satisfied
    (+50)", then "t = 3: count(inspect @ Bridge) >= 1 at bridge by drone" per witness entry."""
    verdict = "satisfied" if task.satisfied else "NOT satisfied"
    lines = [f"{task.id}: {verdict} ({task.score:+d}){', required' if task.required else ''}"]
    lines += [f"t = {w.time}: {w.atom} at {w.node} by {', '.join(w.agents)}" for w in task.witness]
    return lines


def panel_lines(scene: Scene) -> list[PanelLine]:
    """(text, kind) for the panel below the map: per-agent results, then every collaboration event."""
    lines: list[PanelLine] = [PanelLine("Agents", "heading")]
    for i, agent_plan in enumerate(scene.plan.agents):
        lines.append(PanelLine(clip(agent_line(agent_plan)), "agent", agent=i))
        if agent_plan.id in scene.tasks:
            lines.append(PanelLine(clip(f"task {scene.tasks[agent_plan.id]}", MAX_TEXT_CHARS - 3), "task"))
    if not scene.plan.agents:
        lines.append(PanelLine("no plan: no trajectories to draw", "note"))
    count = len(scene.assists)
    lines.append(PanelLine(f"Collaboration ({count} assist{'s' if count != 1 else ''})", "heading"))
    shown = scene.assists if len(scene.assists) <= MAX_PANEL_LINES else scene.assists[: MAX_PANEL_LINES - 1]
    lines += [PanelLine(clip(assist_line(scene, *item)), "assist") for item in shown]
    if len(shown) < len(scene.assists):
        lines.append(PanelLine(f"… and {len(scene.assists) - len(shown)} more", "note"))
    if not scene.assists:
        lines.append(PanelLine(f"none: {no_assist_reason(scene)}", "note"))
    if scene.plan.team_tasks:
        lines.append(PanelLine("Team tasks", "heading"))
        for task in scene.plan.team_tasks:
            first, *witness = team_lines(task)
            lines.append(PanelLine(clip(first), "team"))
            lines += [PanelLine(clip(text, MAX_TEXT_CHARS - 3), "task") for text in witness[:MAX_PANEL_LINES]]
    return lines


def no_assist_reason(scene: Scene) -> str:
    """Why a plan has no assist: collaboration is off, no task has a CAT with an aug part (the only way to
    rely on another agent), or there are such CATs but this plan satisfies none of them through help."""
    if not scene.plan.collaboration:
        return "collaboration is off (options.collaboration), so no task is helped"
    helped = any(cat.aug is not None for agent in scene.problem.agents for cat in cats(agent.task))
    if not helped:
        return "no task relies on another agent's capabilities"
    return "no task holds through another agent's help in this plan"


def label_places(scene: Scene, label: str, limit: int = 12) -> str:
    """The nodes carrying ``label`` as text, the first ``limit`` of them."""
    members = sorted(scene.problem.labels[label])
    names = ", ".join(scene.problem.nodes[q] for q in members[:limit]) or "no node"
    return names + (f" and {len(members) - limit} more" if len(members) > limit else "")


def description(scene: Scene) -> str:
    """The text alternative: environment, every agent's route and result, the objective, the assists."""
    problem, plan = scene.problem, scene.plan
    if problem.grid is not None:
        env = f"a {problem.grid[0]} x {problem.grid[1]} grid"
    else:
        env = f"a graph of {len(problem.nodes)} nodes"
    labels = "; ".join(f"{label} at {label_places(scene, label)}" for label in scene.label_names)
    sentences = [
        f"{summary(scene)}.",
        f"Environment: {env}" + (f"; labels: {labels}." if labels else "."),
    ]
    for agent, agent_plan, path in zip(scene.agents, plan.agents, scene.paths, strict=True):
        kind = "aerial" if agent.aerial else "ground"
        task = scene.tasks.get(agent_plan.id, "unknown")
        sentences.append(
            f"{agent_line(agent_plan)}; {kind} agent; task {task}; route {route_text(scene, path)}."
        )
    if scene.assists:
        sentences.append(f"{len(scene.assists)} collaboration events:")
        sentences += [assist_line(scene, *item) + "." for item in scene.assists[:MAX_PANEL_LINES]]
    else:
        sentences.append("No collaboration events.")
    for result in plan.team_tasks:
        sentences.append("Team task " + "; ".join(team_lines(result)) + ".")
    return " ".join(sentences)
