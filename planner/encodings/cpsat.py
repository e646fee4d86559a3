"""The ``cpsat`` encoding (docs/design.md §4.1): the CAT-MTL team planning problem as a CP-SAT model.

The paper solves its problem (Sect. IV) as a MIP over transition variables, node indices and big-M
co-location constraints; :mod:`planner.encodings.paper` reproduces that. This module encodes the same
optimisation (docs/design.md §3.3: maximise sum_j M * rho_j - J_j under the motion rules, with the semantics
of §3.2) as a Boolean model that CP-SAT propagates and learns on directly, built so that its size grows
linearly with the team. Build steps, in order:

1. reachability: one position literal ``x[j][k][q]`` per (agent, time, node), kept only where ``q`` is
   within ``k`` moves of the agent's start (BFS distances); exactly-one per (agent, time);
2. the motion rule (the paper's ``q_j(k+1) in adj(q_j(k))``): one clause per (agent, time, node);
3. the motion cost J_j: a ``moved`` literal per (agent, step);
4. redundant distance cuts: moves made by time k >= BFS distance of the node at k;
5. tasks: every sub-formula reified once per (agent, structurally distinct sub-formula, time), constants
   folded, polarity-aware (Plaisted-Greenbaum: a literal gets only the implication directions its
   occurrences need; :class:`_Builder` argues why the optimum is unchanged, :func:`_exact_objective` makes
   a non-proven incumbent's objective exact). CAT atoms (paper Definition 2) read the helpers through
   counts per node (``helpers = "count"``, the default; CaTL's counting abstraction): one threshold literal
   "at least m agents with capability c are at node q at time k" per (c, m, q, k) some formula reads,
   shared by every agent that reads it, and one clause per (agent, time, node) tying the CAT to it
   (:meth:`_Builder.cat_by_counts`). The first encoding's pairwise co-location literals (quadratic in the
   team) remain as ``helpers = "pairwise"`` for comparison;
6. team tasks (docs/design.md §10): each team task reified once at time 0, its ``count(c @ pi) >= m`` atoms
   an OR over the nodes carrying pi of the same threshold literals "at least m agents with c at q at k" the
   CATs use, ``<= m`` the negation of ``>= m + 1``, ``agent(a @ pi)`` agent a's label literal; required
   tasks (agents' and team tasks') as assumptions, so that an infeasible model names a conflicting set
   (:func:`_conflict`);
7. motion floors from the relaxed solves and the visits (below); 8. the objective; 9. symmetry breaking
   between interchangeable agents; 10. a hint (a replan's parent plan, else everyone stays).

Around the model (:func:`solve_with_config`):

- independent groups: agents that cannot interact (no task reads a capability of the other, or they can
  never share a node within the horizon) are solved apart, and the team optimum is the sum;
- the decoupled bound (:func:`relaxed_facts`): each agent planned alone with every CAT's collaboration part
  free bounds its performance in every team plan; agents that cannot be satisfied even so get no task
  model, the others a cut ``J_j >= floor_j * sat_j``, and the sum (plus the team tasks' weights) bounds
  the team objective;
- the same bound without a solve (:func:`visit_facts`), on every problem size: the visits each task implies
  whatever the others do, each at least its BFS distance in moves, give motion floors and agents decided
  unsatisfied;
- optionally (``neighbourhoods``, off by default: measured, it gives first plans sooner but worse final
  ones), a large-neighbourhood search before the team model (:func:`_solve_neighbourhoods_first`): a few
  agents re-planned at a time with the others' paths given (constants in the model);
- problems too large for the team model in their time limit (over ``neighbourhoods_alone_above`` position
  cells per second of it) get that neighbourhood search alone, bounded by the visits;
- agents whose task is decided whatever the plan and whom no open task reads are frozen at their start
  (:meth:`_Builder.idle_agents`); when M makes the objective lexicographic, the model is first solved with
  every task required;
- the time limit covers all of it: every build loop checks the clock and the stop request
  (:func:`_build_check`), so a problem at the size caps ends within its limit, and a cancel during the
  build is honoured at once.

``bench/tune_cpsat.py`` and ``bench/team_scale.py`` measured each of these choices (numbers in their
docstrings and bench/README.md); the defaults of :class:`CpsatConfig` are what paid. The public entry point
is :func:`solve_cpsat`; :func:`solve_with_config` lets benchmarks and tests switch the choices.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal, TypeAlias

from ortools.sat.python import cp_model
from ortools.util.python.sorted_interval_list import Domain

from planner.encodings.base import (
    Progress,
    ProgressCallback,
    ProgressThrottle,
    RawSolution,
    RawStatus,
    SolveParams,
    StopCheck,
    StopWatcher,
    gap_of,
)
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
    signed_cats,
    team_atoms,
    walk,
)
from planner.problem import Agent, Problem, TeamTask

log = logging.getLogger(__name__)

Lit: TypeAlias = Any
"""A CP-SAT literal (a Boolean variable or its negation) or a Python ``bool`` for a folded constant."""

ParamValue: TypeAlias = str | int | float | bool

REPEATED_PARAMETERS = frozenset({"subsolvers", "extra_subsolvers", "ignore_subsolvers", "filter_subsolvers"})
"""CP-SAT's repeated string parameters: given as one comma-separated string (a plan's ``parameters`` holds
scalars only), set one value at a time."""

UP = 1
"""Direction ``lit => phi``: the literal may be true only if the sub-formula holds."""
DOWN = 2
"""Direction ``phi => lit``: the literal must be true whenever the sub-formula holds."""
BOTH = UP | DOWN

BACKEND = "CP-SAT"

BUILD_SHARE = 0.9
"""The share of the time limit after which an unfinished model build is abandoned (see _solve_team)."""

SOLVE_SHARE = 0.95
"""The share of the time limit the CP-SAT search may take: it stops up to half a second late under load,
and extracting the plan and its exact objective follow. Measured on 6- to 15-agent teams with 3-10 s limits
at load average 3-4: the solve ended 5-11% past the limit with the whole limit, 1-5% past it (or within
it) with this share."""

SOLVE_MARGIN_S_PER_VARIABLE = 15e-6
"""On big models CP-SAT stops later than its time limit, by more than the 5% above: once its main search has
started, a stop (the limit or ``stop_search``) waited 1.6-4.2 s on 20 agents (270k variables, one worker;
limits of 6 and 12 s) and 4.2-8.9 s on 50 agents (600k variables, limits of 12.5-14.3 s; one worker and a
required task, or two workers), measured with the solve alone and inside the team solve (12 s ended at
14.5-16.2 s, 14 s at 21.2-21.9 s); during the model's loading it stops on time.
So the search of a model of more than :data:`SOLVE_MARGIN_FROM_VARIABLES` variables must end this much per
variable before the limit (4 s and 9 s at those sizes)."""

SOLVE_MARGIN_FROM_VARIABLES = 150_000
"""Models up to this size keep the 95% share alone: the overrun was measured on bigger ones only (where
presolve is off, ``CpsatConfig.presolve_max_variables``), and on small models the margin would take most of
a short limit (a 1 s quick solve of 8k variables would lose an eighth of it)."""


def _search_deadline(started: float, time_limit_s: float, n_variables: int) -> float:
    """When the team model's search must end: at 95% of the limit (:data:`SOLVE_SHARE`), and for a model of
    more than :data:`SOLVE_MARGIN_FROM_VARIABLES` variables no later than the limit less its margin."""
    deadline = started + SOLVE_SHARE * time_limit_s
    if n_variables > SOLVE_MARGIN_FROM_VARIABLES:
        deadline = min(deadline, started + time_limit_s - SOLVE_MARGIN_S_PER_VARIABLE * n_variables)
    return deadline


@dataclass(frozen=True)
class CpsatConfig:
    """The model and search choices of the encoding. The defaults are the best measured by
    ``bench/tune_cpsat.py`` (see its docstring for the numbers)."""

    helpers: Literal["count", "pairwise"] = "count"
    """How a CAT reads its helpers. ``count``: one threshold literal "at least m agents with capability c
    are at node q at time k" per (c, m, q, k) a formula reads, shared by every agent that reads it (CaTL's
    counting abstraction; the model grows linearly with the team). ``pairwise``: a co-location literal per
    pair of agents and time and a count over them (the first encoding; quadratic in the team)."""
    counted_label_literals: bool = True
    """Whether a CAT with counted helpers still gets a literal for its label (``label in L(q_j(k))``, tied
    to the position literals: :meth:`_Builder.label`). The counting form's clauses read the label node by
    node and never that literal, so it is redundant. Kept, as measured with ``bench/trees.py`` (the code
    without the literal beside the code with it, in one run; bench/README.md; ``bench/team_scale.py`` has
    the setting ``no-label-literals``): without it the 20-agent model built in 0.87x the CPU time (its
    definition was then an implication a node, 138k of the 770k constraints; now it is four constraints a
    literal) and the 5-agent case study's one search path proved its optimum in 0.56x, but on 9 seeds of 20
    agents in 60 s the team search fell from a good plan to a poor one on three (738 to 209, 408 to -18, 641
    to 259) and gained 25-85 on three; 10 and 15 agents were even."""
    relaxed_bounds: bool = True
    """Before the team search, plan every agent alone with its helpers free (:func:`relaxed_facts`):
    agents that cannot be satisfied even then get no task model, the others a motion cut, and the sum is
    an upper bound on the team objective."""
    relaxed_max_cells: int = 50_000
    """Only for problems of at most this many position cells (agents x nodes x (T_p + 1)). Measured with
    ``bench/team_scale.py``: on 6 agents, 10x10, T = 15 (9.6k cells) the solves take 0.8 s and give the bound
    its motion floors (173 beside 200 without); on 10 agents, 20x20, T = 20 (84k cells) the team search
    found 141-150 with them and 229 without in the same 30 s, for a bound of 498 instead of 500."""
    quick_solve_s: float = 1.0
    """Where the relaxed bounds would be used: the time of the first solve without them (see
    :func:`_solve_escalating`); 0 computes them first, as a problem with required tasks always does."""
    relaxed_first_min_agents: int | None = 6
    """Teams of at least this many agents skip the quick solve: the relaxed solves come first, then one
    solve (None: the quick solve at every team size). Measured side by side (2026-12-24, bench/README.md,
    "Relaxed bounds first for 6 agents or more"): on the 6-agent worlds of ``bench/team_scale.py`` (10x10,
    T = 15) the quick solve proved 1 of 10 seeds and its second was lost on the others (proofs 0.9-1.3 s
    sooner on 8 of 9; median of seeds 0-4 5.02 s against 6.03 s), while on the 3-agent worlds it proved 4
    of 5 sooner, and on the case study and the Figure 3 worlds it is 1.02-2.55x faster than the relaxed
    solves first. The price of skipping it is a later first plan: after the relaxed solves, 0.45-1.01 s
    instead of 0.19-0.47 s."""
    quick_all_satisfied_full: bool = False
    """Whether the quick first solve's all-satisfied phase may run as long as it would in the whole solve
    (``all_satisfied_share`` of the whole limit, up to the quick solve's own limit) instead of that share of
    the quick solve's limit (0.2 s of 1 s). Off: measured side by side twice (``bench/team_scale.py``
    setting ``quick-full``, 3 and 6 agents, bench/README.md), it proved some worlds sooner and others later
    (3 agents, seed 0: 0.9 s against 2.9 s in one run, 2.7 against 2.9 s in the other; seed 2: 2.4 against
    0.7 s, then 0.7 against 0.7 s), no gain beyond the runs' noise, and a first plan came up to 2.4 s later:
    where the all-satisfied phase needs the whole second, the quick solve ends without the plan its full model
    would have found."""
    relaxed_share: float = 0.1
    """Share of the time limit the relaxed single-agent solves may take together."""
    relaxed_threads: bool = True
    """Run the distinct relaxed solves on as many threads as the call has workers (:func:`relaxed_facts`);
    off: one after the other on the caller's thread."""
    relaxed_agent_s: float = 0.3
    """Cap on one relaxed single-agent solve: past it, its proven bound is kept. (On 20x20 worlds a single
    agent took CP-SAT 1.5-7 s to prove, and the team search did better with that time; on 10x10 and the
    case study each takes about 0.1 s.)"""
    visit_bounds: bool = True
    """The decoupled bound from the visits each task implies (:func:`visit_facts`: BFS distances, no solve),
    on every problem size: motion cuts, agents decided unsatisfied, and a bound on the team objective."""
    decompose: bool = True
    """Solve groups of agents that cannot interact separately (see :func:`solve_with_config`)."""
    polarity: bool = True
    """Reify sub-formulas only in the directions their occurrences need (else: full equivalence)."""
    transitions: Literal["backward", "forward", "both"] = "backward"
    """Motion-rule clauses: each position implies a predecessor one step earlier, a successor one step
    later, or both (with exactly-one per time either alone is the paper's motion constraint)."""
    symmetry: Literal["none", "performance"] = "performance"
    """Order interchangeable agents by performance P_j (``bench/tune_cpsat.py`` also measured a
    lexicographic order of their node indices and an order of their final nodes: both slower)."""
    distance_bounds: bool = True
    """Redundant cuts: the moves made by time k are at least the BFS distance of the node at k."""
    freeze_idle: bool = True
    """Give agents whose task is decided whatever the plan, and whom no open task reads, no variables."""
    all_satisfied_first: bool = True
    """When the objective is lexicographic, first solve with every task required (see solve_with_config)."""
    all_satisfied_share: float = 0.2
    """Share of the time limit after which that first solve is abandoned if it has found nothing."""
    hint: bool = True
    """Hint a first solution (see :meth:`_Builder._step_hint`)."""
    hint_relaxed: bool = False
    """Hint each agent's relaxed optimum (its own best path with free helpers) instead of staying put
    (measured: up to 40x more deterministic time on the Figure 3 worlds, whose relaxed paths count on help
    that is not there; ``bench/tune_cpsat.py`` setting ``relaxed-hint``)."""
    neighbourhoods: bool = False
    """For teams of at least ``neighbourhood_min_agents``: a large-neighbourhood search over the agents
    first (:func:`_solve_neighbourhoods_first`), its plan reported at once. Off by default: measured with
    ``bench/team_scale.py`` (10 agents 20x20 T = 20 at 30 s, 20 agents 30x30 T = 30 at 60 s, two seeds each,
    load average 1.5-3), it gives the first plan 2-4x sooner (0.9-3.6 s against 5.6-9.9 s) but the team
    model, left with 90% of the time, ends lower: 0 and 210 against 222 and 211 on 10 agents, -423 and -423
    against -338 and -427 on 20; a 30% share did no better, the search alone was mixed (bench/README.md)."""
    neighbourhood_min_agents: int = 8
    neighbourhoods_alone_above: float | None = 6_000.0
    """Position cells (:func:`position_cells`) per second of the time limit above which the neighbourhood
    search runs alone (:func:`_solve_neighbourhoods_first`; docs/design.md §4.1) instead of the team model:
    past it the team model's build takes 13-29% of the limit or more (22-48 microseconds a cell on this
    2-core machine in the runs of bench/README.md) and its search finds little in the rest. Measured side by
    side there (``bench/team_scale.py --time-limit 30 --encodings default team-model``): on 30 and 50 agents
    (30x30, T = 30; 10.7k and 18k cells a second) the search alone satisfied 23-63% of the tasks where the
    team model satisfied 0-2; on 20 agents in 30 s (7.2k a second) it was better on 3 of 4 runs. 20 agents
    in 60 s (3.6k a second) keep the team model. Off for problems with required tasks
    (:func:`team_config`); team tasks that are not required keep it. None: never."""
    neighbourhood_share: float = 0.1
    """Share of the time limit the neighbourhood search may take before the team model is built."""
    polish_above: float | None = 2_500.0
    """Position cells per second of the time limit above which (up to ``neighbourhoods_alone_above``) the team
    model's search ends ``polish_share`` of the limit early, and the neighbourhood search goes on from its
    plan if it is not proven (:func:`_polish`, docs/design.md §4.1). Why: on 20 agents (30x30, T = 30, 60 s;
    3.6k cells a second) the team model's 2-thread search satisfied 18-20 of the 20 tasks on 11 of the 15 runs
    on file in bench/results (2026-12-22) and 2-3 on the other four (seed 0 in all three of its runs, seed 5
    in one of two); from such a plan the search reaches 8-11. Measured side by side (``bench/team_scale.py
    --encodings default polish-0.25`` before the switch, rerun as ``--encodings no-polish default``;
    bench/README.md): objectives -304, 669, 635, 649, 588, -5 against -716, 699, 609, 703, 649, -820 without
    (where the team model clicked, -4% to -9% on three seeds, +4% on one). On 15 agents (20x20, T = 20, 30 s;
    1.6k cells a second) it lost one seed of three (41 against 440) and on 10 agents it was even, so smaller
    models keep the whole limit. The threshold lies between those two measured rates (not measured itself).
    None: never."""
    polish_share: float = 0.25
    """The share of the limit the polish takes from the team model's search (0 to 1; at 1 the team model is
    built but not searched)."""
    neighbourhood_size: int = 2
    neighbourhood_max_size: int = 3
    neighbourhood_hint: bool = False
    """Hint the team model with the search's plan (else with everyone staying put, as without the search).
    Measured (``bench/team_scale.py``, 10 agents, 20x20, T = 20, 30 s): hinted, the team model ended at or
    below the search's own plan (-323 where the unhinted model alone reached -11)."""
    neighbourhood_solve_s: float = 2.0
    neighbourhood_solve_det: float = 0.2
    """Caps on one neighbourhood's solve: wall seconds and CP-SAT deterministic time (which the machine's load
    does not change, so the search takes the same steps on a busy machine, only more slowly). Measured on 10
    agents, 20x20, T = 20: 0.2 reached -70 in 15 s of CPU, 0.5 only -77 in 21 s; hinting the step's task
    and motion literals too (beside the positions) stopped every step from improving."""
    neighbourhood_pipeline: bool = True
    """Build the next neighbourhood's model while CP-SAT searches the current one (on one worker), when the
    solve may use two threads (``num_workers`` >= 2): CP-SAT releases the GIL while it searches, so the Python
    build and the search share the two cores instead of taking turns. The next model is built from the
    incumbent as it was before the current step's answer (so which answer arrives first chooses nothing),
    and its answer replaces only its own agents' trajectories in the incumbent, kept if the evaluator scores
    the result higher (:func:`_improve_by_neighbourhoods`). Measured in bench/README.md ("The neighbourhood
    search in a pipeline")."""
    neighbourhood_step_parameters: Mapping[str, ParamValue] = field(
        default_factory=lambda: {"optimize_with_core": True, "linearization_level": 0}
    )
    """Extra CP-SAT parameters of a neighbourhood step's solve on one worker, pipelined or not (over
    ``solver_parameters``): the core-based search, as the 2-worker steps get from ``portfolio``, without the
    LP (on one worker CP-SAT's default search improved the steps of the 30- and 50-agent worlds less,
    measured in bench/README.md)."""
    presolve_max_variables: int | None = 150_000
    """Above this many model variables CP-SAT's presolve is switched off. Measured on 20 agents, 30x30,
    T = 30 (270k variables): presolve alone took 38 s of a 60 s limit, and the search without it reached
    -587 in 40 s where with it only the stay-put -1000 was found (``bench/team_scale.py``)."""
    solver_parameters: Mapping[str, ParamValue] = field(
        default_factory=lambda: {"linearization_level": 1, "cp_model_probing_level": 0}
    )
    """Extra CP-SAT ``SatParameters`` fields, set by name. A repeated string field (see
    :data:`REPEATED_PARAMETERS`) takes its values comma-separated, e.g. ``{"subsolvers": "no_lp,max_lp"}``."""
    portfolio: Mapping[int, str] = field(default_factory=lambda: {2: "core,default_lp"})
    """CP-SAT's full-problem subsolvers by number of workers (its ``subsolvers`` field), where measured to
    pay. With 2 workers CP-SAT runs one full-problem solver and gives the second thread to its heuristics
    (first-solution search, large-neighbourhood search); its own choice of that solver is ``default_lp``.
    Listed first, the core-based search (``core``: the objective's terms as assumptions, the bound raised by
    unsatisfiable cores, as a MaxSAT solver does) takes that place: it suits this objective, a weighted sum of
    task and move literals, and looks for plans that satisfy every task first. ``default_lp`` is listed after
    it for the models on which CP-SAT filters ``core`` out (seen in its logs on tiny models); the log line "1
    full problem subsolver: [core]" shows what ran. Measured side by side (``bench/team_scale.py --encodings
    default:1 default:2 cpsat-portfolio:2``, 3 seeds, bench/README.md): 6 agents (10x10, T = 15, 30 s) gap
    0-2.5% against 5-14.4%; 10 agents (20x20, T = 20) 7-10 tasks satisfied and gaps 15-23% against 6-9 and
    70-1090%; 15 agents 14-15 of 15 satisfied against 6-8; 20 agents (30x30, T = 30, 60 s) mixed. With 1
    worker, interleaving the two in one thread (``interleave_search``) gave worse bounds than ``default_lp``
    alone (184 against 173 on a 6-agent world, measured with a throwaway script) and ``core`` alone worse
    plans (140 against 159); other worker counts keep CP-SAT's own list (not measured: this machine has 2
    cores). Required tasks are assumptions, with which CP-SAT searches on one thread whatever it is given, so
    :func:`planner.solve.default_workers` gives such problems one worker."""


