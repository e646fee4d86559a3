"""Pictures of plans: a problem and its plan drawn as one self-contained SVG document (issue 6).

People read a group trajectory faster as a picture, as in the paper's Figure 4 ("We show the trajectory for
the ground agents using the rectangles and show the aerial agent's trajectory with ovals. In each rectangle
and oval, we specify the exact time steps that the agent occupied the node."). :func:`render_svg` draws:

- the environment: a grid's cells, or a graph's nodes and directed edges on a deterministic layout, filled
  by label (a node with several labels is split into stripes or wedges), with a legend entry per label;
  each label has its own hatch pattern and lightness so the picture survives greyscale printing;
- every agent's trajectory as one ``<path class="trajectory" data-agent="...">`` in the agent's colour and
  dash, with arrows for the direction of motion and small per-agent offsets so shared moves stay visible;
- at each visited node, the time steps the agent occupied it ("0-1,4") in the agent's marker shape (ovals
  for aerial agents, rectangles for ground agents); thinned out on large maps, where only the start
  ("S") and the final node (a filled marker) remain;
- the plan's collaboration events (``assists``, docs/design.md §5) as rings on the map and as a list below it;
- a ``<title>`` and a ``<desc>`` that summarise the plan in words, for readers who cannot see the picture.

The function is pure and deterministic (no randomness, no clock, fixed float formatting), so its output
can be compared with a golden file. It uses only the standard library (``xml.etree.ElementTree`` does all
the escaping) and never imports web code (docs/design.md §8.1).
"""

from __future__ import annotations

import itertools
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from planner.errors import TrajectoryError
from planner.plan import AgentPlan, Assist, Plan
from planner.problem import Problem
from planner.syntax import to_text

__all__ = ["render_svg"]

SVG_NS = "http://www.w3.org/2000/svg"
FONT = "DejaVu Sans, Verdana, Arial, Helvetica, sans-serif"
CHAR_WIDTH = 0.62
"""Average advance of a character as a fraction of the font size (a safe over-estimate for sans fonts)."""

MAP_TARGET = 520.0
"""The longer side of the map aims at this many pixels; cells shrink or grow to fit, within bounds."""
MIN_CELL, MAX_CELL = 12.0, 96.0
TIME_TEXT_MAX_SIDE = 15
"""Per-node time text is drawn only up to 15 x 15 grids (or 225 graph nodes): beyond it the text is
unreadable and only the start and final marks stay (issue 6: "thin out per-cell text on large grids")."""
MIN_TIME_FONT = 5.5
MIN_TIME_CELL = 40.0
"""Cells (or graph nodes) smaller than this get no time text whatever the map's size."""
MAX_PANEL_LINES = 40
MAX_DESC_STEPS = 40
SPRING_MAX_NODES = 150
"""Graphs up to this size get spring steps (about half a second at the cap); larger ones keep the spiral."""
MAX_TEXT_CHARS = 110

# Label fills: (base, ink, pattern). Each entry differs from the others in its pattern and in the lightness
# of its base, so labels stay apart in greyscale; hues follow common map conventions when a label's name
# suggests one (water blue, goal green), see _LABEL_HINTS.
_LABEL_STYLES: tuple[tuple[str, str, str], ...] = (
    ("#b9d6f2", "#1f5f9e", "diag"),
    ("#d3ecc8", "#2e7d32", "dots"),
    ("#f7e7a1", "#8a6d00", "cross"),
    ("#dccbf0", "#6a3d9a", "horiz"),
    ("#f6c7a3", "#b4541a", "vert"),
    ("#c9c9c9", "#4a4a4a", "grid"),
    ("#f3c6dc", "#a8326e", "anti"),
    ("#e9f6f4", "#2a8076", "checker"),
)
_LABEL_HINTS: tuple[tuple[tuple[str, ...], int], ...] = (
    (("water", "river", "lake", "sea", "pond", "flood"), 0),
    (("goal", "target", "village", "destination"), 1),
    (("scenic", "photo", "view", "picture"), 2),
    (("upload", "wifi", "station", "base", "depot"), 3),
    (("supply", "supplies", "charge", "fuel"), 4),
    (("obstacle", "wall", "rock", "bridge"), 5),
)

# Agent colours: dark enough for white text on a filled marker (contrast >= 4.5:1), neighbours at different
# greyscale levels; the dash pattern (also on the marker outlines) cycles with a different period, so colour
# and dash together tell 40 agents apart even in greyscale.
_AGENT_COLOURS: tuple[str, ...] = (
    "#0b5394",
    "#c0461b",
    "#123d22",
    "#7b2d8e",
    "#9c5a00",
    "#222222",
    "#a3245f",
    "#1c6f78",
)
_AGENT_DASHES: tuple[str, ...] = ("", "8 4", "2 3", "10 3 2 3", "5 5")

# Capabilities and ids that make an agent "obviously" aerial (drawn as an oval, like the paper's Figure 4)
# or ground (a rectangle). Anything else falls back to its id, and then to a rectangle.
_AERIAL_WORDS = (
    "aerial",
    "air",
    "drone",
    "uav",
    "fly",
    "flie",
    "flight",
    "quad",
    "copter",
    "heli",
    "hover",
    "carry",
    "inspect",
)
_GROUND_WORDS = ("ground", "rover", "ugv", "wheel", "track", "legged", "truck", "tank", "crawler")


