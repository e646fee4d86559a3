"""The drawing itself: the map (environment, trajectories, visits, starts, collaboration), the legend
and the text panel, laid out on one SVG document.

A :class:`Picture` reads a :class:`Scene` and adds its layers in a fixed order (see :meth:`render`). The
hooks the viewer's script relies on are named in :mod:`planner.render.contract`.
"""

from __future__ import annotations

import itertools
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence

from planner.render.contract import ABSENT_ATTRIBUTE, POINTS_ATTRIBUTE, TRAJECTORY_CLASS
from planner.render.describe import PanelLine, description, panel_lines, route_text, summary
from planner.render.layout import MIN_TIME_FONT
from planner.render.legend import ROW_HEIGHT, draw_legend, legend_rows
from planner.render.scene import Scene
from planner.render.style import AgentStyle
from planner.render.svg import CHAR_WIDTH, FONT, SVG_NS, Svg, clip, num, pt, ranges, text_width

_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")
"""Characters XML 1.0 has no place for, not even as references; ElementTree writes them as they are."""


def _xml_characters(text: str) -> str:
    """``text`` with every character XML cannot hold replaced by U+FFFD: names (agent ids, labels) may carry
    control characters, and one raw NUL made the whole picture unreadable to every XML parser."""
    return _NOT_XML.sub("\ufffd", text)


