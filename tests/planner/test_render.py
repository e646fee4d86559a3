"""The SVG picture of a plan (planner.render, issue 6): structure, contents, scaling, escaping, golden file.

Every assertion reads the SVG back with xml.etree, so it tests what a browser would get. The case-study plan
is the paper's Figure 4 story built by hand (and checked against the reference evaluator below); its picture
is compared with ``tests/planner/golden/case_study_3_agents_cat.svg``. After an intended change to the
drawing, rewrite the golden file with::

    CATPLAN_UPDATE_GOLDEN=1 .venv/bin/pytest tests/planner/test_render.py

and look at it (e.g. ``rsvg-convert`` it to PNG) before committing. The same run rewrites the README's copy,
``docs/case_study_plan.svg``; redraw ``docs/case_study_plan.png`` from it with
``rsvg-convert -z 1.5 docs/case_study_plan.svg -o docs/case_study_plan.png``.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import time
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest

from planner.errors import TrajectoryError
from planner.evaluator import evaluate
from planner.plan import Plan
from planner.problem import Problem, load_problem
from planner.render import render_svg
from planner.render.contract import (
    ABSENT_ATTRIBUTE,
    ASSIST_SELECTORS,
    DATA_ATTRIBUTES,
    MAP_SELECTOR,
    POINTS_ATTRIBUTE,
    TRAJECTORY_CLASS,
    TRAJECTORY_SELECTOR,
    VIEWER_HOOKS,
    VISIT_SELECTORS,
)
from planner.render.style import label_styles
from planner.render.svg import text_width
from tests.conftest import ROOT, fixture

NS = {"s": "http://www.w3.org/2000/svg"}
GOLDEN = Path(__file__).parent / "golden" / "case_study_3_agents_cat.svg"
DOCS_SVG = ROOT / "docs" / "case_study_plan.svg"
CASE_STUDY_TITLE = "Case study: one aerial and two ground agents with CATs (the paper's Figure 4)"
WATER_CAT = "<!Water, {carry,1}, {wheels,1}>"
UPLOAD_CAT = "<Upload, {WiFi,1}>"

# The paper's Figure 4 story on the case-study grid (tests/fixtures/README.md), by hand.
#   t:        0      1      2      3      4      5      6      7      8      9      10
FIGURE_4 = {
    # over the water "1,2" at t=1 (carrying ground1) and t=2 (carrying ground2), to Scenic "0,0" (t=5..7),
    # then to "0,2" where the ground agents' WiFi uploads the picture at t=10: 6 moves.
    "aerial1": ["2,2", "1,2", "1,2", "1,1", "1,0", "0,0", "0,0", "0,0", "0,1", "0,1", "0,2"],
    # carried over "1,2" at t=1, on Goal "0,2" from t=2: 2 moves.
    "ground1": ["2,2", "1,2", *["0,2"] * 9],
    # waits, carried over "1,2" at t=2, on Goal "0,2" from t=3: 2 moves.
    "ground2": ["2,2", "2,2", "1,2", *["0,2"] * 8],
}
FIGURE_4_ASSISTS = {
    "aerial1": [{"time": 10, "cat": UPLOAD_CAT, "helpers": ["ground1", "ground2"]}],
    "ground1": [{"time": 1, "cat": WATER_CAT, "helpers": ["aerial1"]}],
    "ground2": [{"time": 2, "cat": WATER_CAT, "helpers": ["aerial1"]}],
}


def make_plan(
    trajectories: Mapping[str, Sequence[str]],
    assists: Mapping[str, list[dict[str, Any]]] | None = None,
    *,
    satisfied: Mapping[str, bool] | None = None,
    m: int = 50,
) -> Plan:
    """A plan around given trajectories; scores follow docs/design.md §3.3 (P = M * rho - J, J = moves)."""
    agents: list[dict[str, Any]] = []
    objective = 0
    for agent_id, path in trajectories.items():
        moves = sum(1 for a, b in itertools.pairwise(path) if a != b)
        ok = True if satisfied is None else satisfied[agent_id]
        rho = 1 if ok else -1
        objective += m * rho - moves
        agents.append(
            {
                "id": agent_id,
                "trajectory": list(path),
                "satisfied": ok,
                "rho": rho,
                "motion_cost": moves,
                "performance": m * rho - moves,
                "assists": (assists or {}).get(agent_id, []),
            }
        )
    return Plan.model_validate(
        {
            "status": "optimal",
            "objective": objective,
            "bound": float(objective),
            "gap": 0.0,
            "horizon": max(len(p) for p in trajectories.values()) - 1,
            "encoding": "cpsat",
            "solve_seconds": 0.0,
            "agents": agents,
        }
    )


def case_study() -> tuple[Problem, Plan]:
    return load_problem(fixture("case_study_3_agents_cat.json")), make_plan(FIGURE_4, FIGURE_4_ASSISTS)


def grid_problem(
    rows: int, cols: int, labels: Mapping[str, list[str]], agents: list[dict[str, Any]]
) -> Problem:
    return load_problem(
        {"environment": {"grid": {"rows": rows, "cols": cols}, "labels": labels}, "agents": agents}
    )


def parse(svg: str) -> ET.Element:
    return ET.fromstring(svg)


def texts(root: ET.Element, klass: str) -> list[ET.Element]:
    return [e for e in root.iter(f"{{{NS['s']}}}text") if klass in (e.get("class") or "").split()]


def groups(root: ET.Element, klass: str) -> list[ET.Element]:
    return [e for e in root.iter(f"{{{NS['s']}}}g") if klass in (e.get("class") or "").split()]


def times_of(text: str) -> list[int]:
    """Inverse of the drawing's time text: "0-1,4" -> [0, 1, 4]."""
    out: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        out.extend(range(int(low), int(high or low) + 1))
    return out