@dataclass(frozen=True)
class _AgentStyle:
    index: int
    id: str
    colour: str
    dash: str
    aerial: bool
    capabilities: tuple[str, ...]


@dataclass(frozen=True)
class _Layout:
    """Where every node is drawn: its centre and the side of the square (or circle) it occupies."""

    centres: tuple[tuple[float, float], ...]
    cell: float
    width: float
    height: float


def _num(value: float) -> str:
    """Stable float text: two decimals at most, no trailing zeros, never ``-0``."""
    text = f"{value:.2f}".rstrip("0").rstrip(".")
    return "0" if text in {"-0", ""} else text


def _pt(x: float, y: float) -> str:
    return f"{_num(x)},{_num(y)}"


def _clip(text: str, limit: int = MAX_TEXT_CHARS) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _text_width(text: str, size: float) -> float:
    return len(text) * size * CHAR_WIDTH


def _ranges(times: Sequence[int]) -> str:
    """Sorted time steps as compact text: ``[0, 1, 4, 5, 6]`` -> ``"0-1,4-6"`` (the paper's Figure 4)."""
    parts: list[str] = []
    start = prev = times[0]
    for t in times[1:]:
        if t == prev + 1:
            prev = t
            continue
        parts.append(str(start) if start == prev else f"{start}-{prev}")
        start = prev = t
    parts.append(str(start) if start == prev else f"{start}-{prev}")
    return ",".join(parts)


def _words_hit(words: Iterable[str], vocabulary: Sequence[str]) -> bool:
    """Whether a word of ``words`` (split at non-letters, so "aerial1" gives "aerial") starts with a
    vocabulary entry."""
    tokens = [token for word in words for token in re.split(r"[^a-z]+", word.lower()) if token]
    return any(token.startswith(v) for token in tokens for v in vocabulary)


def _is_aerial(agent_id: str, capabilities: Sequence[str]) -> bool:
    """Aerial (oval) or ground (rectangle), by the capabilities' roles where obvious, else by the id."""
    if _words_hit(capabilities, _AERIAL_WORDS) and not _words_hit(capabilities, _GROUND_WORDS):
        return True
    if _words_hit(capabilities, _GROUND_WORDS) and not _words_hit(capabilities, _AERIAL_WORDS):
        return False
    return _words_hit([agent_id], _AERIAL_WORDS) and not _words_hit([agent_id], _GROUND_WORDS)