DEFAULT_CONFIG = CpsatConfig()


class BuildInterrupted(Exception):
    """Raised inside the model build when the time limit has passed or a stop was requested."""


class BudgetSpent(BuildInterrupted):
    """Raised inside a relaxed single-agent build when the relaxed solves' share of the time is spent."""


@dataclass(frozen=True)
class AgentFacts:
    """What is proven about each agent in every team plan: by planning it alone with free helpers
    (:func:`relaxed_facts`), by the visits its task implies (:func:`visit_facts`), or both (:func:`_merged`).

    Why the relaxed facts hold: in the relaxed model every CAT's collaboration part may take any value, so the
    values any team plan gives them are among its choices; the relaxed optimum of agent j is therefore at
    least P_j in every team plan, under negated CATs too. Why the visit facts hold: :func:`visit_facts`.
    """

    unsatisfiable: frozenset[int] = frozenset()
    """Agents whose task holds in no team plan (a relaxed optimum below M - T_p, or a visit it cannot
    make)."""
    motion_floor: Mapping[int, int] = field(default_factory=dict)
    """floor_j = M - UB_j: the moves agent j makes in any team plan that satisfies it."""
    upper_bounds: Mapping[int, float] = field(default_factory=dict)
    """UB_j, the relaxed optimum (or its proven bound) of agent j's performance P_j."""
    trajectories: Mapping[int, list[int]] = field(default_factory=dict)
    """The relaxed optimum's trajectory of each agent (a motion-feasible hint for the team search)."""
    hint: Mapping[int, list[int]] = field(default_factory=dict)
    """A team plan found before (the quick first solve, :func:`_solve_escalating`), hinted first."""

    def team_bound(self, n_agents: int, m: int, not_all: bool = False, *, team_weights: int) -> float | None:
        """sum_j UB_j (an agent with no fact is bounded by M, no motion), plus ``team_weights``: the team
        tasks' weights, each team task adding at most its weight (weight * rho_t, docs/design.md §10.2).

        With ``not_all`` (proven: the tasks cannot all hold together) some agent is unsatisfied, scoring at
        most -M, so the agent that loses least by it, min_j (UB_j + M), is taken off.
        """
        if not self.upper_bounds:
            return None
        bounds = [self.upper_bounds.get(j, m) for j in range(n_agents)]
        total = sum(bounds) + team_weights
        if not_all:
            total -= min(b + m for b in bounds)
        return float(total)


