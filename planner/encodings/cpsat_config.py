"""The ``cpsat`` encoding's choices and the records its parts share (docs/design.md §4.1).

:class:`CpsatConfig` holds every model and search choice, each with the measurement that set its default;
:class:`AgentFacts` what the decoupled bound proves about each agent; :class:`SearchStats` what the solves
of one call cost. They live apart from :mod:`planner.encodings.cpsat` so that the model builder, the bounds
and the neighbourhood search can read them without importing the solve flow that calls them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, TypeAlias, get_args, get_origin, get_type_hints

from planner.encodings.base import BuildInterrupted as BuildInterrupted  # where the encodings import it

Lit: TypeAlias = Any
"""A CP-SAT literal (a Boolean variable or its negation) or a Python ``bool`` for a folded constant."""

ParamValue: TypeAlias = str | int | float | bool

REPEATED_PARAMETERS = frozenset({"subsolvers", "extra_subsolvers", "ignore_subsolvers", "filter_subsolvers"})
"""CP-SAT's repeated string parameters: given as one comma-separated string (a plan's ``parameters`` holds
scalars only), set one value at a time."""

BACKEND = "CP-SAT"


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
    parallel_groups: bool = False
    """Solve those groups on as many threads as the call has workers (at most the cores and the groups), each
    with the workers left to its thread; off: one after the other, each with all the workers. Off: on 2
    cores, 6-agent groups on one worker each bounded far worse than one after the other on two (18-agent
    sites worlds, gaps 5.8% and 31.8% against 0.2% and 1.7%; bench/README.md). The call's workers are its
    thread budget, so the groups cannot have both."""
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
    (:func:`team_config`); team tasks that are not required keep it. None: never. Past
    ``team_model_square_from`` cells the rate falls with the size (:func:`team_model_too_large`)."""
    team_model_square_from: float | None = 170_000.0
    """Position cells past which the limit the team model needs grows with the square of its cells: past it,
    ``neighbourhoods_alone_above`` and ``polish_above`` are multiplied by ``team_model_square_from / cells``
    (:func:`team_model_too_large`). So 20 agents on 30x30 with T = 30 (216k cells) keep the team model from 46
    s on, 30 agents (322k) from 102 s, 50 agents (533-548k) from 279-295 s (the rate alone: 37, 54 and 89-92
    s). Why: at one rate of cells a second, a bigger team's model did worse against the search alone. Measured
    side by side (2026-12-24, ``bench/team_scale.py --encodings default search-alone`` and ``team-model
    search-alone``; bench/README.md, "The team model's size, not only its rate"): at about 3.6k cells a second
    the team model was better on 20 agents (60 s, 2 seeds of 3) and worse on 50 (150 s, both seeds); on 30
    agents even in 60 s and better in 120 s; on 50 agents worse in 120 s, and in 240 s (no polish then) 19
    tasks against 48 on one seed, even (1574 against 1566) on the other; in 300 s, where the rule gives the
    team model with the polish, one seed each way (1497 against 1577, 1745 against 1570). The value lies
    between what those runs allow (144k to about 200k). The longer polish band that follows (2500 cells a
    second scaled alike: 20 agents polished up to 110 s instead of 86, 30 up to 244 s instead of 129) was
    measured after, against the rate alone: 20 agents in 90 s 521, 754, 646 against 413, 754, 640; 30 agents
    in 180 s 942, 1065 against 929, 1068 (``--encodings default rate-alone``, bench/README.md). Above 0 (0
    would send every problem past ``relaxed_max_cells`` without required tasks to the search alone). None:
    the rates as they are at every size."""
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
    Past ``team_model_square_from`` cells it falls with the size as the other rate does. None: never."""
    polish_unclicked: bool = True
    """Below ``polish_above`` (problems past ``relaxed_max_cells`` cells only): the team model's search still
    has the whole limit, but if from ``1 - polish_share`` of it on its incumbent satisfies fewer than half of
    the tasks that can hold, with CP-SAT's bound at least M above it (:func:`not_clicked`), the search is cut
    there and :func:`_polish` takes the rest. Why: the team model's incumbent jumps from the stay-put region
    to most tasks satisfied at one moment, or not at all in the limit; on 10 agents (20x20, T = 30, seed 0;
    2300 cells a second at 30 s, so no polish) 30 s of team model ended at -481 (1 of 10 tasks) where 20 s
    with the polish reached 58 (7). Measured side by side on five seeds, on the code kept: 45 of 50 tasks
    against 42, the worst plan 89 against -223, but lower on 4 seeds (by 1 to 91) for one 406 higher
    (bench/README.md, "The polish where the team model has not clicked")."""
    polish_share: float = 0.25
    """The share of the limit the polish takes from the team model's search (0 to 1; at 1 the team model is
    built but not searched)."""
    neighbourhood_size: int = 2
    """Agents a neighbourhood step re-plans at first (an unsatisfied agent and its nearest helper)."""
    neighbourhood_max_size: int = 3
    """The largest step: the size grows by one, up to this, after a pass that improves nothing. Measured side
    by side (2026-12-24, ``bench/team_scale.py --encodings default max-size-5 size-3``, bench/README.md): up
    to 5 gave the same objectives on 30 agents in 30 s and was within the runs' noise on 20 and 50; starting
    at 3 was worse on 30 agents (25-27 of 30 tasks against 27-28) and 50 (31-39 of 50 against 41-43)."""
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

    def __post_init__(self) -> None:
        """Reject a value outside its field's range with a ValueError naming the field and the range: a
        setting written in code (a benchmark's, a test's) would otherwise fail far from where it was written,
        or not at all (``team_model_square_from = 0`` would send every problem too big for the relaxed bounds
        and without required tasks to the search alone)."""
        for name in _FLAGS:
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise ValueError(f"CpsatConfig.{name} must be True or False, not {value!r}")
        for name, allowed in _CHOICES.items():
            value = getattr(self, name)
            if not isinstance(value, str) or value not in allowed:
                raise ValueError(f"CpsatConfig.{name} must be one of {sorted(allowed)}, not {value!r}")
        for name, (low, high, flags) in _RANGES.items():
            value = getattr(self, name)
            if value is None and "optional" in flags:
                continue
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or ("integer" in flags and not isinstance(value, int))
                or math.isnan(value)
                or not low <= value <= high
                or ("above" in flags and value == low)
            ):
                wanted = "an integer" if "integer" in flags else "a number"
                if high < math.inf:
                    wanted += f" from {low} to {high}"
                else:
                    wanted += f" above {low}" if "above" in flags else f" of at least {low}"
                wanted += " or None" if "optional" in flags else ""
                raise ValueError(f"CpsatConfig.{name} must be {wanted}, not {value!r}")
        if self.neighbourhood_size > self.neighbourhood_max_size:
            # The search would take no step at all (its sizes run from the first up to the largest).
            raise ValueError(
                f"CpsatConfig.neighbourhood_size ({self.neighbourhood_size}) must not exceed "
                f"neighbourhood_max_size ({self.neighbourhood_max_size})"
            )
        portfolio = self.portfolio
        if not isinstance(portfolio, Mapping) or any(
            isinstance(n, bool) or not isinstance(n, int) or n < 1 or not isinstance(v, str) or not v
            for n, v in portfolio.items()
        ):
            raise ValueError(
                "CpsatConfig.portfolio must map worker counts (1 or more) to CP-SAT subsolver names "
                f"(comma-separated), not {portfolio!r}"
            )


_HINTS = get_type_hints(CpsatConfig)
_FLAGS: tuple[str, ...] = tuple(name for name, hint in _HINTS.items() if hint is bool)
"""The True/False fields of :class:`CpsatConfig`, read from its annotations."""
_CHOICES: dict[str, frozenset[str]] = {
    name: frozenset(get_args(hint)) for name, hint in _HINTS.items() if get_origin(hint) is Literal
}
"""The fields of :class:`CpsatConfig` that take one of a few names: their ``Literal`` types' values."""

