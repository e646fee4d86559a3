"""Seeded random problem generators, for benchmarks and cross-checks between encodings.

* :func:`figure3_problem` is the paper's Figure 3 experiment: a square grid with about 60% Water and 1% each
  of Upload, Scenic and Goal (at least one of each), one aerial and two ground agents at random nodes, and
  the case-study tasks.
* :func:`random_small_problem` draws small instances that exercise every operator, CAT parts with counts
  0 to 2, negation and both collaboration settings, small enough for the paper's MIP.

They return the problem as a plain dict in the JSON form of docs/design.md §2, to be posted as it is.
"""

from __future__ import annotations

import random
from typing import Any

AERIAL_TASK = "F[0,6] (<Scenic> & F[0,4] <Upload, {WiFi,1}>)"
GROUND_TASK = "F[0,10] <Goal> & G[0,10] <!Water, {carry,1}, {wheels,1}>"


def figure3_problem(size: int, seed: int, *, collaboration: bool = True) -> dict[str, Any]:
    """A ``size`` x ``size`` random environment of the paper's Figure 3 with the case-study team.

    Upload, Scenic and Goal are placed on distinct nodes (``max(1, round(1% of nodes))`` each); about 60% of
    the remaining nodes are Water. Agents start on random dry nodes: the paper says only "random initial
    nodes"; a ground agent starting in Water could not satisfy its always-task at time 0 whatever the plan,
    which measures nothing.
    """
    rng = random.Random(seed)
    environment, dry = _figure3_world(rng, size)
    starts = [rng.choice(dry) for _ in range(3)]
    return {
        "environment": environment,
        "agents": [
            {"id": "aerial1", "capabilities": ["carry"], "start": starts[0], "task": AERIAL_TASK},
            {"id": "ground1", "capabilities": ["WiFi", "wheels"], "start": starts[1], "task": GROUND_TASK},
            {"id": "ground2", "capabilities": ["WiFi", "wheels"], "start": starts[2], "task": GROUND_TASK},
        ],
        "options": {"M": 50, "collaboration": collaboration},
    }


def _figure3_world(rng: random.Random, size: int) -> tuple[dict[str, Any], list[str]]:
    """The grid of the paper's Figure 3 drawn from ``rng``, and its dry nodes (in shuffled order).

    Upload, Scenic and Goal on distinct nodes (``max(1, round(1% of nodes))`` each); about 60% of the
    remaining nodes are Water.
    """
    nodes = [f"{r},{c}" for r in range(size) for c in range(size)]
    rng.shuffle(nodes)
    each = max(1, round(0.01 * len(nodes)))
    upload, scenic, goal = nodes[:each], nodes[each : 2 * each], nodes[2 * each : 3 * each]
    water = nodes[3 * each : 3 * each + round(0.6 * len(nodes))]
    wet = set(water)
    environment = {
        "grid": {"rows": size, "cols": size},
        "labels": {
            "Water": sorted(water),
            "Goal": sorted(goal),
            "Scenic": sorted(scenic),
            "Upload": sorted(upload),
        },
    }
    return environment, [n for n in nodes if n not in wet]


CAPABILITIES = ("carry", "wifi", "wheels")
LABELS = ("A", "B", "C")


def _random_cat(rng: random.Random) -> str:
    label = ("!" if rng.random() < 0.3 else "") + rng.choice(LABELS)
    parts = []
    if rng.random() < 0.7:
        parts.append(f"{{{rng.choice(CAPABILITIES)},{rng.randint(0, 2)}}}")
        if rng.random() < 0.5:
            parts.append(f"{{{rng.choice(CAPABILITIES)},{rng.randint(0, 2)}}}")
    elif rng.random() < 0.2:
        parts += ["{}", f"{{{rng.choice(CAPABILITIES)},{rng.randint(0, 2)}}}"]
    return "<" + ", ".join([label, *parts]) + ">"