@dataclass
class SearchStats:
    """What the CP-SAT solves of one call cost, summed over its phases (for benchmarks and logs)."""

    phases: list[str] = field(default_factory=list)
    """``all_satisfied`` and/or ``full``, with each phase's CP-SAT status, e.g. ``all_satisfied:OPTIMAL``."""
    relaxed_s: float = 0.0
    """Time of the relaxed single-agent solves (:func:`relaxed_facts`), before the build."""
    build_s: float = 0.0
    model: str = ""
    """The team model's size (:meth:`_Builder.stats`)."""
    wall_s: float = 0.0
    deterministic_s: float = 0.0
    conflicts: int = 0
    branches: int = 0


def solve_cpsat(
    problem: Problem,
    params: SolveParams,
    on_progress: ProgressCallback | None = None,
    stop: StopCheck | None = None,
) -> RawSolution:
    """Solve ``problem`` with the CP-SAT encoding of docs/design.md §4 and the default model choices."""
    return solve_with_config(problem, params, DEFAULT_CONFIG, on_progress, stop)


def solve_with_config(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    on_progress: ProgressCallback | None = None,
    stop: StopCheck | None = None,
    stats: SearchStats | None = None,
) -> RawSolution:
    """Solve ``problem`` with ``config``: each independent group of agents on its own (``config.decompose``).

    Two agents interact when one's task reads a capability the other has and both can reach a common node
    within the horizon; the connected groups of that relation share nothing (no count one reads can change
    with the other's moves), so the team optimum is the sum of the groups' optima. Groups are solved one
    after the other, each with a share of the remaining time in proportion to its agents; progress reports
    the whole team's objective (groups not yet solved count as staying put).
    """
    stats = SearchStats() if stats is None else stats
    config = team_config(problem, config)
    groups = independent_groups(problem, params) if config.decompose else [list(range(len(problem.agents)))]
    if len(groups) == 1:
        return _solve_team(problem, params, config, on_progress, stop, stats)
    started = time.perf_counter()
    deadline = started + params.time_limit_s
    subproblems = [dataclasses.replace(problem, agents=tuple(problem.agents[j] for j in g)) for g in groups]
    pending = [_stay_put_score(sub, params) for sub in subproblems]
    finished = 0
    answers: list[RawSolution] = []
    lock = threading.Lock()
    for index, sub in enumerate(subproblems):
        left_agents = sum(len(g) for g in groups[index:])
        share = max(0.01, (deadline - time.perf_counter()) * len(groups[index]) / left_agents)
        rest = sum(pending[index + 1 :])

        def relay(progress: Progress, offset: int = finished + rest) -> None:
            with lock:
                objective = None if progress.objective is None else progress.objective + offset
                if on_progress is not None:
                    on_progress(dataclasses.replace(progress, objective=objective, bound=None, gap=None))

        warm = {i: params.warm_start[g] for i, g in enumerate(groups[index]) if g in params.warm_start}
        part = dataclasses.replace(params, time_limit_s=share, warm_start=warm)
        answer = _solve_team(sub, part, dataclasses.replace(config, decompose=False), relay, stop, stats)
        if answer.trajectories is None:
            stay = [agent.stay_path(problem.horizon) for agent in sub.agents]
            answer = RawSolution("feasible", stay, pending[index], None, 1, BACKEND, answer.parameters)
        answers.append(answer)
        assert answer.objective is not None
        finished += answer.objective
    trajectories: list[list[int]] = [[] for _ in problem.agents]
    for group, answer in zip(groups, answers, strict=True):
        assert answer.trajectories is not None
        for j, path in zip(group, answer.trajectories, strict=True):
            trajectories[j] = path
    optimal = all(a.status == "optimal" for a in answers)
    bounds = [a.bound if a.status != "optimal" else a.objective for a in answers]
    bound = None if any(b is None for b in bounds) else float(sum(b for b in bounds if b is not None))
    return RawSolution(
        status="optimal" if optimal else "feasible",
        trajectories=trajectories,
        objective=finished,
        bound=bound,
        solutions=sum(a.solutions for a in answers),
        backend=BACKEND,
        parameters={
            **answers[0].parameters,
            "max_time_in_seconds": params.time_limit_s,
            "groups": len(groups),
        },
    )


def team_config(problem: Problem, config: CpsatConfig) -> CpsatConfig:
    """``config`` with the steps off whose soundness argument assumes one task per agent and an objective that
    is a sum over agents, when the problem has team tasks or required tasks (docs/design.md §10.3): the
    independent groups, freezing idle agents and the all-satisfied-first phase. The decoupled bound stays:
    its facts are about each agent's own task in every plan (a team task only adds its weight to the bound,
    :meth:`AgentFacts.team_bound`; required tasks only remove plans), and its single-agent solves leave the
    team tasks and the required flags out (:func:`_solve_relaxed`). Required
    tasks also turn off the neighbourhood search (before the team model, and in its place for large
    problems): a required task must go through the team model's assumptions, and from a start that breaks it
    no step of a few agents may be feasible. Team tasks that are not required keep it (its steps re-plan the
    agents a team task counts, :func:`_team_helpers`)."""
    required = bool(problem.required_ids())
    if not problem.team_tasks and not required:
        return config
    return dataclasses.replace(
        config,
        decompose=False,
        neighbourhoods_alone_above=None if required else config.neighbourhoods_alone_above,
        neighbourhoods=config.neighbourhoods and not required,
        polish_above=None if required else config.polish_above,
        freeze_idle=False,
        all_satisfied_first=False,
    )


def independent_groups(problem: Problem, params: SolveParams) -> list[list[int]]:
    """The connected groups of interacting agents (see :func:`solve_with_config`), in agent order."""
    n = len(problem.agents)
    reads = _capabilities_read(problem, params)
    reach = [_distances(problem, agent.start).keys() for agent in problem.agents]
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(n):
        for j in range(n):
            if i != j and reads[j] & problem.agents[i].capabilities and reach[i] & reach[j]:
                parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for j in range(n):
        groups.setdefault(root(j), []).append(j)
    return sorted(groups.values())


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


def _stay_put_score(problem: Problem, params: SolveParams) -> int:
    """The objective of every agent staying at its start."""
    stay = [agent.stay_path(problem.horizon) for agent in problem.agents]
    return _score_of(problem, params, stay)[0]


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


def _team_weights(problem: Problem, params: SolveParams) -> int:
    """The most the team tasks add to the objective: every one holding, each worth its weight."""
    return sum(_team_weight(params, task) for task in problem.team_tasks)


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


