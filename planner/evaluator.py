"""The reference evaluator: the oracle every solver result is checked against (docs/design.md §3.2, §8.5).

It scores a group trajectory under docs/design.md §3.2, read straight off the paper: the observation
o_j(k) and n_j^c(k) of its "MTL Specifications" subsection, the CAT semantics of its Definition 2, and rho,
J_j and P_j of its "Problem Formulation". It shares no code with any solver encoding: a plan a solver returns
is a result only if the objective recomputed here equals the solver's. It is written to be obviously right,
not fast: a direct recursion over the formula tree (its depth is capped by the problem limits), memoised per
(sub-formula, time) so nested temporal operators stay polynomial.

Assists (docs/design.md §5) are "the CAT instances, at the times the plan relies on them, that held through
collaboration rather than through the label". "Relies on" is defined by witness extraction on a satisfied
task, starting from the task at time 0:

- ``true``, ``false``: nothing;
- a CAT that holds at k: an assist if its label is false at k (so it holds through collaboration), nothing
  if the label holds;
- ``!phi``: nothing (a CAT under a negation is relied on being false, which is no assist);
- ``phi1 & phi2``: the witnesses of both sides;
- ``phi1 | phi2``: the witnesses of the first side that holds, left first;
- ``phi1 -> phi2``: nothing if phi1 is false (satisfied vacuously), else the witnesses of phi2 (phi1 sits
  under a negation);
- ``F[a,b] phi``: the witnesses of phi at the earliest k' in [k+a, k+b] where it holds;
- ``G[a,b] phi``: the witnesses of phi at every k' in [k+a, k+b];
- ``phi1 U[a,b] phi2``: at the earliest k' in [k+a, k+b] where the until is met, the witnesses of phi2 at k'
  and of phi1 at every k'' in [k, k'].

An unsatisfied task has no assists. Assists are sorted by (time, CAT text) and deduplicated.

Team tasks (docs/design.md §10) are judged over the whole group trajectory by the same MTL rules
(:class:`_Semantics`), with the atoms of §10.1: ``count(c @ pi) >= m`` holds at k iff some node carrying pi
has at least m agents with c at k, ``count(c @ pi) <= m`` iff every such node has at most m, and
``agent(a @ pi)`` iff agent a's node at k carries pi. Their witness follows the same extraction rules,
recording each ``count(...) >= m`` (m >= 1) and ``agent(...)`` instance relied on, with the first node (in
node order) where it holds and the agents counted there; an at-most atom, like anything under a negation,
is relied on being low and records nothing. The objective adds weight * rho per team task (§10.2).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, assert_never

from planner.errors import PlannerError, TrajectoryError
from planner.formula import (
    AgentAt,
    Always,
    And,
    Cat,
    Count,
    Eventually,
    FalseF,
    Formula,
    Implies,
    Not,
    Or,
    TrueF,
    Until,
)
from planner.plan import AgentResult, Assist, TeamTaskResult, Witness
from planner.problem import Problem, TeamTask
from planner.syntax import to_text

Trajectories = Mapping[str, Sequence[str]] | Sequence[tuple[str, Sequence[str]]]
"""Agent id -> node ids at times 0..T_p, as a mapping or as (id, trajectory) pairs (which may repeat an id).