def normalised(svg: str) -> str:
    """Whitespace between tags and at line starts does not matter for the golden comparison."""
    return re.sub(r">\s+<", "><", svg).strip()


# -- the document as a whole ---------------------------------------------------------------------------------


def test_svg_is_well_formed_and_accessible() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan))
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert root.get("role") == "img"
    # aria-labelledby names the <title> and <desc>, which are the first children (so tools pick them up).
    title, desc = root[0], root[1]
    assert title.tag.endswith("title") and desc.tag.endswith("desc")
    assert root.get("aria-labelledby") == f"{title.get('id')} {desc.get('id')}"
    assert title.text == "Plan for 3 agents: optimal, objective 140"
    # The text alternative tells the whole story: every agent, its result, its route, and the assists.
    text = desc.text or ""
    for needle in ("objective 140", "3 of 3 tasks satisfied", "3 collaboration events", "5 x 5 grid"):
        assert needle in text
    for agent in plan.agents:
        assert (
            f"{agent.id}: task satisfied, {agent.motion_cost} moves, performance {agent.performance}" in text
        )
    assert "2,2 (t 0) → 1,2 (t 1-2) → 1,1 (t 3) → 1,0 (t 4) → 0,0 (t 5-7)" in text
    assert "aerial1 helped ground1 with <!Water, {carry,1}, {wheels,1}>" in text
    assert "aerial agent" in text and "ground agent" in text


def test_every_reference_points_at_an_element_and_ids_are_unique() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan, id_prefix="p7"))
    ids = [e.get("id") for e in root.iter() if e.get("id")]
    assert len(ids) == len(set(ids))
    assert all(i is not None and i.startswith("p7-") for i in ids)
    refs = {m for e in root.iter() for v in e.attrib.values() for m in re.findall(r"url\(#([^)]+)\)", v)}
    assert refs and refs <= set(ids)


def test_output_is_deterministic_and_has_no_volatile_text() -> None:
    problem, plan = case_study()
    first = render_svg(problem, plan)
    assert render_svg(load_problem(fixture("case_study_3_agents_cat.json")), plan) == first
    assert "solve_seconds" not in first and "e-0" not in first  # no timings, no exponent floats
    # Numbers have at most two decimals.
    assert not re.search(r"\d\.\d{3,}", first)


def test_default_title_can_be_replaced() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan, title="Case study 2"))
    assert root[0].text == "Case study 2"
    assert any(e.text == "Case study 2" for e in root.iter(f"{{{NS['s']}}}text"))


# -- trajectories, time steps, marks ------------------------------------------------------------------------


def test_exactly_one_trajectory_path_per_agent_in_its_own_style() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan))
    paths = [e for e in root.iter(f"{{{NS['s']}}}path") if e.get("class") == "trajectory"]
    assert [p.get("data-agent") for p in paths] == ["aerial1", "ground1", "ground2"]
    styles = {(p.get("stroke"), p.get("stroke-dasharray")) for p in paths}
    assert len(styles) == 3
    # Vertices: one per move (stays add none), offset per agent so shared moves do not coincide.
    for path, agent in zip(paths, plan.agents, strict=True):
        vertices = re.findall(r"[ML]", path.get("d") or "")
        assert len(vertices) == agent.motion_cost + 1
    assert len({p.get("d") for p in paths}) == 3


def test_time_steps_at_every_visited_node_match_the_trajectories() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan))
    stamps = texts(root, "visit-time")
    for agent in plan.agents:
        drawn = {e.get("data-node"): e.text or "" for e in stamps if e.get("data-agent") == agent.id}
        expected: dict[str, list[int]] = {}
        for t, node in enumerate(agent.trajectory):
            expected.setdefault(node, []).append(t)
        assert {node: times_of(text) for node, text in drawn.items()} == expected
        assert drawn[agent.trajectory[0]].startswith("0")  # the start cell says "0" for every agent
    # The paper's Figure 4 notation: a compact list of ranges.
    assert {(e.get("data-agent"), e.get("data-node"), e.text) for e in stamps} >= {
        ("aerial1", "0,0", "5-7"),
        ("ground2", "2,2", "0-1"),
        ("ground1", "0,2", "2-10"),
    }


