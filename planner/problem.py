"""The planning problem (docs/design.md §2): Pydantic schemas at the boundary, a validated value behind.

:class:`ProblemSpec` is the JSON a client sends, checked for shape by Pydantic. :func:`load_problem` turns it
into a :class:`Problem` (node indices, successor lists, label sets, parsed tasks, the planning horizon),
collecting *every* semantic error with its field path before raising one :class:`ProblemError`. Nothing that
fails here ever reaches a solver. Legal-but-suspicious input (a label no node carries, a capability no agent
has) becomes a warning on the problem instead.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from planner.errors import FormulaSyntaxError, Issue, ProblemError
from planner.formula import Formula, cats, depth, horizon, size
from planner.formula_json import formula_from_json
from planner.syntax import parse

Encoding = Literal["cpsat", "paper"]


class GridSpec(BaseModel):
    """A ``rows`` x ``cols`` grid; node ids are ``"row,col"`` (0-based); moves go to the 4 neighbours."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    rows: int = Field(ge=1, description="Number of rows.")
    cols: int = Field(ge=1, description="Number of columns.")


class GraphSpec(BaseModel):
    """An explicit graph: string node ids and directed edges (self-transitions are always present)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    nodes: list[str] = Field(min_length=1, description="Node ids, unique.")
    edges: list[tuple[str, str]] = Field(default_factory=list, description="Directed edges [from, to].")
    undirected: bool = Field(default=False, description="If true every edge also gets its reverse.")


class EnvironmentSpec(BaseModel):
    """The environment: exactly one of ``grid`` or ``graph``, and the labels its nodes carry."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    grid: GridSpec | None = Field(default=None, description="A rows x cols grid (give this or graph).")
    graph: GraphSpec | None = Field(default=None, description="An explicit graph (give this or grid).")
    labels: dict[str, list[str]] = Field(
        default_factory=dict,
        description="Label name to the node ids that carry it; a node may carry several.",
    )

    @model_validator(mode="after")
    def _one_shape(self) -> EnvironmentSpec:
        if (self.grid is None) == (self.graph is None):
            raise ValueError("give exactly one of 'grid' or 'graph'")
        return self


class AgentSpec(BaseModel):
    """One agent: its id, capabilities, start node and task (formula text or JSON tree)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    id: str = Field(min_length=1, max_length=128, description="Unique agent id.")
    capabilities: list[str] = Field(default_factory=list, description="Capability names, e.g. 'carry'.")
    start: str = Field(description="Start node id.")
    task: str | dict[str, Any] = Field(
        description="CAT-MTL task: formula text (docs/design.md §3.1) or JSON tree."
    )


class Options(BaseModel):
    """Solve options carried by a problem; every field has a default."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    M: int = Field(default=50, ge=1, description="Weight of satisfaction; must exceed the planning horizon.")
    collaboration: bool = Field(default=True, description="If false, every CAT is judged by its label alone.")
    time_limit_s: float = Field(default=30.0, gt=0, le=86_400, description="Solver time limit in seconds.")
    encoding: Encoding = Field(default="cpsat", description="'cpsat' (fast) or 'paper' (the paper's MIP).")
    random_seed: int = Field(default=0, ge=0, le=2**31 - 1, description="Solver random seed.")
    num_workers: int | None = Field(
        default=None, ge=1, le=64, description="Solver threads; default chosen for the machine."
    )


class ProblemSpec(BaseModel):
    """A planning problem as clients send it (docs/design.md §2)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    environment: EnvironmentSpec = Field(description="The labelled grid or graph the agents move on.")
    agents: list[AgentSpec] = Field(description="The team; at least one agent, ids unique.")
    options: Options = Field(default_factory=Options, description="Solve options; every field has a default.")


@dataclass(frozen=True)
class Limits:
    """Size caps that keep a single problem from exhausting the machine (all configurable)."""

    max_nodes: int = 10_000
    max_edges: int = 200_000
    max_agents: int = 64
    max_horizon: int = 500
    max_formula_chars: int = 10_000
    max_formula_size: int = 2_000
    max_formula_depth: int = 100
    max_cells: int = 5_000_000
    """Cap on agents x nodes x (horizon + 1), the size of the position table a solver builds."""


DEFAULT_LIMITS = Limits()


@dataclass(frozen=True)
class Agent:
    """A validated agent: capabilities as a set, start as a node index, task parsed."""

    id: str
    capabilities: frozenset[str]
    start: int
    task: Formula


@dataclass(frozen=True)
class Problem:
    """A validated problem. Nodes are referred to by index into ``nodes`` everywhere inside the planner."""

    nodes: tuple[str, ...]
    successors: tuple[tuple[int, ...], ...]
    """successors[q]: the nodes reachable from q in one step, q itself first (self-transition)."""
    labels: Mapping[str, frozenset[int]]
    agents: tuple[Agent, ...]
    options: Options
    horizon: int
    """The planning horizon T_p: the largest task horizon; trajectories have T_p + 1 nodes."""
    grid: tuple[int, int] | None = None
    warnings: tuple[Issue, ...] = ()
    index: Mapping[str, int] = field(default_factory=dict)

    def carries(self, node: int, label: str) -> bool:
        """Whether ``node`` carries ``label`` (a label nobody declared is carried by no node)."""
        return node in self.labels.get(label, frozenset())

    def with_options(self, **changes: Any) -> Problem:
        """The same problem with some options replaced (validated again, e.g. M against the horizon)."""
        options = Options.model_validate({**self.options.model_dump(), **changes})
        if options.M <= self.horizon:
            raise ProblemError([Issue("options.M", _m_message(options.M, self.horizon))])
        return Problem(
            nodes=self.nodes,
            successors=self.successors,
            labels=self.labels,
            agents=self.agents,
            options=options,
            horizon=self.horizon,
            grid=self.grid,
            warnings=self.warnings,
            index=self.index,
        )


def _m_message(m: int, horizon_value: int) -> str:
    return (
        f"M = {m} must be larger than the planning horizon T_p = {horizon_value} "
        "(M must exceed any possible motion cost)"
    )


def _loc(parts: Iterable[int | str]) -> str:
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(root)"


def issues_from_validation_error(exc: ValidationError, prefix: str = "") -> list[Issue]:
    """Pydantic's errors as Issues with dotted field paths such as ``agents[0].start``."""
    found = []
    for err in exc.errors(include_url=False):
        loc = [p for p in err["loc"] if not (isinstance(p, str) and p in {"str", "dict[str,any]"})]
        path = _loc(loc)
        if prefix:
            path = (
                prefix
                if path == "(root)"
                else f"{prefix}.{path}"
                if not path.startswith("[")
                else prefix + path
            )
        found.append(Issue(path, err["msg"]))
    return found