def _random_formula(rng: random.Random, budget: int, max_horizon: int) -> str:
    """Formula text with horizon at most ``max_horizon``, using every operator of docs/design.md §3.1."""
    if budget <= 1 or rng.random() < 0.2:
        roll = rng.random()
        return "true" if roll < 0.04 else "false" if roll < 0.08 else _random_cat(rng)
    op = rng.choice(["!", "&", "|", "->", "F", "G", "U", "F", "G", "U"])
    if op == "!":
        return f"!({_random_formula(rng, budget - 1, max_horizon)})"
    if op in ("&", "|", "->"):
        left = _random_formula(rng, budget // 2, max_horizon)
        right = _random_formula(rng, budget - budget // 2 - 1, max_horizon)
        return f"({left}) {op} ({right})"
    if max_horizon == 0:
        return _random_formula(rng, budget - 1, 0)
    b = rng.randint(0, min(3, max_horizon))
    a = rng.randint(0, b)
    if op == "U":
        left = _random_formula(rng, budget // 2, max_horizon - b)
        right = _random_formula(rng, budget - budget // 2 - 1, max_horizon - b)
        return f"({left}) U[{a},{b}] ({right})"
    return f"{op}[{a},{b}] ({_random_formula(rng, budget - 1, max_horizon - b)})"


def random_small_problem(
    seed: int,
    *,
    max_side: int = 5,
    max_agents: int = 4,
    max_horizon: int = 8,
    budget: int = 7,
) -> dict[str, Any]:
    """A small random instance: a grid of 2x2 up to ``max_side`` squared, 2 to ``max_agents`` agents with
    random capabilities and random formulas (horizon at most ``max_horizon``), collaboration on or off."""
    rng = random.Random(seed)
    rows, cols = rng.randint(2, max_side), rng.randint(2, max_side)
    nodes = [f"{r},{c}" for r in range(rows) for c in range(cols)]
    labels = {label: sorted(rng.sample(nodes, rng.randint(0, max(1, len(nodes) // 3)))) for label in LABELS}
    agents = []
    for i in range(rng.randint(2, max_agents)):
        caps = sorted(c for c in CAPABILITIES if rng.random() < 0.5)
        agents.append(
            {
                "id": f"r{i}",
                "capabilities": caps,
                "start": rng.choice(nodes),
                "task": _random_formula(rng, rng.randint(2, budget), max_horizon),
            }
        )
    return {
        "environment": {"grid": {"rows": rows, "cols": cols}, "labels": labels},
        "agents": agents,
        "options": {"M": 50, "collaboration": rng.random() < 0.7},
    }


def team_problem(n_agents: int, size: int, horizon: int, seed: int) -> dict[str, Any]:
    """A Figure-3-style world with a larger team: the benchmark family of ``bench/team_scale.py``.

    The grid is ``size`` x ``size`` with about 60% Water and 1% each of Goal, Scenic and Upload (at least one
    of each), as :func:`figure3_problem`. The team has one aerial carrier (``carry``) for every two ground
    agents (``WiFi``, ``wheels``): ``round(n_agents / 3)`` aerial agents, at least one, and the rest ground.
    The tasks are the case study's with their windows stretched to ``horizon``: aerial
    ``F[0,a] (<Scenic> & F[0,u] <Upload, {WiFi,1}>)`` with ``a = 6 * horizon // 10`` and ``u = horizon - a``,
    ground ``F[0,T] <Goal> & G[0,T] <!Water, {carry,1}, {wheels,1}>``. Starts are random dry nodes, M = 50,
    or ``horizon + 1`` for a horizon of 50 or more (M must exceed the horizon: with M = 50 always, the
    worlds at the service's caps, T = 98, were invalid problems).
    """
    if n_agents < 1 or size < 2 or horizon < 1:
        raise ValueError("team_problem needs at least one agent, a 2x2 grid and a horizon of at least 1")
    rng = random.Random(seed)
    environment, unsorted_dry = _figure3_world(rng, size)
    dry = sorted(unsorted_dry)
    n_aerial = max(1, round(n_agents / 3))
    a = 6 * horizon // 10
    aerial_task = f"F[0,{a}] (<Scenic> & F[0,{horizon - a}] <Upload, {{WiFi,1}}>)"
    ground_task = f"F[0,{horizon}] <Goal> & G[0,{horizon}] <!Water, {{carry,1}}, {{wheels,1}}>"
    agents = []
    for i in range(n_agents):
        aerial = i < n_aerial
        agents.append(
            {
                "id": f"aerial{i + 1}" if aerial else f"ground{i - n_aerial + 1}",
                "capabilities": ["carry"] if aerial else ["WiFi", "wheels"],
                "start": rng.choice(dry),
                "task": aerial_task if aerial else ground_task,
            }
        )
    return {
        "environment": environment,
        "agents": agents,
        "options": {"M": max(50, horizon + 1)},
    }


def sites_problem(n_sites: int, agents_per_site: int, size: int, horizon: int, seed: int) -> dict[str, Any]:
    """A fleet spread over ``n_sites`` sites that no agent can travel between: site s is
    :func:`team_problem` ``(agents_per_site, size, horizon, seed * 1000 + s)``, given as one graph of
    disjoint grids. Its nodes are ``"s<s>/<row>,<col>"`` and its agents ``"s<s>/<id>"``; agents of two sites
    are never in one independent group of the ``cpsat`` encoding (docs/design.md §4.1). The benchmark
    family of ``bench/team_scale.py --sites``."""
    if n_sites < 1:
        raise ValueError("sites_problem needs at least one site")
    nodes: list[str] = []
    edges: list[list[str]] = []
    labels: dict[str, list[str]] = {}
    agents: list[dict[str, Any]] = []
    for site in range(n_sites):
        world = team_problem(agents_per_site, size, horizon, seed * 1000 + site)

        def name(node: str, site: int = site) -> str:
            return f"s{site}/{node}"

        for r in range(size):
            for c in range(size):
                nodes.append(name(f"{r},{c}"))
                if c + 1 < size:
                    edges.append([name(f"{r},{c}"), name(f"{r},{c + 1}")])
                if r + 1 < size:
                    edges.append([name(f"{r},{c}"), name(f"{r + 1},{c}")])
        for label, carriers in world["environment"]["labels"].items():
            labels.setdefault(label, []).extend(name(node) for node in carriers)
        for agent in world["agents"]:
            agents.append({**agent, "id": name(agent["id"]), "start": name(agent["start"])})
    return {
        "environment": {"graph": {"nodes": nodes, "edges": edges, "undirected": True}, "labels": labels},
        "agents": agents,
        "options": {"M": max(50, horizon + 1)},  # team_problem's M
    }


def team_tasks_problem(n_agents: int, size: int, horizon: int, seed: int) -> dict[str, Any]:
    """:func:`team_problem` with two soft team tasks (docs/design.md §10) of weight M: no wheeled agent on a
    Goal until a carrier has been on Scenic, and at some step two wheeled agents on one Goal node. The
    benchmark family of ``bench/team_tasks.py`` and ``bench/team_scale.py --team-tasks``."""
    data = team_problem(n_agents, size, horizon, seed)
    data["team_tasks"] = [
        {
            "id": "scenic-first",
            "task": f"count(wheels @ Goal) <= 0 U[0,{horizon}] count(carry @ Scenic) >= 1",
        },
        {"id": "meet-at-goal", "task": f"F[0,{horizon}] count(wheels @ Goal) >= 2"},
    ]
    return data