def test_gaps_in_a_stay_are_written_as_separate_ranges() -> None:
    problem = grid_problem(3, 3, {"Goal": ["0,0"]}, [{"id": "r", "start": "1,1", "task": "F[0,6] <Goal>"}])
    plan = make_plan({"r": ["1,1", "1,1", "1,2", "1,1", "1,1", "1,1", "0,1"]})
    root = parse(render_svg(problem, plan))
    assert {e.get("data-node"): e.text for e in texts(root, "visit-time")} == {
        "1,1": "0-1,3-5",
        "1,2": "2",
        "0,1": "6",
    }


def test_aerial_agents_are_ovals_and_ground_agents_rectangles() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan))
    for visit in groups(root, "visit"):
        shapes = {child.tag.split("}")[1] for child in visit if not child.tag.endswith("title")}
        expected = "ellipse" if visit.get("data-agent") == "aerial1" else "rect"
        assert shapes == {expected}, visit.attrib


@pytest.mark.parametrize(
    ("agent_id", "capabilities", "shape"),
    [
        ("a", ["carry"], "ellipse"),
        ("a", ["inspection", "delivery"], "ellipse"),
        ("a", ["fly"], "ellipse"),
        ("a", ["wheels", "WiFi"], "rect"),
        ("a", ["carry", "wheels"], "rect"),  # mixed roles: decided by the id, which says nothing
        ("drone7", [], "ellipse"),  # no telling capabilities: the id decides
        ("uav", ["camera"], "ellipse"),
        ("ground3", ["carry"], "ellipse"),  # capabilities first: "carry" is an aerial role
        ("r2", [], "rect"),
    ],
)
def test_marker_shape_follows_capability_roles_then_id(
    agent_id: str, capabilities: list[str], shape: str
) -> None:
    problem = grid_problem(
        3, 3, {}, [{"id": agent_id, "capabilities": capabilities, "start": "0,0", "task": "true"}]
    )
    root = parse(render_svg(problem, make_plan({agent_id: ["0,0"]})))
    (visit,) = groups(root, "visit")
    assert [c.tag.split("}")[1] for c in visit if not c.tag.endswith("title")] == [shape]


def test_start_and_final_nodes_are_marked() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan))
    (start,) = groups(root, "start")
    assert start.get("data-node") == "2,2"
    assert any(e.text == "S" for e in start.iter(f"{{{NS['s']}}}text"))
    finals = {(g.get("data-agent"), g.get("data-node")) for g in groups(root, "final")}
    assert finals == {("aerial1", "0,2"), ("ground1", "0,2"), ("ground2", "0,2")}
    # The final marker is filled in the agent's colour; the others are white.
    path_colour = {
        p.get("data-agent"): p.get("stroke")
        for p in root.iter(f"{{{NS['s']}}}path")
        if p.get("class") == "trajectory"
    }
    for visit in groups(root, "visit"):
        shape = next(c for c in visit if not c.tag.endswith("title"))
        final = "final" in (visit.get("class") or "").split()
        assert (shape.get("fill") == path_colour[visit.get("data-agent")]) == final


# -- labels and the legend -----------------------------------------------------------------------------------


def test_a_legend_entry_per_label_with_the_pattern_its_cells_use() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan))
    entries = groups(root, "legend-label")
    assert [e.get("data-label") for e in entries] == ["Water", "Goal", "Scenic", "Upload"]
    fills = {}
    for entry in entries:
        rect = entry.find("s:rect", NS)
        assert rect is not None
        fills[entry.get("data-label")] = rect.get("fill")
    assert len(set(fills.values())) == 4  # one pattern per label
    cells = {g.get("data-node"): g for g in groups(root, "cell")}
    labelled = {problem.nodes[q]: label for label, nodes in problem.labels.items() for q in nodes}
    assert set(cells) == set(labelled)
    for node, label in labelled.items():
        assert [r.get("fill") for r in cells[node].findall("s:rect", NS)] == [fills[label]]


def test_a_node_with_several_labels_is_striped_one_stripe_per_label() -> None:
    problem = grid_problem(
        3,
        3,
        {"Goal": ["0,0"], "Water": ["0,0", "1,1"], "Scenic": ["0,0"]},
        [{"id": "r", "start": "2,2", "task": "true"}],
    )
    root = parse(render_svg(problem, make_plan({"r": ["2,2"]})))
    cells = {g.get("data-node"): g for g in groups(root, "cell")}
    stripes = cells["0,0"].findall("s:rect", NS)
    assert len(stripes) == 3 and len({s.get("fill") for s in stripes}) == 3
    widths = {s.get("width") for s in stripes}
    assert len(widths) == 1
    assert len(cells["1,1"].findall("s:rect", NS)) == 1
    title = cells["0,0"].find("s:title", NS)
    assert title is not None and title.text == "0,0: Goal, Water, Scenic"


