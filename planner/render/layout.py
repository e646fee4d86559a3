"""Where every node of the environment is drawn: a grid's cells, or a deterministic layout of a graph.

No randomness anywhere (a graph starts from a fixed spiral and relaxes by a fixed number of spring steps,
coordinates are rounded), so the same problem always gets the same picture.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from planner.problem import Problem

MAP_TARGET = 520.0
"""The longer side of the map aims at this many pixels; cells shrink or grow to fit, within bounds."""
MIN_CELL, MAX_CELL = 12.0, 96.0
TIME_TEXT_MAX_SIDE = 15
"""Per-node time text is drawn only up to 15 x 15 grids (or 225 graph nodes): beyond it the text is
unreadable and only the start and final marks stay (issue 6: "thin out per-cell text on large grids")."""
MIN_TIME_FONT = 5.5
MIN_TIME_CELL = 40.0
"""Cells (or graph nodes) smaller than this get no time text whatever the map's size."""
SPRING_MAX_NODES = 150
"""Graphs up to this size get spring steps (about half a second at the cap); larger ones keep the spiral."""


@dataclass(frozen=True)
class Layout:
    """Where every node is drawn: its centre and the side of the square (or circle) it occupies."""

    centres: tuple[tuple[float, float], ...]
    cell: float
    width: float
    height: float


def grid_layout(problem: Problem) -> Layout:
    """Square cells, as large as :data:`MAP_TARGET` allows within the cell bounds."""
    if problem.grid is None:
        raise ValueError("grid_layout needs a grid problem")
    rows, cols = problem.grid
    cell = max(MIN_CELL, min(MAX_CELL, math.floor(MAP_TARGET / max(rows, cols))))
    if max(rows, cols) <= TIME_TEXT_MAX_SIDE:
        cell = max(cell, MIN_TIME_CELL)  # room for the time text (a 15 x 15 map is then 600 px wide)
    centres = tuple(((c + 0.5) * cell, (r + 0.5) * cell) for r in range(rows) for c in range(cols))
    return Layout(centres, float(cell), cols * cell, rows * cell)


def graph_layout(problem: Problem) -> Layout:
    """A deterministic layout: a spiral in breadth-first order, relaxed by spring steps when small enough.

    No randomness anywhere (the start is a fixed spiral, the number of steps is fixed, coordinates are
    rounded), so the same graph always gets the same picture.
    """
    n = len(problem.nodes)
    points = spiral(bfs_order(problem.successors))
    if 2 < n <= SPRING_MAX_NODES:
        points = spring(points, undirected_edges(problem.successors))
    area = max(300.0, min(760.0, 110.0 * math.sqrt(n)))
    xs = [p[0] for p in points]
    ys = [p[1] for p in points]
    span = max(max(xs) - min(xs), max(ys) - min(ys), 1e-9)
    nearest = nearest_distance(points) if n > 1 else span
    cell = max(MIN_CELL, min(MAX_CELL, 0.8 * nearest / span * (area - MAX_CELL), area / 3))
    scale = (area - cell) / span
    centres = tuple((cell / 2 + (x - min(xs)) * scale, cell / 2 + (y - min(ys)) * scale) for x, y in points)
    width = max(c[0] for c in centres) + cell / 2
    height = max(c[1] for c in centres) + cell / 2
    return Layout(centres, cell, width, height)


def undirected_edges(successors: Sequence[Sequence[int]]) -> list[tuple[int, int]]:
    """The graph's edges without direction, self-transitions and duplicates, in a fixed order."""
    return sorted({(min(a, b), max(a, b)) for a, succ in enumerate(successors) for b in succ if a != b})


def bfs_order(successors: Sequence[Sequence[int]]) -> list[int]:
    """Nodes in breadth-first order over the undirected skeleton, components taken in node order.

    Returned as the position rank of every node: order[node] = rank, so neighbours get nearby ranks.
    """
    neighbours: list[list[int]] = [[] for _ in successors]
    for a, b in undirected_edges(successors):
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


def spiral(rank: Sequence[int]) -> list[tuple[float, float]]:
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


def spring(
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


def nearest_distance(points: Sequence[tuple[float, float]]) -> float:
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
