"""The team model of the ``cpsat`` encoding (docs/design.md §4.1 and §8.4): :class:`_Builder` and the
helpers it needs.

The builder writes the position literals, the motion rule and cost, the distance cuts, the tasks (CATs
through counted helpers, or the first wave's pairwise co-location), team tasks, required tasks, the motion
floors, the objective, symmetry breaking and the hint, step by step; :func:`_build` rebuilds it with idle
agents frozen. The same builder makes the relaxed single-agent models of :mod:`planner.encodings.cpsat_bounds`
(helpers free) and the step models of :mod:`planner.encodings.cpsat_neighbourhoods` (the others' paths
given). Also here: the plan scores the evaluator gives (:func:`_scores`), used by every part to report
exact objectives.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from collections import deque
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeAlias

from ortools.sat.python import cp_model, cp_model_helper
from ortools.util.python.sorted_interval_list import Domain

from planner.encodings.base import (
    SolveParams,
)
from planner.encodings.cpsat_config import AgentFacts, CpsatConfig, Lit
from planner.errors import SolveError, TrajectoryError
from planner.evaluator import Evaluation, evaluate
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
    Part,
    TrueF,
    Until,
    cats,
    children,
    team_atoms,
    walk,
)
from planner.problem import Agent, Problem, TeamTask

UP = 1
"""Direction ``lit => phi``: the literal may be true only if the sub-formula holds."""
DOWN = 2
"""Direction ``phi => lit``: the literal must be true whenever the sub-formula holds."""
BOTH = UP | DOWN


# -- read off the problem: capabilities, distances, the evaluator's scores -----------------------------------


def _capabilities_read(problem: Problem, params: SolveParams) -> list[set[str]]:
    """Per agent, the capabilities its CATs count (none with collaboration off: labels alone decide)."""
    reads: list[set[str]] = [set() for _ in problem.agents]
    if params.collaboration:
        for j, agent in enumerate(problem.agents):
            for cat in cats(agent.task):
                reads[j].update(part.capability for part in (cat.aug, cat.al) if part is not None)
    return reads


def _distances(problem: Problem, start: int) -> dict[int, int]:
    """BFS distances from ``start`` along ``problem.successors`` to every node within the horizon."""
    dist = {start: 0}
    queue = deque([start])
    while queue:
        q = queue.popleft()
        if dist[q] >= problem.horizon:
            continue
        for nxt in problem.successors[q]:
            if nxt not in dist:
                dist[nxt] = dist[q] + 1
                queue.append(nxt)
    return dist


def _score_of(
    problem: Problem, params: SolveParams, trajectories: Sequence[Sequence[int]]
) -> tuple[int, list[bool]]:
    """The exact objective of a group trajectory and each agent's satisfaction: the reference evaluator's
    (docs/design.md §4.3), under the solve's collaboration setting."""
    objective, satisfied, _ = _scores(problem, params, trajectories)
    return objective, satisfied


def _evaluation(problem: Problem, params: SolveParams, trajectories: Sequence[Sequence[int]]) -> Evaluation:
    """The reference evaluator's verdict on a group trajectory (docs/design.md §4.3) under the solve's
    collaboration setting and M (:func:`planner.solve.solve` puts the solve's M into the problem's options
    too). A trajectory the evaluator refuses is a fault of the encoding's, reported as such."""
    if params.M != problem.options.M:
        problem = dataclasses.replace(problem, options=problem.options.model_copy(update={"M": params.M}))
    try:
        return evaluate(problem, problem.named(trajectories), collaboration=params.collaboration)
    except TrajectoryError as refused:
        raise SolveError(
            f"internal error: the cpsat encoding produced an invalid trajectory: {refused}"
        ) from None


def _team_weight(params: SolveParams, task: TeamTask) -> int:
    """A team task's weight in this solve: its own, or the solve's M (as the evaluator scores it)."""
    return params.M if task.weight is None else task.weight


def _problem_start(problem: Problem, params: SolveParams) -> list[list[int]]:
    """The plan a search starts from when it has none better: a replan's warm start, else every agent staying
    at its start."""
    return [
        list(params.warm_start.get(j, agent.stay_path(problem.horizon)))
        for j, agent in enumerate(problem.agents)
    ]


def _scores(
    problem: Problem, params: SolveParams, trajectories: Sequence[Sequence[int]]
) -> tuple[int, list[bool], list[bool]]:
    """:func:`_score_of` and each team task's satisfaction."""
    scored = _evaluation(problem, params, trajectories)
    return (
        scored.objective,
        [result.satisfied for result in scored.agents],
        [result.satisfied for result in scored.team_tasks],
    )


# -- the build, within the time limit ------------------------------------------------------------------------


def _build(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    facts: AgentFacts | None = None,
    check: Callable[[], None] | None = None,
) -> tuple[_Builder, _Variables]:
    """Build the model, freezing idle agents at their start and rebuilding until none is left."""
    frozen: frozenset[int] = frozenset()
    while True:
        builder = _Builder(problem, params, config, frozen, facts, check)
        variables = builder.build()
        idle = builder.idle_agents() if config.freeze_idle else frozenset()
        if not idle:
            return builder, variables
        frozen |= idle


def _collaboration_never(cat: Cat, others: Mapping[str, int]) -> bool:
    """Whether no team plan can make ``cat`` (with an aug part) hold through collaboration, ``others``
    counting per capability the other agents that have it: its aug part asks for more of them than there
    are, or its al part asks for fewer than m <= 0."""
    assert cat.aug is not None
    if cat.aug.count > 0 and others.get(cat.aug.capability, 0) < cat.aug.count:
        return True
    return cat.al is not None and cat.al.count <= 0


# -- the model -----------------------------------------------------------------------------------------------


@dataclass
class _Variables:
    """Every decision literal of the model, indexed by agent (problem.agents order), then time, then node."""

    x: list[list[dict[int, Lit]]]
    """x[j][k][q]: agent j is at node q at time k (only nodes within k moves of its start)."""
    moved: list[list[Lit]]
    """moved[j][k]: agent j does not stay put between k and k + 1 (J_j is their sum)."""
    sat: list[Lit]
    """sat[j]: agent j's task holds at time 0 (rho_j = 2 * sat_j - 1)."""

    starts: list[int] = field(default_factory=list)
    """Each agent's start: the padding before it joins (docs/design.md §9)."""

    def extract(self, solver: cp_model.CpSolver) -> list[list[int]]:
        """The node index of every agent at every time in the solver's solution (padded where absent)."""
        paths: list[list[int]] = []
        for j, per_time in enumerate(self.x):
            path: list[int] = []
            for at in per_time:
                if not at:  # absent: its start before it joins, its last node after it departs
                    path.append(path[-1] if path else self.starts[j])
                    continue
                path.append(next(q for q, lit in at.items() if _value(solver, lit)))
            paths.append(path)
        return paths