def _solve_escalating(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    on_progress: ProgressCallback | None,
    stop: StopCheck | None,
    stats: SearchStats,
) -> RawSolution:
    """A quick solve without the relaxed bounds first; only if it proves nothing, the relaxed solves and a
    second solve that starts from the first one's plan. Teams of ``relaxed_first_min_agents`` or more, and
    problems with required tasks, have no quick solve: the relaxed solves, then one solve.

    Measured (``bench/tune_cpsat.py``): the relaxed solves first made the Figure 3 worlds, which CP-SAT proves
    at once, 3-4x slower (1.02-2.55x in the run of 2026-12-23, whose case study searched the same with and
    without them, 1.08-1.10x the time with their cost; an earlier run had found them halving the case
    study's time to proof). The answer is the better plan of the two
    solves; progress reports only improvements, so it stays monotone across them. A problem with required
    tasks gets the relaxed solves first and one solve (its conflict is shrunk within that solve's limit).
    """
    started = time.perf_counter()
    best: list[int] = []
    offset = {"solutions": 0, "elapsed_s": 0.0}
    """What the second solve's own reports do not count: the first's solutions and the time before it."""

    def improving(progress: Progress) -> None:
        if progress.objective is not None and (not best or progress.objective > best[0]):
            best[:] = [progress.objective]
            if on_progress is not None:
                on_progress(
                    dataclasses.replace(
                        progress,
                        solutions=progress.solutions + int(offset["solutions"]),
                        elapsed_s=progress.elapsed_s + offset["elapsed_s"],
                    )
                )

    quick = dataclasses.replace(params, time_limit_s=min(config.quick_solve_s, params.time_limit_s))
    # The problem went here because it is small; the threshold of the search alone is for the whole limit,
    # not the quick solve's 1 s.
    plain = dataclasses.replace(
        config, relaxed_bounds=False, neighbourhoods_alone_above=None, polish_above=None
    )
    required = bool(problem.required_ids())
    least = config.relaxed_first_min_agents
    large = least is not None and len(problem.agents) >= least
    if config.quick_solve_s <= 0 or required or large:
        # The relaxed solves first, then one solve. With required tasks always: that one solve keeps the whole
        # limit for shrinking a conflict (docs/design.md §10.3), which a quick solve would cut to its 1 s. A
        # large team: the quick solve rarely proves it, and its second is lost (relaxed_first_min_agents).
        first = RawSolution("unknown", None, None, None, 0, BACKEND, _parameters(params, config))
    else:
        hurried = plain
        if config.quick_all_satisfied_full:
            # The all-satisfied phase keeps the time it has in the whole solve: cut at its share of the quick
            # limit, a proof that needed a little more was thrown away and redone after the relaxed solves.
            share = config.all_satisfied_share * params.time_limit_s / quick.time_limit_s
            hurried = dataclasses.replace(plain, all_satisfied_share=min(1.0, share))
        first = _solve_team(problem, quick, hurried, improving, stop, stats)
    left = params.time_limit_s - (time.perf_counter() - started)
    # The parameters that reproduce the run are the call's: its time limit, not a phase's share.
    first = dataclasses.replace(
        first, parameters={**first.parameters, "max_time_in_seconds": params.time_limit_s}
    )
    if first.status == "optimal" or left <= 0 or (stop is not None and stop()):
        return first
    relaxed_started = time.perf_counter()
    budget = relaxed_started + config.relaxed_share * params.time_limit_s
    try:
        facts = relaxed_facts(problem, params, config, budget, stop)
    except BuildInterrupted:
        return first
    stats.relaxed_s = time.perf_counter() - relaxed_started
    if first.trajectories is not None:
        facts = dataclasses.replace(facts, hint=dict(enumerate(first.trajectories)))
    rest = dataclasses.replace(params, time_limit_s=params.time_limit_s - (time.perf_counter() - started))
    if rest.time_limit_s <= 0:
        return first
    offset.update(solutions=first.solutions, elapsed_s=time.perf_counter() - started)
    second = _solve_team(problem, rest, plain, improving, stop, stats, facts)
    found = [a for a in (second, first) if a.trajectories is not None and a.objective is not None]
    if not found:
        return second
    chosen = max(found, key=lambda a: (a.objective or 0, a.status == "optimal"))
    bounds = [b for b in (first.bound, second.bound) if b is not None]
    bound = min(bounds) if bounds else None
    parameters = {**chosen.parameters, "max_time_in_seconds": params.time_limit_s}
    # The quick solve's plan may reach the bound the second solve proved without that solve finding it again.
    return _proven_by_bound(
        dataclasses.replace(
            chosen, bound=bound, solutions=first.solutions + second.solutions, parameters=parameters
        )
    )


def _solve_team(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    on_progress: ProgressCallback | None,
    stop: StopCheck | None,
    stats: SearchStats,
    facts: AgentFacts | None = None,
) -> RawSolution:
    """Build the model with ``config``, solve it anytime, and return the best group trajectory found.

    The status is ``optimal`` when CP-SAT proved it (or the polish's plan reaches the bound), ``feasible`` for
    an unproven incumbent (time limit or ``stop``), ``unknown`` when no solution was found in time. The
    objective is always the exact value of the returned trajectory (docs/design.md §4: the evaluator re-checks
    it).

    With ``config.all_satisfied_first``, and when M is large enough for the objective to be lexicographic
    (see :meth:`_Builder.lexicographic`), the model is first solved with every task required; only if that
    is proven impossible (or finds nothing within its share of the time) is the full model solved. Where the
    problem is large for its limit (``config.polish_above``) both solves end ``polish_share`` of the limit
    early and :func:`_polish` takes the rest. ``stats`` receives what the solves cost.
    """
    started = time.perf_counter()
    cells = len(problem.agents) * len(problem.nodes) * (problem.horizon + 1)
    if config.relaxed_bounds and cells <= config.relaxed_max_cells:
        return _solve_escalating(problem, params, config, on_progress, stop, stats)
    above, polish_above = config.neighbourhoods_alone_above, config.polish_above
    polish = False
    """Whether the team model's search leaves the end of the limit to :func:`_polish`."""
    if facts is None and (above is not None or polish_above is not None):
        positions = position_cells(problem)  # those the model would have, not the upper bound above
        # A limit under a second counts as one: a problem of at most ``above`` cells builds in a few tenths
        # of a second and keeps the team model however short its limit.
        seconds = max(1.0, params.time_limit_s)
        polish = polish_above is not None and positions > polish_above * seconds
        if above is not None and positions > above * seconds:
            alone = dataclasses.replace(config, neighbourhood_share=1.0, neighbourhood_hint=True)
            stats.phases.append("neighbourhoods-alone")
            return _solve_neighbourhoods_first(
                problem, params, alone, on_progress, stop, stats, positions, started
            )
    if config.neighbourhoods and len(problem.agents) >= config.neighbourhood_min_agents and facts is None:
        return _solve_neighbourhoods_first(problem, params, config, on_progress, stop, stats)
    parameters = _parameters(params, config)
    # The build stops at 90% of the limit: freeing a partial model at the size caps took another 15% of the
    # time it had been building (0.6 s after 4 s), and the answer must come within the limit.
    check = _build_check(started + BUILD_SHARE * params.time_limit_s, stop)
    facts = AgentFacts() if facts is None else facts
    if config.visit_bounds:
        facts = _merged(facts, visit_facts(problem, params))
    try:
        builder, variables = _build(problem, params, config, facts, check)
    except BuildInterrupted as interrupted:
        log.info("cpsat model build stopped after %.3f s: %s", time.perf_counter() - started, interrupted)
        return RawSolution("unknown", None, None, None, 0, BACKEND, parameters)
    stats.build_s += time.perf_counter() - started
    log.debug("cpsat model built in %.3f s: %s", stats.build_s, builder.stats())
    stats.model = builder.stats()
    n_variables = len(builder.model.proto.variables)
    deadline = _search_deadline(started, params.time_limit_s, n_variables)
    limit = config.presolve_max_variables
    if limit is not None and n_variables > limit:
        parameters["cp_model_presolve"] = False
    reporter = _ProgressReporter(on_progress, started)
    if builder.refuted:
        # A required task folded to false: it cannot hold in any plan, a conflict on its own.
        return RawSolution("infeasible", None, None, None, 0, BACKEND, parameters, [builder.refuted[0]])
    run: _Run | None = None
    not_all = False
    """Proven: the tasks cannot all hold together."""
    full_deadline = deadline
    """When the team model's search ends: before ``deadline`` where it leaves the rest to the polish."""
    if polish:
        full_deadline = min(deadline, started + (1 - config.polish_share) * params.time_limit_s)
    if (
        config.all_satisfied_first
        and builder.lexicographic()
        and all(sat is not False for sat in builder.sat)
        and time.perf_counter() < full_deadline
    ):
        give_up = time.perf_counter() + config.all_satisfied_share * params.time_limit_s
        model = builder.all_satisfied_model()
        run = _solve("all_satisfied", model, parameters, full_deadline, reporter, stop, give_up, stats)
        if run.status == cp_model.INFEASIBLE:
            builder.forbid_all_satisfied()
            not_all = True
    stopped = run is not None and run.user_stopped
    if (run is None or not run.has_solution) and not stopped and time.perf_counter() < full_deadline:
        run = _solve("full", builder.model, parameters, full_deadline, reporter, stop, None, stats)
    reporter.flush()

    if run is not None and run.status == cp_model.INFEASIBLE and builder.assumed:
        conflict = _conflict(builder, run.solver, parameters, deadline, stop)
        return RawSolution("infeasible", None, None, None, 0, BACKEND, parameters, conflict)
    if run is None or not run.has_solution:
        answer = _stay_put(builder, reporter, parameters)
        if polish and answer.trajectories is not None:
            # Nothing found in time: the search from its own start (a replan's warm start, else everyone
            # staying put), with the bound the facts give.
            weights = _team_weights(problem, params)
            bound = facts.team_bound(len(problem.agents), params.M, not_all, team_weights=weights)
            answer = dataclasses.replace(answer, bound=bound)
            start = _problem_start(problem, params)
            answer = _polish(
                problem, params, config, deadline, stop, answer, on_progress, started, stats, start
            )
        return answer
    trajectories = variables.extract(run.solver)
    objective = round(run.solver.objective_value)
    if run.status == cp_model.OPTIMAL:
        raw_status: RawStatus = "optimal"
    else:
        raw_status = "feasible"
        if config.polarity:
            objective = _exact_objective(builder, trajectories)
    bound = _bound(run.solver)
    weights = _team_weights(problem, params)
    relaxed_bound = facts.team_bound(len(problem.agents), params.M, not_all, team_weights=weights)
    if relaxed_bound is not None:
        bound = relaxed_bound if bound is None else min(bound, relaxed_bound)
    answer = RawSolution(
        status=raw_status,
        trajectories=trajectories,
        objective=objective,
        bound=bound,
        solutions=max(reporter.solutions, 1),
        backend=BACKEND,
        parameters=parameters,
    )
    if polish:
        answer = _polish(problem, params, config, deadline, stop, answer, on_progress, started, stats)
    return answer


