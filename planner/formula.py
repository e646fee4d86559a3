"""The CAT-MTL formula tree (docs/design.md §3): plain immutable data, nothing else.

Parsing and printing live in :mod:`planner.syntax`, the JSON tree form in :mod:`planner.formula_json`, the
reference semantics in :mod:`planner.evaluator` and each encoding in :mod:`planner.encodings`: every one of
them walks these classes, none of them mutates them.

The node classes follow the paper's grammar (its equation for MTL plus Definition 1 for CATs)::

    phi := true | false | CAT | !phi | phi & phi | phi | phi | phi -> phi
         | F[a,b] phi | G[a,b] phi | phi U[a,b] phi

A team task (docs/design.md §10) uses the same operators over two more atoms instead of CATs: :class:`Count`
(how many agents with a capability stand on one node carrying a label) and :class:`AgentAt` (where one named
agent is). Which atoms a formula may hold is decided where it is read (an agent's task or a team task).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass


@dataclass(frozen=True)
class Part:
    """One part of a CAT: ``{capability, count}`` (the paper's ``{c_aug, m_aug}`` or ``{c_al, m_al}``)."""

    capability: str
    count: int


@dataclass(frozen=True)
class Cat:
    """A Capability-Augmenting Task ``<pi, {c_aug, m_aug}, {c_al, m_al}>`` (paper, Definition 1).

    ``negated`` is the paper's ``!pi``: a label on every node that does not carry ``pi``. ``aug`` missing
    means the label alone decides; ``al`` missing means the augmenting agents are always available.
    """

    label: str
    negated: bool = False
    aug: Part | None = None
    al: Part | None = None


@dataclass(frozen=True)
class Count:
    """``count(c @ pi) >= m`` or ``count(c @ pi) <= m`` (docs/design.md §10.1): a team task's counting atom.

    Its value at time k is read off N = the largest number of agents with capability ``capability`` on any
    one node carrying ``pi`` (``!pi`` with ``negated``), 0 when no node carries it: ``N >= count`` (at least)
    or, with ``at_most``, ``N <= count``; so ``at most m`` is exactly ``not at least m + 1``.
    """

    capability: str
    label: str
    count: int
    at_most: bool = False
    negated: bool = False


@dataclass(frozen=True)
class AgentAt:
    """``agent(a @ pi)``: the agent with id ``agent`` is on a node carrying ``pi`` (``!pi``: ``negated``)."""

    agent: str
    label: str
    negated: bool = False


@dataclass(frozen=True)
class TrueF:
    """The constant ``true`` (the paper's top)."""


@dataclass(frozen=True)
class FalseF:
    """The constant ``false``."""


@dataclass(frozen=True)
class Not:
    child: Formula


@dataclass(frozen=True)
class And:
    left: Formula
    right: Formula


@dataclass(frozen=True)
class Or:
    left: Formula
    right: Formula


@dataclass(frozen=True)
class Implies:
    """``left -> right``, i.e. ``!left | right``."""

    left: Formula
    right: Formula


@dataclass(frozen=True)
class Eventually:
    """``F[a,b] child``: child holds at some k' in [k+a, k+b]."""

    a: int
    b: int
    child: Formula


@dataclass(frozen=True)
class Always:
    """``G[a,b] child``: child holds at every k' in [k+a, k+b]."""

    a: int
    b: int
    child: Formula


@dataclass(frozen=True)
class Until:
    """``left U[a,b] right``: right at some k' in [k+a, k+b], left at every k'' in [k, k'] (k' included)."""

    a: int
    b: int
    left: Formula
    right: Formula


Formula = TrueF | FalseF | Cat | Count | AgentAt | Not | And | Or | Implies | Eventually | Always | Until

TeamAtom = Count | AgentAt
"""The atoms only a team task may hold (docs/design.md §10.1)."""

TRUE = TrueF()
FALSE = FalseF()


def children(formula: Formula) -> tuple[Formula, ...]:
    """The direct sub-formulas, left to right."""
    match formula:
        case Not(child) | Eventually(_, _, child) | Always(_, _, child):
            return (child,)
        case And(left, right) | Or(left, right) | Implies(left, right) | Until(_, _, left, right):
            return (left, right)
        case _:
            return ()


def walk(formula: Formula) -> Iterator[Formula]:
    """Every node of the tree, parents before children (iterative: safe on deep trees)."""
    stack = [formula]
    while stack:
        node = stack.pop()
        yield node
        stack.extend(reversed(children(node)))


def cats(formula: Formula) -> Iterator[Cat]:
    """Every CAT occurrence in the tree."""
    for node in walk(formula):
        if isinstance(node, Cat):
            yield node


def signed_cats(formula: Formula) -> Iterator[tuple[Cat, bool]]:
    """Every CAT occurrence with its polarity: True where it occurs under an even number of negations (the
    left side of ``->`` counts as one), so that making the CAT hold can only help the formula hold."""
    stack: list[tuple[Formula, bool]] = [(formula, True)]
    while stack:
        node, positive = stack.pop()
        match node:
            case Cat():
                yield node, positive
            case Not(child):
                stack.append((child, not positive))
            case Implies(left, right):
                stack.append((right, positive))
                stack.append((left, not positive))
            case _:
                stack.extend((child, positive) for child in reversed(children(node)))


def team_atoms(formula: Formula) -> Iterator[TeamAtom]:
    """Every ``count(...)`` and ``agent(...)`` occurrence in the tree."""
    for node in walk(formula):
        if isinstance(node, Count | AgentAt):
            yield node


def size(formula: Formula) -> int:
    """Number of nodes of the tree."""
    return sum(1 for _ in walk(formula))


def depth(formula: Formula) -> int:
    """Height of the tree (an atom has depth 1); iterative, so safe on any tree."""
    best = 0
    stack: list[tuple[Formula, int]] = [(formula, 1)]
    while stack:
        node, level = stack.pop()
        best = max(best, level)
        stack.extend((child, level + 1) for child in children(node))
    return best


def horizon(formula: Formula) -> int:
    """The horizon T_phi of docs/design.md §3.2.

    0 for atoms; the max over children for Boolean operators; ``b + T(child)`` for F and G;
    ``b + max(T(left), T(right))`` for U. Computed bottom-up without recursion.
    """
    order = list(walk(formula))
    value: dict[int, int] = {}
    for node in reversed(order):
        kids = [value[id(child)] for child in children(node)]
        inner = max(kids, default=0)
        match node:
            case Eventually(_, b, _) | Always(_, b, _) | Until(b=b):
                value[id(node)] = b + inner
            case _:
                value[id(node)] = inner
    return value[id(formula)]
