"""The paper's mixed-integer program, as written (docs/design.md §4.2; the paper, Sect. IV.B, "Mixed Integer
Program Formulation").

This encoding exists to reproduce the paper faithfully and to serve as the side-by-side baseline of the fast
CP-SAT encoding: every variable family and every constraint of section IV.B is built by its own small step
below, named after the equation it implements, in the order of the paper's Algorithm 1:

==============================  ============================================================================
step                            paper equation
==============================  ============================================================================
:func:`add_transitions`         MIP-Contraint-1, -2, -3 (transition binaries z_{j,(q,q'),k})
:func:`add_executed`            (not the paper's: a replan's history and absences fixed, design §9)
:func:`add_node_indices`        MIP-CAP-Encoding-1 (ind(q_j(k)) as a weighted sum of z)
:func:`add_colocation`          MIP-CAP-Encoding-2 (alpha^j_{j',k} by big-M on |ind - ind'|)
:func:`add_counts`              MIP-CAP-Encoding-3 (n^c_j(k) as sums of alpha)
:func:`add_cat_parts`           determine-CAT-vars (z_{j,aug,k}, z_{j,al,k})
:func:`add_labels`              label-sat (z_{j,pi,k})
:func:`add_task_evaluation`     Task-evaluation (the max/min rules of rho)
:func:`add_costs`               MIP-Cost-Evaluation (J_j)
:func:`add_objective`           Central-Objective: max sum_j M * rho_j - J_j
==============================  ============================================================================

Team tasks and required tasks (docs/design.md §10) are not in the paper; they are added in its style, each
family its own step between Task-evaluation and the costs:

==============================  ============================================================================
:func:`add_team_counts`         N^c(q, k) = sum_{i in I_c} sum_{q'} z_{i,(q',q),k} (CaTL's per-node counts)
:func:`add_team_evaluation`     rho of each team task by the same max/min rules; ``count(c @ pi) >= m`` is
                                max over q carrying pi of [N^c(q, k) >= m] (determine-CAT-vars' inequalities)
:func:`add_required`            t(phi, 0) = 1 for every required task
==============================  ============================================================================

and Central-Objective adds ``sum_t w_t * rho_t``.

Where the text cannot be typed in literally, the smallest faithful reading is used and said so at the step:

- ``||ind - ind'||_1`` is not linear: :func:`add_colocation` introduces d = |diff| exactly (argued there).
- determine-CAT-vars divides by ``|I_c \\ j|`` and by ``m``: multiplied through where both are positive, and
  the paper's special cases (a part dropped when ``m > |I_c|``) plus the two divisions by zero handled by
  fixing the binary to the value docs/design.md §3.2 gives it (:func:`resolve_cat`).
- rho in {-1, +1} is carried as a truth binary t with rho = 2t - 1, so max/min of rho are max/min of t and
  negation is 1 - t (the paper's rho(!CAT) = -rho(CAT)).
- MIP-Cost-Evaluation sums z over k = 0..T_p-1, but in the paper's own convention z_{j,(q,q'),k} = 1 means
  q_j(k) = q' (the move *ending* at k), so that sum misses the last move and counts the forced
  self-transition at k = 0. :func:`add_costs` sums k = 1..T_p, which is the paper's eq. individual-cost
  (every move (q_j(k), q_j(k+1)), k = 0..T_p-1) and docs/design.md §2 ("every move that is not a
  self-transition costs 1").

Backend: SCIP through pywraplp (``pywraplp.Solver.CreateSolver("SCIP")``). MathOpt's gSCIP was measured as
the alternative: it does deliver incumbents to a callback (``Event.MIP_SOLUTION``), but its
``SolveInterrupter`` is only honoured between branch-and-bound nodes (a stop asked for at 3 s on the 3-agent
case study took effect at 13-16 s, inside the root node) and, combined with a callback, makes SCIP print
event-handler errors on stderr. ``pywraplp.Solver.InterruptSolve`` stops within ~0.1 s, keeping the incumbent,
so this encoding uses pywraplp and reports one final :class:`Progress` (pywraplp has no incumbent callback).
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from ortools.linear_solver import pywraplp

from planner.encodings.base import (
    BuildInterrupted,
    Progress,
    ProgressCallback,
    RawSolution,
    RawStatus,
    SolveParams,
    StopCheck,
    StopWatcher,
    build_check,
    gap_of,
    integral_bound,
)
from planner.errors import SolveError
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
    team_atoms,
)
from planner.problem import Problem

log = logging.getLogger(__name__)

BACKEND = "SCIP"

Var = Any
"""A ``pywraplp.Variable`` (OR-Tools ships no type information)."""
Expr = Any
"""A pywraplp linear expression, a variable, or a number."""

PartKind = Literal["aug", "al"]


# --------------------------------------------------------------------------------------------------------
# CAT parts after the paper's special cases
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PartRule:
    """One CAT part of one agent, ready for determine-CAT-vars.

    The binary is z_{j,aug,k} = [n >= count] for an aug part and z_{j,al,k} = [n < count] for an al part,
    where n = n^{capability}_j(k) counts the agents ``others`` (the paper's I_c \\ j) in j's node.
    ``fixed`` is the binary's constant value where the paper's inequalities divide by zero (``count == 0``
    or ``others`` empty); ``None`` means the inequalities, multiplied through, decide it.
    """

    kind: PartKind
    capability: str
    count: int
    others: tuple[int, ...]
    fixed: bool | None

    @property
    def key(self) -> tuple[PartKind, str, int]:
        return (self.kind, self.capability, self.count)


@dataclass(frozen=True)
class CatRule:
    """How a CAT is judged for one agent: by its label alone (``aug is None``) or with collaboration."""

    aug: PartRule | None
    al: PartRule | None


LABEL_ONLY = CatRule(None, None)


def holders(problem: Problem, capability: str) -> tuple[int, ...]:
    """The paper's I_c: indices of the agents that have ``capability``."""
    return tuple(i for i, agent in enumerate(problem.agents) if capability in agent.capabilities)


def resolve_cat(problem: Problem, j: int, cat: Cat, collaboration: bool) -> CatRule:
    """Apply the paper's special cases (its section II.C, after Definition 2) to ``cat`` as read by agent j.

    The result keeps docs/design.md §3.2: CAT = label or (n_aug >= m_aug and n_al < m_al), a missing al part
    always available, a missing aug part meaning the label alone.

    - Without collaboration (the paper's baseline), or with no aug part: the label alone.
    - ``m_aug > |I_{c_aug}|``: the paper turns the CAT into <pi, {}, {}> (label alone); indeed
      n_aug <= |I_c \\ j| < m_aug, so the collaboration disjunct is false whatever the al part says.
    - ``m_al > |I_{c_al}|``: the paper drops the al part (always available); indeed n_al < m_al always.
    - ``m = 0`` (the paper's bound n/m divides by zero): n >= 0 always, so z_aug = 1; n < 0 never, so
      z_al = 0 (the augmenting agents are never available).
    - ``|I_c \\ j| = 0`` with ``m >= 1`` (the paper's other bound divides by zero; possible when j is the
      only holder and m = 1): n = 0, so z_aug = 0 and z_al = 1.
    """
    if not collaboration or cat.aug is None:
        return LABEL_ONLY
    aug = _resolve_part(problem, j, cat.aug, "aug")
    if aug is None:
        return LABEL_ONLY
    al = None if cat.al is None else _resolve_part(problem, j, cat.al, "al")
    return CatRule(aug, al)


def _resolve_part(problem: Problem, j: int, part: Part, kind: PartKind) -> PartRule | None:
    team = holders(problem, part.capability)
    if part.count > len(team):
        return None  # dropped by the paper's special case
    others = tuple(i for i in team if i != j)
    fixed: bool | None = None
    if part.count == 0:
        fixed = kind == "aug"
    elif not others:
        fixed = kind == "al"
    return PartRule(kind, part.capability, part.count, others, fixed)


# --------------------------------------------------------------------------------------------------------
# The variable container
# --------------------------------------------------------------------------------------------------------


@dataclass
class PaperModel:
    """The MIP and every variable family of section IV.B, keyed the way the paper indexes them.

    Build steps fill it in order (:func:`build_model`); tests may run a prefix of them and pin variables.
    Agents are indices into ``problem.agents``, nodes indices into ``problem.nodes``; the paper's node index
    is ``ind(q) = q + 1`` (so ind ranges over 1..N_Q).
    """

    problem: Problem
    params: SolveParams
    solver: Any
    """The ``pywraplp.Solver`` (SCIP) holding the model."""
    edges: tuple[tuple[int, int], ...] = ()
    """E, self-transitions included: (q, q') for q' in successors[q]."""
    preds: tuple[tuple[int, ...], ...] = ()
    """preds[q]: the q' with (q', q) in E, i.e. {q' | q in adj(q')}."""
    rules: list[dict[Cat, CatRule]] = field(default_factory=list)
    """rules[j][cat]: how agent j's CAT is judged (:func:`resolve_cat`)."""
    z: dict[tuple[int, int, int, int], Var] = field(default_factory=dict)
    """z[j, q, q', k]: agent j takes transition (q, q') ending at time k (MIP-Contraint-1..3)."""
    ind: dict[tuple[int, int], Var] = field(default_factory=dict)
    """ind[j, k] = ind(q_j(k)) in 1..N_Q (MIP-CAP-Encoding-1)."""
    dist: dict[tuple[int, int, int], Var] = field(default_factory=dict)
    """dist[a, b, k] = |ind(q_a(k)) - ind(q_b(k))| for a < b, exactly (the linearised ||.||_1)."""
    sign: dict[tuple[int, int, int], Var] = field(default_factory=dict)
    """sign[a, b, k] = 1 if ind(q_a(k)) >= ind(q_b(k)) (the branch of the absolute value)."""
    alpha: dict[tuple[int, int, int], Var] = field(default_factory=dict)
    """alpha[j, j', k] = alpha^j_{j',k}: j' is in j's node at time k (MIP-CAP-Encoding-2)."""
    n: dict[tuple[int, str, int], Var] = field(default_factory=dict)
    """n[j, c, k] = n^c_j(k) (MIP-CAP-Encoding-3)."""
    part: dict[tuple[int, PartKind, str, int, int], Var] = field(default_factory=dict)
    """part[j, kind, c, m, k] = z_{j,aug,k} (kind "aug") or z_{j,al,k} (kind "al") (determine-CAT-vars)."""
    label: dict[tuple[int, str, bool, int], Var] = field(default_factory=dict)
    """label[j, pi, negated, k] = z_{j,pi,k}, or z_{j,!pi,k} (label-sat)."""
    truth: dict[tuple[int, int, int], Var] = field(default_factory=dict)
    """truth[j, id(node), k] = (rho(O_j, node, k) + 1) / 2 for each formula node read at time k."""
    satisfied: dict[int, Var] = field(default_factory=dict)
    """satisfied[j] = (rho(O_j, phi_j, 0) + 1) / 2."""
    cost: dict[int, Var] = field(default_factory=dict)
    """cost[j] = J_j (MIP-Cost-Evaluation)."""
    team_count: dict[tuple[str, int, int], Var] = field(default_factory=dict)
    """team_count[c, q, k] = N^c(q, k): agents with capability c at node q at time k (docs/design.md §10)."""
    team_satisfied: dict[int, Var] = field(default_factory=dict)
    """team_satisfied[t] = (rho_t + 1) / 2 for team task t."""
    required: frozenset[str] | None = None
    """The ids of the tasks :func:`add_required` makes hard; None: the problem's required tasks."""
    check: Callable[[], None] = field(default=lambda: None)
    """Called in the build loops (once per agent and time, and per formula node read): raises
    :class:`~planner.encodings.base.BuildInterrupted` once the time limit has passed or a stop was asked
    for. It adds nothing to the model."""

    @property
    def horizon(self) -> int:
        return self.problem.horizon

    def occupancy(self, j: int, q: int, k: int) -> Expr:
        """sum_{q' in {q' | q in adj(q')}} z_{j,(q',q),k}: 1 iff q_j(k) = q (the inner sum of eq. 5)."""
        return self.solver.Sum([self.z[j, p, q, k] for p in self.preds[q]])


def new_model(problem: Problem, params: SolveParams) -> PaperModel:
    """An empty :class:`PaperModel` on a fresh SCIP solver: edge lists and each CAT's rule, no variables."""
    solver = pywraplp.Solver.CreateSolver("SCIP")
    if solver is None:
        raise SolveError("SCIP is not available in this OR-Tools build")
    edges = tuple((q, q2) for q, succ in enumerate(problem.successors) for q2 in succ)
    preds: list[list[int]] = [[] for _ in problem.nodes]
    for q, q2 in edges:
        preds[q2].append(q)
    rules = [
        {cat: resolve_cat(problem, j, cat, params.collaboration) for cat in dict.fromkeys(cats(agent.task))}
        for j, agent in enumerate(problem.agents)
    ]
    return PaperModel(problem, params, solver, edges=edges, preds=tuple(tuple(p) for p in preds), rules=rules)


# --------------------------------------------------------------------------------------------------------
# Build steps, in the order of the paper's Algorithm 1
# --------------------------------------------------------------------------------------------------------


def add_transitions(pm: PaperModel) -> None:
    """Transition binaries z_{j,(q,q'),k} for every (q, q') in E and k in 0..T_p, with

    - MIP-Contraint-1: z_{j,(q,q),0} = beta(q = q_j(0)) (the start, as a self-transition at k = 0);
    - MIP-Contraint-2: sum_{(q,q') in E} z_{j,(q,q'),k} = 1 (one transition per agent and time);
    - MIP-Contraint-3: sum_{q'} z_{j,(q',q),k} = sum_{q' in adj(q)} z_{j,(q,q'),k+1} (flow conservation:
      the transition taken at k+1 leaves the node reached at k).
    """
    solver, T = pm.solver, pm.horizon
    for j, agent in enumerate(pm.problem.agents):
        for k in range(T + 1):
            pm.check()
            for q, q2 in pm.edges:
                pm.z[j, q, q2, k] = solver.BoolVar(f"z[{j},{q}->{q2},{k}]")
        for q in range(len(pm.problem.nodes)):
            solver.Add(pm.z[j, q, q, 0] == (1 if q == agent.start else 0), f"c1[{j},{q}]")
        for k in range(T + 1):
            pm.check()
            solver.Add(solver.Sum([pm.z[j, q, q2, k] for q, q2 in pm.edges]) == 1, f"c2[{j},{k}]")
        for k in range(T):
            pm.check()
            for q, succ in enumerate(pm.problem.successors):
                leave = solver.Sum([pm.z[j, q, q2, k + 1] for q2 in succ])
                solver.Add(pm.occupancy(j, q, k) == leave, f"c3[{j},{q},{k}]")


def add_executed(pm: PaperModel) -> None:
    """A replan's executed prefix and absences (docs/design.md §9), by fixing transition variables.

    At a time the history (or a join) fixes, the transition ending there is the one from the node before
    into the fixed node; before a join the agent stays at its start, after a departure at its last node
    (the padding of the plan's trajectories: only self-transitions). Nothing is fixed for a problem
    without history, departures or joins.
    """
    solver = pm.solver
    for j, agent in enumerate(pm.problem.agents):
        for k in range(1, pm.horizon + 1):
            pm.check()
            tag = f"[{j},{k}]"
            fixed, before = agent.fixed(k), agent.fixed(k - 1)
            if fixed is not None:
                source = before if before is not None else fixed  # a join: at its start from before
                solver.Add(pm.z[j, source, fixed, k] == 1, f"executed{tag}")
            elif not agent.present(k):
                stays = solver.Sum([pm.z[j, q, q, k] for q in range(len(pm.problem.nodes))])
                solver.Add(stays == 1, f"absent{tag}")


def add_node_indices(pm: PaperModel) -> None:
    """MIP-CAP-Encoding-1: ind(q_j(k)) = sum_q (sum_{q'} z_{j,(q',q),k}) * ind(q), with ind(q) = q + 1."""
    solver, n_q = pm.solver, len(pm.problem.nodes)
    for j in range(len(pm.problem.agents)):
        for k in range(pm.horizon + 1):
            pm.check()
            ind = solver.IntVar(1, n_q, f"ind[{j},{k}]")
            weighted = solver.Sum([(q + 1) * pm.z[j, p, q, k] for q in range(n_q) for p in pm.preds[q]])
            solver.Add(ind == weighted, f"ind_def[{j},{k}]")
            pm.ind[j, k] = ind


def colocation_partners(pm: PaperModel, j: int) -> tuple[int, ...]:
    """The j' that get alpha^j_{j',k}: the members of I_c \\ j for each counted part of j's CATs."""
    found: set[int] = set()
    for rule in pm.rules[j].values():
        for part in (rule.aug, rule.al):
            if part is not None and part.fixed is None:
                found.update(part.others)
    return tuple(sorted(found))


def add_colocation(pm: PaperModel) -> None:
    """MIP-CAP-Encoding-2: alpha^j_{j',k} by the paper's two big-M constraints

        1 - alpha <= ||ind(q_j(k)) - ind(q_j'(k))||_1,     N_Q (1 - alpha) >= ||ind(q_j(k)) - ind(q_j'(k))||_1

    for every j' in I_{c_aug} \\ j and I_{c_al} \\ j of a counted CAT part of agent j, at every k.

    With diff = ind_j - ind_j', an integer in [-(N_Q - 1), N_Q - 1], these force alpha exactly when the
    norm is exact: diff = 0 gives 1 - alpha <= 0, so alpha = 1 (and 0 >= 0 holds); diff != 0 gives
    N_Q (1 - alpha) >= |diff| >= 1, so alpha = 0 (and 1 <= |diff| holds, as does N_Q >= N_Q - 1 >= |diff|).

    The norm therefore needs a variable d with d == |diff| *exactly*: an over-estimate (d >= |diff| only)
    would let the solver take d = 1 at diff = 0 and so alpha = 0 for co-located agents (e.g. to hide an agent
    from an al count); an under-estimate would break the second constraint. With a binary s (s = 1 for
    diff >= 0) and B = 2 (N_Q - 1):

        d >= diff,  d >= -diff,  d <= diff + B (1 - s),  d <= -diff + B s.

    If s = 1 then d <= diff <= d, so d = diff, and d >= -diff forces diff >= 0; the last bound reads
    diff <= -diff + B, i.e. diff <= N_Q - 1, always true. Symmetrically s = 0 gives d = -diff with diff <= 0.
    Every diff has a feasible s (both when diff = 0), and in each case d = |diff|.

    The norm is symmetric, so d and s are built once per unordered pair {j, j'} and time (keyed with the
    smaller agent index first); alpha^j_{j',k} and alpha^{j'}_{j,k} stay separate, as the paper indexes them.
    """
    agents = pm.problem.agents
    for j in range(len(agents)):
        for j2 in colocation_partners(pm, j):
            for k in range(pm.horizon + 1):
                pm.check()
                tag = f"[{j},{j2},{k}]"
                alpha = pm.solver.BoolVar(f"alpha{tag}")
                if not (agents[j].present(k) and agents[j2].present(k)):
                    # A replan's absent agent is nowhere (docs/design.md §9): no one counts it, and an
                    # absent j's own CATs are false anyway. Its padding node must not read as co-location.
                    pm.solver.Add(alpha == 0, f"alpha_absent{tag}")
                    pm.alpha[j, j2, k] = alpha
                    continue
                d = _distance(pm, j, j2, k)
                pm.solver.Add(1 - alpha <= d, f"alpha_lo{tag}")
                pm.solver.Add(len(pm.problem.nodes) * (1 - alpha) >= d, f"alpha_hi{tag}")
                pm.alpha[j, j2, k] = alpha


def _distance(pm: PaperModel, j: int, j2: int, k: int) -> Var:
    """d = |ind(q_a(k)) - ind(q_b(k))| for a < b, exactly (see :func:`add_colocation`)."""
    a, b = min(j, j2), max(j, j2)
    found = pm.dist.get((a, b, k))
    if found is not None:
        return found
    solver, n_q = pm.solver, len(pm.problem.nodes)
    big = 2 * (n_q - 1)
    tag = f"[{a},{b},{k}]"
    diff = pm.ind[a, k] - pm.ind[b, k]
    d = solver.NumVar(0, n_q - 1, f"dist{tag}")  # integral: it equals |diff|
    s = solver.BoolVar(f"sign{tag}")
    solver.Add(d >= diff, f"abs_ge_pos{tag}")
    solver.Add(d >= -diff, f"abs_ge_neg{tag}")
    solver.Add(d <= diff + big * (1 - s), f"abs_le_pos{tag}")
    solver.Add(d <= -diff + big * s, f"abs_le_neg{tag}")
    pm.dist[a, b, k], pm.sign[a, b, k] = d, s
    return d


def add_counts(pm: PaperModel) -> None:
    """MIP-CAP-Encoding-3: n^c_j(k) = sum_{j' in I_c \\ j} alpha^j_{j',k}, for each counted part's c."""
    solver = pm.solver
    for j in range(len(pm.problem.agents)):
        counted = {
            part.capability: part.others
            for rule in pm.rules[j].values()
            for part in (rule.aug, rule.al)
            if part is not None and part.fixed is None
        }
        for c, others in counted.items():
            for k in range(pm.horizon + 1):
                pm.check()
                count = solver.IntVar(0, len(others), f"n[{j},{c},{k}]")
                solver.Add(count == solver.Sum([pm.alpha[j, j2, k] for j2 in others]), f"n_def[{j},{c},{k}]")
                pm.n[j, c, k] = count


def add_threshold(solver: Any, at_least: Expr, count: Expr, m: int, others: int, name: str) -> None:
    """The pair of determine-CAT-vars inequalities that make the binary ``at_least`` = [count >= m].

    The paper writes ``at_least >= (count - m + 1) / |I_c \\ j|`` and ``at_least <= count / m``; with
    ``others = |I_c \\ j| >= 1`` and ``m >= 1`` both multiply through without changing their solution set:

        others * at_least >= count - m + 1,        m * at_least <= count.

    For an integer count in 0..others: count >= m makes the first right side >= 1, so at_least = 1 (and
    m <= count satisfies the second); count < m makes m * at_least <= count < m, so at_least = 0 (and the
    first right side is <= 0). ``at_least`` is z_{j,aug,k} for an aug part and 1 - z_{j,al,k} for an al part.
    The cases m = 0 and others = 0 are :func:`resolve_cat`'s fixed values, never built here.
    """
    if m < 1 or others < 1:
        raise SolveError(f"determine-CAT-vars needs m >= 1 and |I_c \\ j| >= 1, got m = {m}, {others}")
    solver.Add(others * at_least >= count - m + 1, f"{name}_lo")
    solver.Add(m * at_least <= count, f"{name}_hi")


def add_cat_parts(pm: PaperModel) -> None:
    """determine-CAT-vars: z_{j,aug,k} = [n^{c_aug}_j(k) >= m_aug] and z_{j,al,k} = [n^{c_al}_j(k) < m_al].

    Counted parts use :func:`add_threshold` (on z_aug, and on 1 - z_al as the paper writes it); parts whose
    inequalities would divide by zero get their binary fixed to the value :func:`resolve_cat` derived.
    """
    solver = pm.solver
    for j in range(len(pm.problem.agents)):
        parts = {
            part.key: part
            for rule in pm.rules[j].values()
            for part in (rule.aug, rule.al)
            if part is not None
        }
        for (kind, c, m), part in parts.items():
            for k in range(pm.horizon + 1):
                pm.check()
                tag = f"{kind}[{j},{c},{m},{k}]"
                var = solver.BoolVar(f"z_{tag}")
                if part.fixed is not None:
                    solver.Add(var == (1 if part.fixed else 0), f"fixed_{tag}")
                elif kind == "aug":
                    add_threshold(solver, var, pm.n[j, c, k], m, len(part.others), tag)
                else:
                    add_threshold(solver, 1 - var, pm.n[j, c, k], m, len(part.others), tag)
                pm.part[j, kind, c, m, k] = var


def add_labels(pm: PaperModel) -> None:
    """label-sat: z_{j,pi,k} = sum_{q in L^-1(pi)} sum_{q'} z_{j,(q',q),k} for each label j's CATs name.

    A negated label ``!pi`` (the paper's label on every node without pi) gets 1 - that sum. A label no node
    carries gives the empty sum, 0.
    """
    for j in range(len(pm.problem.agents)):
        for cat in pm.rules[j]:
            for k in range(pm.horizon + 1):
                pm.check()
                label_var(pm, j, cat.label, cat.negated, k)


def label_var(pm: PaperModel, j: int, label: str, negated: bool, k: int) -> Var:
    """z_{j,pi,k} (or z_{j,!pi,k}) of label-sat, created once."""
    found = pm.label.get((j, label, negated, k))
    if found is not None:
        return found
    solver = pm.solver
    carriers = sorted(pm.problem.labels.get(label, frozenset()))
    shown = ("!" if negated else "") + label
    var = solver.BoolVar(f"z_pi[{j},{shown},{k}]")
    inside = solver.Sum([pm.occupancy(j, q, k) for q in carriers])
    solver.Add(var == (1 - inside if negated else inside), f"label_sat[{j},{shown},{k}]")
    pm.label[j, label, negated, k] = var
    return var


def add_max(solver: Any, terms: Sequence[Expr], name: str) -> Var:
    """A binary t = max(terms) of {0,1}-valued terms, exact both ways: t >= each term, t <= their sum.

    Some term is 1: t >= 1. All are 0: t <= 0. A single variable term is returned as it is.
    """
    if len(terms) == 1 and isinstance(terms[0], pywraplp.Variable):
        return terms[0]
    t = solver.BoolVar(name)
    for i, term in enumerate(terms):
        solver.Add(t >= term, f"{name}_ge{i}")
    solver.Add(t <= solver.Sum(list(terms)), f"{name}_le")
    return t


def add_min(solver: Any, terms: Sequence[Expr], name: str) -> Var:
    """A binary t = min(terms) of {0,1}-valued terms, exact both ways: t <= each term, t >= sum - (n - 1).

    All terms are 1: t >= 1. Some is 0: t <= 0. A single variable term is returned as it is.
    """
    if len(terms) == 1 and isinstance(terms[0], pywraplp.Variable):
        return terms[0]
    t = solver.BoolVar(name)
    for i, term in enumerate(terms):
        solver.Add(t <= term, f"{name}_le{i}")
    solver.Add(t >= solver.Sum(list(terms)) - (len(terms) - 1), f"{name}_ge")
    return t


def add_task_evaluation(pm: PaperModel) -> None:
    """Task-evaluation: rho(O_j, phi, k) by the paper's max/min rules, as truth binaries t = (rho + 1) / 2.

    - CAT: rho = 2 (max(z_pi, min(z_aug, z_al)) - 0.5), so t = max(z_pi, min(z_aug, z_al)); a missing al
      part leaves min(z_aug) = z_aug; a CAT judged by its label alone is t = z_pi.
    - negation: rho(!phi) = -rho(phi), so t = 1 - t(phi); ``a -> b`` is ``!a | b``; true/false are 1/0.
    - and/or: min/max; F[a,b]: max over k' in [k+a, k+b]; G[a,b]: min over the same window;
    - phi1 U[a,b] phi2: max over k' in [k+a, k+b] of min(t(phi2, k'), min over k'' in [k, k'] of
      t(phi1, k'')), k' included, exactly as the paper writes it.

    Only the (sub-formula, time) pairs that rho(O_j, phi_j, 0) reads are built.
    """
    for j, agent in enumerate(pm.problem.agents):
        pm.satisfied[j] = _truth(pm, j, agent.task, 0)


def _truth(pm: PaperModel, j: int, node: Formula, k: int) -> Var:
    key = (j, id(node), k)
    found = pm.truth.get(key)
    if found is not None:
        return found
    pm.check()
    if k > pm.horizon:
        raise SolveError(
            f"the task of agent {pm.problem.agents[j].id!r} reads time {k} past T_p = {pm.horizon}"
        )
    solver = pm.solver
    name = f"t[{j},{type(node).__name__}#{len(pm.truth)},{k}]"
    var: Var
    match node:
        case TrueF() | FalseF():
            var = solver.BoolVar(name)
            solver.Add(var == (1 if isinstance(node, TrueF) else 0), f"{name}_const")
        case Cat():
            var = _cat_truth(pm, j, node, k, name)
        case Count():
            var = _count_truth(pm, node, k, name)
        case AgentAt(agent, label, negated):
            a = next(i for i, other in enumerate(pm.problem.agents) if other.id == agent)
            if pm.problem.agents[a].present(k):
                var = label_var(pm, a, label, negated, k)
            else:  # an absent agent is at no node, labelled or not (docs/design.md §9)
                var = _constant(pm, False, f"{name}_absent")
        case Not(child):
            var = solver.BoolVar(name)
            solver.Add(var == 1 - _truth(pm, j, child, k), f"{name}_not")
        case And(left, right):
            var = add_min(solver, [_truth(pm, j, left, k), _truth(pm, j, right, k)], name)
        case Or(left, right):
            var = add_max(solver, [_truth(pm, j, left, k), _truth(pm, j, right, k)], name)
        case Implies(left, right):
            var = add_max(solver, [1 - _truth(pm, j, left, k), _truth(pm, j, right, k)], name)
        case Eventually(a, b, child):
            var = add_max(solver, [_truth(pm, j, child, kk) for kk in range(k + a, k + b + 1)], name)
        case Always(a, b, child):
            var = add_min(solver, [_truth(pm, j, child, kk) for kk in range(k + a, k + b + 1)], name)
        case Until(a, b, left, right):
            witnesses = []
            for kk in range(k + a, k + b + 1):
                terms = [_truth(pm, j, right, kk)] + [_truth(pm, j, left, k2) for k2 in range(k, kk + 1)]
                witnesses.append(add_min(solver, terms, f"{name}_w{kk}"))
            var = add_max(solver, witnesses, name)
    pm.truth[key] = var
    return var


def _cat_truth(pm: PaperModel, j: int, cat: Cat, k: int, name: str) -> Var:
    if not pm.problem.agents[j].present(k):
        var = pm.solver.BoolVar(name)  # an absent agent's atoms are false (docs/design.md §9)
        pm.solver.Add(var == 0, f"{name}_absent")
        return var
    rule = pm.rules[j][cat]
    label = pm.label[j, cat.label, cat.negated, k]
    if rule.aug is None:
        return label
    helped_by = [pm.part[(j, *rule.aug.key, k)]]
    if rule.al is not None:
        helped_by.append(pm.part[(j, *rule.al.key, k)])
    helped = add_min(pm.solver, helped_by, f"{name}_collab")
    return add_max(pm.solver, [label, helped], name)


def _counted_nodes(pm: PaperModel, atom: Count) -> list[int]:
    carriers = pm.problem.labels.get(atom.label, frozenset())
    return [q for q in range(len(pm.problem.nodes)) if (q in carriers) != atom.negated]


def add_team_counts(pm: PaperModel) -> None:
    """N^c(q, k) = sum over agents i with c of sum_{q'} z_{i,(q',q),k}, for every capability c, time k and
    node q a ``count(c @ pi)`` atom reads (docs/design.md §10.1; CaTL's counts per node and capability)."""
    solver = pm.solver
    for task in pm.problem.team_tasks:
        for atom in team_atoms(task.task):
            if not isinstance(atom, Count):
                continue
            holders_ = holders(pm.problem, atom.capability)
            for q in _counted_nodes(pm, atom):
                for k in range(pm.horizon + 1):
                    pm.check()
                    if (atom.capability, q, k) in pm.team_count:
                        continue
                    count = solver.IntVar(0, len(holders_), f"N[{atom.capability},{q},{k}]")
                    # An absent agent (a replan's, docs/design.md §9) is counted by no one.
                    present = [i for i in holders_ if pm.problem.agents[i].present(k)]
                    occupied = solver.Sum([pm.occupancy(i, q, k) for i in present])
                    solver.Add(count == occupied, f"N_def[{atom.capability},{q},{k}]")
                    pm.team_count[atom.capability, q, k] = count


def _constant(pm: PaperModel, value: bool, name: str) -> Var:
    var = pm.solver.BoolVar(name)
    pm.solver.Add(var == int(value), f"{name}_const")
    return var


def _count_truth(pm: PaperModel, atom: Count, k: int, name: str) -> Var:
    """t(count(c @ pi) >= m) = max over q carrying pi of [N^c(q, k) >= m], each by determine-CAT-vars'
    inequalities (:func:`add_threshold`, |I_c| in place of |I_c \\ j|); ``<= m`` is 1 - t(>= m + 1).
    m <= 0 always holds and more than |I_c| never (the paper's special cases, read for the team)."""
    m = atom.count + 1 if atom.at_most else atom.count
    n_holders = len(holders(pm.problem, atom.capability))
    nodes = _counted_nodes(pm, atom)
    if m <= 0 or m > n_holders or not nodes:
        some = _constant(pm, m <= 0, f"{name}_some")
    else:
        reached = []
        for q in nodes:
            y = pm.solver.BoolVar(f"{name}_N{q}")
            add_threshold(pm.solver, y, pm.team_count[atom.capability, q, k], m, n_holders, f"{name}_N{q}")
            reached.append(y)
        some = add_max(pm.solver, reached, f"{name}_some")
    if not atom.at_most:
        return some
    var = pm.solver.BoolVar(name)
    pm.solver.Add(var == 1 - some, f"{name}_at_most")
    return var


def add_team_evaluation(pm: PaperModel) -> None:
    """rho of every team task at time 0 by Task-evaluation's max/min rules (docs/design.md §10); a team task's
    truth binaries are keyed by the owner ``-1 - t`` so they never mix with an agent's."""
    for t, task in enumerate(pm.problem.team_tasks):
        pm.team_satisfied[t] = _truth(pm, -1 - t, task.task, 0)


def add_required(pm: PaperModel) -> None:
    """t(phi, 0) = 1 for every required task (docs/design.md §10.3): agents' and team tasks' alike."""
    required = set(pm.problem.required_ids()) if pm.required is None else pm.required
    for j, agent in enumerate(pm.problem.agents):
        if agent.id in required:
            pm.solver.Add(pm.satisfied[j] == 1, f"required[{agent.id}]")
    for t, task in enumerate(pm.problem.team_tasks):
        if task.id in required:
            pm.solver.Add(pm.team_satisfied[t] == 1, f"required[{task.id}]")


def add_costs(pm: PaperModel) -> None:
    """MIP-Cost-Evaluation: J_j = the number of transitions (q, q') with q' != q that agent j takes.

    z_{j,(q,q'),k} is the move ending at time k, so the moves are k = 1..T_p (k = 0 is the forced start
    self-transition); see the module docstring for why this is the paper's eq. individual-cost.
    """
    solver = pm.solver
    for j in range(len(pm.problem.agents)):
        pm.check()
        moves = solver.Sum(
            [pm.z[j, q, q2, k] for k in range(1, pm.horizon + 1) for q, q2 in pm.edges if q != q2]
        )
        cost = solver.IntVar(0, pm.horizon, f"J[{j}]")
        solver.Add(cost == moves, f"J_def[{j}]")
        pm.cost[j] = cost


def add_objective(pm: PaperModel) -> None:
    """Central-Objective: maximise sum_j P_j = M * rho(O_j, phi_j, 0) - J_j, with rho = 2 t - 1, plus
    sum_t w_t * rho_t over the team tasks (docs/design.md §10.2)."""
    big_m = pm.params.M
    agents = [big_m * (2 * pm.satisfied[j] - 1) - pm.cost[j] for j in range(len(pm.problem.agents))]
    team = [
        pm.problem.team_weight(task) * (2 * pm.team_satisfied[t] - 1)
        for t, task in enumerate(pm.problem.team_tasks)
    ]
    pm.solver.Maximize(pm.solver.Sum(agents + team))


BUILD_STEPS = (
    add_transitions,
    add_executed,
    add_node_indices,
    add_colocation,
    add_counts,
    add_cat_parts,
    add_labels,
    add_task_evaluation,
    add_team_counts,
    add_team_evaluation,
    add_required,
    add_costs,
    add_objective,
)


class _TimeLimitReached(BuildInterrupted):
    """The MIP's build ran past the time limit (a stop raises :class:`BuildInterrupted` itself)."""


def build_model(
    problem: Problem,
    params: SolveParams,
    required: frozenset[str] | None = None,
    check: Callable[[], None] | None = None,
) -> PaperModel:
    """The whole MIP of section IV.B: every build step, in order (``required``: see PaperModel.required).

    ``check`` (see :attr:`PaperModel.check`, e.g. :func:`~planner.encodings.base.build_check`) may raise
    :class:`~planner.encodings.base.BuildInterrupted` in the
    build loops: a big problem's MIP takes minutes and gigabytes to build, which its time limit and a
    cancel must be able to cut short. It changes nothing in the model.
    """
    pm = new_model(problem, params)
    pm.required = required
    if check is not None:
        pm.check = check
    for step in BUILD_STEPS:
        step(pm)
    return pm


_EXACT_GAP = "limits/absgap = 0.999\n"
"""SCIP's absolute gap limit, in its parameter syntax: a plan's objective is an integer, so a dual bound less
than 1 above the incumbent proves it optimal (and SCIP reports the gap limit as optimal)."""


def _exact_parameters() -> Any:
    """pywraplp's parameters with no relative gap, so that only :data:`_EXACT_GAP` ends the search early.

    pywraplp's default relative MIP gap, 1e-4, lets SCIP call a plan optimal when the bound is within
    1e-4 of its objective; once the objective exceeds 10^4 (M = 10^6 on the case study's three agents) that
    is more than one move, and SCIP stopped at a plan 8 moves worse than the optimum while reporting it
    optimal. A relative gap of 0 alone made SCIP run to the time limit on the case study (objective 140,
    "feasible" after 30 s): its bound does not reach the incumbent exactly.
    """
    parameters = pywraplp.MPSolverParameters()
    parameters.SetDoubleParam(pywraplp.MPSolverParameters.RELATIVE_MIP_GAP, 0.0)
    return parameters


# --------------------------------------------------------------------------------------------------------
# Reading a solution back
# --------------------------------------------------------------------------------------------------------


def extract(pm: PaperModel) -> list[list[int]]:
    """Node indices per agent (problem.agents order) at times 0..T_p, read from the solved z.

    Raises :class:`SolveError` if some (j, k) does not have exactly one node with in-flow 1 (impossible in
    a solution that satisfies MIP-Contraint-2).
    """
    trajectories = []
    for j in range(len(pm.problem.agents)):
        path = []
        for k in range(pm.horizon + 1):
            here = [q for q in range(len(pm.problem.nodes)) if pm.occupancy(j, q, k).solution_value() > 0.5]
            if len(here) != 1:
                raise SolveError(f"the MIP places agent {pm.problem.agents[j].id!r} at {here} at time {k}")
            path.append(here[0])
        trajectories.append(path)
    return trajectories


def objective_of(pm: PaperModel, trajectories: list[list[int]]) -> int:
    """The exact integer objective: rho_j from the rounded truth binaries, J_j counted on the trajectories."""
    total = 0
    for j, path in enumerate(trajectories):
        rho = 1 if pm.satisfied[j].solution_value() > 0.5 else -1
        moves = sum(1 for a, b in itertools.pairwise(path) if a != b)
        total += pm.params.M * rho - moves
    for t, task in enumerate(pm.problem.team_tasks):
        total += pm.problem.team_weight(task) * (1 if pm.team_satisfied[t].solution_value() > 0.5 else -1)
    return total


# --------------------------------------------------------------------------------------------------------
# Solving
# --------------------------------------------------------------------------------------------------------


class RepeatedInterrupt:
    """``on_stop`` for :class:`StopWatcher`: ``InterruptSolve``, repeated every 50 ms until the solve returns.

    pywraplp drops an ``InterruptSolve`` that arrives before ``Solve()`` has started SCIP (measured: the solve
    then runs to its time limit), so a single call could be lost in that window.
    """

    def __init__(self, solver: Any) -> None:
        self.solver = solver
        self.finished = threading.Event()

    def __call__(self) -> None:
        while True:
            self.solver.InterruptSolve()
            if self.finished.wait(0.05):
                return


def add_warm_start(pm: PaperModel) -> None:
    """A replan's warm start (docs/design.md §9.4) as SCIP's hint: the transition binaries along it."""
    hinted: list[Var] = []
    for j, path in pm.params.warm_start.items():
        hinted.append(pm.z[j, path[0], path[0], 0])
        hinted.extend(pm.z[j, path[k - 1], path[k], k] for k in range(1, pm.horizon + 1))
    if hinted:
        pm.solver.SetHint(hinted, [1.0] * len(hinted))


def solve_paper(
    problem: Problem,
    params: SolveParams,
    on_progress: ProgressCallback | None = None,
    stop: StopCheck | None = None,
) -> RawSolution:
    """Build the paper's MIP (section IV.B) and solve it with SCIP, anytime.

    Returns the best incumbent at the time limit or at ``stop``, its exact integer objective, SCIP's dual
    bound, and status "optimal" (proven), "feasible" (incumbent, not proven) or "unknown" (none found). The
    time limit covers building and solving. SCIP runs on one thread whatever ``params.num_workers`` says
    (the comment at ``SetNumThreads`` says why; the parameters record both). ``params.random_seed`` sets
    SCIP's ``randomization/randomseedshift``. One :class:`Progress` is reported, at the end.
    """
    started = time.monotonic()
    try:
        check = build_check(started + params.time_limit_s, stop, _TimeLimitReached, time.monotonic)
        pm = build_model(problem, params, check=check)
    except BuildInterrupted as exc:
        # No model, so no incumbent: "unknown", as a solve that found nothing in its time (docs/design.md §5).
        elapsed = time.monotonic() - started
        log.debug("paper MIP: %s after %.3f s", exc, elapsed)
        if on_progress is not None:
            on_progress(Progress(None, None, None, elapsed, 0))
        built_in: dict[str, str | int | float | bool] = {
            "interface": "pywraplp",
            "num_threads": 1,
            "num_workers_requested": params.num_workers,
            "random_seed": params.random_seed,
            "collaboration": params.collaboration,
            "M": params.M,
            "stopped": not isinstance(exc, _TimeLimitReached),
            "build_interrupted": True,
        }
        return RawSolution("unknown", None, None, None, 0, BACKEND, built_in)
    solver = pm.solver
    built = time.monotonic() - started
    remaining = max(0.01, params.time_limit_s - built)
    solver.SetTimeLimit(max(1, round(remaining * 1000)))
    # One thread, whatever params.num_workers asks: through pywraplp more than one thread makes SCIP race
    # that many solvers concurrently, which ignores InterruptSolve (measured: a stop at 5 s ran on to the
    # 60 s limit) and overruns the time limit by seconds.
    solver.SetNumThreads(1)
    seed_set = solver.SetSolverSpecificParametersAsString(
        f"randomization/randomseedshift = {params.random_seed}\n{_EXACT_GAP}"
    )
    add_warm_start(pm)
    log.debug(
        "paper MIP: %d variables, %d constraints, built in %.3f s; %.2f s left",
        solver.NumVariables(),
        solver.NumConstraints(),
        built,
        remaining,
    )
    already = stop is not None and stop()  # stopped while the model was being built: do not start SCIP
    interrupt = RepeatedInterrupt(solver)
    with StopWatcher(None if already else stop, interrupt) as watcher:
        try:
            code = pywraplp.Solver.NOT_SOLVED if already else solver.Solve(_exact_parameters())
        finally:
            interrupt.finished.set()
    stopped = already or watcher.triggered
    status: RawStatus
    conflict: list[str] | None = None
    if code == pywraplp.Solver.INFEASIBLE and problem.required_ids():
        # Only the required tasks can make the model infeasible (without them everyone may stay put).
        conflict = _conflict(problem, params, started + params.time_limit_s)
        status = "infeasible"
    elif code == pywraplp.Solver.OPTIMAL:
        status = "optimal"
    elif code == pywraplp.Solver.FEASIBLE:
        status = "feasible"
    elif code == pywraplp.Solver.NOT_SOLVED or (code == pywraplp.Solver.ABNORMAL and stopped):
        # A time limit before any incumbent gives NOT_SOLVED; InterruptSolve before one gives ABNORMAL.
        status = "unknown"
    else:
        # The model is feasible by construction (every agent may stay at its start), so INFEASIBLE,
        # UNBOUNDED, ABNORMAL or MODEL_INVALID is a failure of the solve, never a result.
        raise SolveError(f"SCIP failed on the paper MIP (MPSolver result status {code})")
    trajectories: list[list[int]] | None = None
    objective: int | None = None
    if status in ("optimal", "feasible"):
        trajectories = extract(pm)
        objective = objective_of(pm, trajectories)
        reported = solver.Objective().Value()
        if abs(objective - reported) > 0.5:
            log.warning("SCIP's objective %s differs from the recomputed %d", reported, objective)
    bound: float | None
    if status == "optimal" and objective is not None:
        bound = float(objective)
    elif status == "feasible":
        bound = integral_bound(solver.Objective().BestBound(), objective)  # SCIP's dual bound
    else:
        bound = None  # MPSolver reports 0 as the "best bound" of a solve that ended without a solution
    elapsed = time.monotonic() - started
    solutions = 0 if objective is None else 1  # pywraplp exposes only the final incumbent
    if on_progress is not None:
        on_progress(Progress(objective, bound, gap_of(objective, bound), elapsed, solutions))
    parameters: dict[str, str | int | float | bool] = {
        "interface": "pywraplp",
        "solver_version": solver.SolverVersion(),
        "time_limit_s": round(remaining, 3),
        "num_threads": 1,
        "num_workers_requested": params.num_workers,
        "random_seed": params.random_seed,
        "random_seed_accepted": bool(seed_set),
        "collaboration": params.collaboration,
        "M": params.M,
        "stopped": stopped,
    }
    log.debug("paper MIP: %s, objective %s, bound %s, %.3f s", status, objective, bound, elapsed)
    return RawSolution(status, trajectories, objective, bound, solutions, BACKEND, parameters, conflict)


def _conflict(problem: Problem, params: SolveParams, deadline: float) -> list[str]:
    """Required task ids that cannot hold together, none removable (docs/design.md §10.3): deletion from all
    of them, the MIP rebuilt and solved for each trial set (SCIP through pywraplp has no assumptions). When
    the time runs out the set found so far is returned: still proven conflicting, perhaps not minimal."""
    core = problem.required_ids()
    i = 0
    while i < len(core) and len(core) > 1:
        trial = core[:i] + core[i + 1 :]
        left = deadline - time.monotonic()
        if left <= 0:
            return core
        try:
            pm = build_model(
                problem, params, frozenset(trial), build_check(deadline, None, clock=time.monotonic)
            )
        except BuildInterrupted:
            return core
        left = deadline - time.monotonic()
        pm.solver.SetTimeLimit(max(1, round(left * 1000)))
        pm.solver.SetNumThreads(1)
        if pm.solver.Solve(_exact_parameters()) == pywraplp.Solver.INFEASIBLE:
            core = trial
        else:
            i += 1  # feasible without it (or not shown otherwise in time): it stays in the conflict
    return core