def _polish(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    deadline: float,
    stop: StopCheck | None,
    answer: RawSolution,
    on_progress: ProgressCallback | None,
    started: float,
    stats: SearchStats,
    start: Sequence[Sequence[int]] | None = None,
) -> RawSolution:
    """The team model's ``answer`` improved by the neighbourhood search from its plan (or from ``start``)
    until ``deadline`` (``CpsatConfig.polish_above``), unless it is proven, has no plan, or the time is up
    or a stop came.

    The search's improvements are reported with the answer's bound (valid for every plan), so progress stays
    monotone: each is above the start's exact objective, which is at least what the team model reported
    (nothing, when ``start`` is given: the team model found no plan).
    """
    objective = answer.objective
    start = answer.trajectories if start is None else start
    if answer.status != "feasible" or start is None or objective is None:
        return answer
    if time.perf_counter() >= deadline or (stop is not None and stop()):
        return answer

    def report(incumbent: _Incumbent) -> None:
        if on_progress is not None:
            gap = gap_of(incumbent.objective, answer.bound)
            elapsed = time.perf_counter() - started
            solutions = answer.solutions + incumbent.solutions
            on_progress(Progress(incumbent.objective, answer.bound, gap, elapsed, solutions))

    searched = _improve_by_neighbourhoods(problem, params, config, deadline, stop, report, start)
    stats.phases.append(f"polish:{searched.solutions}")
    if searched.objective <= objective:
        return answer
    better = dataclasses.replace(
        answer,
        trajectories=searched.trajectories,
        objective=searched.objective,
        solutions=answer.solutions + searched.solutions,
    )
    return _proven_by_bound(better)


def position_cells(problem: Problem) -> int:
    """The (agent, time, node) cells the team model gets a position literal for: the nodes within reach of
    each agent's anchor by each time it is present (:meth:`_Builder._step_positions`), from BFS distances
    alone. The build's cost is about proportional to it (bench/README.md)."""
    total = 0
    for agent in problem.agents:
        first, node = agent.anchor
        within = [0] * (problem.horizon + 1)
        for d in _distances(problem, node).values():
            if d <= problem.horizon:
                within[d] += 1
        reach = 0
        for k in range(problem.horizon + 1):
            if k >= first:
                reach += within[k - first]
            if k > first and agent.present(k):
                total += reach
    return total


def _solve_neighbourhoods_first(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    on_progress: ProgressCallback | None,
    stop: StopCheck | None,
    stats: SearchStats,
    cells: int | None = None,
    started: float | None = None,
) -> RawSolution:
    """The neighbourhood search for ``config.neighbourhood_share`` of the time, then the team model (hinted
    with its plan where ``config.neighbourhood_hint``) for the rest (docs/design.md §4.1). The answer is the
    better plan of the two, with the team model's bound; progress stays monotone across them. A search that
    improved nothing on everyone staying put leaves the answer to the team model alone (as without it).

    Alone (share 1: problems too large for the team model, ``cells`` of them): the search runs to 90% of the
    limit, growing its neighbourhoods while time is left; the team model follows only if the time left is no
    longer too short for it. Its answer is the search's best plan (its start if nothing was better, none if
    no step's model was built in time) with the visits' bound (M per agent where they are off) plus each
    team task's weight, optimal where it reaches that bound.

    ``started``: when the caller's clock began (the time limit counts from there; counting the cells takes
    a few tenths of a second at the size caps)."""
    started = time.perf_counter() if started is None else started
    best_reported: list[int | None] = [None]

    def report(incumbent: _Incumbent) -> None:
        best_reported[0] = incumbent.objective
        if on_progress is not None:
            elapsed = time.perf_counter() - started
            on_progress(Progress(incumbent.objective, None, None, elapsed, incumbent.solutions))

    def improving(progress: Progress) -> None:
        if progress.objective is not None and progress.objective > (best_reported[0] or -math.inf):
            best_reported[0] = progress.objective
            if on_progress is not None:
                on_progress(dataclasses.replace(progress, elapsed_s=time.perf_counter() - started))

    parameters = {**_parameters(params, config), "max_time_in_seconds": params.time_limit_s}
    alone = config.neighbourhood_share >= 1
    if alone:
        # Alone, the search stops where the team model's build would (BUILD_SHARE: freeing a step's partial
        # model and scoring the answer take the rest), and grows its neighbourhoods while time is left.
        deadline = started + BUILD_SHARE * params.time_limit_s
        config = dataclasses.replace(config, neighbourhood_max_size=len(problem.agents))
    else:
        deadline = started + config.neighbourhood_share * params.time_limit_s
    searched = _improve_by_neighbourhoods(problem, params, config, deadline, stop, report)
    stats.phases.append(f"neighbourhoods:{searched.solutions}")
    rest = params.time_limit_s - (time.perf_counter() - started)
    # The team model after the search alone only where it is no longer too large for the time left (its
    # ``cells``, counted by the caller).
    above = config.neighbourhoods_alone_above
    team_fits = not alone or cells is None or above is None or cells <= above * rest
    if alone and not team_fits and searched.steps == 0:
        # No neighbourhood model was built in time (at the size caps): no plan, like an unfinished build.
        return RawSolution("unknown", None, None, None, 0, BACKEND, parameters)
    if searched.solutions == 0 and team_fits:
        if rest <= 0 or (stop is not None and stop()):
            return RawSolution("unknown", None, None, None, 0, BACKEND, parameters)
        team = _solve_team(
            problem,
            dataclasses.replace(params, time_limit_s=rest),
            config,
            improving,
            stop,
            stats,
            AgentFacts(),
        )
        return dataclasses.replace(
            team, parameters={**team.parameters, "max_time_in_seconds": params.time_limit_s}
        )
    visited = visit_facts(problem, params) if config.visit_bounds else AgentFacts()
    team_weights = _team_weights(problem, params)
    visit_bound = visited.team_bound(len(problem.agents), params.M, team_weights=team_weights)
    trivial = float(len(problem.agents) * params.M + team_weights) if visit_bound is None else visit_bound
    """The bound when the team model gives none (its build did not finish): the visits' (P_j <= M for an
    agent they say nothing of), plus each team task's weight (weight * rho_t <= weight)."""
    # With no improvement (the search alone, steps searched), the start: everyone staying put, or a replan's
    # warm start, scored exactly like any plan.
    found = RawSolution(
        "feasible",
        searched.trajectories,
        searched.objective,
        trivial,
        max(searched.solutions, 1),
        BACKEND,
        parameters,
    )
    if rest <= 0 or (stop is not None and stop()) or not team_fits:
        return _proven_by_bound(found)
    facts = AgentFacts(hint=dict(enumerate(searched.trajectories)) if config.neighbourhood_hint else {})
    team = _solve_team(
        problem, dataclasses.replace(params, time_limit_s=rest), config, improving, stop, stats, facts
    )
    if team.trajectories is None or team.objective is None or team.objective < searched.objective:
        bound = trivial if team.bound is None else min(trivial, team.bound)
        return _proven_by_bound(
            dataclasses.replace(found, bound=bound, solutions=searched.solutions + team.solutions)
        )
    return dataclasses.replace(
        team,
        solutions=searched.solutions + team.solutions,
        parameters={**team.parameters, "max_time_in_seconds": params.time_limit_s},
    )


def _proven_by_bound(answer: RawSolution) -> RawSolution:
    """A feasible answer whose objective reaches its (valid) bound is optimal: nothing can score more."""
    bound, objective = answer.bound, answer.objective
    if answer.status == "feasible" and bound is not None and objective is not None and objective >= bound:
        return dataclasses.replace(answer, status="optimal")
    return answer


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


def _build_check(
    deadline: float, stop: StopCheck | None, late: type[BuildInterrupted] = BuildInterrupted
) -> Callable[[], None]:
    """A check for the build loops: raises ``late`` past ``deadline``, BuildInterrupted once ``stop()``.

    ``stop`` is polled at most every 50 ms (it may take a lock); the clock on every call.
    """
    polled = [0.0]

    def check() -> None:
        now = time.perf_counter()
        if now > deadline:
            raise late("time limit reached while building the model")
        if stop is not None and now - polled[0] >= 0.05:
            polled[0] = now
            if stop():
                raise BuildInterrupted("stop requested while building the model")

    return check


# -- the decoupled bound: every agent planned alone with free helpers --------------------------------------


Visit: TypeAlias = tuple[frozenset[int], int, int]
"""``(nodes, lo, hi)``: the agent stands on one of ``nodes`` at some time in ``[k + lo, k + hi]`` (k: the time
the formula is judged at)."""


def visits(
    problem: Problem, params: SolveParams, others: Mapping[str, int], f: Formula, positive: bool = True
) -> list[Visit]:
    """Visits that ``f`` (``positive``) or ``not f`` implies for an agent in every team plan, whatever the
    others do: the requirements behind :func:`visit_facts`. ``others`` counts, per capability, the OTHER
    agents that have it (:func:`_others_with`).

    A CAT implies its label's nodes only where collaboration can never make it hold (collaboration off, no
    aug part, more helpers asked for than the team has, or an al part with m <= 0); a negated CAT occurrence
    (``not <pi, ...>``) implies the nodes without pi's label, since it needs the label part false. ``and``
    collects both sides, ``F[a,b]`` widens its child's windows by [a, b], ``G[a,b]`` keeps them at a and at
    b, ``U[a,b]`` its right side's widened and its left side's at 0; ``or``, ``->`` and the other mixed
    cases imply nothing here (a sound under-approximation). An empty node set means the formula cannot
    hold. Absence (docs/design.md §9) is for :func:`visit_facts` to rule out: a CAT of an absent agent is
    false, so only a present agent's ``not <...>`` needs the complement.
    """

    def of(child: Formula, polarity: bool = True) -> list[Visit]:
        return visits(problem, params, others, child, polarity)

    match f:
        case Cat():
            every = frozenset(range(len(problem.nodes)))
            carriers = frozenset(problem.labels.get(f.label, ()))
            nodes = every - carriers if f.negated else carriers  # where the label part holds
            if not positive:
                return [(every - nodes, 0, 0)]
            if params.collaboration and f.aug is not None and not _collaboration_never(f, others):
                return []
            return [(nodes, 0, 0)]
        case TrueF():
            return [] if positive else [(frozenset(), 0, 0)]
        case FalseF():
            return [(frozenset(), 0, 0)] if positive else []
        case Not(child):
            return of(child, not positive)
        case And(left, right) if positive:
            return of(left) + of(right)
        case Or(left, right) if not positive:
            return of(left, False) + of(right, False)
        case Implies(left, right) if not positive:
            return of(left) + of(right, False)
        case Eventually(a, b, child) if positive:
            return [(nodes, a + lo, b + hi) for nodes, lo, hi in of(child)]
        case Always(a, b, child) if not positive:
            return [(nodes, a + lo, b + hi) for nodes, lo, hi in of(child, False)]
        case Always(a, b, child) | Eventually(a, b, child):
            # G positive or F negated: the child (negated for F) holds at every time in [a, b], so at a and b.
            inner = of(child, isinstance(f, Always))
            return [(nodes, t + lo, t + hi) for nodes, lo, hi in inner for t in dict.fromkeys((a, b))]
        case Until(a, b, left, right) if positive:
            right_visits = of(right)
            return of(left) + [(n, a + lo, b + hi) for n, lo, hi in right_visits]
    return []