def test_labels_get_distinct_patterns_even_beyond_the_palette() -> None:
    labels = {f"L{i}": [f"0,{i}"] for i in range(12)}
    problem = grid_problem(1, 12, labels, [{"id": "r", "start": "0,0", "task": "true"}])
    root = parse(render_svg(problem, make_plan({"r": ["0,0"]})))
    patterns = root.findall("s:defs/s:pattern", NS)
    assert len(patterns) == 12
    looks = {ET.tostring(p).decode().split(">", 1)[1] for p in patterns}  # the content, without the id
    assert len(looks) == 12
    assert len(groups(root, "legend-label")) == 12


def test_labels_agent_ids_and_titles_are_escaped() -> None:
    problem = load_problem(
        {
            "environment": {
                "grid": {"rows": 2, "cols": 2},
                "labels": {"Village 1": ["0,0"], "<&>": ["0,1"], 'quote"d': ["1,0"]},
            },
            "agents": [
                {"id": "a<b>&'c\"", "start": "1,1", "task": 'F[0,2] <"Village 1"> | F[0,2] <"<&>">'},
            ],
        }
    )
    plan = make_plan({"a<b>&'c\"": ["1,1", "0,1", "0,0"]})
    svg = render_svg(problem, plan, title='Plan <&> "x"')
    assert "<&>" not in svg and "&lt;&amp;&gt;" in svg
    root = parse(svg)
    assert [e.get("data-label") for e in groups(root, "legend-label")] == ["Village 1", "<&>", 'quote"d']
    (path,) = [p for p in root.iter(f"{{{NS['s']}}}path") if p.get("class") == "trajectory"]
    assert path.get("data-agent") == "a<b>&'c\""
    assert root[0].text == 'Plan <&> "x"'
    assert any((e.text or "").startswith("a<b>&'c\": task satisfied") for e in texts(root, "agent"))
    assert 'task F[0,2] <"Village 1"> | F[0,2] <"<&>">' in [e.text for e in texts(root, "task")]


# -- collaboration -------------------------------------------------------------------------------------------


def test_assists_are_ringed_on_the_map_and_listed_below_it() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan))
    lines = [e.text for e in texts(root, "assist")]
    assert lines == [
        f"A1  t = 1 at 1,2: aerial1 helped ground1 with {WATER_CAT}",
        f"A2  t = 2 at 1,2: aerial1 helped ground2 with {WATER_CAT}",
        f"A3  t = 10 at 0,2: ground1, ground2 helped aerial1 with {UPLOAD_CAT}",
    ]
    rings = {g.get("data-node"): g.get("data-assists") for g in groups(root, "assist")}
    assert rings == {"1,2": "A1 A2", "0,2": "A3"}
    tags = {g.get("data-node"): "".join(g.itertext()).strip() for g in groups(root, "assist-tag")}
    assert tags == {"1,2": "A1 A2", "0,2": "A3"}
    assert any(e.text == "Collaboration (3 assists)" for e in texts(root, "heading"))


def test_a_plan_without_assists_says_so_and_draws_no_rings() -> None:
    problem = load_problem(fixture("case_study_3_agents_nocat.json"))
    plan = make_plan(
        {a.id: [problem.nodes[a.start]] * 11 for a in problem.agents},
        satisfied=dict.fromkeys([a.id for a in problem.agents], False),
    )
    root = parse(render_svg(problem, plan))
    assert groups(root, "assist") == [] and groups(root, "assist-tag") == []
    assert any((e.text or "").startswith("none") for e in texts(root, "note"))
    assert all("NOT satisfied" in (e.text or "") for e in texts(root, "agent"))


def test_an_assist_outside_the_trajectory_is_listed_but_not_ringed() -> None:
    problem = grid_problem(2, 2, {}, [{"id": "r", "start": "0,0", "task": "true"}])
    plan = make_plan({"r": ["0,0", "0,1"]}, {"r": [{"time": 9, "cat": "<X, {c,1}>", "helpers": []}]})
    root = parse(render_svg(problem, plan))
    assert [e.text for e in texts(root, "assist")] == ["A1  t = 9: no one helped r with <X, {c,1}>"]
    assert groups(root, "assist") == []


# -- other environments and sizes ----------------------------------------------------------------------------


def graph_problem() -> Problem:
    return load_problem(
        {
            "environment": {
                "graph": {
                    "nodes": ["base", "a", "b", "c", "Village 1"],
                    "edges": [["base", "a"], ["a", "base"], ["a", "b"], ["b", "c"], ["a", "Village 1"]],
                },
                "labels": {"Village 1": ["Village 1"], "Supply": ["b", "Village 1"]},
            },
            "agents": [
                {"id": "drone", "capabilities": ["fly"], "start": "base", "task": 'F[0,3] <"Village 1">'},
                {"id": "rover", "capabilities": ["wheels"], "start": "base", "task": "F[0,3] <Supply>"},
            ],
        }
    )