class Picture:
    """One drawing of a scene: the map, legend and text panel, added in layers."""

    def __init__(self, scene: Scene, svg: Svg) -> None:
        self.scene = scene
        self.svg = svg

    def render(self) -> str:
        svg, lay = self.svg, self.scene.layout
        pad = 16.0
        axis = 22.0 if self.scene.problem.grid is not None else 0.0  # room for the row and column numbers
        header = 58.0
        map_x, map_y = pad + axis, header + axis
        legend = legend_rows(self.scene)
        legend_x = map_x + lay.width + 24
        legend_w = max((text_width(row.text, 12) + row.indent for row in legend), default=0.0)
        legend_h = ROW_HEIGHT * len(legend)
        panel = panel_lines(self.scene)
        panel_y = max(map_y + lay.height, header + legend_h) + 28
        width = max(
            legend_x + legend_w + pad,
            max((text_width(line.text, 12.5) + 20 for line in panel), default=0) + 2 * pad,
        )
        # The title and the summary line under it: the summary was cut on small maps (a 2x2 grid's picture
        # was 479 wide and ended "0 of 1 tasks satis").
        heading = max(text_width(self.scene.title, 18), text_width(clip(summary(self.scene), 160), 12))
        width = max(width, heading + 2 * pad)
        height = panel_y + 18.0 * len(panel) + pad
        width, height = math.ceil(width), math.ceil(height)

        root = ET.Element("svg")
        for key, value in {
            "xmlns": SVG_NS,
            "version": "1.1",
            "width": str(width),
            "height": str(height),
            "viewBox": f"0 0 {width} {height}",
            "role": "img",
            "aria-labelledby": f"{svg.id('title')} {svg.id('desc')}",
            "font-family": FONT,
            "class": "catplan-plan",
        }.items():
            root.set(key, value)
        svg.el(root, "title", {"id": svg.id("title")}, self.scene.title)
        svg.el(root, "desc", {"id": svg.id("desc")}, description(self.scene))
        self._defs(root)
        svg.el(root, "rect", {"x": 0, "y": 0, "width": width, "height": height, "fill": "#ffffff"})
        svg.el(
            root,
            "text",
            {"x": pad, "y": 28, "font-size": 18, "font-weight": "bold", "fill": "#111111"},
            self.scene.title,
        )
        svg.el(
            root,
            "text",
            {"x": pad, "y": 47, "font-size": 12, "fill": "#333333"},
            clip(summary(self.scene), 160),
        )

        world = svg.el(root, "g", {"class": "map", "transform": f"translate({num(map_x)},{num(map_y)})"})
        if self.scene.problem.grid is not None:
            self._grid(world)
            self._axes(root, map_x, map_y)
        else:
            self._graph(world)
        # Layers, bottom to top: rings under everything of the plan, the paths, the agents' opaque markers
        # over them (where several agents share a cell for many steps, no line crosses their time text),
        # the time text, the arrowheads (placed between the markers, where the move is visible), and the
        # start and assist badges last.
        badges = self._assist_layer(world)
        arrows = self._trajectory_layer(world)
        marks = svg.el(world, "g", {"class": "visits"})
        times = svg.el(world, "g", {"class": "visit-times", "text-anchor": "middle"})
        self._visit_layer(marks, times)
        world.append(arrows)
        self._start_marks(world)
        if badges is not None:
            world.append(badges)
        draw_legend(
            svg,
            root,
            legend_x,
            header,
            legend,
            scene=self.scene,
            stroke_width=self._stroke_width(),
            marker=self._marker,
        )
        self._panel(root, pad, panel_y, panel)
        ET.indent(root, space=" ")
        return _xml_characters(ET.tostring(root, encoding="unicode")) + "\n"

    def _defs(self, root: ET.Element) -> None:
        svg = self.svg
        defs = svg.el(root, "defs")
        for i, label in enumerate(self.scene.label_names):
            base, ink, kind = self.scene.label_styles[label]
            pattern = svg.el(
                defs,
                "pattern",
                {"id": svg.id(f"label{i}"), "patternUnits": "userSpaceOnUse", "width": 8, "height": 8},
            )
            svg.el(pattern, "rect", {"width": 8, "height": 8, "fill": base})
            stroke: dict[str, str | float] = {"fill": "none", "stroke": ink, "stroke-width": 1.1}
            shapes = {
                "diag": "M-2,2 L2,-2 M0,8 L8,0 M6,10 L10,6",
                "anti": "M-2,6 L2,10 M0,0 L8,8 M6,-2 L10,2",
                "cross": "M0,0 L8,8 M0,8 L8,0",
                "horiz": "M0,4 L8,4",
                "vert": "M4,0 L4,8",
                "grid": "M0,0.5 L8,0.5 M0.5,0 L0.5,8",
            }
            if kind in shapes:
                svg.el(pattern, "path", {"d": shapes[kind], **stroke})
            elif kind == "dots":
                svg.el(pattern, "circle", {"cx": 4, "cy": 4, "r": 1.4, "fill": ink})
            else:  # checker
                svg.el(pattern, "rect", {"width": 4, "height": 4, "fill": ink, "fill-opacity": 0.35})
                svg.el(
                    pattern,
                    "rect",
                    {"x": 4, "y": 4, "width": 4, "height": 4, "fill": ink, "fill-opacity": 0.35},
                )

    # ----------------------------------------------------------------------------------------- environment

    def _node_labels(self) -> list[list[int]]:
        """For every node, the indices (into label_names) of the labels it carries, in legend order."""
        per_node: list[list[int]] = [[] for _ in self.scene.problem.nodes]
        for i, label in enumerate(self.scene.label_names):
            for node in sorted(self.scene.problem.labels[label]):
                per_node[node].append(i)
        return per_node

    def _node_title(self, node: int, labels: Sequence[int]) -> str:
        names = ", ".join(self.scene.label_names[i] for i in labels)
        return f"{self.scene.problem.nodes[node]}: {names}" if names else self.scene.problem.nodes[node]

    def _grid(self, world: ET.Element) -> None:
        svg, lay = self.svg, self.scene.layout
        assert self.scene.problem.grid is not None
        rows, cols = self.scene.problem.grid
        env = svg.el(world, "g", {"class": "environment"})
        svg.el(env, "rect", {"x": 0, "y": 0, "width": lay.width, "height": lay.height, "fill": "#ffffff"})
        cell = lay.cell
        for node, labels in enumerate(self._node_labels()):
            if not labels:
                continue
            x, y = lay.centres[node][0] - cell / 2, lay.centres[node][1] - cell / 2
            group = svg.el(
                env,
                "g",
                {
                    "class": "cell",
                    "data-node": self.scene.problem.nodes[node],
                    "data-labels": str(len(labels)),
                },
            )
            svg.el(group, "title", None, self._node_title(node, labels))
            # A node with several labels is split into vertical stripes, one per label (legend order).
            stripe = cell / len(labels)
            for k, label in enumerate(labels):
                svg.el(
                    group,
                    "rect",
                    {
                        "x": x + k * stripe,
                        "y": y,
                        "width": stripe,
                        "height": cell,
                        "fill": f"url(#{svg.id(f'label{label}')})",
                    },
                )
        lines = [f"M{num(c * cell)},0 V{num(lay.height)}" for c in range(cols + 1)]
        lines += [f"M0,{num(r * cell)} H{num(lay.width)}" for r in range(rows + 1)]
        svg.el(
            env,
            "path",
            {
                "class": "grid-lines",
                "d": " ".join(lines),
                "fill": "none",
                "stroke": "#8c8c8c",
                "stroke-width": 0.8,
            },
        )

    def _axes(self, root: ET.Element, map_x: float, map_y: float) -> None:
        """Column numbers above and row numbers left of the grid; every k-th index on large grids."""
        svg, lay = self.svg, self.scene.layout
        assert self.scene.problem.grid is not None
        rows, cols = self.scene.problem.grid
        size = min(11.0, max(8.0, lay.cell * 0.5))
        step = 1 if lay.cell >= 22 else 5 if lay.cell >= 10 else 10
        group = svg.el(
            root, "g", {"class": "axes", "font-size": size, "fill": "#555555", "text-anchor": "middle"}
        )
        for c in range(0, cols, step):
            svg.el(group, "text", {"x": map_x + (c + 0.5) * lay.cell, "y": map_y - 7}, str(c))
        for r in range(0, rows, step):
            svg.el(
                group,
                "text",
                {"x": map_x - 11, "y": map_y + (r + 0.5) * lay.cell + size * 0.35},
                str(r),
            )

    def _graph(self, world: ET.Element) -> None:
        svg, lay = self.svg, self.scene.layout
        env = svg.el(world, "g", {"class": "environment"})
        radius = lay.cell * 0.45
        edge_group = svg.el(
            env,
            "g",
            {
                "class": "edges",
                "stroke": "#7a7a7a",
                "stroke-width": max(1.0, lay.cell * 0.025),
                "fill": "none",
            },
        )
        arrow = f"url(#{svg.id('edge-arrow')})"
        one_way = False  # the arrowhead is defined only if some edge is one-way
        for a, succ in enumerate(self.scene.problem.successors):
            for b in succ:
                if a == b:
                    continue  # self-transitions always exist (docs/design.md §2) and are not drawn
                both = a in self.scene.problem.successors[b]
                if both and b < a:
                    continue  # a two-way pair is one line without arrowheads
                (x1, y1), (x2, y2) = lay.centres[a], lay.centres[b]
                d = max(math.hypot(x2 - x1, y2 - y1), 1e-9)
                ux, uy = (x2 - x1) / d, (y2 - y1) / d
                attrs: dict[str, str | float] = {
                    "x1": x1 + ux * radius,
                    "y1": y1 + uy * radius,
                    "x2": x2 - ux * (radius + (0 if both else 2)),
                    "y2": y2 - uy * (radius + (0 if both else 2)),
                    "data-from": self.scene.problem.nodes[a],
                    "data-to": self.scene.problem.nodes[b],
                }
                if not both:
                    attrs["marker-end"] = arrow
                    one_way = True
                svg.el(edge_group, "line", attrs)
        if one_way:
            defs = svg.el(env, "defs")
            marker = svg.el(
                defs,
                "marker",
                {
                    "id": svg.id("edge-arrow"),
                    "viewBox": "0 0 10 10",
                    "refX": 9,
                    "refY": 5,
                    "markerWidth": 7,
                    "markerHeight": 7,
                    "markerUnits": "userSpaceOnUse" if lay.cell < 30 else "strokeWidth",
                    "orient": "auto",
                },
            )
            svg.el(marker, "path", {"d": "M0,0 L10,5 L0,10 Z", "fill": "#7a7a7a"})
        show_ids = lay.cell >= 24
        for node, labels in enumerate(self._node_labels()):
            cx, cy = lay.centres[node]
            group = svg.el(env, "g", {"class": "node", "data-node": self.scene.problem.nodes[node]})
            svg.el(group, "title", None, self._node_title(node, labels))
            if len(labels) <= 1:
                fill = f"url(#{svg.id(f'label{labels[0]}')})" if labels else "#ffffff"
                svg.el(group, "circle", {"cx": cx, "cy": cy, "r": radius, "fill": fill})
            else:
                # Several labels: one pie wedge per label, clockwise from the top, in legend order.
                share = 2 * math.pi / len(labels)
                for k, label in enumerate(labels):
                    a0, a1 = -math.pi / 2 + k * share, -math.pi / 2 + (k + 1) * share
                    start = pt(cx + radius * math.cos(a0), cy + radius * math.sin(a0))
                    end = pt(cx + radius * math.cos(a1), cy + radius * math.sin(a1))
                    wedge = f"M{pt(cx, cy)} L{start} A{num(radius)},{num(radius)} 0 0 1 {end} Z"
                    svg.el(group, "path", {"d": wedge, "fill": f"url(#{svg.id(f'label{label}')})"})
            svg.el(
                group,
                "circle",
                {"cx": cx, "cy": cy, "r": radius, "fill": "none", "stroke": "#666666", "stroke-width": 1},
            )
            if show_ids:
                svg.el(
                    group,
                    "text",
                    {
                        "x": cx,
                        "y": cy + radius + 16,
                        "font-size": 10,
                        "text-anchor": "middle",
                        "fill": "#444444",
                    },
                    clip(self.scene.problem.nodes[node], 24),
                )

    # ----------------------------------------------------------------------------------------- plan layers

    def _offset(self, agent: AgentStyle) -> float:
        """Per-agent shift of the drawn path so agents moving together stay visible side by side."""
        n = len(self.scene.agents)
        step = min(self.scene.layout.cell * 0.12, self.scene.layout.cell * 0.5 / max(n, 1))
        return (agent.index - (n - 1) / 2) * step

    def _stroke_width(self) -> float:
        return max(1.5, min(4.0, self.scene.layout.cell * 0.045))

    def _stacks(self) -> dict[int, list[int]]:
        """Which agents visit each node, in team order: their markers are stacked top to bottom there."""
        stacked: dict[int, list[int]] = {}
        for k, agent_visits in enumerate(self._visits()):
            for node in agent_visits:
                stacked.setdefault(node, []).append(k)
        return stacked

    def _stack_height(self, team_size: int) -> float:
        """The height of one marker in a node's stack of ``team_size`` markers."""
        cell = self.scene.layout.cell
        return min(cell * 0.25, cell * 0.78 / team_size)

    def _clear_of_stacks(self, a: int, b: int, stacks: dict[int, list[int]]) -> tuple[float, float, float]:
        """Where the arrowhead of a move from node ``a`` to ``b`` goes, relative to the nodes' centres: the
        middle of the part of the move between the two nodes' marker stacks, so that it covers no time text
        (the move's middle where the stacks leave no room), and the length of that part."""
        (x1, y1), (x2, y2) = self.scene.layout.centres[a], self.scene.layout.centres[b]
        length = max(math.hypot(x2 - x1, y2 - y1), 1e-9)
        ux, uy = (x2 - x1) / length, (y2 - y1) / length

        def reach(node: int) -> float:
            """How far from the node's centre a line in direction (ux, uy) leaves its stack."""
            if not self.scene.show_times:
                return 0.0  # no stacks of time text, only a final marker
            half_w = self.scene.layout.cell * 0.84 / 2
            half_h = self._stack_height(len(stacks[node])) * len(stacks[node]) / 2
            return min(half_w / abs(ux) if ux else math.inf, half_h / abs(uy) if uy else math.inf)

        leave, enter = reach(a), length - reach(b)
        if enter <= leave:
            return (x1 + x2) / 2, (y1 + y2) / 2, length
        centre = (leave + enter) / 2
        return x1 + ux * centre, y1 + uy * centre, enter - leave

    def _trajectory_layer(self, world: ET.Element) -> ET.Element:
        """The agents' paths, drawn into ``world``; their arrowheads are returned detached, for the caller
        to put over the markers."""
        svg, lay = self.svg, self.scene.layout
        layer = svg.el(world, "g", {"class": "trajectories", "fill": "none", "stroke-linecap": "round"})
        heads = ET.Element("g", {"class": "arrowheads"})
        stacks = self._stacks()
        width = self._stroke_width()
        for agent, path in zip(self.scene.agents, self.scene.paths, strict=True):
            off = self._offset(agent)
            points: list[tuple[float, float]] = []
            nodes: list[int] = []
            for node in path:
                point = (lay.centres[node][0] + off, lay.centres[node][1] + off)
                if not points or points[-1] != point:
                    points.append(point)  # a stay (self-transition) adds no segment
                    nodes.append(node)
            d = " ".join(f"{'M' if i == 0 else 'L'}{num(x)},{num(y)}" for i, (x, y) in enumerate(points))
            attrs: dict[str, str | float] = {
                "class": TRAJECTORY_CLASS,
                "data-agent": agent.id,
                "d": d or "M0,0",
                POINTS_ATTRIBUTE: " ".join(pt(x, y) for x, y in points),
                "stroke": agent.colour,
                "stroke-width": width,
                "stroke-linejoin": "round",
            }
            if agent.dash:
                attrs["stroke-dasharray"] = agent.dash
            absent = self.scene.absent[agent.index]
            if absent:  # the viewer shows the agent nowhere at these times (its trajectory's padding)
                attrs[ABSENT_ATTRIBUTE] = ranges(sorted(absent))
            element = svg.el(layer, "path", attrs)
            svg.el(element, "title", None, f"{agent.id}: {route_text(self.scene, path)}")
            # One arrowhead on every move, between the markers, shows the direction of travel.
            arrows = svg.el(heads, "g", {"class": "arrows", "data-agent": agent.id, "fill": agent.colour})
            for (a, b), ((x1, y1), (x2, y2)) in zip(
                itertools.pairwise(nodes), itertools.pairwise(points), strict=True
            ):
                mx, my, room = self._clear_of_stacks(a, b, stacks)
                # Onto this agent's shifted path, across it rather than along it (so it stays in the gap).
                d_len = max(math.hypot(x2 - x1, y2 - y1), 1e-9)
                ux, uy = (x2 - x1) / d_len, (y2 - y1) / d_len
                along = ux * off + uy * off
                mx, my = mx + off - ux * along, my + off - uy * along
                size = max(width * 1.2, min(width * 2.2, room / 2.4))  # the head fits between the stacks
                tip = (mx + ux * size, my + uy * size)
                left = (mx - ux * size - uy * size, my - uy * size + ux * size)
                right = (mx - ux * size + uy * size, my - uy * size - ux * size)
                svg.el(
                    arrows,
                    "path",
                    {
                        "d": f"M{num(tip[0])},{num(tip[1])} L{num(left[0])},{num(left[1])} "
                        f"L{num(right[0])},{num(right[1])} Z"
                    },
                )
        return heads

    def _assist_layer(self, world: ET.Element) -> ET.Element | None:
        """A ring around every node where collaboration happened, and a badge with the assists' list tags.

        The rings go into ``world`` now (under the plan); the badges are returned detached, for the caller
        to put on top of everything (None when the plan has no collaboration on the map).
        """
        svg, lay = self.svg, self.scene.layout
        by_node: dict[int, list[str]] = {}
        for tag, _, _, node in self.scene.assists:
            if node is not None:
                by_node.setdefault(node, []).append(tag)
        if not by_node:
            return None
        rings = svg.el(world, "g", {"class": "assists", "fill": "none"})
        badges = ET.Element("g", {"class": "assist-tags", "text-anchor": "middle", "font-weight": "bold"})
        cell = lay.cell
        inset = max(1.5, cell * 0.035)
        stroke = max(2.0, cell * 0.035)
        size = max(7.0, min(11.0, cell * 0.13))
        for node in sorted(by_node):
            tags = by_node[node]
            name = self.scene.problem.nodes[node]
            cx, cy = lay.centres[node]
            group = svg.el(rings, "g", {"class": "assist", "data-node": name, "data-assists": " ".join(tags)})
            svg.el(group, "title", None, f"collaboration at {name}: {', '.join(tags)}")
            if self.scene.problem.grid is not None:
                shape = "rect"
                geometry: dict[str, str | float] = {
                    "x": cx - cell / 2 + inset,
                    "y": cy - cell / 2 + inset,
                    "width": cell - 2 * inset,
                    "height": cell - 2 * inset,
                    "rx": cell * 0.2,
                }
            else:
                shape = "circle"
                geometry = {"cx": cx, "cy": cy, "r": cell * 0.45 + 2 * inset}
            svg.el(group, shape, {**geometry, "stroke": "#ffffff", "stroke-width": stroke + 2})
            svg.el(
                group,
                shape,
                {**geometry, "stroke": "#111111", "stroke-width": stroke, "stroke-dasharray": "5 3"},
            )
            text = clip(" ".join(tags), 12)
            w = text_width(text, size) + 6
            h = size + 5
            x, y = cx + cell / 2 - inset - w, cy - cell / 2 + inset - h / 2
            badge = svg.el(badges, "g", {"class": "assist-tag", "data-node": name})
            svg.el(badge, "rect", {"x": x, "y": y, "width": w, "height": h, "rx": 3, "fill": "#111111"})
            svg.el(
                badge, "text", {"x": x + w / 2, "y": y + size + 1, "font-size": size, "fill": "#ffffff"}, text
            )
        return badges

    def _visits(self) -> list[dict[int, list[int]]]:
        """For every agent, node -> the sorted time steps it occupied that node."""
        out = []
        for path, absent in zip(self.scene.paths, self.scene.absent, strict=True):
            visits: dict[int, list[int]] = {}
            for t, node in enumerate(path):
                if t not in absent:  # padding, which means nowhere (docs/design.md §9)
                    visits.setdefault(node, []).append(t)
            out.append(visits)
        return out

    def _visit_layer(self, marks: ET.Element, times: ET.Element) -> None:
        """Time steps per visited node in the agent's marker shape (the paper's Figure 4).

        Shapes go into ``marks`` (over the paths), the text into ``times`` (over them, with a halo). On
        large maps there is no time text: each agent's final node gets a filled marker instead.
        """
        svg, lay = self.svg, self.scene.layout
        cell = lay.cell
        visits = self._visits()
        if not self.scene.show_times:
            for agent, path in zip(self.scene.agents, self.scene.paths, strict=True):
                if not path:
                    continue
                off = self._offset(agent)
                name = self.scene.problem.nodes[path[-1]]
                cx, cy = lay.centres[path[-1]]
                group = svg.el(marks, "g", {"class": "final", "data-agent": agent.id, "data-node": name})
                svg.el(group, "title", None, f"{agent.id} ends at {name}")
                side = max(6.0, cell * 0.55)
                self._marker(group, agent, cx + off, cy + off, side, side * 0.7, filled=True)
            return
        stacked = self._stacks()
        width = cell * 0.84
        for node in sorted(stacked):
            team = stacked[node]
            name = self.scene.problem.nodes[node]
            height = self._stack_height(len(team))
            cx, cy = lay.centres[node]
            top = cy - height * len(team) / 2
            for row, k in enumerate(team):
                agent = self.scene.agents[k]
                text = ranges(visits[k][node])
                final = self.scene.paths[k][-1] == node
                mid = top + height * (row + 0.5)
                data = {"data-agent": agent.id, "data-node": name, "data-times": text}
                group = svg.el(marks, "g", {"class": "visit" + (" final" if final else ""), **data})
                svg.el(group, "title", None, f"{agent.id} at {name}, t = {text}")
                self._marker(group, agent, cx, mid, width, height * 0.88, filled=final)
                size = min(height * 0.64, (width - 6) / (CHAR_WIDTH * len(text) + 0.3))
                if size >= MIN_TIME_FONT:
                    halo = agent.colour if final else "#ffffff"
                    svg.el(
                        times,
                        "text",
                        {
                            "class": "visit-time",
                            **data,
                            "x": cx,
                            "y": mid + size * 0.36,
                            "font-size": size,
                            "fill": "#ffffff" if final else "#111111",
                            "stroke": halo,
                            "stroke-width": max(1.5, size * 0.22),
                            "stroke-linejoin": "round",
                            "paint-order": "stroke",
                        },
                        text,
                    )

    def _marker(
        self,
        parent: ET.Element,
        agent: AgentStyle,
        cx: float,
        cy: float,
        w: float,
        h: float,
        *,
        filled: bool,
    ) -> None:
        """The agent's shape (the paper's Figure 4: ovals for aerial agents, rectangles for ground agents)."""
        paint: dict[str, str | float] = {
            "fill": agent.colour if filled else "#ffffff",
            "fill-opacity": 1,  # opaque: the paths under a marker do not show through its time text
            "stroke": agent.colour,
            "stroke-width": max(1.0, min(2.2, h * 0.1)),
        }
        if agent.dash and not filled:
            paint["stroke-dasharray"] = " ".join(num(float(v) * 0.5) for v in agent.dash.split())
        if agent.aerial:
            self.svg.el(parent, "ellipse", {"cx": cx, "cy": cy, "rx": w / 2, "ry": h / 2, **paint})
        else:
            self.svg.el(
                parent,
                "rect",
                {
                    "x": cx - w / 2,
                    "y": cy - h / 2,
                    "width": w,
                    "height": h,
                    "rx": min(2.0, h * 0.15),
                    **paint,
                },
            )

    def _start_marks(self, world: ET.Element) -> None:
        """An "S" badge in the corner of every start node, naming the agents that start there."""
        svg, lay = self.svg, self.scene.layout
        layer = svg.el(world, "g", {"class": "starts", "text-anchor": "middle"})
        starts: dict[int, list[str]] = {}
        for agent, path in zip(self.scene.agents, self.scene.paths, strict=True):
            if path:
                starts.setdefault(path[0], []).append(agent.id)
        size = max(7.0, min(13.0, lay.cell * 0.16))
        for node in sorted(starts):
            cx, cy = lay.centres[node]
            x, y = cx - lay.cell / 2 + 1, cy - lay.cell / 2 + 1
            group = svg.el(layer, "g", {"class": "start", "data-node": self.scene.problem.nodes[node]})
            svg.el(
                group,
                "title",
                None,
                f"start of {', '.join(starts[node])} at {self.scene.problem.nodes[node]}",
            )
            side = size * 1.35
            svg.el(group, "rect", {"x": x, "y": y, "width": side, "height": side, "rx": 2, "fill": "#111111"})
            svg.el(
                group,
                "text",
                {
                    "x": x + side / 2,
                    "y": y + side / 2 + size * 0.36,
                    "font-size": size,
                    "font-weight": "bold",
                    "fill": "#ffffff",
                },
                "S",
            )

    # ------------------------------------------------------------------------------------------ text panel

    def _panel(self, root: ET.Element, x: float, y: float, lines: Sequence[PanelLine]) -> None:
        svg = self.svg
        panel = svg.el(root, "g", {"class": "panel", "font-size": 12.5, "fill": "#111111"})
        for n, line in enumerate(lines):
            top = y + 18.0 * n
            indent = 20.0 if line.kind in {"task", "agent"} else 0.0
            if line.kind == "agent" and line.agent is not None:
                self._marker(panel, self.scene.agents[line.agent], x + 7, top + 9, 13, 9, filled=True)
            attrs: dict[str, str | float] = {"x": x + indent, "y": top + 13, "class": line.kind}
            if line.kind == "heading":
                attrs["font-weight"] = "bold"
            elif line.kind == "task":
                attrs["fill"] = "#444444"
            svg.el(panel, "text", attrs, line.text)
