"""What the viewer's script (``service/static/viewer.js``) reads from a plan picture: stated here, once.

The picture is a document for people first; the viewer page also animates it with a time slider, and for
that it reads these hooks and nothing else (``tests/planner/test_render.py`` checks that every picture has
them and that the script uses exactly these names):

- the map: ``g.map``, whose coordinates every point below is in;
- per agent, ``path.trajectory[data-agent]`` with its ``stroke`` and ``stroke-width``, and
  ``data-points``: the node centres the agent passes through as ``"x,y x,y ..."``, one point per run of
  equal nodes (a stay adds none), so run k of the agent's trajectory is point k; and, for an agent of a
  replan that joins late or departs (docs/design.md §9), ``data-absent``: the times it is nowhere, as ranges
  (its trajectory's padding there is not a position);
- per visited node and agent, ``g.visit`` and ``text.visit-time`` with ``data-agent``, ``data-node`` and
  ``data-times``, the time steps at the node as ranges (``"0-1,4"``);
- per node where collaboration happens, ``g.assist`` and ``g.assist-tag`` with ``data-node``.

The path's ``d`` draws the same points but is not part of the contract: its syntax may change.
"""

from __future__ import annotations

MAP_SELECTOR = "g.map"
TRAJECTORY_CLASS = "trajectory"
TRAJECTORY_SELECTOR = "path.trajectory"
POINTS_ATTRIBUTE = "data-points"
ABSENT_ATTRIBUTE = "data-absent"
VISIT_SELECTORS = ("g.visit[data-times]", "text.visit-time[data-times]")
ASSIST_SELECTORS = ("g.assist[data-node]", "g.assist-tag[data-node]")
DATA_ATTRIBUTES = ("data-agent", "data-node", "data-times", POINTS_ATTRIBUTE, ABSENT_ATTRIBUTE)

VIEWER_HOOKS = (MAP_SELECTOR, TRAJECTORY_SELECTOR, *VISIT_SELECTORS, *ASSIST_SELECTORS, *DATA_ATTRIBUTES)
"""Every selector and attribute the viewer's script reads (a test finds each one in the script)."""