def _value(solver: cp_model.CpSolver, lit: Lit) -> bool:
    return lit if isinstance(lit, bool) else bool(solver.boolean_value(lit))


def _neg(lit: Lit) -> Lit:
    return (not lit) if isinstance(lit, bool) else lit.Not()


def _flip(need: int) -> int:
    """The directions a negated occurrence needs: ``lit => phi`` becomes ``!phi => !lit`` and vice versa."""
    return ((need & UP) << 1) | ((need & DOWN) >> 1)


_Holders: TypeAlias = tuple[dict[int, int], dict[int, list[tuple[int, Lit]]]]
"""The agents with one capability that may be at each node at one time: node -> how many are there for certain
(their path is given), and node -> (agent, position literal) of the others."""


@dataclass
class _Entry:
    lit: Lit
    done: int
    """The directions (UP / DOWN bits) whose constraints have been added."""


class _Builder:
    """Builds the CP-SAT model step by step (docs/design.md §8.4); each ``_step`` method adds one family of
    constraints.

    Polarity (``config.polarity``): a literal standing for a sub-formula that occurs only positively under
    the objective gets only ``lit => phi`` (UP), one that occurs only negatively only ``phi => lit`` (DOWN),
    mixed ones both. Why the optimum is unchanged: for a FIXED group trajectory, (a) every assignment that
    satisfies the one-directional constraints has sat_j = 1 only if task j truly holds (UP chains down to the
    exact position literals, DOWN chains are their contrapositive under negation) and moved_jk = 1 whenever
    agent j truly moves, so its objective is at most the trajectory's true score; (b) setting every literal to
    its true value satisfies all constraints and attains that score. So max over the model = max over
    trajectories of the true score: the optimum, the proven bound and an OPTIMAL incumbent's objective are
    exact. Only a non-proven incumbent may carry an objective below its true score (the solver had no reason
    to push its literals up yet); :func:`_exact_objective` gives its exact value (the evaluator's score).
    """

    def __init__(
        self,
        problem: Problem,
        params: SolveParams,
        config: CpsatConfig,
        frozen: frozenset[int] = frozenset(),
        facts: AgentFacts | None = None,
        check: Callable[[], None] | None = None,
        relaxed: Mapping[str, int] | None = None,
        fixed: Mapping[int, Sequence[int]] | None = None,
    ) -> None:
        self.problem = problem
        fixed = {} if fixed is None else fixed
        self.paths: dict[int, Sequence[int]] = {
            j: problem.agents[j].stay_path(problem.horizon) for j in frozen
        }
        self.paths.update(fixed)
        """Agents whose trajectory is given (constants, no variables): the frozen ones at their start, and
        the ``fixed`` ones of a neighbourhood search (:func:`_improve_by_neighbourhoods`)."""
        self.frozen = frozen | frozenset(fixed)
        """Agents known to stay at their start in some optimum (see :meth:`idle_agents`), or whose trajectory
        is ``fixed``: no variables."""
        self.facts = AgentFacts() if facts is None else facts
        """What the relaxed solves and the visits proved (unsatisfiable tasks, motion floors)."""
        self.check = check if check is not None else (lambda: None)
        """Raises :class:`BuildInterrupted` once the deadline has passed or a stop was requested."""
        self.relaxed = relaxed
        """Set for the relaxed single-agent model (:func:`relaxed_facts`): per capability, how many OTHER
        agents of the team have it. Every CAT's collaboration part is then free
        (:meth:`free_collaboration`)."""
        self.params = params
        self.config = config
        self.model = _acyclic(cp_model.CpModel())
        self.new_bool = _bool_maker(self.model)
        self.add_or = _bool_or_adder(self.model)
        self.horizon = problem.horizon
        self.n_agents = len(problem.agents)
        self.memo: dict[Hashable, _Entry] = {}
        self.canon: dict[int, int] = {}
        """id(sub-formula) -> structural id: identical sub-trees of one task share their literals."""
        self._signatures: dict[Hashable, int] = {}
        self.dist: list[dict[int, int]] = []
        self.x: list[list[dict[int, Lit]]] = []
        self.moved: list[list[Lit]] = []
        self.sat: list[Lit] = []
        self.reads: list[set[int]] = [set() for _ in problem.agents]
        """reads[j]: the agents whose co-location with j some CAT of j's task reads (not folded away)."""
        self.symmetry_switch = self.model.new_bool_var("symmetry_switch")
        _fix(self.model, self.symmetry_switch, True)
        self.counts = {"gates": 0, "colocations": 0, "counts": 0, "labels": 0, "thresholds": 0}
        self.team_sat: list[Lit] = []
        """team_sat[t]: team task t holds at time 0 (rho_t = 2 * team_sat_t - 1), docs/design.md §10."""
        self.assumed: list[tuple[str, Lit]] = []
        """(task id, truth literal) of every required task that is not decided: the model's assumptions."""
        self.refuted: list[str] = []
        """Ids of required tasks whose truth literal folded to false."""
        self._agent_index = {agent.id: j for j, agent in enumerate(problem.agents)}
        self._holders: dict[str, tuple[int, ...]] = {}
        """capability -> the agents that have it, in order (:meth:`_holders_of`)."""
        self._helpers_at: dict[tuple[str, int], _Holders] = {}
        """(capability, time) -> the agents with it that may be at each node (:data:`_Holders`)."""
        self._folded_labels: dict[Hashable, Lit] = {}
        """("label", agent, label, time) -> the label's value where it needs no literal (:meth:`label`)."""
        self._collab_cache: dict[Hashable, dict[int, tuple[Lit, int, tuple[int, ...]]]] = {}
        """(aug part, al part, m_aug, m_al, time) -> node -> :meth:`_collaboration_at`'s entry."""

    def build(self) -> _Variables:
        """Every build step in order; returns the variable container."""
        self._step_reachability()
        self._step_positions()
        self._step_transitions()
        self._step_motion_cost()
        self._step_distance_bounds()
        self._step_tasks()
        self._step_team_tasks()
        self._step_required()
        self._step_motion_floor()
        self._step_objective()
        self._step_symmetry_breaking()
        self._step_hint()
        return _Variables(self.x, self.moved, self.sat, [agent.start for agent in self.problem.agents])

    def idle_agents(self) -> frozenset[int]:
        """Agents, not yet frozen, that can stay at their start in an optimal plan without loss.

        An agent whose task literal folded to a constant has a performance that only its moves change, so
        staying put is best for it, unless a task that still depends on the plan reads its co-location.
        Freezing such agents and rebuilding can fold more tasks (their co-locations become fixed), so
        :func:`_build` repeats until nothing changes.
        """
        live = {j for j, sat in enumerate(self.sat) if not isinstance(sat, bool)}
        needed = live.union(*(self.reads[j] for j in live))
        return frozenset(j for j in range(self.n_agents) if j not in needed and j not in self.frozen)

    def lexicographic(self) -> bool:
        """Whether every group trajectory satisfying all tasks beats every one that does not.

        All satisfied scores at least n * M - n * T_p; at most n - 1 satisfied scores at most (n - 2) * M. So
        2 * M >= n * T_p suffices (the paper's M = 50 with up to 10 agents over 10 steps).
        """
        return 2 * self.params.M >= self.n_agents * self.horizon

    def all_satisfied_model(self) -> cp_model.CpModel:
        """A copy of the model in which every task must hold at time 0."""
        model = _acyclic(self.model.clone())
        for sat in self.sat:
            if not isinstance(sat, bool):
                _fix(model, sat, True)
        return model

    def forbid_all_satisfied(self) -> None:
        """Add the proven fact that the tasks cannot all hold together (a cut on the objective bound)."""
        self.model.add(sum(_as_expr(sat) for sat in self.sat) <= self.n_agents - 1)

    def stats(self) -> str:
        """A one-line size summary for logs and benchmarks."""
        proto = self.model.proto
        return f"{len(proto.variables)} variables, {len(proto.constraints)} constraints, {self.counts}"

    # -- low-level helpers: constant-folding clauses and reified gates ---------------------------------------

    def clause(self, lits: Iterable[Lit]) -> None:
        """Add the disjunction of ``lits`` with constants folded (a True member drops the clause)."""
        keep = []
        for lit in lits:
            if lit is True:
                return
            if lit is not False:
                keep.append(lit)
        self.add_or(keep)

    def reified(
        self, key: Hashable, need: int, up: Callable[[Lit], object], down: Callable[[Lit], object]
    ) -> Lit:
        """The literal memoised under ``key``, with the constraints of the directions in ``need`` added once.

        ``up(g)`` must add ``g => phi`` and ``down(g)`` ``phi => g`` for the new literal ``g``.
        """
        entry = self.memo.get(key)
        if entry is None:
            entry = _Entry(self.new_bool(), 0)
            self.memo[key] = entry
        missing = need & ~entry.done
        entry.done |= need
        if missing & UP:
            up(entry.lit)
        if missing & DOWN:
            down(entry.lit)
        return entry.lit

    def gate(self, key: Hashable, conjunction: bool, kids: Sequence[Lit], need: int) -> Lit:
        """A literal for the AND (``conjunction``) or OR of ``kids``, constants folded, memoised by key."""
        absorbing = not conjunction  # True absorbs an OR, False absorbs an AND
        rest = [lit for lit in kids if not isinstance(lit, bool)]
        folded: Lit | None = None
        if any(lit is absorbing for lit in kids):
            folded = absorbing
        elif not rest:
            folded = conjunction  # empty AND is true, empty OR is false
        if folded is not None or len(rest) == 1:
            # Memoise folded results too: a constant needs nothing, an alias has had ``need`` requested of
            # its only kid (without this, nested operators over a folded atom would be re-walked
            # exponentially often).
            entry = self.memo.setdefault(key, _Entry(rest[0] if folded is None else folded, 0))
            entry.done |= BOTH if folded is not None else need
            return entry.lit
        self.counts["gates"] += key not in self.memo
        if conjunction:
            return self.reified(
                key,
                need,
                lambda g: self.model.add_bool_and(rest).only_enforce_if(g),
                lambda g: self.add_or([_neg(lit) for lit in rest] + [g]),
            )

        def down_or(g: Lit) -> None:
            for lit in rest:
                self.model.add_implication(lit, g)

        return self.reified(key, need, lambda g: self.add_or([*rest, _neg(g)]), down_or)

    def need(self, want: int) -> int:
        """The directions to add: what the occurrence wants, or both without polarity."""
        return want if self.config.polarity else BOTH

    # -- step 1: reachability (docs/design.md §4: keep only nodes reachable from the start by then) ----------

    def _step_reachability(self) -> None:
        """BFS distances from each agent's anchor along ``problem.successors``. The anchor is its start at
        time 0, or for a replan its last fixed position (docs/design.md §9): the executed prefix becomes
        constants, so a replan at time k has no variables before k. An agent with a given path (frozen, or
        held by the neighbourhood search): its nodes, at distance 0, so that no distance bound is written."""
        for j, agent in enumerate(self.problem.agents):
            path = self.paths.get(j)
            if path is not None:
                self.dist.append(dict.fromkeys(path, 0))
                continue
            _, node = agent.anchor
            self.dist.append(_distances(self.problem, node))

    # -- step 2: positions (the paper's q_j(k); exactly one node per agent and time) -------------------------

    def _step_positions(self) -> None:
        """One literal per (agent, time, reachable node); exactly one of them per (agent, time).

        Folded (docs/design.md §9): a time the history (or a join) fixes is the constant ``{node: True}``;
        a time the agent is absent has no node at all (``{}``), which every later step reads as nowhere.
        """
        for j, dist in enumerate(self.dist):
            agent = self.problem.agents[j]
            path = self.paths.get(j)
            if path is not None:  # given: a constant where present, nowhere where absent (§9)
                self.x.append([{q: True} if agent.present(k) else {} for k, q in enumerate(path)])
                continue
            first, _ = agent.anchor
            by_distance = sorted(dist, key=lambda q: (dist[q], q))
            per_time: list[dict[int, Lit]] = []
            for k in range(self.horizon + 1):
                self.check()
                fixed = agent.fixed(k)
                if fixed is not None or not agent.present(k):
                    per_time.append({} if fixed is None else {fixed: True})
                    continue
                nodes = [q for q in by_distance if dist[q] <= k - first]
                if len(nodes) == 1:
                    per_time.append({nodes[0]: True})
                    continue
                at = {q: self.new_bool() for q in nodes}
                self.model.add_exactly_one(at.values())
                per_time.append(at)
            self.x.append(per_time)

    # -- step 3: motion rule (the paper's q_j(k+1) in adj(q_j(k))) -------------------------------------------

    def _step_transitions(self) -> None:
        """Clauses tying consecutive positions together along ``problem.successors`` (self-moves included)."""
        predecessors: dict[int, list[int]] = {}
        if self.config.transitions in ("backward", "both"):
            for q, succ in enumerate(self.problem.successors):
                for nxt in succ:
                    predecessors.setdefault(nxt, []).append(q)
        add_or = self.add_or
        for per_time in self.x:
            for k in range(self.horizon):
                self.check()
                now, nxt_at = per_time[k], per_time[k + 1]
                if not now or not nxt_at:
                    continue  # a join or a departure: no motion rule across an absence (§9)
                if self.config.transitions in ("backward", "both"):
                    if len(now) > 1 and len(nxt_at) > 1:  # no constants: the clauses go in as they are
                        for q2, lit in nxt_at.items():
                            add_or([lit.Not(), *[now[q] for q in predecessors.get(q2, ()) if q in now]])
                    else:
                        for q2, lit in nxt_at.items():
                            self.clause([_neg(lit), *(now[q] for q in predecessors.get(q2, ()) if q in now)])
                if self.config.transitions in ("forward", "both"):
                    for q, lit in now.items():
                        follow = (nxt_at.get(q2, False) for q2 in self.problem.successors[q])
                        self.clause([_neg(lit), *follow])

    # -- step 4: motion cost J_j (the paper's sum of non-self transitions) -----------------------------------

    def _step_motion_cost(self) -> None:
        """``moved[j][k]`` iff agent j's node at k + 1 differs from its node at k.

        The cost is minimised, so only ``moved >= x[j,k,q] - x[j,k+1,q]`` is needed (DOWN); the converse is
        added without polarity. Where the node at k is fixed (k = 0), moved is just the negated stay literal.
        """
        add_or = self.add_or
        for per_time in self.x:
            steps: list[Lit] = []
            for k in range(self.horizon):
                self.check()
                now, nxt_at = per_time[k], per_time[k + 1]
                if not now or not nxt_at:
                    steps.append(False)  # absent at k or k + 1: no move (§9)
                    continue
                if len(now) == 1:
                    (q,) = now
                    steps.append(_neg(nxt_at.get(q, False)))  # a given path may leave q
                    continue
                moved = self.new_bool()
                for q, lit in now.items():
                    add_or([lit.Not(), nxt_at[q], moved])  # len(now) > 1, so no literal here is a constant
                    if not self.config.polarity:
                        add_or([lit.Not(), nxt_at[q].Not(), moved.Not()])
                steps.append(moved)
            self.moved.append(steps)

    def _step_distance_bounds(self) -> None:
        """Redundant: ``sum_{k' < k} moved[j][k'] >= sum_q dist_j(q) * x[j][k][q]`` for every k.

        Valid because every move changes the BFS distance from the start by at most one. It ties positions
        to the motion cost directly, so a tight objective bound prunes far nodes by propagation alone.
        """
        if not self.config.distance_bounds:
            return
        for j, per_time in enumerate(self.x):
            dist = self.dist[j]
            first, _ = self.problem.agents[j].anchor  # distances count from the anchor (§9)
            for k in range(first + 2, self.horizon + 1):
                self.check()
                far = [(dist[q], lit) for q, lit in per_time[k].items() if dist[q] > 1]
                if far:
                    made = _weighted_sum((1, lit) for lit in self.moved[j][first:k])
                    self.model.add(made >= _weighted_sum(far))

    # -- step 5: tasks (docs/design.md §3.2; rho of the paper's Sect. IV.B) ----------------------------------

    def _step_tasks(self) -> None:
        """Reify every agent's task at time 0; the objective only rewards satisfaction, so UP suffices."""
        for j, agent in enumerate(self.problem.agents):
            self.check()
            self._intern(agent.task)
            if j in self.facts.unsatisfiable:
                # Proven (relaxed solve or visits): no team plan satisfies it, so its task needs no model.
                self.sat.append(False)
                continue
            self.sat.append(self.formula(j, agent.task, 0, self.need(UP)))

    def _step_team_tasks(self) -> None:
        """Reify every team task at time 0 (docs/design.md §10); its owner key is ``-1 - t``, so its
        sub-formula literals never mix with an agent's."""
        for t, task in enumerate(self.problem.team_tasks):
            self.check()
            self._intern(task.task)
            self.team_sat.append(self.formula(-1 - t, task.task, 0, self.need(UP)))

    def _step_required(self) -> None:
        """Required tasks (docs/design.md §10.3): each undecided truth literal becomes an assumption.

        UP alone suffices: a true literal forces its formula to hold (the polarity argument of the class).
        """
        required = [(a.id, sat) for a, sat in zip(self.problem.agents, self.sat, strict=True) if a.required]
        required += [
            (t.id, sat) for t, sat in zip(self.problem.team_tasks, self.team_sat, strict=True) if t.required
        ]
        for task_id, sat in required:
            if sat is False:
                self.refuted.append(task_id)
            elif sat is not True:
                self.assumed.append((task_id, sat))
        self.model.add_assumptions([sat for _, sat in self.assumed])

    def _step_motion_floor(self) -> None:
        """``J_j >= floor_j * sat_j``: a satisfied agent moves at least as much as it had to alone.

        The relaxed solve (helpers free) or the visits its task implies proved that satisfying agent j needs
        ``floor_j`` moves in every team plan, so the cut removes no team plan (:class:`AgentFacts`).
        """
        for j, floor in self.facts.motion_floor.items():
            sat = self.sat[j]
            if floor <= 0 or sat is False or j in self.frozen:
                continue
            moved = sum(_as_expr(lit) for lit in self.moved[j])
            self.model.add(moved >= floor * _as_expr(sat))

    def _intern(self, root: Formula) -> None:
        """Give every node of ``root`` a structural id, bottom-up (no recursion, no repeated deep hashing)."""
        for node in reversed(list(walk(root))):
            if id(node) in self.canon:
                continue
            match node:
                case Cat() | Count() | AgentAt():
                    params: Hashable = node
                case Eventually(a, b) | Always(a, b) | Until(a, b):
                    params = (a, b)
                case _:
                    params = ()
            signature = (type(node).__name__, params, tuple(self.canon[id(c)] for c in children(node)))
            self.canon[id(node)] = self._signatures.setdefault(signature, len(self._signatures))

    def formula(self, j: int, f: Formula, k: int, need: int) -> Lit:
        """The literal of ``(O_j, k) |= f`` with the directions ``need`` enforced (memoised per agent)."""
        match f:
            case TrueF():
                return True
            case FalseF():
                return False
            case Not(child):
                return _neg(self.formula(j, child, k, _flip(need)))
            case Cat():
                return self.cat(j, f, k, need)
            case Count():
                return self.team_count(f, k, need)
            case AgentAt():
                a = self._agent_index[f.agent]
                if not self.x[a][k]:
                    return False  # an absent agent is at no node, labelled or not (docs/design.md §9)
                label = self.label(a, f.label, k)
                return _neg(label) if f.negated else label
        key = ("phi", j, self.canon[id(f)], k)
        entry = self.memo.get(key)
        if entry is not None and entry.done & need == need:
            return entry.lit
        self.check()
        match f:
            case And(left, right):
                return self.gate(
                    key, True, [self.formula(j, left, k, need), self.formula(j, right, k, need)], need
                )
            case Or(left, right):
                return self.gate(
                    key, False, [self.formula(j, left, k, need), self.formula(j, right, k, need)], need
                )
            case Implies(left, right):
                kids = [_neg(self.formula(j, left, k, _flip(need))), self.formula(j, right, k, need)]
                return self.gate(key, False, kids, need)
            case Eventually(a, b, child):
                return self.gate(
                    key, False, [self.formula(j, child, t, need) for t in range(k + a, k + b + 1)], need
                )
            case Always(a, b, child):
                return self.gate(
                    key, True, [self.formula(j, child, t, need) for t in range(k + a, k + b + 1)], need
                )
            case Until(a, b, left, right):
                return self.gate(key, False, self._until_terms(j, f, k, need), need)
        raise SolveError(f"internal error: unknown formula node {f!r}")

    def _until_terms(self, j: int, until: Until, k: int, need: int) -> list[Lit]:
        """For each t in [k+a, k+b]: ``right`` at t and ``left`` at every k'' in [k, t] (docs/design.md §3.2,
        the paper's Until rule). ``left`` on [k, t] is a chain of binary ANDs, so all terms share one
        prefix."""
        left_id = self.canon[id(until.left)]
        prefix = self.formula(j, until.left, k, need)
        terms = []
        for t in range(k, k + until.b + 1):
            if t > k:
                step = [prefix, self.formula(j, until.left, t, need)]
                prefix = self.gate(("prefix", j, left_id, k, t), True, step, need)
            if t >= k + until.a:
                term = [self.formula(j, until.right, t, need), prefix]
                terms.append(self.gate(("until", j, self.canon[id(until)], k, t), True, term, need))
        return terms

    # -- CAT atoms (paper Definition 2; docs/design.md §3.2) -------------------------------------------------

    def cat(self, j: int, cat: Cat, k: int, need: int) -> Lit:
        """``pi in L(q_j(k)) or (n^{c_aug} >= m_aug and n^{c_al} < m_al)``, with the special cases folded.

        An absent agent's atoms are all false, negated ones too (docs/design.md §9).
        """
        if not self.x[j][k]:
            return False
        counted = (
            self.params.collaboration
            and cat.aug is not None
            and self.relaxed is None
            and self.config.helpers == "count"
        )
        if counted:
            if self.config.counted_label_literals:
                self.label(j, cat.label, k)  # redundant, kept as measured: CpsatConfig.counted_label_literals
            return self.cat_by_counts(j, cat, k, need)
        label = self.label(j, cat.label, k)
        if cat.negated:
            label = _neg(label)
        if not self.params.collaboration or cat.aug is None:
            return label  # the paper's baseline, or a missing aug part: the label alone decides
        if self.relaxed is not None:
            return self.gate(("cat", j, cat, k), False, [label, self.free_collaboration(cat, k)], need)
        augmented = self.at_least(j, cat.aug, k, need)
        # A missing al part means always available; n < m is NOT (n >= m), so it needs the flipped directions.
        available = True if cat.al is None else _neg(self.at_least(j, cat.al, k, _flip(need)))
        collaboration = self.gate(("collab", j, cat.aug, cat.al, k), True, [augmented, available], need)
        return self.gate(("cat", j, cat, k), False, [label, collaboration], need)

    def label(self, j: int, label: str, k: int) -> Lit:
        """``label in L(q_j(k))`` as a literal L defined from the position literals at time k.

        Every node decides L: ``x => L`` for a node carrying the label, ``x => !L`` for one that does not,
        plus ``L => OR(carriers)`` and ``!L => OR(others)``. Under exactly-one half of this is redundant, but
        the binary implications let unit propagation alone forbid every node on the wrong side once L is
        known, which CP-SAT would otherwise need expensive probing to find (e.g. a ground agent's ``!Water``
        everywhere). Where the carriers are few (under 1 in 9 of the nodes) only their side is written. A
        label no reachable node carries (or every one does) folds to a constant, and a single carrier (or
        non-carrier) is its own position literal.
        """
        key = ("label", j, label, k)
        # Asked for by every window that reads time k, and each answer reads hundreds of nodes: both the
        # literals and the folded answers are kept.
        entry = self.memo.get(key)
        if entry is not None:
            return entry.lit
        if key in self._folded_labels:
            return self._folded_labels[key]
        at = self.x[j][k]
        carriers = self.problem.labels.get(label, frozenset())
        inside = [lit for q, lit in at.items() if q in carriers]
        outside = [lit for q, lit in at.items() if q not in carriers]
        folded: Lit | None = None
        if not inside or not outside:
            folded = bool(inside)
        elif len(inside) == 1:
            folded = inside[0]
        elif len(outside) == 1:
            folded = _neg(outside[0])
        if folded is not None:
            self._folded_labels[key] = folded
            return folded
        self.check()
        self.counts["labels"] += 1

        def define(g: Lit) -> None:
            # Each side's implications ``x => L`` (``x => !L``) as one enforced AND, ``!L => all of them
            # false`` (``L => ...``): CP-SAT loads it as the same binary clauses, from one call instead of one
            # per node (a label literal has hundreds).
            self.model.add_bool_and([_neg(lit) for lit in inside]).only_enforce_if(_neg(g))
            self.add_or([*inside, _neg(g)])
            if 8 * len(inside) < len(outside):
                # Few carriers (a Goal among hundreds of nodes): L <=> OR(carriers) from that side alone;
                # exactly-one then decides the others, and hundreds of implications per time are saved.
                return
            self.model.add_bool_and([_neg(lit) for lit in outside]).only_enforce_if(g)
            self.add_or([*outside, g])

        return self.reified(key, BOTH, define, lambda g: None)

    def free_collaboration(self, cat: Cat, k: int) -> Lit:
        """The collaboration part of a CAT in the relaxed model: any value, unless the team settles it.

        ``self.relaxed`` counts, per capability, the OTHER agents of the team that have it. Settled whatever
        the plan: an aug part with m <= 0 holds and one with fewer such agents than m never does; an al part
        with m <= 0 is never available and one with fewer such agents than m always is. Anything else is a
        free literal, one per (CAT, time): a superset of every value a team plan can give it.
        """
        assert self.relaxed is not None and cat.aug is not None
        if _collaboration_never(cat, self.relaxed):
            return False
        parts_settled = cat.aug.count <= 0
        if cat.al is not None:
            parts_settled = parts_settled and self.relaxed.get(cat.al.capability, 0) < cat.al.count
        if parts_settled:
            return True
        key = ("free", cat, k)
        entry = self.memo.get(key)
        if entry is None:
            entry = self.memo[key] = _Entry(self.new_bool(), BOTH)
        return entry.lit

    def cat_by_counts(self, j: int, cat: Cat, k: int, need: int) -> Lit:
        """The CAT with its helpers counted per node (``helpers = "count"``).

        For each node q agent j can be at, the CAT's value there is a constant True where q decides the label
        part, else the node's collaboration literal (:meth:`_collaboration_at`). The CAT literal g then needs
        ``g & x[j][k][q] => value_q`` (UP) and ``x[j][k][q] & value_q => g`` (DOWN): one clause per node,
        never a pair of agents.
        """
        key = ("catc", j, cat, k)
        entry = self.memo.get(key)
        if entry is not None and entry.done & need == need:
            return entry.lit
        self.check()
        assert cat.aug is not None
        at = self.x[j][k]
        carriers = self.problem.labels.get(cat.label, frozenset())
        # n_j counts the OTHER agents, so for an agent that has the capability itself the threshold on the
        # node's count (which then includes j) is one higher.
        caps = self.problem.agents[j].capabilities
        m_aug = cat.aug.count + (cat.aug.capability in caps)
        m_al = 0 if cat.al is None else cat.al.count + (cat.al.capability in caps)
        # Agents of one kind ask for the same literals at every node: one table per kind and time (its key
        # hashed once here, not once per node: this loop runs once per (agent, time, node)).
        table = self._collab_cache.setdefault((cat.aug, cat.al, m_aug, m_al, k), {})
        values: dict[int, Lit] = {}
        read: list[tuple[int, ...]] = []
        for q in at:
            if (q in carriers) != cat.negated:
                values[q] = True
                continue
            known = table.get(q)
            if known is None or known[1] & need != need:
                known = self._collaboration_at(cat, (m_aug, m_al), q, k, need, table)
            values[q] = known[0]
            read.append(known[2])
        self.reads[j].update(*read)
        if len(at) == 1:
            (value,) = values.values()
            return value
        distinct = set(values.values())
        if len(distinct) == 1 and isinstance(next(iter(distinct)), bool):
            return next(iter(distinct))  # the same constant on every node
        self.counts["gates"] += key not in self.memo

        # Here every at[q] and g are variables (a single node returned above), so the clauses go in as they
        # are: this runs once per (agent, time, node), the build's largest family (clause() would re-check).
        add_or = self.add_or

        def up(g: Lit) -> None:
            not_g = g.Not()
            for q, value in values.items():
                if value is False:
                    add_or([not_g, at[q].Not()])
                elif value is not True:
                    add_or([not_g, at[q].Not(), value])

        def down(g: Lit) -> None:
            for q, value in values.items():
                if value is True:
                    add_or([at[q].Not(), g])
                elif value is not False:
                    add_or([at[q].Not(), _neg(value), g])

        return self.reified(key, need, up, down)

    def _collaboration_at(
        self,
        cat: Cat,
        thresholds: tuple[int, int],
        q: int,
        k: int,
        need: int,
        table: dict[int, tuple[Lit, int, tuple[int, ...]]],
    ) -> tuple[Lit, int, tuple[int, ...]]:
        """``N^{c_aug}(q, k) >= m_aug and N^{c_al}(q, k) < m_al`` (``thresholds``: m_aug, m_al, counted with
        the agent standing at node q at time k), entered into its kind's ``table`` as (literal, directions
        done, the helpers it reads, for :meth:`idle_agents`); the literal is shared by every agent of the same
        kind. This runs once per (kind, time, node), so the usual outcomes (a constant, or one helper's
        position literal) are settled here without a gate."""
        assert cat.aug is not None
        m_aug, m_al = thresholds
        lit, read = self.threshold(cat.aug.capability, m_aug, q, k, need)
        if cat.al is not None:
            # Built even where no help can come (lit False), where nothing reads it: left so, because the
            # team model's search was measured with these literals in it.
            crowded, also = self.threshold(cat.al.capability, m_al, q, k, _flip(need))
            read += also
            if crowded is True:
                lit = False
            elif crowded is not False and lit is not False:
                key = ("collab@", cat.aug.capability, m_aug, cat.al.capability, m_al, q, k)
                lit = self.gate(key, True, [lit, _neg(crowded)], need)
        known = table.get(q)
        if known is not None:
            need |= known[1]
            read += known[2]
        entry = table[q] = (lit, need, read)
        return entry

    def threshold(self, capability: str, m: int, q: int, k: int, need: int) -> tuple[Lit, tuple[int, ...]]:
        """``N^c(q, k) >= m``: at least ``m`` agents with capability c are at node q at time k, and the agents
        whose position literals it reads (for :meth:`idle_agents`; none when it folds to a constant).

        Folded: m <= 0 always holds, fewer candidates than m never; m = 1 with one candidate is its position
        literal, m = 1 an OR of position literals, m = the number of candidates an AND; otherwise a reified
        linear count.
        """
        if m <= 0:
            return True, ()
        sure, pairs = self._holders_at_node(capability, q, k)
        m -= sure
        if m <= 0:
            return True, ()
        if len(pairs) < m:
            return False, ()
        if len(pairs) == 1:
            i, lit = pairs[0]
            return lit, (i,)
        lits = [lit for _, lit in pairs]
        return (
            self.count_at_least(("thr", capability, m, q, k), lits, m, need, "thresholds"),
            tuple(i for i, _ in pairs),
        )

    def _holders_at_node(self, capability: str, q: int, k: int) -> tuple[int, list[tuple[int, Lit]]]:
        """One node's entry of :meth:`_holders_at`: how many agents with ``capability`` are at node q at time
        k for certain, and (agent, position literal) of those that may be, in agent order.

        Looked up agent by agent instead of from the whole time's table: a CAT reads the counts of some
        nodes only (the ground agents' Water), and the table costs a pass over every node of every holder
        (0.41 s of the 20-agent world's 4.3 s build under cProfile, bench/README.md).
        """
        sure = 0
        pairs: list[tuple[int, Lit]] = []
        for i in self._holders_of(capability):
            lit = self.x[i][k].get(q, False)
            if lit is True:
                sure += 1
            elif lit is not False:
                pairs.append((i, lit))
        return sure, pairs

    def _holders_of(self, capability: str) -> tuple[int, ...]:
        """The agents that have ``capability``, in order (made once per capability)."""
        holders = self._holders.get(capability)
        if holders is None:
            holders = self._holders[capability] = tuple(
                i for i, other in enumerate(self.problem.agents) if capability in other.capabilities
            )
        return holders

    def _holders_at(self, capability: str, k: int) -> _Holders:
        """The agents with ``capability`` that may be at each node at time k (:data:`_Holders`)."""
        here = self._helpers_at.get((capability, k))
        if here is None:
            sure: dict[int, int] = {}
            free: dict[int, list[tuple[int, Lit]]] = {}
            for i in self._holders_of(capability):
                for node, lit in self.x[i][k].items():
                    if lit is True:
                        sure[node] = sure.get(node, 0) + 1
                    elif lit is not False:
                        free.setdefault(node, []).append((i, lit))
            here = self._helpers_at[(capability, k)] = (sure, free)
        return here

    def team_count(self, atom: Count, k: int, need: int) -> Lit:
        """``count(c @ pi) >= m``: an OR over the nodes carrying pi of ``N^c(q, k) >= m``; ``<= m`` is its
        negation at m + 1 (docs/design.md §10.1). Only nodes some agent with c can reach are read."""
        m = atom.count + 1 if atom.at_most else atom.count
        want = _flip(need) if atom.at_most else need
        carriers = self.problem.labels.get(atom.label, frozenset())
        sure, free = self._holders_at(atom.capability, k)
        nodes = [q for q in sure.keys() | free.keys() if (q in carriers) != atom.negated]
        some = True if m <= 0 else None
        if some is None:
            kids = [self.threshold(atom.capability, m, q, k, want)[0] for q in sorted(nodes)]
            some = self.gate(
                ("team_count", atom.capability, m, atom.label, atom.negated, k), False, kids, want
            )
        return _neg(some) if atom.at_most else some

    def count_at_least(self, key: Hashable, rest: Sequence[Lit], m: int, need: int, counter: str) -> Lit:
        """At least ``m`` of the literals ``rest`` hold (1 <= m <= len(rest)): an OR for m = 1, an AND for
        m = len(rest), else a reified linear count (tallied under ``counter`` in :meth:`stats`)."""
        if m == 1:
            return self.gate(key, False, rest, need)
        if m == len(rest):
            return self.gate(key, True, rest, need)
        self.counts[counter] += key not in self.memo
        total = sum(rest)
        return self.reified(
            key,
            need,
            lambda g: self.model.add(total >= m).only_enforce_if(g),
            lambda g: self.model.add(total <= m - 1).only_enforce_if(_neg(g)),
        )

    def at_least(self, j: int, part: Part, k: int, need: int) -> Lit:
        """``n_j^c(k) >= m``: at least ``m`` OTHER agents with capability ``c`` share agent j's node at k.

        Folded: m <= 0 is always true, fewer candidate helpers than m never; m = 1 is an OR of co-location
        literals and m = number of candidates an AND; otherwise a reified linear count.
        """
        m = part.count
        helpers = [
            i
            for i, other in enumerate(self.problem.agents)
            if i != j and part.capability in other.capabilities
        ]
        lits = [self.colocated(i, j, k, need) for i in helpers]
        self.reads[j].update(i for i, lit in zip(helpers, lits, strict=True) if not isinstance(lit, bool))
        m -= sum(1 for lit in lits if lit is True)
        rest = [lit for lit in lits if not isinstance(lit, bool)]
        if m <= 0:
            return True
        if len(rest) < m:
            return False
        return self.count_at_least(("atleast", j, part.capability, part.count, k), rest, m, need, "counts")

    def colocated(self, i: int, j: int, k: int, need: int) -> Lit:
        """``q_i(k) = q_j(k)`` from the two agents' position literals (created lazily, shared by the pair).

        UP: colocated and j at q imply i at q; DOWN: i and j both at q imply colocated.
        """
        a, b = min(i, j), max(i, j)
        at_a, at_b = self.x[a][k], self.x[b][k]
        common = at_a.keys() & at_b.keys()
        if not common:
            return False
        if len(at_a) == 1 or len(at_b) == 1:
            # One position is fixed (time 0, a frozen agent, an isolated start): the other agent's literal
            # for that node is the co-location literal itself.
            fixed, other = (at_a, at_b) if len(at_a) == 1 else (at_b, at_a)
            (q,) = fixed
            return other[q]
        key = ("coloc", a, b, k)
        self.counts["colocations"] += key not in self.memo
        small, large = (at_a, at_b) if len(at_a) <= len(at_b) else (at_b, at_a)

        def up(g: Lit) -> None:
            for q, lit in small.items():
                self.clause([_neg(g), _neg(lit), large.get(q, False)])

        def down(g: Lit) -> None:
            for q in common:
                self.clause([_neg(at_a[q]), _neg(at_b[q]), g])

        return self.reified(key, self.need(need), up, down)

    # -- step 6: objective (docs/design.md §3.3) -------------------------------------------------------------

    def _step_objective(self) -> None:
        """Maximise sum_j M * rho_j - J_j with rho_j = 2 * sat_j - 1 (the paper's P_j summed over agents)."""
        m = self.params.M
        terms: list[Any] = []
        for sat, moved in zip(self.sat, self.moved, strict=True):
            terms.append(2 * m * _as_expr(sat) - m)
            terms.extend(-_as_expr(lit) for lit in moved)
        for task, sat in zip(self.problem.team_tasks, self.team_sat, strict=True):
            weight = _team_weight(self.params, task)  # weight * rho_t (docs/design.md §10.2)
            terms.append(2 * weight * _as_expr(sat) - weight)
        self.model.maximize(sum(terms))

    # -- step 7: symmetry breaking between interchangeable agents --------------------------------------------

    def _step_symmetry_breaking(self) -> None:
        """Order agents with the same capabilities, start and task (docs/design.md §4).

        Sound: swapping the trajectories of two such agents maps every group trajectory to one with the same
        objective (their tasks, starts and the counts n^c other agents see are unchanged), so every optimum
        has a permutation that meets the order; and true literal values always satisfy the model. The order
        is enforced by ``symmetry_switch`` so that it can be lifted where the positions are fixed (the test
        of the model's score of a given trajectory): the order must not hold literals below their true values.
        """
        if self.config.symmetry == "none":
            return
        groups: dict[Hashable, list[int]] = {}
        # An agent a team task names (agent(a @ pi)) is not interchangeable; one whose task is required is
        # only with another required one (docs/design.md §10.3). Counting atoms see only capabilities.
        named = {
            atom.agent
            for t in self.problem.team_tasks
            for atom in team_atoms(t.task)
            if isinstance(atom, AgentAt)
        }
        for j, agent in enumerate(self.problem.agents):
            if j in self.paths or agent.id in named:  # given paths and named agents are not interchangeable
                continue
            key = (
                agent.capabilities,
                agent.start,
                self.canon[id(agent.task)],
                _presence(agent),
                agent.required,
            )
            groups.setdefault(key, []).append(j)
        for members in groups.values():
            for i, j in itertools.pairwise(members):
                order = self.model.add(self._performance(i) >= self._performance(j))
                order.only_enforce_if(self.symmetry_switch)

    def _performance(self, j: int) -> Any:
        return self.params.M * 2 * _as_expr(self.sat[j]) - sum(_as_expr(lit) for lit in self.moved[j])

    # -- step 8: hint ----------------------------------------------------------------------------------------

    def _step_hint(self) -> None:
        """Hint a group trajectory: each agent's relaxed optimum where one is known (``hint_relaxed``), else
        staying at its start (always feasible).

        Only the literal of the hinted node is hinted, per agent and time: exactly-one makes the others
        false, and a hint per position literal cost a large share of the build on big teams.
        """
        if not self.config.hint:
            return
        for j, per_time in enumerate(self.x):
            path: Sequence[int] | None = self.facts.hint.get(j)
            if path is None:
                path = self.params.warm_start.get(j)  # a replan's parent plan, made consistent (§9)
            if path is None and self.config.hint_relaxed:
                path = self.facts.trajectories.get(j)
            if path is None or j in self.frozen:
                path = self.problem.agents[j].stay_path(self.horizon)
            for k, at in enumerate(per_time):
                lit = at.get(path[k])
                if lit is not None and not isinstance(lit, bool):
                    self.model.add_hint(lit, True)