def _others_with(problem: Problem, j: int) -> dict[str, int]:
    """Per capability of the team, how many agents other than j have it."""
    team = [agent.capabilities for agent in problem.agents]
    return {c: sum(c in caps for i, caps in enumerate(team) if i != j) for c in set().union(*team)}


def _collaboration_never(cat: Cat, others: Mapping[str, int]) -> bool:
    """Whether no team plan can make ``cat`` (with an aug part) hold through collaboration, ``others``
    counting per capability the other agents that have it: its aug part asks for more of them than there
    are, or its al part asks for fewer than m <= 0."""
    assert cat.aug is not None
    if cat.aug.count > 0 and others.get(cat.aug.capability, 0) < cat.aug.count:
        return True
    return cat.al is not None and cat.al.count <= 0


def visit_facts(problem: Problem, params: SolveParams) -> AgentFacts:
    """The decoupled bound without a solve: what the visits each task implies (:func:`visits`) prove.

    A visit of ``nodes`` in ``[lo, hi]`` needs at least ``d = min BFS distance`` from the agent's anchor to
    those nodes in moves (every move changes the distance by at most one), and is impossible when
    ``d > hi - first`` (``first``: the anchor's time) or no such node is reachable: the task then holds in no
    team plan. So floor_j = the largest such d bounds a satisfied agent's moves, and UB_j = M - floor_j its
    performance (an unsatisfied agent scores at most -M). Cheap (BFS only), so it serves every problem size,
    where :func:`relaxed_facts` serves only small ones. A replanned agent's executed prefix (docs/design.md
    §9) either makes a visit (then it needs nothing) or leaves it to the times from the anchor on. Agents
    absent at some time (joining late, departing) get no facts: an absent agent's CATs are false, so a
    ``not <...>`` of its task holds without any visit.
    """
    m = params.M
    unsat: set[int] = set()
    floors: dict[int, int] = {}
    bounds: dict[int, float] = {}
    for j, agent in enumerate(problem.agents):
        if agent.departs is not None or agent.joins > 0:
            continue  # absent at some time: its CATs are false there, so a `not <...>` holds with no visit
        first, node = agent.anchor
        dist = _distances(problem, node)
        floor = 0
        for nodes, lo, hi in visits(problem, params, _others_with(problem, j), agent.task):
            if any(agent.fixed(t) in nodes for t in range(lo, min(hi, first - 1) + 1)):
                continue  # made in the executed prefix
            reach = [dist[q] for q in nodes if q in dist]
            d = min(reach, default=None)
            if d is None or d > min(hi, problem.horizon) - first:
                unsat.add(j)
                break
            floor = max(floor, d)
        if j in unsat:
            bounds[j] = float(-m)
        elif floor > 0:
            floors[j] = floor
            bounds[j] = float(max(m - floor, -m))
    return AgentFacts(frozenset(unsat), floors, bounds)


def _merged(one: AgentFacts, other: AgentFacts) -> AgentFacts:
    """Both sets of facts at once: every unsatisfiable agent, the larger floor and the smaller bound of each
    agent; ``one``'s trajectories and hint."""
    floors = dict(one.motion_floor)
    for j, floor in other.motion_floor.items():
        floors[j] = max(floor, floors.get(j, 0))
    bounds = dict(one.upper_bounds)
    for j, bound in other.upper_bounds.items():
        bounds[j] = min(bound, bounds.get(j, bound))
    return dataclasses.replace(
        one, unsatisfiable=one.unsatisfiable | other.unsatisfiable, motion_floor=floors, upper_bounds=bounds
    )


def relaxed_facts(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    budget: float,
    stop: StopCheck | None = None,
) -> AgentFacts:
    """Plan every agent alone, each CAT's collaboration part free, until the clock time ``budget``.

    The relaxed optimum UB_j bounds agent j's performance in every team plan (see :class:`AgentFacts`), so:
    UB_j < M - T_p means no team plan satisfies j (a satisfied agent scores at least M - T_p); otherwise a
    satisfied j moves at least M - UB_j times. Agents with the same start, capabilities and task share one
    solve. An agent whose solve is cut short by the budget keeps the solver's proven bound, or no fact; the
    facts found when the budget is spent are kept. A ``stop`` raises :class:`BuildInterrupted`.

    The solves are independent, one CP-SAT worker each, so they run on as many threads as the call has
    workers (``params.num_workers``, at most the machine's cores; ``config.relaxed_threads``): CP-SAT
    solves without Python's lock, and on 2 cores the 6-agent worlds' six solves took 0.51-0.58x the time of
    one after the other, with the same bounds (2026-12-24, bench/README.md, "The relaxed solves on two
    threads").
    """
    check = _build_check(budget, stop, BudgetSpent)
    m, horizon = params.M, problem.horizon
    first_of: dict[Hashable, int] = {}
    """Each distinct solve's key and the first agent that asks for it."""
    keys: list[Hashable] = []
    others_of: list[dict[str, int]] = []
    for j, agent in enumerate(problem.agents):
        others = _others_with(problem, j)
        key: Hashable = (
            agent.start,
            agent.capabilities,
            agent.task,
            _presence(agent),
            tuple(sorted(others.items())),
        )
        first_of.setdefault(key, j)
        keys.append(key)
        others_of.append(others)
    threads = max(1, min(params.num_workers, os.cpu_count() or 1, len(first_of)))
    if not config.relaxed_threads:
        threads = 1
    waiting = [len(first_of)]
    lock = threading.Lock()

    def solve(key: Hashable) -> tuple[float | None, list[int] | None]:
        """One distinct solve, with an even share of the budget left among the solves not yet started (each
        thread takes its own share), never past the budget itself."""
        with lock:
            share = max(0.01, (budget - time.perf_counter()) * min(1.0, threads / max(1, waiting[0])))
            waiting[0] -= 1
        j = first_of[key]
        check()
        return _solve_relaxed(
            problem, j, others_of[j], params, config, min(share, config.relaxed_agent_s), check
        )

    solved: dict[Hashable, tuple[float | None, list[int] | None]] = {}
    if threads == 1:
        for key in first_of:
            try:
                solved[key] = solve(key)
            except BudgetSpent:
                break
    else:
        pool = ThreadPoolExecutor(threads, thread_name_prefix="catplan-relaxed")
        try:
            futures = {key: pool.submit(solve, key) for key in first_of}
            for key, future in futures.items():
                with contextlib.suppress(BudgetSpent):  # a stop (BuildInterrupted) propagates
                    solved[key] = future.result()
        finally:
            # After a stop the solves not yet started are dropped, as the loop above drops them on one thread;
            # the running ones end at their next check (or their own time limit, at most relaxed_agent_s).
            pool.shutdown(wait=True, cancel_futures=True)
    unsat: set[int] = set()
    floors: dict[int, int] = {}
    bounds: dict[int, float] = {}
    paths: dict[int, list[int]] = {}
    for j, key in enumerate(keys):
        upper, path = solved.get(key, (None, None))
        if upper is None:
            continue
        bounds[j] = upper
        if path is not None:
            paths[j] = path
        if upper < m - horizon:
            unsat.add(j)
        elif m - upper > 0:
            floors[j] = math.ceil(m - upper - 1e-9)
    log.debug("relaxed facts: %d unsatisfiable, floors %s (%d threads)", len(unsat), floors, threads)
    return AgentFacts(frozenset(unsat), floors, bounds, paths)


def _solve_relaxed(
    problem: Problem,
    j: int,
    others: Mapping[str, int],
    params: SolveParams,
    config: CpsatConfig,
    time_limit_s: float,
    check: Callable[[], None],
) -> tuple[float | None, list[int] | None]:
    """Agent j alone, helpers free: (UB_j, its trajectory), or (None, None) when nothing was proven.

    Alone means without the team tasks (UB_j bounds agent j's own performance P_j; the team tasks' part of
    the objective is bounded apart, :meth:`AgentFacts.team_bound`) and not required: a task that cannot
    hold is then found unsatisfiable (UB_j = -M, staying put) instead of leaving an infeasible model that
    proves nothing; the team model refutes it (docs/design.md §10.3)."""
    agent = dataclasses.replace(problem.agents[j], required=False)
    alone = dataclasses.replace(problem, agents=(agent,), team_tasks=())
    warm = {0: params.warm_start[j]} if j in params.warm_start else {}
    params = dataclasses.replace(params, warm_start=warm)
    single = dataclasses.replace(
        config, relaxed_bounds=False, symmetry="none", freeze_idle=False, all_satisfied_first=False
    )
    builder = _Builder(alone, params, single, check=check, relaxed=others)
    variables = builder.build()
    log.debug("relaxed model of agent %s built: %s", problem.agents[j].id, builder.stats())
    solver = cp_model.CpSolver()
    one = dataclasses.replace(params, num_workers=1)
    _apply(solver, {**_parameters(one, single), "max_time_in_seconds": time_limit_s})
    status = solver.solve(builder.model)
    if status == cp_model.OPTIMAL:
        return float(round(solver.objective_value)), variables.extract(solver)[0]
    if status == cp_model.FEASIBLE:
        return _bound(solver), variables.extract(solver)[0]
    return None, None


# -- good plans early: large-neighbourhood search over the agents -------------------------------------------


def _start_distances(problem: Problem) -> list[dict[int, int]]:
    """Each agent's BFS distances from its start (what the neighbourhoods are ranked by)."""
    return [_distances(problem, agent.start) for agent in problem.agents]


def _capabilities_helping(problem: Problem, params: SolveParams) -> list[set[str]]:
    """Per agent, the capabilities whose holders can make one of its CATs help its task: that of the aug part
    of a CAT occurring positively, and that of the al part of one occurring negatively (crowding it then
    helps). The al part of a positive CAT (the ground agents' ``{wheels,1}``) is read but can only hinder."""
    helping: list[set[str]] = [set() for _ in problem.agents]
    if params.collaboration:
        for j, agent in enumerate(problem.agents):
            for cat, positive in signed_cats(agent.task):
                part = cat.aug if positive else cat.al
                if part is not None:
                    helping[j].add(part.capability)
    return helping