def _label_styles(labels: Sequence[str]) -> dict[str, tuple[str, str, str]]:
    """A style per label: hinted labels take their conventional entry first, the rest fill in by order."""
    chosen: dict[str, int] = {}
    used: set[int] = set()
    for label in labels:
        for words, slot in _LABEL_HINTS:
            if slot not in used and _words_hit([label], words):
                chosen[label] = slot
                used.add(slot)
                break
    free = [i for i in range(len(_LABEL_STYLES)) if i not in used]
    overflow = len(_LABEL_STYLES)
    for label in labels:
        if label in chosen:
            continue
        if free:
            chosen[label] = free.pop(0)
        else:
            chosen[label] = overflow
            overflow += 1
    styles = {}
    n = len(_LABEL_STYLES)
    for label, slot in chosen.items():
        base, ink, _ = _LABEL_STYLES[slot % n]
        # Beyond eight labels, shift the pattern against the colour so the pair stays unique.
        pattern = _LABEL_STYLES[(slot + slot // n) % n][2]
        styles[label] = (base, ink, pattern)
    return styles


def _undirected_edges(successors: Sequence[Sequence[int]]) -> list[tuple[int, int]]:
    """The graph's edges without direction, self-transitions and duplicates, in a fixed order."""
    return sorted({(min(a, b), max(a, b)) for a, succ in enumerate(successors) for b in succ if a != b})


def _bfs_order(successors: Sequence[Sequence[int]]) -> list[int]:
    """Nodes in breadth-first order over the undirected skeleton, components taken in node order.

    Returned as the position rank of every node: order[node] = rank, so neighbours get nearby ranks.
    """
    neighbours: list[list[int]] = [[] for _ in successors]
    for a, b in _undirected_edges(successors):
        neighbours[a].append(b)
        neighbours[b].append(a)
    rank = [-1] * len(successors)
    count = 0
    for root in range(len(successors)):
        if rank[root] >= 0:
            continue
        rank[root] = count
        count += 1
        queue = [root]
        for node in queue:
            for other in neighbours[node]:
                if rank[other] < 0:
                    rank[other] = count
                    count += 1
                    queue.append(other)
    return rank


def _spiral(rank: Sequence[int]) -> list[tuple[float, float]]:
    """Vogel's sunflower spiral: node of rank i at radius sqrt((i + 0.5) / n), turned by the golden angle."""
    n = len(rank)
    golden = math.pi * (3 - math.sqrt(5))
    return [
        (
            round(math.sqrt((i + 0.5) / n) * math.cos(i * golden), 6),
            round(math.sqrt((i + 0.5) / n) * math.sin(i * golden), 6),
        )
        for i in rank
    ]


def _spring(
    points: Sequence[tuple[float, float]], edges: Sequence[tuple[int, int]]
) -> list[tuple[float, float]]:
    """Fruchterman-Reingold force layout, with repulsion only between nodes in neighbouring buckets.

    The bucket grid (side 2k, FR's own speed-up) keeps one step near-linear in the number of nodes; the
    temperature cools linearly over a fixed number of steps, and there is no randomness.
    """
    n = len(points)
    pos = [list(p) for p in points]
    k = math.sqrt(math.pi / n)
    steps = 100 if n <= 60 else 40
    reach = 2 * k
    for step in range(steps):
        temperature = 0.12 * (1 - step / steps) + 0.002
        disp = [[0.0, 0.0] for _ in range(n)]
        buckets: dict[tuple[int, int], list[int]] = {}
        for i, (x, y) in enumerate(pos):
            buckets.setdefault((math.floor(x / reach), math.floor(y / reach)), []).append(i)
        for (bx, by), members in sorted(buckets.items()):
            near = [j for dx in (-1, 0, 1) for dy in (-1, 0, 1) for j in buckets.get((bx + dx, by + dy), ())]
            for i in members:
                xi, yi = pos[i]
                for j in near:
                    if j == i:
                        continue
                    dx_, dy_ = xi - pos[j][0], yi - pos[j][1]
                    d = max(math.hypot(dx_, dy_), 1e-3)
                    if d < reach:
                        force = k * k / d
                        disp[i][0] += dx_ / d * force
                        disp[i][1] += dy_ / d * force
        for a, b in edges:
            dx_, dy_ = pos[a][0] - pos[b][0], pos[a][1] - pos[b][1]
            d = max(math.hypot(dx_, dy_), 1e-3)
            force = d * d / k
            disp[a][0] -= dx_ / d * force
            disp[a][1] -= dy_ / d * force
            disp[b][0] += dx_ / d * force
            disp[b][1] += dy_ / d * force
        for i in range(n):
            d = max(math.hypot(disp[i][0], disp[i][1]), 1e-9)
            move = min(d, temperature)
            pos[i][0] = round(pos[i][0] + disp[i][0] / d * move, 6)
            pos[i][1] = round(pos[i][1] + disp[i][1] / d * move, 6)
    return [(p[0], p[1]) for p in pos]


def _nearest_distance(points: Sequence[tuple[float, float]]) -> float:
    """The smallest distance between two of the points (at least two); it sizes the nodes of a graph.

    Beyond 64 points only pairs in the same or adjacent buckets are measured. The buckets are so coarse
    that there are fewer of them than points, so some pair is always measured; the answer is exact
    whenever the nearest pair is closer than a bucket's side, and a slight over-estimate otherwise.
    """
    n = len(points)
    if n <= 64:
        return max(min(math.dist(points[i], points[j]) for i in range(n) for j in range(i + 1, n)), 1e-9)
    xs = [p[0] for p in points]
    ys = [p[1] for p in points]
    side = max(max(xs) - min(xs), max(ys) - min(ys), 1e-9) / math.sqrt(n / 4)
    buckets: dict[tuple[int, int], list[int]] = {}
    for i, (x, y) in enumerate(points):
        buckets.setdefault((math.floor((x - min(xs)) / side), math.floor((y - min(ys)) / side)), []).append(i)
    best = math.inf
    for (bx, by), members in buckets.items():
        near = [j for dx in (-1, 0, 1) for dy in (-1, 0, 1) for j in buckets.get((bx + dx, by + dy), ())]
        for i in members:
            for j in near:
                if j > i:
                    best = min(best, math.dist(points[i], points[j]))
    return max(best, 1e-9)


class _Svg:
    """A thin builder over ElementTree that formats numbers once and keeps ids unique per document."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix

    def id(self, name: str) -> str:
        return f"{self.prefix}-{name}"

    @staticmethod
    def el(
        parent: ET.Element, tag: str, attrs: Mapping[str, str | float] | None = None, text: str = ""
    ) -> ET.Element:
        node = ET.SubElement(parent, tag)
        for key, value in (attrs or {}).items():
            node.set(key, value if isinstance(value, str) else _num(value))
        if text:
            node.text = text
        return node


def render_svg(problem: Problem, plan: Plan, *, title: str | None = None, id_prefix: str = "catplan") -> str:
    """Draw ``plan`` on ``problem``'s environment as SVG text (see the module docstring for what is drawn).

    ``title`` replaces the default heading; ``id_prefix`` keeps element ids unique when several pictures
    are inlined in one HTML page. Raises :class:`TrajectoryError` if a trajectory names a node the problem
    does not have.
    """
    return _Renderer(problem, plan, title, _Svg(id_prefix)).render()


class _Renderer:
    """One drawing: computes the layout once, then adds the map, legend and text panel in layers."""

    def __init__(self, problem: Problem, plan: Plan, title: str | None, svg: _Svg) -> None:
        self.problem = problem
        self.plan = plan
        self.svg = svg
        self.paths = self._trajectories()
        caps = {a.id: tuple(sorted(a.capabilities)) for a in problem.agents}
        self.agents = [
            _AgentStyle(
                index=i,
                id=a.id,
                colour=_AGENT_COLOURS[i % len(_AGENT_COLOURS)],
                dash=_AGENT_DASHES[i % len(_AGENT_DASHES)],
                aerial=_is_aerial(a.id, caps.get(a.id, ())),
                capabilities=caps.get(a.id, ()),
            )
            for i, a in enumerate(plan.agents)
        ]
        self.label_names = list(problem.labels)
        self.label_styles = _label_styles(self.label_names)
        self.layout = self._grid_layout() if problem.grid is not None else self._graph_layout()
        side = (
            max(problem.grid) if problem.grid is not None else math.isqrt(max(1, len(problem.nodes) - 1)) + 1
        )
        self.show_times = side <= TIME_TEXT_MAX_SIDE and self.layout.cell >= MIN_TIME_CELL
        self.assists = self._assists()
        self.title = title if title is not None else self._default_title()
        self.tasks = {a.id: to_text(a.task) for a in problem.agents}

    # ----------------------------------------------------------------------------------------- inputs

    def _trajectories(self) -> list[list[int]]:
        """Node indices per plan agent; a node the problem does not know is the caller's error."""
        out = []
        for i, agent in enumerate(self.plan.agents):
            nodes = []
            for t, name in enumerate(agent.trajectory):
                index = self.problem.index.get(name)
                if index is None:
                    raise TrajectoryError(f"unknown node {name!r}", f"agents[{i}].trajectory[{t}]")
                nodes.append(index)
            out.append(nodes)
        return out

    def _assists(self) -> list[tuple[str, AgentPlan, Assist, int | None]]:
        """Every assist with a reference tag ("A1"...), the agent helped and the node where it happened."""
        found = []
        for i, agent in enumerate(self.plan.agents):
            for assist in agent.assists:
                path = self.paths[i]
                node = path[assist.time] if 0 <= assist.time < len(path) else None
                found.append((assist.time, i, agent, assist, node))
        found.sort(key=lambda item: (item[0], item[1], item[3].cat))
        return [(f"A{n + 1}", agent, assist, node) for n, (_, _, agent, assist, node) in enumerate(found)]

    def _default_title(self) -> str:
        n = len(self.plan.agents)
        objective = "no objective" if self.plan.objective is None else f"objective {self.plan.objective}"
        return f"Plan for {n} agent{'s' if n != 1 else ''}: {self.plan.status}, {objective}"

    # ----------------------------------------------------------------------------------------- layout

    def _grid_layout(self) -> _Layout:
        assert self.problem.grid is not None
        rows, cols = self.problem.grid
        cell = max(MIN_CELL, min(MAX_CELL, math.floor(MAP_TARGET / max(rows, cols))))
        if max(rows, cols) <= TIME_TEXT_MAX_SIDE:
            cell = max(cell, MIN_TIME_CELL)  # room for the time text (a 15 x 15 map is then 600 px wide)
        centres = tuple(((c + 0.5) * cell, (r + 0.5) * cell) for r in range(rows) for c in range(cols))
        return _Layout(centres, float(cell), cols * cell, rows * cell)

    def _graph_layout(self) -> _Layout:
        """A deterministic layout: a spiral in breadth-first order, relaxed by spring steps when small enough.

        No randomness anywhere (the start is a fixed spiral, the number of steps is fixed, coordinates are
        rounded), so the same graph always gets the same picture.
        """
        n = len(self.problem.nodes)
        points = _spiral(_bfs_order(self.problem.successors))
        if 2 < n <= SPRING_MAX_NODES:
            points = _spring(points, _undirected_edges(self.problem.successors))
        area = max(300.0, min(760.0, 110.0 * math.sqrt(n)))
        xs = [p[0] for p in points]
        ys = [p[1] for p in points]
        span = max(max(xs) - min(xs), max(ys) - min(ys), 1e-9)
        nearest = _nearest_distance(points) if n > 1 else span
        cell = max(MIN_CELL, min(MAX_CELL, 0.8 * nearest / span * (area - MAX_CELL), area / 3))
        scale = (area - cell) / span
        centres = tuple(
            (cell / 2 + (x - min(xs)) * scale, cell / 2 + (y - min(ys)) * scale) for x, y in points
        )
        width = max(c[0] for c in centres) + cell / 2
        height = max(c[1] for c in centres) + cell / 2
        return _Layout(centres, cell, width, height)

    # ----------------------------------------------------------------------------------------- document

    def render(self) -> str:
        svg, lay = self.svg, self.layout
        pad = 16.0
        axis = 22.0 if self.problem.grid is not None else 0.0  # room for the row and column numbers
        header = 58.0
        map_x, map_y = pad + axis, header + axis
        legend_lines = self._legend_lines()
        legend_x = map_x + lay.width + 24
        legend_w = max((_text_width(text, 12) + indent for text, indent, _ in legend_lines), default=0.0)
        legend_h = 18.0 * len(legend_lines)
        panel = self._panel_lines()
        panel_y = max(map_y + lay.height, header + legend_h) + 28
        width = max(
            legend_x + legend_w + pad, max((_text_width(t, 12.5) + 20 for t, _ in panel), default=0) + 2 * pad
        )
        width = max(width, _text_width(self.title, 18) + 2 * pad)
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
        svg.el(root, "title", {"id": svg.id("title")}, self.title)
        svg.el(root, "desc", {"id": svg.id("desc")}, self._description())
        self._defs(root)
        svg.el(root, "rect", {"x": 0, "y": 0, "width": width, "height": height, "fill": "#ffffff"})
        svg.el(
            root,
            "text",
            {"x": pad, "y": 28, "font-size": 18, "font-weight": "bold", "fill": "#111111"},
            self.title,
        )
        svg.el(
            root, "text", {"x": pad, "y": 47, "font-size": 12, "fill": "#333333"}, _clip(self._summary(), 160)
        )

        world = svg.el(root, "g", {"class": "map", "transform": f"translate({_num(map_x)},{_num(map_y)})"})
        if self.problem.grid is not None:
            self._grid(world)
            self._axes(root, map_x, map_y)
        else:
            self._graph(world)
        # Layers, bottom to top: rings under everything of the plan, the agents' markers, the paths over
        # the markers (so a move is never hidden behind another agent's box), the time text with a halo
        # over the paths, and the start and assist badges last.
        badges = self._assist_layer(world)
        marks = svg.el(world, "g", {"class": "visits"})
        self._trajectory_layer(world)
        times = svg.el(world, "g", {"class": "visit-times", "text-anchor": "middle"})
        self._visit_layer(marks, times)
        self._start_marks(world)
        if badges is not None:
            world.append(badges)
        self._legend(root, legend_x, header, legend_lines)
        self._panel(root, pad, panel_y, panel)
        ET.indent(root, space=" ")
        return ET.tostring(root, encoding="unicode") + "\n"

    def _defs(self, root: ET.Element) -> None:
        svg = self.svg
        defs = svg.el(root, "defs")
        for i, label in enumerate(self.label_names):
            base, ink, kind = self.label_styles[label]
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
        per_node: list[list[int]] = [[] for _ in self.problem.nodes]
        for i, label in enumerate(self.label_names):
            for node in sorted(self.problem.labels[label]):
                per_node[node].append(i)
        return per_node

    def _node_title(self, node: int, labels: Sequence[int]) -> str:
        names = ", ".join(self.label_names[i] for i in labels)
        return f"{self.problem.nodes[node]}: {names}" if names else self.problem.nodes[node]

    def _grid(self, world: ET.Element) -> None:
        svg, lay = self.svg, self.layout
        assert self.problem.grid is not None
        rows, cols = self.problem.grid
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
                {"class": "cell", "data-node": self.problem.nodes[node], "data-labels": str(len(labels))},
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
        lines = [f"M{_num(c * cell)},0 V{_num(lay.height)}" for c in range(cols + 1)]
        lines += [f"M0,{_num(r * cell)} H{_num(lay.width)}" for r in range(rows + 1)]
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
        svg, lay = self.svg, self.layout
        assert self.problem.grid is not None
        rows, cols = self.problem.grid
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
        svg, lay = self.svg, self.layout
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
        for a, succ in enumerate(self.problem.successors):
            for b in succ:
                if a == b:
                    continue  # self-transitions always exist (docs/design.md §2) and are not drawn
                both = a in self.problem.successors[b]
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
                    "data-from": self.problem.nodes[a],
                    "data-to": self.problem.nodes[b],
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
            group = svg.el(env, "g", {"class": "node", "data-node": self.problem.nodes[node]})
            svg.el(group, "title", None, self._node_title(node, labels))
            if len(labels) <= 1:
                fill = f"url(#{svg.id(f'label{labels[0]}')})" if labels else "#ffffff"
                svg.el(group, "circle", {"cx": cx, "cy": cy, "r": radius, "fill": fill})
            else:
                # Several labels: one pie wedge per label, clockwise from the top, in legend order.
                share = 2 * math.pi / len(labels)
                for k, label in enumerate(labels):
                    a0, a1 = -math.pi / 2 + k * share, -math.pi / 2 + (k + 1) * share
                    start = _pt(cx + radius * math.cos(a0), cy + radius * math.sin(a0))
                    end = _pt(cx + radius * math.cos(a1), cy + radius * math.sin(a1))
                    wedge = f"M{_pt(cx, cy)} L{start} A{_num(radius)},{_num(radius)} 0 0 1 {end} Z"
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
                    _clip(self.problem.nodes[node], 24),
                )

    # ----------------------------------------------------------------------------------------- plan layers

    def _offset(self, agent: _AgentStyle) -> float:
        """Per-agent shift of the drawn path so agents moving together stay visible side by side."""
        n = len(self.agents)
        step = min(self.layout.cell * 0.12, self.layout.cell * 0.5 / max(n, 1))
        return (agent.index - (n - 1) / 2) * step

    def _stroke_width(self) -> float:
        return max(1.5, min(4.0, self.layout.cell * 0.045))

    def _trajectory_layer(self, world: ET.Element) -> None:
        svg, lay = self.svg, self.layout
        layer = svg.el(world, "g", {"class": "trajectories", "fill": "none", "stroke-linecap": "round"})
        width = self._stroke_width()
        for agent, path in zip(self.agents, self.paths, strict=True):
            off = self._offset(agent)
            points: list[tuple[float, float]] = []
            for node in path:
                point = (lay.centres[node][0] + off, lay.centres[node][1] + off)
                if not points or points[-1] != point:
                    points.append(point)  # a stay (self-transition) adds no segment
            d = " ".join(f"{'M' if i == 0 else 'L'}{_num(x)},{_num(y)}" for i, (x, y) in enumerate(points))
            attrs: dict[str, str | float] = {
                "class": "trajectory",
                "data-agent": agent.id,
                "d": d or "M0,0",
                "stroke": agent.colour,
                "stroke-width": width,
                "stroke-linejoin": "round",
            }
            if agent.dash:
                attrs["stroke-dasharray"] = agent.dash
            element = svg.el(layer, "path", attrs)
            svg.el(element, "title", None, f"{agent.id}: {self._route_text(path)}")
            # One arrowhead at the middle of every move shows the direction of travel.
            arrows = svg.el(layer, "g", {"class": "arrows", "data-agent": agent.id, "fill": agent.colour})
            size = width * 2.2
            for (x1, y1), (x2, y2) in itertools.pairwise(points):
                mx, my = (x1 + x2) / 2, (y1 + y2) / 2
                d_len = max(math.hypot(x2 - x1, y2 - y1), 1e-9)
                ux, uy = (x2 - x1) / d_len, (y2 - y1) / d_len
                tip = (mx + ux * size, my + uy * size)
                left = (mx - ux * size - uy * size, my - uy * size + ux * size)
                right = (mx - ux * size + uy * size, my - uy * size - ux * size)
                svg.el(
                    arrows,
                    "path",
                    {
                        "d": f"M{_num(tip[0])},{_num(tip[1])} L{_num(left[0])},{_num(left[1])} "
                        f"L{_num(right[0])},{_num(right[1])} Z"
                    },
                )

    def _assist_layer(self, world: ET.Element) -> ET.Element | None:
        """A ring around every node where collaboration happened, and a badge with the assists' list tags.

        The rings go into ``world`` now (under the plan); the badges are returned detached, for the caller
        to put on top of everything (None when the plan has no collaboration on the map).
        """
        svg, lay = self.svg, self.layout
        by_node: dict[int, list[str]] = {}
        for tag, _, _, node in self.assists:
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
            name = self.problem.nodes[node]
            cx, cy = lay.centres[node]
            group = svg.el(rings, "g", {"class": "assist", "data-node": name, "data-assists": " ".join(tags)})
            svg.el(group, "title", None, f"collaboration at {name}: {', '.join(tags)}")
            if self.problem.grid is not None:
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
            text = _clip(" ".join(tags), 12)
            w = _text_width(text, size) + 6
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
        for path in self.paths:
            visits: dict[int, list[int]] = {}
            for t, node in enumerate(path):
                visits.setdefault(node, []).append(t)
            out.append(visits)
        return out

    def _visit_layer(self, marks: ET.Element, times: ET.Element) -> None:
        """Time steps per visited node in the agent's marker shape (the paper's Figure 4).

        Shapes go into ``marks`` (under the paths), the text into ``times`` (over them, with a halo). On
        large maps there is no time text: each agent's final node gets a filled marker instead.
        """
        svg, lay = self.svg, self.layout
        cell = lay.cell
        visits = self._visits()
        if not self.show_times:
            for agent, path in zip(self.agents, self.paths, strict=True):
                if not path:
                    continue
                off = self._offset(agent)
                name = self.problem.nodes[path[-1]]
                cx, cy = lay.centres[path[-1]]
                group = svg.el(marks, "g", {"class": "final", "data-agent": agent.id, "data-node": name})
                svg.el(group, "title", None, f"{agent.id} ends at {name}")
                side = max(6.0, cell * 0.55)
                self._marker(group, agent, cx + off, cy + off, side, side * 0.7, filled=True)
            return
        # Which agents visit each node, in team order: their markers are stacked top to bottom.
        stacked: dict[int, list[int]] = {}
        for k, agent_visits in enumerate(visits):
            for node in agent_visits:
                stacked.setdefault(node, []).append(k)
        width = cell * 0.84
        for node in sorted(stacked):
            team = stacked[node]
            name = self.problem.nodes[node]
            height = min(cell * 0.25, cell * 0.78 / len(team))
            cx, cy = lay.centres[node]
            top = cy - height * len(team) / 2
            for row, k in enumerate(team):
                agent = self.agents[k]
                text = _ranges(visits[k][node])
                final = self.paths[k][-1] == node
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
        agent: _AgentStyle,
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
            "fill-opacity": 1 if filled else 0.92,
            "stroke": agent.colour,
            "stroke-width": max(1.0, min(2.2, h * 0.1)),
        }
        if agent.dash and not filled:
            paint["stroke-dasharray"] = " ".join(_num(float(v) * 0.5) for v in agent.dash.split())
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
        svg, lay = self.svg, self.layout
        layer = svg.el(world, "g", {"class": "starts", "text-anchor": "middle"})
        starts: dict[int, list[str]] = {}
        for agent, path in zip(self.agents, self.paths, strict=True):
            if path:
                starts.setdefault(path[0], []).append(agent.id)
        size = max(7.0, min(13.0, lay.cell * 0.16))
        for node in sorted(starts):
            cx, cy = lay.centres[node]
            x, y = cx - lay.cell / 2 + 1, cy - lay.cell / 2 + 1
            group = svg.el(layer, "g", {"class": "start", "data-node": self.problem.nodes[node]})
            svg.el(group, "title", None, f"start of {', '.join(starts[node])} at {self.problem.nodes[node]}")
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

    # ------------------------------------------------------------------------------------- legend and text

    def _legend_lines(self) -> list[tuple[str, float, str]]:
        """(text, indent before the text, kind) per legend row; kinds pick the swatch drawn in front."""
        rows: list[tuple[str, float, str]] = [("Labels", 0, "heading")]
        rows += [(_clip(label, 40), 26, f"label:{i}") for i, label in enumerate(self.label_names)]
        if not self.label_names:
            rows.append(("(no labels)", 0, "note"))
        rows.append(("Agents", 0, "heading"))
        for agent in self.agents:
            kind = "aerial" if agent.aerial else "ground"
            caps = ", ".join(agent.capabilities)
            rows.append(
                (_clip(f"{agent.id} ({kind}{': ' + caps if caps else ''})", 48), 50, f"agent:{agent.index}")
            )
        rows.append(("Marks", 0, "heading"))
        rows.append(("start", 26, "mark:start"))
        rows.append(("final node (filled)", 26, "mark:final"))
        if self.show_times:
            rows.append(("time steps at the node", 26, "mark:times"))
        rows.append(("collaboration (see list)", 26, "mark:assist"))
        return rows

    def _legend(self, root: ET.Element, x: float, y: float, rows: Sequence[tuple[str, float, str]]) -> None:
        svg = self.svg
        legend = svg.el(root, "g", {"class": "legend", "font-size": 12, "fill": "#111111"})
        for n, (text, indent, kind) in enumerate(rows):
            top = y + 18.0 * n
            base = top + 13
            if kind == "heading":
                svg.el(legend, "text", {"x": x, "y": base, "font-weight": "bold"}, text)
                continue
            group = svg.el(legend, "g", {"class": kind.split(":")[0] + "-entry"})
            what, _, ref = kind.partition(":")
            if what == "label":
                label = self.label_names[int(ref)]
                group.set("class", "legend-label")
                group.set("data-label", label)
                svg.el(
                    group,
                    "rect",
                    {
                        "x": x,
                        "y": top + 2,
                        "width": 20,
                        "height": 13,
                        "fill": f"url(#{svg.id(f'label{ref}')})",
                        "stroke": "#666666",
                        "stroke-width": 0.8,
                    },
                )
            elif what == "agent":
                agent = self.agents[int(ref)]
                group.set("class", "legend-agent")
                group.set("data-agent", agent.id)
                line: dict[str, str | float] = {
                    "x1": x,
                    "y1": top + 9,
                    "x2": x + 28,
                    "y2": top + 9,
                    "stroke": agent.colour,
                    "stroke-width": self._stroke_width(),
                }
                if agent.dash:
                    line["stroke-dasharray"] = agent.dash
                svg.el(group, "line", line)
                self._marker(group, agent, x + 38, top + 9, 14, 10, filled=False)
            elif kind == "mark:start":
                svg.el(
                    group,
                    "rect",
                    {"x": x + 3, "y": top + 1, "width": 15, "height": 15, "rx": 2, "fill": "#111111"},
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
            elif kind == "mark:final":
                svg.el(
                    group,
                    "rect",
                    {"x": x, "y": top + 3, "width": 20, "height": 12, "rx": 2, "fill": "#444444"},
                )
            elif kind == "mark:times":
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
                svg.el(
                    group,
                    "text",
                    {"x": x + 10, "y": top + 12, "font-size": 8, "text-anchor": "middle"},
                    "0-1",
                )
            elif kind == "mark:assist":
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
            svg.el(group, "text", {"x": x + indent, "y": base}, text)

    def _summary(self) -> str:
        plan = self.plan
        done = sum(1 for a in plan.agents if a.satisfied)
        parts = [f"status {plan.status}"]
        if plan.objective is not None:
            parts.append(f"objective {plan.objective}")
        if plan.bound is not None:
            parts.append(f"bound {_num(plan.bound)}")
        parts.append(f"horizon T_p = {plan.horizon}")
        parts.append(f"{done} of {len(plan.agents)} tasks satisfied")
        parts.append(f"encoding {plan.encoding}")
        if not plan.collaboration:
            parts.append("collaboration off")
        return " · ".join(parts)

    def _route_text(self, path: Sequence[int]) -> str:
        """A trajectory as words: "2,2 (t 0) → 1,2 (t 1-2) → ..." (stays are folded into one entry)."""
        steps: list[str] = []
        t = 0
        while t < len(path):
            end = t
            while end + 1 < len(path) and path[end + 1] == path[t]:
                end += 1
            when = str(t) if end == t else f"{t}-{end}"
            steps.append(f"{self.problem.nodes[path[t]]} (t {when})")
            t = end + 1
        if len(steps) > MAX_DESC_STEPS:
            steps = [*steps[: MAX_DESC_STEPS - 1], f"… {len(steps) - MAX_DESC_STEPS + 1} more", steps[-1]]
        return " → ".join(steps) if steps else "no trajectory"

    def _agent_line(self, agent_plan: AgentPlan) -> str:
        verdict = "satisfied" if agent_plan.satisfied else "NOT satisfied"
        line = (
            f"{agent_plan.id}: task {verdict}, {agent_plan.motion_cost} move"
            f"{'s' if agent_plan.motion_cost != 1 else ''}, performance {agent_plan.performance}"
        )
        return line

    def _assist_line(self, tag: str, agent_plan: AgentPlan, assist: Assist, node: int | None) -> str:
        where = f" at {self.problem.nodes[node]}" if node is not None else ""
        helpers = ", ".join(assist.helpers) or "no one"
        return f"{tag}  t = {assist.time}{where}: {helpers} helped {agent_plan.id} with {assist.cat}"

    def _panel_lines(self) -> list[tuple[str, str]]:
        """(text, kind) for the panel below the map: per-agent results, then every collaboration event."""
        lines: list[tuple[str, str]] = [("Agents", "heading")]
        for i, agent_plan in enumerate(self.plan.agents):
            lines.append((_clip(self._agent_line(agent_plan)), f"agent:{i}"))
            if agent_plan.id in self.tasks:
                lines.append((_clip(f"task {self.tasks[agent_plan.id]}", MAX_TEXT_CHARS - 3), "task"))
        if not self.plan.agents:
            lines.append(("no plan: no trajectories to draw", "note"))
        lines.append(
            (f"Collaboration ({len(self.assists)} assist{'s' if len(self.assists) != 1 else ''})", "heading")
        )
        shown = self.assists if len(self.assists) <= MAX_PANEL_LINES else self.assists[: MAX_PANEL_LINES - 1]
        lines += [(_clip(self._assist_line(*item)), "assist") for item in shown]
        if len(shown) < len(self.assists):
            lines.append((f"… and {len(self.assists) - len(shown)} more", "note"))
        if not self.assists:
            lines.append(("none: no task relies on another agent's capabilities", "note"))
        return lines

    def _panel(self, root: ET.Element, x: float, y: float, lines: Sequence[tuple[str, str]]) -> None:
        svg = self.svg
        panel = svg.el(root, "g", {"class": "panel", "font-size": 12.5, "fill": "#111111"})
        for n, (text, kind) in enumerate(lines):
            top = y + 18.0 * n
            what, _, ref = kind.partition(":")
            indent = 20.0 if what in {"task", "agent"} else 0.0
            if what == "agent":
                self._marker(panel, self.agents[int(ref)], x + 7, top + 9, 13, 9, filled=True)
            attrs: dict[str, str | float] = {"x": x + indent, "y": top + 13, "class": what}
            if kind == "heading":
                attrs["font-weight"] = "bold"
            elif kind == "task":
                attrs["fill"] = "#444444"
            svg.el(panel, "text", attrs, text)

    def _label_places(self, label: str, limit: int = 12) -> str:
        """The nodes carrying ``label`` as text, the first ``limit`` of them."""
        members = sorted(self.problem.labels[label])
        names = ", ".join(self.problem.nodes[q] for q in members[:limit]) or "no node"
        return names + (f" and {len(members) - limit} more" if len(members) > limit else "")

    def _description(self) -> str:
        """The text alternative: environment, every agent's route and result, the objective, the assists."""
        problem, plan = self.problem, self.plan
        if problem.grid is not None:
            env = f"a {problem.grid[0]} x {problem.grid[1]} grid"
        else:
            env = f"a graph of {len(problem.nodes)} nodes"
        labels = "; ".join(f"{label} at {self._label_places(label)}" for label in self.label_names)
        sentences = [
            f"{self._summary()}.",
            f"Environment: {env}" + (f"; labels: {labels}." if labels else "."),
        ]
        for agent, agent_plan, path in zip(self.agents, plan.agents, self.paths, strict=True):
            kind = "aerial" if agent.aerial else "ground"
            task = self.tasks.get(agent_plan.id, "unknown")
            sentences.append(
                f"{self._agent_line(agent_plan)}; {kind} agent; task {task}; route {self._route_text(path)}."
            )
        if self.assists:
            sentences.append(f"{len(self.assists)} collaboration events:")
            sentences += [self._assist_line(*item) + "." for item in self.assists[:MAX_PANEL_LINES]]
        else:
            sentences.append("No collaboration events.")
        return " ".join(sentences)