def test_a_graph_environment_renders_nodes_edges_and_paths() -> None:
    problem = graph_problem()
    plan = make_plan(
        {"drone": ["base", "a", "Village 1", "Village 1"], "rover": ["base", "a", "b", "b"]},
        {"rover": [{"time": 2, "cat": "<Supply, {fly,1}>", "helpers": ["drone"]}]},
    )
    root = parse(render_svg(problem, plan))
    assert [g.get("data-node") for g in groups(root, "node")] == list(problem.nodes)
    edges = {
        (e.get("data-from"), e.get("data-to")): e
        for e in root.iter(f"{{{NS['s']}}}line")
        if e.get("data-from")
    }
    # base <-> a is one undirected line; the one-way edges carry an arrowhead.
    assert set(edges) == {("base", "a"), ("a", "b"), ("b", "c"), ("a", "Village 1")}
    assert edges[("base", "a")].get("marker-end") is None
    assert all(edges[k].get("marker-end") for k in [("a", "b"), ("b", "c"), ("a", "Village 1")])
    paths = [p.get("data-agent") for p in root.iter(f"{{{NS['s']}}}path") if p.get("class") == "trajectory"]
    assert paths == ["drone", "rover"]
    assert {(e.get("data-agent"), e.get("data-node"), e.text) for e in texts(root, "visit-time")} >= {
        ("drone", "base", "0"),
        ("rover", "b", "2-3"),
    }
    # "Village 1" carries two labels: drawn as two wedges.
    village = next(g for g in groups(root, "node") if g.get("data-node") == "Village 1")
    assert len(village.findall("s:path", NS)) == 2
    assert "a graph of 5 nodes" in (root[1].text or "")