def load_problem(data: ProblemSpec | Mapping[str, Any], limits: Limits = DEFAULT_LIMITS) -> Problem:
    """Validate a problem (a dict from JSON, or a :class:`ProblemSpec`) and compile it.

    Raises :class:`ProblemError` listing every error found, each with its field path.
    """
    if isinstance(data, ProblemSpec):
        spec = data
    else:
        try:
            spec = ProblemSpec.model_validate(data)
        except ValidationError as exc:
            raise ProblemError(issues_from_validation_error(exc)) from exc
    return _Compiler(spec, limits).compile()


class _Compiler:
    """Checks one ProblemSpec field by field, recording every issue, then builds the Problem."""

    def __init__(self, spec: ProblemSpec, limits: Limits) -> None:
        self.spec = spec
        self.limits = limits
        self.errors: list[Issue] = []
        self.warnings: list[Issue] = []

    def error(self, path: str, message: str, position: int | None = None, snippet: str | None = None) -> None:
        self.errors.append(Issue(path, message, position, snippet))

    def compile(self) -> Problem:
        nodes, successors, grid = self._environment()
        index = {name: i for i, name in enumerate(nodes)}
        labels = self._labels(index) if nodes else {}
        agents = self._agents(index)
        tasks_horizon = max((horizon(a.task) for a in agents), default=0)
        self._check_sizes(len(nodes), tasks_horizon)
        if self.errors:
            raise ProblemError(self.errors)
        self._warnings(agents, labels)
        return Problem(
            nodes=nodes,
            successors=successors,
            labels=labels,
            agents=tuple(agents),
            options=self.spec.options,
            horizon=tasks_horizon,
            grid=grid,
            warnings=tuple(self.warnings),
            index=index,
        )

    def _environment(self) -> tuple[tuple[str, ...], tuple[tuple[int, ...], ...], tuple[int, int] | None]:
        env = self.spec.environment
        limit = self.limits.max_nodes
        if env.grid is not None:
            rows, cols = env.grid.rows, env.grid.cols
            if rows * cols > limit:
                self.error(
                    "environment.grid", f"{rows} x {cols} = {rows * cols} nodes exceeds the limit {limit}"
                )
                return (), (), (rows, cols)
            nodes = tuple(f"{r},{c}" for r in range(rows) for c in range(cols))
            succ: list[tuple[int, ...]] = []
            for r in range(rows):
                for c in range(cols):
                    here = r * cols + c
                    out = [here]
                    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                        rr, cc = r + dr, c + dc
                        if 0 <= rr < rows and 0 <= cc < cols:
                            out.append(rr * cols + cc)
                    succ.append(tuple(out))
            return nodes, tuple(succ), (rows, cols)
        assert env.graph is not None  # guaranteed by EnvironmentSpec._one_shape
        graph = env.graph
        if len(graph.nodes) > limit:
            self.error("environment.graph.nodes", f"{len(graph.nodes)} nodes exceeds the limit {limit}")
            return (), (), None
        if len(graph.edges) > self.limits.max_edges:
            self.error(
                "environment.graph.edges",
                f"{len(graph.edges)} edges exceeds the limit {self.limits.max_edges}",
            )
            return (), (), None
        index: dict[str, int] = {}
        for i, name in enumerate(graph.nodes):
            if name in index:
                self.error(f"environment.graph.nodes[{i}]", f"duplicate node id {name!r}")
            else:
                index[name] = len(index)
        nodes = tuple(index)
        out_sets: list[dict[int, None]] = [{i: None} for i in range(len(nodes))]
        for i, (a, b) in enumerate(graph.edges):
            bad = False
            for j, end in enumerate((a, b)):
                if end not in index:
                    self.error(f"environment.graph.edges[{i}][{j}]", f"unknown node {end!r}")
                    bad = True
            if bad:
                continue
            out_sets[index[a]][index[b]] = None
            if graph.undirected:
                out_sets[index[b]][index[a]] = None
        return nodes, tuple(tuple(s) for s in out_sets), None

    def _labels(self, index: Mapping[str, int]) -> dict[str, frozenset[int]]:
        labels: dict[str, frozenset[int]] = {}
        for label, members in self.spec.environment.labels.items():
            found = set()
            for i, name in enumerate(members):
                if name in index:
                    found.add(index[name])
                else:
                    self.error(f"environment.labels.{label}[{i}]", f"unknown node {name!r}")
            labels[label] = frozenset(found)
        return labels

    def _agents(self, index: Mapping[str, int]) -> list[Agent]:
        specs = self.spec.agents
        if not specs:
            self.error("agents", "the team is empty: give at least one agent")
        if len(specs) > self.limits.max_agents:
            self.error("agents", f"{len(specs)} agents exceeds the limit {self.limits.max_agents}")
            return []
        seen: dict[str, int] = {}
        agents = []
        for i, spec in enumerate(specs):
            path = f"agents[{i}]"
            if spec.id in seen:
                self.error(f"{path}.id", f"duplicate agent id {spec.id!r} (first at agents[{seen[spec.id]}])")
            else:
                seen[spec.id] = i
            start = index.get(spec.start)
            if start is None and index:
                self.error(f"{path}.start", f"unknown node {spec.start!r}")
            task: Formula | None = None
            if isinstance(spec.task, str):
                if len(spec.task) > self.limits.max_formula_chars:
                    self.error(
                        f"{path}.task",
                        f"formula text of {len(spec.task)} characters exceeds the limit "
                        f"{self.limits.max_formula_chars}",
                    )
                else:
                    try:
                        task = parse(spec.task, max_depth=self.limits.max_formula_depth)
                    except FormulaSyntaxError as exc:
                        self.error(f"{path}.task", exc.message, exc.position, exc.snippet)
            else:
                try:
                    task = formula_from_json(spec.task, max_depth=self.limits.max_formula_depth)
                except ProblemError as exc:
                    for issue in exc.issues:
                        sub = (
                            issue.path
                            if issue.path.startswith("[") or issue.path == "(root)"
                            else "." + issue.path
                        )
                        self.error(f"{path}.task" + ("" if sub == "(root)" else sub), issue.message)
            if task is not None:
                self._check_formula(path, task)
                if start is not None:
                    agents.append(Agent(spec.id, frozenset(spec.capabilities), start, task))
        return agents

    def _check_formula(self, path: str, task: Formula) -> None:
        n = size(task)
        if n > self.limits.max_formula_size:
            self.error(
                f"{path}.task", f"formula has {n} nodes, more than the limit {self.limits.max_formula_size}"
            )
        d = depth(task)
        if d > self.limits.max_formula_depth:
            self.error(
                f"{path}.task", f"formula nests {d} deep, more than the limit {self.limits.max_formula_depth}"
            )
        h = horizon(task)
        if h > self.limits.max_horizon:
            self.error(f"{path}.task", f"task horizon {h} exceeds the limit {self.limits.max_horizon}")

    def _check_sizes(self, n_nodes: int, tasks_horizon: int) -> None:
        if self.errors:
            return
        if self.spec.options.M <= tasks_horizon:
            self.error("options.M", _m_message(self.spec.options.M, tasks_horizon))
        cells = len(self.spec.agents) * n_nodes * (tasks_horizon + 1)
        if cells > self.limits.max_cells:
            self.error(
                "(root)",
                f"agents x nodes x (horizon + 1) = {cells} exceeds the limit {self.limits.max_cells}",
            )

    def _warnings(self, agents: list[Agent], labels: Mapping[str, frozenset[int]]) -> None:
        team_caps = set().union(*(a.capabilities for a in agents)) if agents else set()
        for i, agent in enumerate(agents):
            named_labels: dict[str, None] = {}
            named_caps: dict[str, None] = {}
            for cat in cats(agent.task):
                named_labels[cat.label] = None
                for part in (cat.aug, cat.al):
                    if part is not None:
                        named_caps[part.capability] = None
            for label in named_labels:
                if not labels.get(label):
                    self.warnings.append(
                        Issue(f"agents[{i}].task", f"label {label!r} is carried by no node: it never holds")
                    )
            for cap in named_caps:
                if cap not in team_caps:
                    self.warnings.append(
                        Issue(
                            f"agents[{i}].task",
                            f"capability {cap!r} is held by no agent: CAT parts with it follow the paper's "
                            "special cases (an aug part never met, an al part never binding)",
                        )
                    )