def _acyclic(model: cp_model.CpModel) -> cp_model.CpModel:
    """``model`` without the pre-PEP 8 aliases OR-Tools 9.15 sets on every instance (``AddBoolOr`` for
    ``add_bool_or`` and 60 more), returned for chaining.

    Each alias wraps a bound method of the model itself, so every model is a reference cycle that only the
    cyclic garbage collector frees: a model dropped at the end of a solve, a neighbourhood step or a
    relaxed bound kept its C++ model (hundreds of MB for a big team) until the next full collection, and
    the builds after it took longer (bench/README.md: without the aliases, 10- to 30-agent builds one after
    another in one process take 0.75-0.85x the CPU, and a worker holds about half the memory between
    20-agent jobs). The planner calls the PEP 8 names only; a release without the aliases has nothing to
    remove.
    """
    for name in [name for name in vars(model) if name[:1].isupper()]:
        delattr(model, name)
    return model


def _bool_maker(model: cp_model.CpModel) -> Callable[[], Lit]:
    """A maker of new unnamed Boolean variables of ``model``.

    In OR-Tools 9.15 ``new_bool_var`` is ``IntVar(proto).with_name(name).with_domain(Domain(0, 1))``, a new
    Domain each call; the same calls with one shared Domain and no name cut the 20-agent build's CPU time by
    about a fifth (bench/README.md), the team model making one per position cell. A release whose IntVar has
    no ``with_domain`` (older ones) gets ``new_bool_var``.
    """
    int_var = cp_model.IntVar
    if not hasattr(int_var, "with_domain"):
        return lambda: model.new_bool_var("")
    proto, boolean = model.model_proto, Domain(0, 1)
    return lambda: int_var(proto).with_domain(boolean)