def test_graph_layout_is_deterministic_and_keeps_nodes_apart() -> None:
    problem = graph_problem()
    plan = make_plan({"drone": ["base"] * 4, "rover": ["base"] * 4})
    first = render_svg(problem, plan)
    assert render_svg(graph_problem(), plan) == first
    root = parse(first)
    circles = [g.find("s:circle", NS) for g in groups(root, "node")]
    centres = [(float(c.get("cx", "")), float(c.get("cy", ""))) for c in circles if c is not None]
    radius = float(circles[0].get("r", "")) if circles[0] is not None else 0.0
    assert len(centres) == 5
    for i, p in enumerate(centres):
        for q in centres[i + 1 :]:
            assert ((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2) ** 0.5 > 2 * radius  # no two nodes overlap


def test_a_large_graph_renders_quickly_without_time_text() -> None:
    n = 600
    nodes = [f"n{i}" for i in range(n)]
    edges = [[f"n{i}", f"n{i + 1}"] for i in range(n - 1)]
    problem = load_problem(
        {
            "environment": {
                "graph": {"nodes": nodes, "edges": edges, "undirected": True},
                "labels": {"G": ["n9"]},
            },
            "agents": [{"id": "r", "start": "n0", "task": "F[0,9] <G>"}],
        }
    )
    plan = make_plan({"r": [f"n{i}" for i in range(10)]})
    started = time.perf_counter()
    root = parse(render_svg(problem, plan))
    assert time.perf_counter() - started < 3.0  # well under a second in practice; generous for 2 shared cores
    assert len(groups(root, "node")) == n
    assert texts(root, "visit-time") == []
    assert len(groups(root, "final")) == 1


@pytest.mark.parametrize("side", [3, 5, 15, 16, 50])
def test_cells_adapt_so_every_size_fits_a_sensible_picture(side: int) -> None:
    problem = grid_problem(
        side, side, {"Goal": [f"{side - 1},{side - 1}"]}, [{"id": "r", "start": "0,0", "task": "true"}]
    )
    root = parse(render_svg(problem, make_plan({"r": ["0,0", "0,1", "1,1"]})))
    width, height = int(root.get("width", "")), int(root.get("height", ""))
    assert root.get("viewBox") == f"0 0 {width} {height}"
    assert 280 <= width <= 1400 and 280 <= height <= 1400
    # Time text is drawn up to 15 x 15 and thinned out above, where start and final marks remain.
    assert bool(texts(root, "visit-time")) == (side <= 15)
    assert len(groups(root, "start")) == 1
    if side > 15:
        assert len(groups(root, "final")) == 1


def test_a_50x50_grid_renders_quickly_without_per_cell_time_text() -> None:
    side = 50
    water = [f"{r},{c}" for r in range(side) for c in range(side) if (r * 7 + c * 3) % 5 < 3]
    agents = [
        {"id": f"g{i}", "capabilities": ["wheels"], "start": "25,25", "task": "F[0,40] <Goal>"}
        for i in range(4)
    ]
    problem = grid_problem(side, side, {"Water": water, "Goal": ["0,0"]}, agents)
    walk = [f"{25 - min(t, 25)},{25 - max(0, min(t - 25, 15))}" for t in range(41)]
    plan = make_plan({f"g{i}": walk for i in range(4)})
    started = time.perf_counter()
    svg = render_svg(problem, plan)
    assert time.perf_counter() - started < 2.0  # about 0.1 s in practice; generous for 2 shared cores
    root = parse(svg)
    assert texts(root, "visit-time") == [] and groups(root, "visit") == []
    assert len([p for p in root.iter(f"{{{NS['s']}}}path") if p.get("class") == "trajectory"]) == 4
    assert len(groups(root, "final")) == 4 and len(groups(root, "start")) == 1
    # Axis numbers are thinned out too: every 5th of 50.
    axis = [e.text for g in groups(root, "axes") for e in g]
    assert axis.count("45") == 2 and "44" not in axis
    assert len(svg) < 600_000


def test_a_plan_without_agents_draws_the_map_and_says_there_is_no_plan() -> None:
    problem = load_problem(fixture("case_study_3_agents_cat.json"))
    plan = Plan(
        status="infeasible",
        objective=None,
        bound=None,
        gap=None,
        horizon=10,
        encoding="paper",
        solve_seconds=0.0,
    )
    root = parse(render_svg(problem, plan))
    assert root[0].text == "Plan for 0 agents: infeasible, no objective"
    assert [p for p in root.iter(f"{{{NS['s']}}}path") if p.get("class") == "trajectory"] == []
    assert len(groups(root, "legend-label")) == 4
    assert any("no plan" in (e.text or "") for e in texts(root, "note"))


def test_a_trajectory_with_an_unknown_node_is_a_trajectory_error() -> None:
    problem, _ = case_study()
    plan = make_plan({"aerial1": ["2,2", "9,9"], "ground1": ["2,2"], "ground2": ["2,2"]})
    with pytest.raises(TrajectoryError) as info:
        render_svg(problem, plan)
    assert info.value.path == "agents[0].trajectory[1]"
    assert "'9,9'" in info.value.message


# -- the case study, golden ----------------------------------------------------------------------------------


def test_the_golden_plan_is_a_real_optimal_plan() -> None:
    """The picture in the golden file and the README shows what the reference evaluator accepts."""
    problem, plan = case_study()
    scored = evaluate(problem, {a.id: a.trajectory for a in plan.agents})
    assert scored.objective == plan.objective == 140
    for result, agent in zip(scored.agents, plan.agents, strict=True):
        assert result.model_dump() == agent.model_dump(exclude={"trajectory"})


@pytest.mark.parametrize("target", [GOLDEN, DOCS_SVG], ids=["golden", "docs"])
def test_case_study_picture_matches_the_golden_file(target: Path) -> None:
    """The golden file pins the drawing; the README's copy under docs/ must be the same picture."""
    problem, plan = case_study()
    svg = render_svg(problem, plan, title=CASE_STUDY_TITLE)
    if os.environ.get("CATPLAN_UPDATE_GOLDEN") == "1":
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(svg, encoding="utf-8")
    assert target.exists(), f"no {target.name}: run with CATPLAN_UPDATE_GOLDEN=1 to write it"
    assert normalised(svg) == normalised(target.read_text(encoding="utf-8")), (
        f"the case-study picture differs from {target}; if intended, rerun with CATPLAN_UPDATE_GOLDEN=1, "
        "look at it, and redraw docs/case_study_plan.png (see this module's docstring)"
    )


# -- the picture's contract with the viewer page (planner/render/contract.py) ------------------------------


def test_every_trajectory_carries_one_data_point_per_run_of_equal_nodes() -> None:
    problem, plan = case_study()
    root = ET.fromstring(render_svg(problem, plan))
    paths = {
        p.get("data-agent"): p for p in root.iter(f"{{{NS['s']}}}path") if p.get("class") == TRAJECTORY_CLASS
    }
    assert set(paths) == {a.id for a in plan.agents}
    for agent in plan.agents:
        element = paths[agent.id]
        points = [
            tuple(map(float, pair.split(","))) for pair in (element.get(POINTS_ATTRIBUTE) or "").split()
        ]
        runs = [node for node, _ in itertools.groupby(agent.trajectory)]
        assert len(points) == len(runs), agent.id
        drawn = [
            tuple(map(float, m)) for m in re.findall(r"[ML](-?[\d.]+),(-?[\d.]+)", element.get("d") or "")
        ]
        assert points == drawn, "the path draws exactly the contract's points"


def test_the_case_study_picture_has_every_hook_the_viewer_reads() -> None:
    problem, plan = case_study()
    root = ET.fromstring(render_svg(problem, plan))
    found = {(e.tag.split("}")[1], c) for e in root.iter() for c in (e.get("class") or "").split()}
    attributes = {name for e in root.iter() for name in e.attrib}
    for selector in (MAP_SELECTOR, TRAJECTORY_SELECTOR, *VISIT_SELECTORS, *ASSIST_SELECTORS):
        tag, _, rest = selector.partition(".")
        assert (tag, rest.split("[")[0]) in found, selector
    # data-absent is only on agents that join late or depart (test_absent_times_are_no_visits_and_are_marked).
    assert set(DATA_ATTRIBUTES) - {ABSENT_ATTRIBUTE} <= attributes
    assert ABSENT_ATTRIBUTE not in attributes


def test_absent_times_are_no_visits_and_are_marked() -> None:
    """A replan's agent that departs or joins late (docs/design.md §9) has padding in its trajectory at the
    times it is nowhere: the picture drew a visit box there ("0-4" for an agent that joined at 2)."""
    problem = load_problem(
        {
            "environment": {"grid": {"rows": 1, "cols": 4}, "labels": {"Goal": ["0,3"]}},
            "agents": [
                {"id": "a", "start": "0,0", "task": "F[0,4] <Goal>"},
                {"id": "b", "start": "0,0", "task": "F[0,4] <Goal>", "departs": 2},
                {"id": "c", "start": "0,1", "task": "F[0,4] <Goal>", "joins": 2},
            ],
        }
    )
    plan = make_plan(
        {
            "a": ["0,0", "0,1", "0,2", "0,3", "0,3"],
            "b": ["0,0", "0,1", "0,1", "0,1", "0,1"],  # departs from 0,1 after t = 2
            "c": ["0,1", "0,1", "0,1", "0,2", "0,3"],  # joins at 0,1 at t = 2
        },
        satisfied={"a": True, "b": False, "c": True},
    )
    root = parse(render_svg(problem, plan))
    times = {(g.get("data-agent"), g.get("data-node")): g.get("data-times") for g in groups(root, "visit")}
    assert times[("b", "0,1")] == "1-2" and times[("c", "0,1")] == "2"
    assert times[("a", "0,0")] == "0" and times[("c", "0,3")] == "4"
    absent = {p.get("data-agent"): p.get(ABSENT_ATTRIBUTE) for p in root.iter(f"{{{NS['s']}}}path")}
    assert absent["b"] == "3-4" and absent["c"] == "0-1" and absent.get("a") is None


def test_the_viewer_script_reads_exactly_the_contract_hooks() -> None:
    script = (ROOT / "service" / "static" / "viewer.js").read_text(encoding="utf-8")
    for hook in VIEWER_HOOKS:
        assert hook in script, f"viewer.js no longer reads {hook}"
    assert 'getAttribute("d")' not in script, "the path syntax is not part of the contract"


def _marker_boxes(root: ET.Element) -> list[tuple[float, float, float, float]]:
    """The box (left, top, right, bottom) of every visit marker: the shapes that carry the time text."""
    boxes = []
    for group in groups(root, "visit"):
        for shape in group:
            tag = shape.tag.split("}")[1]
            if tag == "rect":
                x, y = float(shape.get("x", 0)), float(shape.get("y", 0))
                boxes.append((x, y, x + float(shape.get("width", 0)), y + float(shape.get("height", 0))))
            elif tag == "ellipse":
                cx, cy = float(shape.get("cx", 0)), float(shape.get("cy", 0))
                rx, ry = float(shape.get("rx", 0)), float(shape.get("ry", 0))
                boxes.append((cx - rx, cy - ry, cx + rx, cy + ry))
    return boxes


def test_where_agents_share_a_cell_no_line_or_arrowhead_crosses_their_time_text() -> None:
    # The case study's column 2: all three agents in "2,2", "1,2" and "0,2", for many steps.
    problem, plan = case_study()
    root = parse(render_svg(problem, plan))
    (world,) = groups(root, "map")
    layers = [child.get("class") for child in world]
    # The paths lie under the opaque markers; the arrowheads go over them, between the stacks.
    assert layers.index("trajectories") < layers.index("visits") < layers.index("arrowheads")
    for group in groups(root, "visit"):
        assert all(
            shape.get("fill-opacity") == "1" for shape in group if shape.tag.endswith(("rect", "ellipse"))
        )
    boxes = _marker_boxes(root)
    heads = [p for g in groups(root, "arrows") for p in g if p.tag.endswith("path")]
    assert len(heads) == sum(
        sum(1 for a, b in itertools.pairwise(agent.trajectory) if a != b) for agent in plan.agents
    )
    for head in heads:
        corners = [
            tuple(map(float, xy.split(","))) for xy in re.findall(r"[-\d.]+,[-\d.]+", head.get("d", ""))
        ]
        for x, y in corners:
            inside = [b for b in boxes if b[0] + 0.5 < x < b[2] - 0.5 and b[1] + 0.5 < y < b[3] - 0.5]
            assert not inside, f"an arrowhead corner ({x}, {y}) lies on a time label's marker {inside}"


def test_team_tasks_are_listed_with_their_witness_below_the_map_and_in_the_description() -> None:
    # The bridge (examples/bridge_inspection.json) with a hand-made plan: the drone is on the bridge at t=2,
    # the rover crosses at t=3 (docs/design.md §10.4).
    problem = load_problem(json.loads((ROOT / "examples" / "bridge_inspection.json").read_text()))
    trajectories = {
        "rover": ["west", "west", "west", "bridge", *["east"] * 7],
        "drone": ["pad", "air", "bridge", "air", *["pad"] * 7],
    }
    scored = evaluate(problem, trajectories)
    plan = Plan(
        status="feasible",
        objective=scored.objective,
        bound=None,
        gap=None,
        horizon=problem.horizon,
        encoding="given",
        solve_seconds=0.0,
        agents=[{**r.model_dump(), "trajectory": trajectories[r.id]} for r in scored.agents],
        team_tasks=scored.team_tasks,
    )
    root = parse(render_svg(problem, plan))
    assert [e.text for e in texts(root, "team")] == ["inspect-first: satisfied (+50)"]
    assert "t = 2: count(inspect @ Bridge) >= 1 at bridge by drone" in [e.text for e in texts(root, "task")]
    assert any(e.text == "Team tasks" for e in texts(root, "heading"))
    desc = root[1].text or ""  # the <desc> (see test_svg_is_well_formed_and_accessible)
    assert (
        "Team task inspect-first: satisfied (+50); t = 2: count(inspect @ Bridge) >= 1 at bridge by drone."
        in desc
    )


def test_a_plan_without_team_tasks_has_no_team_heading() -> None:
    problem, plan = case_study()
    root = parse(render_svg(problem, plan))
    assert not any(e.text == "Team tasks" for e in texts(root, "heading"))


def test_names_with_control_characters_still_give_well_formed_xml() -> None:
    """XML has no place for most control characters, not even as references, and ElementTree writes them
    raw: an agent id with a NUL made the picture unreadable. They are drawn as U+FFFD."""
    problem = grid_problem(
        1, 2, {"Goal\x07": ["0,1"]}, [{"id": "r\x00\x1b1", "start": "0,0", "task": 'F[0,1] <"Goal\x07">'}]
    )
    plan = make_plan({"r\x00\x1b1": ["0,0", "0,1"]})
    svg = render_svg(problem, plan)
    root = parse(svg)  # raised ParseError ("not well-formed (invalid token)") before
    (path,) = [p for p in root.iter(f"{{{NS['s']}}}path") if p.get("class") == TRAJECTORY_CLASS]
    assert path.get("data-agent") == "r\ufffd\ufffd1"
    assert "Goal\ufffd" in svg
    assert not re.search("[\x00-\x08\x0b\x0c\x0e-\x1f]", svg)


# -- small maps, plans without assists, labels without a convention (a review of the viewer, 2026-12-24) --


def test_the_summary_line_fits_in_a_small_map_s_picture() -> None:
    """A 2x2 grid's picture was 479 wide, and its summary line ended "... 0 of 1 tasks satis"."""
    problem = grid_problem(2, 2, {"Goal": ["1,1"]}, [{"id": "r3", "start": "0,1", "task": "F[0,3] <Goal>"}])
    root = parse(render_svg(problem, make_plan({"r3": ["0,1", "1,1", "1,1", "1,1"]})))
    width = float(root.get("width") or 0)
    (line,) = [e for e in root.iter(f"{{{NS['s']}}}text") if e.get("y") == "47"]
    assert line.text == (
        "status optimal · objective 49 · bound 49 · horizon T_p = 3 · 1 of 1 tasks satisfied · encoding cpsat"
    )
    assert text_width(line.text, 12) + 2 * 16 <= width, width


@pytest.mark.parametrize(
    ("task", "collaboration", "note"),
    [
        ("F[0,3] <Goal>", True, "none: no task relies on another agent's capabilities"),
        ("F[0,3] <Goal, {lift,1}>", True, "none: no task holds through another agent's help in this plan"),
        (
            "F[0,3] <Goal, {lift,1}>",
            False,
            "none: collaboration is off (options.collaboration), so no task is helped",
        ),
    ],
)
def test_a_plan_without_assists_says_why(task: str, collaboration: bool, note: str) -> None:
    """ "No task relies on another agent's capabilities" was said of every plan without an assist, also where
    every task had CATs (a plan cut short) or collaboration was off."""
    problem = grid_problem(
        1,
        3,
        {"Goal": ["0,2"]},
        [
            {"id": "r", "start": "0,0", "task": task},
            {"id": "lifter", "capabilities": ["lift"], "start": "0,2", "task": "G[0,3] <Goal>"},
        ],
    )
    plan = make_plan({"r": ["0,0", "0,1", "0,2", "0,2"], "lifter": ["0,2"] * 4}).model_copy(
        update={"collaboration": collaboration}
    )
    svg = render_svg(problem, plan)
    assert note in svg
    assert svg.count("none: ") == 1


def test_a_label_without_a_convention_does_not_look_like_water() -> None:
    styles = label_styles(["Dock", "Goal"])
    water = label_styles(["Water"])["Water"]
    assert styles["Dock"] != water and styles["Goal"] == label_styles(["Goal"])["Goal"]
    # With more unhinted labels than free entries, water's look is still the last one handed out.
    many = label_styles([f"Zone{i}" for i in range(7)])
    assert water not in many.values()
    assert label_styles([f"Zone{i}" for i in range(8)])["Zone7"] == water