def _helpers_by_distance(
    problem: Problem, params: SolveParams, reach: Sequence[Mapping[int, int]]
) -> list[list[int]]:
    """For each agent j, the other agents that have a capability j's task reads and can reach a node j can
    reach (``reach``: :func:`_start_distances`): the agents whose moves can change j's CATs. Those that can
    help come first (a capability of :func:`_capabilities_helping`: the carriers of a ground agent), then
    those that can only hinder (the other ground agents, which only crowd its carrier); nearest start first
    within each, ties by index. So a neighbourhood of two re-plans an agent with the nearest agent that can
    help it (docs/design.md §4.1)."""
    reads = _capabilities_read(problem, params)
    helping = _capabilities_helping(problem, params)
    helpers: list[list[int]] = []
    for j, dist in enumerate(reach):
        near: list[tuple[bool, int, int]] = []
        for i, other in enumerate(problem.agents):
            if i == j or not reads[j] & other.capabilities:
                continue
            common = reach[i].keys() & dist.keys()
            if common:
                hinders_only = not helping[j] & other.capabilities
                near.append((hinders_only, dist.get(other.start, 2 * problem.horizon), i))
        helpers.append([i for *_, i in sorted(near)])
    return helpers


def _team_helpers(problem: Problem, reach: Sequence[Mapping[int, int]]) -> list[list[int]]:
    """For each team task, the agents whose moves can change it, in the order a neighbourhood takes them.

    A ``count(c @ pi)`` atom counts the agents with capability c, nearest to a node carrying pi first (BFS
    from the start; any node for ``!pi``); an ``agent(a @ pi)`` atom reads agent a. The atoms' lists are
    interleaved (the first of each, then the second, ...), so that a neighbourhood of a few agents holds
    some of each kind a task counts. ``reach``: :func:`_start_distances`.
    """
    index = {agent.id: j for j, agent in enumerate(problem.agents)}
    result: list[list[int]] = []
    for task in problem.team_tasks:
        per_atom: list[list[int]] = []
        for atom in dict.fromkeys(team_atoms(task.task)):
            if isinstance(atom, AgentAt):
                per_atom.append([index[atom.agent]] if atom.agent in index else [])
                continue
            carriers = problem.labels.get(atom.label, frozenset())
            near: list[tuple[int, int]] = []
            for j, agent in enumerate(problem.agents):
                if atom.capability in agent.capabilities:
                    hits = [d for q, d in reach[j].items() if (q in carriers) != atom.negated]
                    near.append((min(hits, default=2 * problem.horizon + 1), j))
            per_atom.append([j for _, j in sorted(near)])
        order: list[int] = []
        for rank in itertools.zip_longest(*per_atom):
            for j in rank:
                if j is not None and j not in order:
                    order.append(j)
        result.append(order)
    return result


def _team_need(task: TeamTask) -> int:
    """How many agents a team task may need on the move at once: each ``count(c @ pi) >= m`` atom's m, each
    ``agent(a @ pi)`` atom's one (an ``at most`` count needs nobody: staying away satisfies it)."""
    need = 0
    for atom in dict.fromkeys(team_atoms(task.task)):
        if isinstance(atom, AgentAt):
            need += 1
        elif not atom.at_most:
            need += max(0, atom.count)
    return need


def _neighbourhoods(
    problem: Problem,
    helpers: Sequence[Sequence[int]],
    satisfied: Sequence[bool],
    size: int,
    team_helpers: Sequence[Sequence[int]] = (),
    team_satisfied: Sequence[bool] = (),
    rotation: int = 0,
) -> list[tuple[int, ...]]:
    """The neighbourhoods of one pass: for each unsatisfied team task, its first agents (see
    :func:`_team_helpers`), ``size`` of them or as many as its counts ask for (:func:`_team_need`) if more;
    then each unsatisfied agent with ``size - 1`` of its helpers, then each satisfied one with its nearest
    (its moves may shrink), duplicates dropped.

    ``rotation``: how many passes at this size came before. An agent still unsatisfied after them takes the
    helpers after those it was given then (wrapping around its list): re-planned again with the same nearest
    helper, it mostly found nothing, that helper being busy with others (docs/design.md §4.1)."""
    groups = [
        tuple(sorted(team_helpers[t][: max(size, _team_need(problem.team_tasks[t]))]))
        for t, held in enumerate(team_satisfied)
        if not held and team_helpers[t]
    ]
    first = rotation * (size - 1)  # where this pass's window of helpers starts
    for j, near in enumerate(helpers):
        if not satisfied[j]:
            chosen = [near[(first + i) % len(near)] for i in range(min(size - 1, len(near)))]
            groups.append(tuple(sorted({j, *chosen})))
    groups += [tuple(sorted({j, *helpers[j][: size - 1]})) for j, held in enumerate(satisfied) if held]
    return list(dict.fromkeys(groups))


@dataclass
class _Incumbent:
    """The best group trajectory of the neighbourhood search, its exact objective and satisfied tasks."""

    trajectories: list[list[int]]
    objective: int
    satisfied: list[bool]
    solutions: int = 0
    """Improvements found (0: still the start)."""
    steps: int = 0
    """Neighbourhood models built and searched (0: none was built in time)."""
    team_satisfied: list[bool] = field(default_factory=list)
    """Each team task's satisfaction, in ``problem.team_tasks`` order."""


@dataclass
class _Step:
    """One neighbourhood's model, built from the incumbent ``base``, and the solver that searches it."""

    group: tuple[int, ...]
    builder: _Builder
    variables: _Variables
    base: _Incumbent
    solver: cp_model.CpSolver = field(default_factory=cp_model.CpSolver)


@dataclass
class _StepAnswer:
    """What a neighbourhood's search found: the whole team's trajectories (the step's agents re-planned, the
    others as in the step's base) and their exact score."""

    trajectories: list[list[int]]
    objective: int
    satisfied: list[bool]
    team_satisfied: list[bool]


def _improve_by_neighbourhoods(
    problem: Problem,
    params: SolveParams,
    config: CpsatConfig,
    deadline: float,
    stop: StopCheck | None,
    report: Callable[[_Incumbent], None],
    start: Sequence[Sequence[int]] | None = None,
) -> _Incumbent:
    """Large-neighbourhood search from ``start`` (by default everyone staying put; a replan: its warm start),
    until ``deadline``, ``stop`` or a pass at the largest neighbourhood size that improves nothing
    (docs/design.md §4.1).

    Each step re-plans a few agents (an unsatisfied agent and its nearest helpers, :func:`_neighbourhoods`)
    with every other agent's trajectory fixed (:class:`_Builder` ``fixed``): the model then holds only the
    free agents' positions, while every task that their moves can change stays in the objective, so the
    step's optimum is the team objective with the others fixed. The incumbent is hinted, so a step never
    returns worse; a better one replaces it and is reported at once. Sizes grow from
    ``config.neighbourhood_size`` to ``config.neighbourhood_max_size`` when a pass finds nothing.

    Pipelined (``config.neighbourhood_pipeline`` with two threads or more): step i + 1's model is built while
    step i searches on one worker. It is built from the incumbent before step i's answer, so its answer,
    which re-plans only its own agents, is put into the current incumbent and scored by the evaluator there
    (another step may have moved the agents it counted on). Either way the steps taken are a function of
    the problem and the parameters alone, as long as no search reaches its wall-clock cap
    (``config.neighbourhood_solve_s``) before its deterministic one; how many of them fit before the
    deadline is the machine's.
    """
    n = len(problem.agents)
    first = _problem_start(problem, params) if start is None else [list(path) for path in start]
    check = _build_check(deadline, stop)
    objective, satisfied, team_satisfied = _scores(problem, params, first)
    best = _Incumbent(first, objective, satisfied, team_satisfied=team_satisfied)
    reach = _start_distances(problem)
    helpers = _helpers_by_distance(problem, params, reach)
    team_helpers = _team_helpers(problem, reach)
    step_config = dataclasses.replace(config, all_satisfied_first=False, freeze_idle=False, hint=True)
    pipelined = config.neighbourhood_pipeline and params.num_workers >= 2
    one_worker = pipelined or params.num_workers == 1
    # No presolve: on these small models it took the whole step before the hint was even tried.
    parameters: dict[str, ParamValue] = {
        **_parameters(dataclasses.replace(params, num_workers=1) if pipelined else params, step_config),
        **(config.neighbourhood_step_parameters if one_worker else {}),
        "cp_model_presolve": False,
        "max_deterministic_time": config.neighbourhood_solve_det,
    }

    def build(group: tuple[int, ...]) -> _Step | None:
        """The group's model from the incumbent ``best``; None once the deadline or a stop interrupts it."""
        if time.perf_counter() >= deadline or (stop is not None and stop()):
            return None
        fixed = {i: best.trajectories[i] for i in range(n) if i not in group}
        hint = {j: best.trajectories[j] for j in group}
        try:
            builder = _Builder(
                problem, params, step_config, facts=AgentFacts(hint=hint), check=check, fixed=fixed
            )
            variables = builder.build()
        except BuildInterrupted:
            return None
        return _Step(group, builder, variables, best)

    def search(step: _Step) -> _StepAnswer | None:
        """Search the step's model (in the pipeline's thread when pipelined): its answer if it beats its
        base, else None."""
        solver = step.solver
        limit = min(config.neighbourhood_solve_s, deadline - time.perf_counter())
        _apply(solver, {**parameters, "max_time_in_seconds": max(0.01, limit)})
        with StopWatcher(stop, solver.stop_search):
            status = solver.solve(step.builder.model)
        found = status in (cp_model.OPTIMAL, cp_model.FEASIBLE)
        log.debug(
            "neighbourhood %s: %s, %s in %.3f s, objective %s (base %d)",
            step.group,
            step.builder.stats(),
            solver.status_name(status),
            solver.wall_time,
            round(solver.objective_value) if found else None,
            step.base.objective,
        )
        if not found:
            return None
        trajectories = step.variables.extract(solver)
        if status != cp_model.OPTIMAL and config.polarity:
            # Unproven, the solver's task literals may be below the truth (as its objective may): the
            # evaluator's verdict, so that the next pass does not re-plan tasks that already hold.
            objective, satisfied, team_satisfied = _scores(problem, params, trajectories)
        else:
            objective = round(solver.objective_value)
            satisfied = [_value(solver, sat) for sat in step.builder.sat]
            team_satisfied = [_value(solver, sat) for sat in step.builder.team_sat]
        if objective <= step.base.objective:
            return None
        return _StepAnswer(trajectories, objective, satisfied, team_satisfied)

    def take(step: _Step, answer: _StepAnswer | None) -> bool:
        """Count the step and keep its answer if it beats the incumbent; whether it did."""
        nonlocal best
        best.steps += 1
        if answer is None:
            return False
        if step.base is not best:
            # Built from an older incumbent: its agents' new paths in the current one, scored there.
            trajectories = [list(path) for path in best.trajectories]
            for j in step.group:
                trajectories[j] = answer.trajectories[j]
            answer = _StepAnswer(trajectories, *_scores(problem, params, trajectories))
        if answer.objective <= best.objective:
            return False
        best = _Incumbent(
            answer.trajectories,
            answer.objective,
            answer.satisfied,
            best.solutions + 1,
            best.steps,
            answer.team_satisfied,
        )
        report(best)
        return True

    size = min(config.neighbourhood_size, n)
    with contextlib.ExitStack() as cleanup:
        pool = None
        if pipelined:
            pool = cleanup.enter_context(ThreadPoolExecutor(max_workers=1, thread_name_prefix="catplan-step"))
        running: tuple[_Step, Future[_StepAnswer | None]] | None = None

        def settle() -> bool:
            """Wait for the running step's search and take its answer; whether it improved the incumbent."""
            nonlocal running
            if running is None:
                return False
            step, future = running
            running = None
            return take(step, future.result())

        def abandon() -> None:
            # Should the build of the next model fail, the running search is told to stop before the pool
            # waits for it (the pool's exit runs after this callback).
            if running is not None:
                running[0].solver.stop_search()

        cleanup.callback(abandon)
        rotation = 0  # passes taken at the current size (see _neighbourhoods)
        while size <= min(config.neighbourhood_max_size, n):
            improved = False
            for group in _neighbourhoods(
                problem, helpers, best.satisfied, size, team_helpers, best.team_satisfied, rotation
            ):
                step = build(group)
                if pool is None:
                    if step is None:
                        return best
                    improved |= take(step, search(step))
                    continue
                improved |= settle()
                if step is None:
                    return best
                running = (step, pool.submit(search, step))
            improved |= settle()
            rotation += 1
            if not improved:
                size, rotation = size + 1, 0
    return best


