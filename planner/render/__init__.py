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

The package, by concern: :mod:`.scene` computes what is shown, :mod:`.layout` where nodes go,
:mod:`.style` how agents and labels look, :mod:`.svg` the document primitives, :mod:`.legend` the typed
legend rows, :mod:`.describe` the words, :mod:`.picture` the drawing, and :mod:`.contract` the hooks the
viewer page reads.
"""

from __future__ import annotations

from planner.plan import Plan
from planner.problem import Problem
from planner.render.picture import Picture
from planner.render.scene import Scene
from planner.render.svg import Svg

__all__ = ["render_svg"]


def render_svg(problem: Problem, plan: Plan, *, title: str | None = None, id_prefix: str = "catplan") -> str:
    """Draw ``plan`` on ``problem``'s environment as SVG text (see the module docstring for what is drawn).

    ``title`` replaces the default heading; ``id_prefix`` keeps element ids unique when several pictures
    are inlined in one HTML page. Raises :class:`TrajectoryError` if a trajectory names a node the problem
    does not have.
    """
    return Picture(Scene.build(problem, plan, title), Svg(id_prefix)).render()