def _bool_or_adder(model: cp_model.CpModel) -> Callable[[Sequence[Lit]], object]:
    """``model.add_bool_or`` for a list of literals, without its Python wrapper where the release allows.

    In OR-Tools 9.15 ``add_bool_or`` is a Python method packing its arguments for the C++ method
    ``_add_bool_argument_constraint``; calling that one directly (bound to its kind) adds the same constraint
    in 0.82x the time (bench/README.md), and the build adds one per (agent, time, node) cell for each of
    the motion and CAT parts. That method is private, so it is used only where :func:`_direct_bool_or`
    finds it adding what ``add_bool_or`` adds; any other release gets ``add_bool_or``.
    """
    kind = _direct_bool_or()
    if kind is None:
        return model.add_bool_or
    return functools.partial(getattr(model, _DIRECT_BOOL_OR), kind)


_DIRECT_BOOL_OR = "_add_bool_argument_constraint"
"""The C++ method under ``CpModel.add_bool_or`` in OR-Tools 9.15 (private: see :func:`_direct_bool_or`)."""


@functools.cache
def _direct_bool_or() -> cp_model_helper.BoolArgumentConstraint | None:
    """The kind argument under which this release's ``CpModel._add_bool_argument_constraint`` adds the
    clause ``add_bool_or`` adds, or None where it has no such method or it does something else: probed once
    a process, on a two-literal clause."""
    kind = getattr(getattr(cp_model_helper, "BoolArgumentConstraint", None), "bool_or", None)
    if kind is None or not hasattr(cp_model.CpModel, _DIRECT_BOOL_OR):
        return None
    direct, usual = _acyclic(cp_model.CpModel()), _acyclic(cp_model.CpModel())
    try:
        for model, add in (
            (direct, functools.partial(getattr(direct, _DIRECT_BOOL_OR), kind)),
            (usual, usual.add_bool_or),
        ):
            a, b = model.new_bool_var("a"), model.new_bool_var("b")
            add([a, b.Not()])
        same = str(direct.proto) == str(usual.proto)
    except Exception:  # a private method of another release may take other arguments: use the public one
        return None
    return kind if same else None