@dataclass
class _Run:
    """One CP-SAT solve: its status, the solver holding the response, and whether the user stopped it."""

    status: Any
    solver: cp_model.CpSolver
    user_stopped: bool

    @property
    def has_solution(self) -> bool:
        return bool(self.status in (cp_model.OPTIMAL, cp_model.FEASIBLE))


def _solve(
    phase: str,
    model: cp_model.CpModel,
    parameters: Mapping[str, ParamValue],
    deadline: float,
    reporter: _ProgressReporter,
    stop: StopCheck | None,
    give_up: float | None,
    stats: SearchStats,
) -> _Run:
    """Solve ``model`` until ``deadline``, ``stop``, or (``give_up``) a time with no solution found yet."""
    solver = cp_model.CpSolver()
    _apply(solver, {**parameters, "max_time_in_seconds": max(0.01, deadline - time.perf_counter())})
    found_before = reporter.solutions
    user_stopped = False

    def should_stop() -> bool:
        nonlocal user_stopped
        if stop is not None and stop():
            user_stopped = True
            return True
        return give_up is not None and reporter.solutions == found_before and time.perf_counter() > give_up

    with StopWatcher(should_stop if (stop is not None or give_up is not None) else None, solver.stop_search):
        status = solver.solve(model, reporter)
    stats.phases.append(f"{phase}:{solver.status_name(status)}")
    stats.wall_s += solver.wall_time
    stats.deterministic_s += solver.deterministic_time
    stats.conflicts += solver.num_conflicts
    stats.branches += solver.num_branches
    log.debug(
        "cpsat %s phase: %s in %.3f s wall, %.3f deterministic, %d conflicts",
        phase,
        solver.status_name(status),
        solver.wall_time,
        solver.deterministic_time,
        solver.num_conflicts,
    )
    if status == cp_model.MODEL_INVALID:
        raise SolveError(f"internal error: invalid CP-SAT model: {model.validate()}")
    return _Run(status, solver, user_stopped)


def _conflict(
    builder: _Builder,
    solver: cp_model.CpSolver,
    parameters: Mapping[str, ParamValue],
    deadline: float,
    stop: StopCheck | None,
) -> list[str]:
    """A set of required task ids that cannot hold together, none removable (docs/design.md §10.3).

    Starts from CP-SAT's ``SufficientAssumptionsForInfeasibility`` (all required tasks if it gives none),
    then drops each id in turn and keeps it out when the rest is still infeasible. Without any required task
    the model is feasible (everyone may stay put), so one id left is a conflict on its own. When the time runs
    out the set found so far is returned: still proven conflicting, perhaps not minimal.
    """
    by_index = {lit.index: task_id for task_id, lit in builder.assumed}
    core = [by_index[i] for i in solver.sufficient_assumptions_for_infeasibility() if i in by_index]
    lits = dict(builder.assumed)
    core = core or list(lits)
    i = 0
    while i < len(core) and len(core) > 1:
        trial = core[:i] + core[i + 1 :]
        model = builder.model.clone()
        model.clear_assumptions()
        model.add_assumptions([lits[task_id] for task_id in trial])
        check = cp_model.CpSolver()
        left = deadline - time.perf_counter()
        if left <= 0 or (stop is not None and stop()):
            return core  # infeasible as it stands; not shown minimal in time
        _apply(check, {**parameters, "max_time_in_seconds": left, "stop_after_first_solution": True})
        status = check.solve(model)
        if status == cp_model.INFEASIBLE:
            core = trial
        else:
            i += 1  # feasible without it (or not proven otherwise in time): it stays in the conflict
    log.debug("required tasks in conflict: %s", core)
    return core


def _stay_put(
    builder: _Builder, reporter: _ProgressReporter, parameters: dict[str, ParamValue]
) -> RawSolution:
    """No solve produced a solution (stopped or out of time early): every agent staying put, scored by the
    evaluator, unless it breaks a required task (then no plan)."""
    trajectories = [agent.stay_path(builder.horizon) for agent in builder.problem.agents]
    scored = _evaluation(builder.problem, builder.params, trajectories)
    if scored.unmet_required:
        return RawSolution("unknown", None, None, None, reporter.solutions, BACKEND, parameters)
    return RawSolution(
        "feasible", trajectories, scored.objective, None, reporter.solutions + 1, BACKEND, parameters
    )


def _bound(solver: cp_model.CpSolver) -> float | None:
    bound = float(solver.best_objective_bound)
    return bound if abs(bound) < 1e30 else None


def _parameters(params: SolveParams, config: CpsatConfig) -> dict[str, ParamValue]:
    """The CP-SAT parameters of a solve: time limit, workers and seed from ``params``, then the config's."""
    chosen: dict[str, ParamValue] = {
        "max_time_in_seconds": params.time_limit_s,
        "num_workers": params.num_workers,
        "random_seed": params.random_seed,
    }
    subsolvers = config.portfolio.get(params.num_workers)
    if subsolvers:
        chosen["subsolvers"] = subsolvers
    chosen.update(config.solver_parameters)
    return chosen


def _apply(solver: cp_model.CpSolver, parameters: Mapping[str, ParamValue]) -> None:
    for name, value in parameters.items():
        if name in REPEATED_PARAMETERS:
            values = [part.strip() for part in str(value).split(",") if part.strip()]
            text = " ".join(f'{name}: "{part}"' for part in values)
        else:
            # The text format takes every field kind alike, enums by name ("search_branching: FIXED_SEARCH").
            text = f"{name}: {str(value).lower() if isinstance(value, bool) else value}"
        if not solver.parameters.merge_text_format(text):
            raise SolveError(f"invalid CP-SAT parameter {name} = {value!r}")


# -- the model ---------------------------------------------------------------------------------------------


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
        self.model = cp_model.CpModel()
        self.new_bool = _bool_maker(self.model)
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
        model = self.model.clone()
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
        self.model.add_bool_or(keep)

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
                lambda g: self.model.add_bool_or([_neg(lit) for lit in rest] + [g]),
            )

        def down_or(g: Lit) -> None:
            for lit in rest:
                self.model.add_implication(lit, g)

        return self.reified(key, need, lambda g: self.model.add_bool_or([*rest, _neg(g)]), down_or)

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
        add_or = self.model.add_bool_or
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
        add_or = self.model.add_bool_or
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
            self.model.add_bool_or([*inside, _neg(g)])
            if 8 * len(inside) < len(outside):
                # Few carriers (a Goal among hundreds of nodes): L <=> OR(carriers) from that side alone;
                # exactly-one then decides the others, and hundreds of implications per time are saved.
                return
            self.model.add_bool_and([_neg(lit) for lit in outside]).only_enforce_if(g)
            self.model.add_bool_or([*outside, g])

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
        add_or = self.model.add_bool_or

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
        sure, free = self._holders_at(capability, k)
        m -= sure.get(q, 0)
        if m <= 0:
            return True, ()
        pairs = free.get(q, ())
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

    def _holders_at(self, capability: str, k: int) -> _Holders:
        """The agents with ``capability`` that may be at each node at time k (:data:`_Holders`)."""
        here = self._helpers_at.get((capability, k))
        if here is None:
            sure: dict[int, int] = {}
            free: dict[int, list[tuple[int, Lit]]] = {}
            for i, other in enumerate(self.problem.agents):
                if capability in other.capabilities:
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


# -- anytime reporting ---------------------------------------------------------------------------------------


class _ProgressReporter(cp_model.CpSolverSolutionCallback):
    """Reports each new incumbent to ``on_progress`` through a :class:`ProgressThrottle`: the first at once,
    then at most one per ``PROGRESS_INTERVAL_S``, and :meth:`flush` sends the last one held back."""

    def __init__(self, on_progress: ProgressCallback | None, started: float) -> None:
        super().__init__()
        self._throttle = ProgressThrottle(on_progress) if on_progress is not None else None
        self._started = started
        self._lock = threading.Lock()
        self.solutions = 0

    def on_solution_callback(self) -> None:
        objective = round(self.objective_value)
        bound = float(self.best_objective_bound)
        elapsed = time.perf_counter() - self._started
        with self._lock:  # counted and relayed in one step, so that the reports keep their order
            self.solutions += 1
            if self._throttle is not None:
                progress = Progress(objective, bound, gap_of(objective, bound), elapsed, self.solutions)
                self._throttle(progress)

    def flush(self) -> None:
        """Report the last incumbent if throttling held it back, so the stream ends on the final one."""
        if self._throttle is not None:
            self._throttle.flush()