_RANGES: dict[str, tuple[float, float, frozenset[str]]] = {
    "relaxed_max_cells": (0, math.inf, frozenset({"integer"})),
    "quick_solve_s": (0, math.inf, frozenset()),
    "relaxed_first_min_agents": (1, math.inf, frozenset({"integer", "optional"})),
    "relaxed_share": (0, 1, frozenset()),
    "relaxed_agent_s": (0, math.inf, frozenset({"above"})),
    "all_satisfied_share": (0, 1, frozenset()),
    "neighbourhood_min_agents": (1, math.inf, frozenset({"integer"})),
    "neighbourhoods_alone_above": (0, math.inf, frozenset({"optional"})),
    "team_model_square_from": (0, math.inf, frozenset({"optional", "above"})),
    "neighbourhood_share": (0, 1, frozenset()),
    "polish_above": (0, math.inf, frozenset({"optional"})),
    "polish_share": (0, 1, frozenset()),
    "neighbourhood_size": (1, math.inf, frozenset({"integer"})),
    "neighbourhood_max_size": (1, math.inf, frozenset({"integer"})),
    "neighbourhood_solve_s": (0, math.inf, frozenset({"above"})),
    "neighbourhood_solve_det": (0, math.inf, frozenset({"above"})),
    "presolve_max_variables": (0, math.inf, frozenset({"integer", "optional"})),
}
"""The numeric fields of :class:`CpsatConfig`: (lowest, highest, flags), checked by its ``__post_init__``.
Flags: ``integer`` (a whole number), ``optional`` (None allowed), ``above`` (the lowest value itself is not
allowed)."""


DEFAULT_CONFIG = CpsatConfig()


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