Error paths ``agents[i]`` count entries in the order given (a mapping's iteration order), so for a plan's
``agents`` list turned into pairs they point at the plan's own entries.
"""


@dataclass(frozen=True)
class Evaluation:
    """The score of a group trajectory: one result per agent (in ``problem.agents`` order) and their sum."""

    agents: list[AgentResult]
    objective: int
    """Sum over agents of P_j = M * rho_j - J_j (docs/design.md §3.3), plus weight * rho per team task."""
    team_tasks: list[TeamTaskResult] = field(default_factory=list)
    """One result per team task, in ``problem.team_tasks`` order (docs/design.md §10)."""

    unmet_required: list[str] = field(default_factory=list)
    """The ids of the required tasks the trajectory does not satisfy (docs/design.md §10.3)."""


def check_trajectories(problem: Problem, trajectories: Trajectories) -> list[list[int]]:
    """Validate a group trajectory; return it as node indices, one list per agent in ``problem.agents`` order.

    Raises :class:`TrajectoryError` (with a field path such as ``agents[1].trajectory[3]``) for an unknown or
    duplicate agent id, a missing agent, a trajectory that is not exactly T_p + 1 long, an unknown node id, a
    first node other than the agent's start, or a step that is neither a stay nor along an edge
    (docs/design.md §2; the paper's motion constraint q_j(k+1) in adj(q_j(k))); and, for a replan
    (docs/design.md §9), a node other than the history's at an executed time or other than the padding
    (the start before a join, the departure node after a departure) at an absent one.
    """
    entries = list(trajectories.items()) if isinstance(trajectories, Mapping) else list(trajectories)
    order = {agent.id: j for j, agent in enumerate(problem.agents)}
    length = problem.horizon + 1
    found: dict[str, int] = {}
    result: list[list[int] | None] = [None] * len(problem.agents)
    for i, (agent_id, nodes) in enumerate(entries):
        path = f"agents[{i}]"
        if agent_id not in order:
            known = ", ".join(repr(a.id) for a in problem.agents)
            raise TrajectoryError(
                f"unknown agent id {agent_id!r}; the problem's agents are {known}", f"{path}.id"
            )
        if agent_id in found:
            raise TrajectoryError(
                f"duplicate agent id {agent_id!r} (first at agents[{found[agent_id]}])", f"{path}.id"
            )
        found[agent_id] = i
        result[order[agent_id]] = _check_one(problem, order[agent_id], nodes, f"{path}.trajectory", length)
    positions: list[list[int]] = []
    for agent, checked in zip(problem.agents, result, strict=True):
        if checked is None:
            raise TrajectoryError(f"no trajectory for agent {agent.id!r}", "agents")
        positions.append(checked)
    return positions


def _check_one(problem: Problem, j: int, nodes: Sequence[str], path: str, length: int) -> list[int]:
    """One agent's trajectory: shape, node ids, start, and every step a stay or along an edge."""
    agent = problem.agents[j]
    if isinstance(nodes, str):
        raise TrajectoryError("must be a list of node ids, not a string", path)
    if len(nodes) != length:
        raise TrajectoryError(
            f"has {len(nodes)} entries; expected T_p + 1 = {length} (times 0..{problem.horizon})", path
        )
    positions: list[int] = []
    for k, name in enumerate(nodes):
        q = problem.index.get(name) if isinstance(name, str) else None
        if q is None:
            raise TrajectoryError(f"unknown node id {name!r}", f"{path}[{k}]")
        positions.append(q)
    if positions[0] != agent.start:
        raise TrajectoryError(
            f"starts at {nodes[0]!r} but agent {agent.id!r} starts at {problem.nodes[agent.start]!r}",
            f"{path}[0]",
        )
    for k in range(1, length):
        before, after = positions[k - 1], positions[k]
        # successors[q] holds q itself (the self-transition) and every node one edge away (docs/design.md §2).
        if after not in problem.successors[before]:
            raise TrajectoryError(
                f"step from {nodes[k - 1]!r} at time {k - 1} to {nodes[k]!r} at time {k} "
                "is neither a stay nor along an edge",
                f"{path}[{k}]",
            )
    _check_presence(problem, j, positions, path)
    return positions


def _check_presence(problem: Problem, j: int, positions: list[int], path: str) -> None:
    """The executed history is kept, and an absent agent's entries are the padding (docs/design.md §9)."""
    agent = problem.agents[j]
    for k, q in enumerate(positions):
        fixed = agent.fixed(k)
        if fixed is not None and q != fixed:
            raise TrajectoryError(
                f"is at {problem.nodes[q]!r} at time {k}, but agent {agent.id!r} was at "
                f"{problem.nodes[fixed]!r} then (its executed history)",
                f"{path}[{k}]",
            )
        if agent.present(k):
            continue
        pad = agent.start if k < agent.joins else positions[k - 1]
        if q != pad:
            when = (
                f"before it joins at {agent.joins}"
                if k < agent.joins
                else f"after it departs at {agent.departs}"
            )
            raise TrajectoryError(
                f"agent {agent.id!r} is absent at time {k} ({when}): its trajectory repeats "
                f"{problem.nodes[pad]!r} there",
                f"{path}[{k}]",
            )


def evaluate(
    problem: Problem, trajectories: Trajectories, *, collaboration: bool | None = None
) -> Evaluation:
    """Score a group trajectory under the reference semantics of docs/design.md §3.2.

    ``collaboration`` defaults to ``problem.options.collaboration``; with False every CAT is judged by its
    label alone and there are no assists. The trajectory is validated first (see
    :func:`check_trajectories`). Assists follow the witness rules of the module docstring.
    """
    positions = check_trajectories(problem, trajectories)
    collab = problem.options.collaboration if collaboration is None else collaboration
    results: list[AgentResult] = []
    for j, agent in enumerate(problem.agents):
        trace = _Trace(problem, positions, j, collab)
        satisfied = trace.holds(agent.task, 0)  # a task is satisfied iff it holds at time 0
        rho = 1 if satisfied else -1
        own = positions[j]
        motion = sum(1 for k in range(problem.horizon) if own[k + 1] != own[k])  # J_j: non-self transitions
        assists = trace.assists(agent.task) if satisfied else []
        results.append(
            AgentResult(
                id=agent.id,
                satisfied=satisfied,
                rho=rho,
                motion_cost=motion,
                performance=problem.options.M * rho - motion,  # P_j = M * rho_j - J_j
                assists=assists,
            )
        )
    team = [_team_result(problem, positions, task) for task in problem.team_tasks]
    return Evaluation(
        agents=results,
        objective=sum(r.performance for r in results) + sum(t.score for t in team),
        team_tasks=team,
        unmet_required=[
            r.id for r, a in zip(results, problem.agents, strict=True) if a.required and not r.satisfied
        ]
        + [t.id for t in team if t.required and not t.satisfied],
    )


def _team_result(problem: Problem, positions: list[list[int]], task: TeamTask) -> TeamTaskResult:
    """A team task judged at time 0 over the group trajectory, scored weight * rho (docs/design.md §10.2)."""
    trace = _TeamTrace(problem, positions)
    satisfied = trace.holds(task.task, 0)
    weight = problem.team_weight(task)
    rho = 1 if satisfied else -1
    witness: list[Witness] = []
    if satisfied:
        found: dict[tuple[int, Formula], Witness] = {}
        trace.witness(task.task, 0, found)
        witness = sorted(found.values(), key=lambda w: (w.time, w.atom))
    return TeamTaskResult(
        id=task.id,
        satisfied=satisfied,
        rho=rho,
        weight=weight,
        score=weight * rho,
        required=task.required,
        witness=witness,
    )


class _Semantics:
    """The MTL rules of docs/design.md §3.2 and the witness rules of the module docstring, over the atoms a
    subclass judges (``_atom`` and ``_atom_witness``)."""

    def __init__(self, problem: Problem, positions: list[list[int]]) -> None:
        self.problem = problem
        self.positions = positions
        # Memo keyed by (id of the sub-formula object, time): the task tree stays alive during evaluation.
        self._memo: dict[tuple[int, int], bool] = {}

    def _atom(self, atom: Formula, k: int) -> bool:  # pragma: no cover - every subclass overrides it
        raise PlannerError(f"internal error: no semantics for the atom {atom!r} here")

    def _atom_witness(self, atom: Formula, k: int, found: dict[Any, Any]) -> None:
        """Record what the atom (true at k) is relied on for; nothing by default."""

    def _check_time(self, k: int) -> None:
        if not 0 <= k <= self.problem.horizon:
            # The horizon T_p bounds every time a task reads (docs/design.md §3.2); reaching here is a bug.
            raise PlannerError(f"internal error: a formula read time {k} outside 0..{self.problem.horizon}")

    # -- MTL semantics (docs/design.md §3.2) ---------------------------------------------------------------

    def holds(self, formula: Formula, k: int) -> bool:
        """The formula holds at time k."""
        key = (id(formula), k)
        if key not in self._memo:
            self._memo[key] = self._holds(formula, k)
        return self._memo[key]

    def _holds(self, formula: Formula, k: int) -> bool:
        match formula:
            case TrueF():
                return True
            case FalseF():
                return False
            case Cat() | Count() | AgentAt():
                return self._atom(formula, k)
            case Not(child):
                return not self.holds(child, k)
            case And(left, right):
                return self.holds(left, k) and self.holds(right, k)
            case Or(left, right):
                return self.holds(left, k) or self.holds(right, k)
            case Implies(left, right):
                return not self.holds(left, k) or self.holds(right, k)
            case Eventually(a, b, child):
                return any(self.holds(child, t) for t in range(k + a, k + b + 1))
            case Always(a, b, child):
                return all(self.holds(child, t) for t in range(k + a, k + b + 1))
            case Until(a, b):
                return any(self._until_met(formula, k, t) for t in range(k + a, k + b + 1))
            case _:
                assert_never(formula)

    def _until_met(self, until: Until, k: int, t: int) -> bool:
        """phi2 at t and phi1 at every k'' in [k, t], t included (docs/design.md §3.2, the MIP's Until)."""
        return self.holds(until.right, t) and all(self.holds(until.left, s) for s in range(k, t + 1))

    def witness(
        self, formula: Formula, k: int, found: dict[Any, Any], seen: set[tuple[int, int]] | None = None
    ) -> None:
        """Collect into ``found`` the atom instances that ``formula`` (true at k) relies on."""
        seen = set() if seen is None else seen
        key = (id(formula), k)
        if key in seen:
            return
        seen.add(key)
        match formula:
            case TrueF() | FalseF() | Not():
                return
            case Cat() | Count() | AgentAt():
                self._atom_witness(formula, k, found)
            case And(left, right):
                self.witness(left, k, found, seen)
                self.witness(right, k, found, seen)
            case Or(left, right):
                self.witness(left if self.holds(left, k) else right, k, found, seen)
            case Implies(left, right):
                if self.holds(left, k):
                    self.witness(right, k, found, seen)
            case Eventually(a, b, child):
                first = next(t for t in range(k + a, k + b + 1) if self.holds(child, t))
                self.witness(child, first, found, seen)
            case Always(a, b, child):
                for t in range(k + a, k + b + 1):
                    self.witness(child, t, found, seen)
            case Until(a, b, left, right):
                first = next(t for t in range(k + a, k + b + 1) if self._until_met(formula, k, t))
                self.witness(right, first, found, seen)
                for s in range(k, first + 1):
                    self.witness(left, s, found, seen)
            case _:
                assert_never(formula)


class _TeamTrace(_Semantics):
    """The group trajectory as a team task reads it: the atoms of docs/design.md §10.1."""

    def _counted(self, atom: Count, k: int, enough: int | None = None) -> tuple[int, int, list[int]]:
        """(N, the first node reaching N, the agents with the capability there): N is the largest number of
        agents with the capability on one node carrying the label (``!label``: not carrying it), 0 if none.
        With ``enough``, the first node (in node order) with at least that many instead: the witness's node
        (docs/design.md §10.4), which was the fullest node rather than the first one where the count held."""
        self._check_time(k)
        best: tuple[int, int, list[int]] = (0, -1, [])
        for q in range(len(self.problem.nodes)):
            if self.problem.carries(q, atom.label) == atom.negated:
                continue
            here = [
                i
                for i, agent in enumerate(self.problem.agents)
                if atom.capability in agent.capabilities
                and agent.present(k)  # an absent agent is counted by no one (§9)
                and self.positions[i][k] == q
            ]
            if len(here) > best[0]:
                best = (len(here), q, here)
            if enough is not None and len(here) >= enough:
                return len(here), q, here
        return best

    def _agent_node(self, atom: AgentAt, k: int) -> tuple[int, int]:
        """(agent index, its node at k)."""
        self._check_time(k)
        i = next(i for i, agent in enumerate(self.problem.agents) if agent.id == atom.agent)
        return i, self.positions[i][k]

    def _atom(self, atom: Formula, k: int) -> bool:
        match atom:
            case Count():
                n = self._counted(atom, k)[0]
                return n <= atom.count if atom.at_most else n >= atom.count
            case AgentAt():
                i, q = self._agent_node(atom, k)
                if not self.problem.agents[i].present(k):
                    return False  # an absent agent is at no node, labelled or not (§9)
                return self.problem.carries(q, atom.label) != atom.negated
        raise PlannerError(f"internal error: a team task holds the atom {atom!r}")

    def _atom_witness(self, atom: Formula, k: int, found: dict[Any, Any]) -> None:
        nodes, ids = self.problem.nodes, [a.id for a in self.problem.agents]
        match atom:
            case Count(at_most=False, count=m) if m >= 1:
                _, q, here = self._counted(atom, k, enough=m)
                found[k, atom] = Witness(
                    time=k, atom=to_text(atom), node=nodes[q], agents=[ids[i] for i in here]
                )
            case AgentAt():
                i, q = self._agent_node(atom, k)
                found[k, atom] = Witness(time=k, atom=to_text(atom), node=nodes[q], agents=[ids[i]])


class _Trace(_Semantics):
    """Agent j's trace o_j(0..T_p) in a group trajectory, and the semantics of formulas over it."""

    def __init__(self, problem: Problem, positions: list[list[int]], j: int, collaboration: bool) -> None:
        super().__init__(problem, positions)
        self.j = j
        self.collaboration = collaboration

    # -- observations (paper Sect. II-B) --------------------------------------------------------------

    def _node(self, k: int) -> int:
        self._check_time(k)
        return self.positions[self.j][k]

    def _others_with(self, capability: str, k: int) -> list[int]:
        """The OTHER agents with ``capability`` present in agent j's node at time k (problem.agents order)."""
        here = self._node(k)
        return [
            i
            for i, agent in enumerate(self.problem.agents)
            if i != self.j
            and capability in agent.capabilities
            and agent.present(k)  # an absent agent helps no one and is counted by no one (§9)
            and self.positions[i][k] == here
        ]

    def _n(self, capability: str, k: int) -> int:
        """n_j^c(k): how many other agents with capability c share j's node at time k."""
        return len(self._others_with(capability, k))

    # -- CAT semantics (paper Definition 2) -------------------------------------------------------------

    def _by_label(self, cat: Cat, k: int) -> bool:
        """pi in L(q_j(k)); for the negated label !pi: pi not in L(q_j(k))."""
        return self.problem.carries(self._node(k), cat.label) != cat.negated

    def _by_collaboration(self, cat: Cat, k: int) -> bool:
        """n^{c_aug} >= m_aug and n^{c_al} < m_al; a missing al part is always available, a missing aug
        part means the label alone decides; with collaboration off no CAT holds this way."""
        if not self.collaboration or cat.aug is None:
            return False
        augmented = self._n(cat.aug.capability, k) >= cat.aug.count
        available = cat.al is None or self._n(cat.al.capability, k) < cat.al.count
        return augmented and available

    def _atom(self, atom: Formula, k: int) -> bool:
        if not isinstance(atom, Cat):
            raise PlannerError(f"internal error: an agent's task holds the team atom {atom!r}")
        if not self.problem.agents[self.j].present(k):
            return False  # no atom of an absent agent's own holds, negated ones neither (§9)
        return self._by_label(atom, k) or self._by_collaboration(atom, k)

    def _atom_witness(self, atom: Formula, k: int, found: dict[Any, Any]) -> None:
        # Held through collaboration rather than the label: the helpers are the other agents in j's node
        # holding the augmenting capability (docs/design.md §5).
        if not isinstance(atom, Cat) or atom.aug is None:
            return
        if not self._by_label(atom, k) and self._by_collaboration(atom, k):
            helpers = self._others_with(atom.aug.capability, k)
            found[k, atom] = [self.problem.agents[i].id for i in helpers]

    # -- assists (docs/design.md §5): witness extraction, rules in the module docstring -------------------

    def assists(self, task: Formula) -> list[Assist]:
        """The assists a satisfied ``task`` relies on at time 0, sorted by (time, CAT text), deduplicated."""
        found: dict[tuple[int, Cat], list[str]] = {}
        self.witness(task, 0, found)
        unique = {(k, to_text(cat)): helpers for (k, cat), helpers in found.items()}
        return [Assist(time=k, cat=text, helpers=unique[k, text]) for k, text in sorted(unique)]