def _presence(agent: Agent) -> Hashable:
    """What of an agent a replan fixes (docs/design.md §9): agents differing here are not interchangeable."""
    return agent.history, agent.joins, agent.departs


def _fix(model: cp_model.CpModel, lit: Lit, value: bool) -> None:
    """Fix a literal of ``model`` (or of a model it was cloned from: indices carry over) by its domain."""
    index = lit.index
    if index < 0:  # a negated literal: fix its variable to the opposite value
        index, value = -index - 1, not value
    domain = model.proto.variables[index].domain
    domain[0] = domain[1] = int(value)


def _as_expr(lit: Lit) -> Any:
    return int(lit) if isinstance(lit, bool) else lit


def _weighted_sum(terms: Iterable[tuple[int, Lit]]) -> Any:
    """``sum(coefficient * literal)``, constants folded, as one CP-SAT expression built in C++: a Python
    ``sum`` builds one intermediate expression per term (the distance cuts have up to a node count of terms
    per agent and time)."""
    constant = 0
    lits: list[Lit] = []
    coefficients: list[int] = []
    for coefficient, lit in terms:
        if isinstance(lit, bool):
            constant += coefficient * lit
        else:
            lits.append(lit)
            coefficients.append(coefficient)
    return cp_model.LinearExpr.weighted_sum(lits, coefficients) + constant


def _exact_objective(builder: _Builder, trajectories: Sequence[Sequence[int]]) -> int:
    """The exact objective of a group trajectory the model holds: the reference evaluator's score of it.

    Needed for a non-proven incumbent under the polarity encoding, whose objective in the solver may be below
    its true score. By the argument of :class:`_Builder` the model's optimum with the positions fixed is that
    score (tests/planner/test_cpsat.py checks it on every tiny instance); solving a clone of the model with
    the positions fixed, as this did until 2026-12-22, took seconds on big models (4.4 s at 50 agents, 1.8M
    constraints, past the time limit), the evaluator milliseconds.
    """
    return _score_of(builder.problem, builder.params, trajectories)[0]
