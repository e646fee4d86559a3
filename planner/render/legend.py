"""The legend beside the map: one typed row per label, per agent and per kind of mark.

Each row says what it stands for (:class:`LabelRow` a label's fill, :class:`AgentRow` an agent's line and
marker, :class:`MarkRow` one of the marks on the map); :func:`draw_legend` draws the swatch each kind of row
needs in front of its text.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from planner.render.scene import Scene
from planner.render.style import AgentStyle
from planner.render.svg import Svg, clip

ROW_HEIGHT = 18.0


@dataclass(frozen=True)
class Heading:
    text: str
    indent: float = 0


@dataclass(frozen=True)
class Note:
    text: str
    indent: float = 0


@dataclass(frozen=True)
class LabelRow:
    """A label's fill; ``label`` indexes :attr:`Scene.label_names` (and the label's pattern id)."""

    text: str
    label: int
    indent: float = 26


@dataclass(frozen=True)
class AgentRow:
    """An agent's line and marker; ``agent`` indexes :attr:`Scene.agents`."""

    text: str
    agent: int
    indent: float = 50


Mark = Literal["start", "final", "times", "assist"]


@dataclass(frozen=True)
class MarkRow:
    """One of the marks drawn on the map."""

    text: str
    mark: Mark
    indent: float = 26


LegendRow = Heading | Note | LabelRow | AgentRow | MarkRow

MarkerFn = Callable[..., None]
"""Draws an agent's marker: ``(parent, agent, cx, cy, w, h, *, filled)``."""


def legend_rows(scene: Scene) -> list[LegendRow]:
    """The legend's rows, top to bottom: labels, agents, marks."""
    rows: list[LegendRow] = [Heading("Labels")]
    rows += [LabelRow(clip(label, 40), i) for i, label in enumerate(scene.label_names)]
    if not scene.label_names:
        rows.append(Note("(no labels)"))
    rows.append(Heading("Agents"))
    for agent in scene.agents:
        kind = "aerial" if agent.aerial else "ground"
        caps = ", ".join(agent.capabilities)
        rows.append(AgentRow(clip(f"{agent.id} ({kind}{': ' + caps if caps else ''})", 48), agent.index))
    rows.append(Heading("Marks"))
    rows.append(MarkRow("start", "start"))
    rows.append(MarkRow("final node (filled)", "final"))
    if scene.show_times:
        rows.append(MarkRow("time steps at the node", "times"))
    rows.append(MarkRow("collaboration (see list)", "assist"))
    return rows


def draw_legend(
    svg: Svg,
    root: ET.Element,
    x: float,
    y: float,
    rows: Sequence[LegendRow],
    *,
    scene: Scene,
    stroke_width: float,
    marker: MarkerFn,
) -> None:
    """Draw ``rows`` from (x, y) down, each with its swatch in front of its text."""
    legend = svg.el(root, "g", {"class": "legend", "font-size": 12, "fill": "#111111"})
    for n, row in enumerate(rows):
        top = y + ROW_HEIGHT * n
        base = top + 13
        if isinstance(row, Heading):
            svg.el(legend, "text", {"x": x, "y": base, "font-weight": "bold"}, row.text)
            continue
        if isinstance(row, LabelRow):
            label = scene.label_names[row.label]
            group = svg.el(legend, "g", {"class": "legend-label", "data-label": label})
            _label_swatch(svg, group, x, top, row.label)
        elif isinstance(row, AgentRow):
            agent = scene.agents[row.agent]
            group = svg.el(legend, "g", {"class": "legend-agent", "data-agent": agent.id})
            _agent_swatch(svg, group, x, top, agent, stroke_width, marker)
        elif isinstance(row, MarkRow):
            group = svg.el(legend, "g", {"class": "mark-entry"})
            _mark_swatch(svg, group, x, top, row.mark)
        else:
            group = svg.el(legend, "g", {"class": "note-entry"})
        svg.el(group, "text", {"x": x + row.indent, "y": base}, row.text)


def _label_swatch(svg: Svg, group: ET.Element, x: float, top: float, label: int) -> None:
    svg.el(
        group,
        "rect",
        {
            "x": x,
            "y": top + 2,
            "width": 20,
            "height": 13,
            "fill": f"url(#{svg.id(f'label{label}')})",
            "stroke": "#666666",
            "stroke-width": 0.8,
        },
    )


def _agent_swatch(
    svg: Svg,
    group: ET.Element,
    x: float,
    top: float,
    agent: AgentStyle,
    stroke_width: float,
    marker: MarkerFn,
) -> None:
    line: dict[str, str | float] = {
        "x1": x,
        "y1": top + 9,
        "x2": x + 28,
        "y2": top + 9,
        "stroke": agent.colour,
        "stroke-width": stroke_width,
    }
    if agent.dash:
        line["stroke-dasharray"] = agent.dash
    svg.el(group, "line", line)
    marker(group, agent, x + 38, top + 9, 14, 10, filled=False)


def _mark_swatch(svg: Svg, group: ET.Element, x: float, top: float, mark: Mark) -> None:
    if mark == "start":
        svg.el(
            group, "rect", {"x": x + 3, "y": top + 1, "width": 15, "height": 15, "rx": 2, "fill": "#111111"}
        )
        svg.el(
            group,
            "text",
            {
                "x": x + 10.5,
                "y": top + 13,
                "font-size": 11,
                "font-weight": "bold",
                "fill": "#ffffff",
                "text-anchor": "middle",
            },
            "S",
        )
    elif mark == "final":
        svg.el(group, "rect", {"x": x, "y": top + 3, "width": 20, "height": 12, "rx": 2, "fill": "#444444"})
    elif mark == "times":
        svg.el(
            group,
            "rect",
            {
                "x": x,
                "y": top + 2,
                "width": 20,
                "height": 13,
                "rx": 2,
                "fill": "#ffffff",
                "stroke": "#444444",
            },
        )
        svg.el(group, "text", {"x": x + 10, "y": top + 12, "font-size": 8, "text-anchor": "middle"}, "0-1")
    else:  # assist
        svg.el(
            group,
            "rect",
            {
                "x": x + 1,
                "y": top + 1,
                "width": 18,
                "height": 15,
                "rx": 4,
                "fill": "none",
                "stroke": "#111111",
                "stroke-width": 2,
                "stroke-dasharray": "4 2",
            },
        )
