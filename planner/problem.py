"""The planning problem (docs/design.md §2): Pydantic schemas at the boundary, a validated value behind.

:class:`ProblemSpec` is the JSON a client sends; its field descriptions and examples are the reference of
the format (they reach ``openapi.json``, and ``docs/problem-format.md`` is generated from there by
:mod:`planner.problem_docs`). :func:`load_problem` turns the JSON into a :class:`Problem` (node indices,
successor lists, label sets, parsed tasks, the planning horizon).

Validation answers once, completely: it checks every part of the problem it can read, even when another
part is broken (a missing field does not hide a bad formula or an unknown node elsewhere), and raises one
:class:`ProblemError` with every error, each with its field path, and every warning. Nothing that fails here
ever reaches a solver. Legal-but-suspicious input (a label no node carries, a capability no agent has)
becomes a warning on the problem instead. Names that differ only in case or separators from a name used
elsewhere (``wifi`` and ``WiFi``) are errors unless ``options.allow_similar_names`` says they are meant.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import re
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, TypeVar, get_args

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    model_validator,
)
from pydantic_core import PydanticCustomError

from planner.errors import FormulaSyntaxError, Issue, ProblemError
from planner.formula import AgentAt, Count, Formula, cats, depth, horizon, size, team_atoms
from planner.formula_json import formula_from_json
from planner.syntax import parse

Encoding = Literal["cpsat", "paper"]

DEFAULT_M = 50
"""The paper's M; an omitted M is this, or T_p + 1 where the planning horizon T_p is 50 or more."""
MAX_WEIGHT = 1_000_000
"""The largest M and team-task weight. The objective, at most 64 agents' M plus the team tasks' weights, then
stays far inside the range where both encodings' arithmetic is exact (CP-SAT's integers; SCIP's doubles,
whose gap test must tell one move apart). No ranking needs more: from M = 16,001 on, one more satisfied
task (2M) outweighs all the team's motion (at most 64 agents x 500 moves)."""


def _json_kind(value: object) -> str:
    return "a boolean" if isinstance(value, bool) else "a string" if isinstance(value, str) else "a number"


def _integer_only(value: object) -> object:
    """Before Pydantic's int check: a JSON string or boolean is no integer (Pydantic alone reads ``"5"``
    as 5 and ``true`` as 1, so a quoted or mistyped value would be solved as something nobody wrote)."""
    if isinstance(value, bool | str):
        raise PydanticCustomError(
            "int_type", "Input should be an integer, not {kind}", {"kind": _json_kind(value)}
        )
    return value


def _number_only(value: object) -> object:
    """Before Pydantic's float check: a JSON string or boolean is no number."""
    if isinstance(value, bool | str):
        raise PydanticCustomError(
            "float_type", "Input should be a number, not {kind}", {"kind": _json_kind(value)}
        )
    return value


def _boolean_only(value: object) -> object:
    """Before Pydantic's bool check: only ``true`` and ``false`` (Pydantic alone reads ``"no"``, ``0`` and
    ``"off"`` as false, so ``"collaboration": "false "`` or a 2 would be a silent guess)."""
    if not isinstance(value, bool):
        raise PydanticCustomError(
            "bool_type", "Input should be true or false, not {kind}", {"kind": _json_kind(value)}
        )
    return value


JsonInt = Annotated[int, BeforeValidator(_integer_only)]
"""An integer field of the JSON formats: a JSON number with no fractional part (``5`` or ``5.0``), never a
string or a boolean; the formula JSON trees read their numbers the same way (:mod:`planner.formula_json`)."""
OptionalJsonInt = Annotated[int | None, BeforeValidator(_integer_only)]
""":data:`JsonInt` or null. The validator stands outside the union: inside it, the field's bounds would leave
the schema (``openapi.json`` would say ``ge`` where JSON Schema says ``minimum``)."""
JsonFloat = Annotated[float, BeforeValidator(_number_only)]
"""A number field of the JSON formats: any JSON number, never a string or a boolean."""
JsonBool = Annotated[bool, BeforeValidator(_boolean_only)]
"""A boolean field of the JSON formats: ``true`` or ``false`` only."""


def default_m(planning_horizon: int) -> int:
    """The M a problem that does not set one is solved with: the smallest valid value at least 50."""
    return max(DEFAULT_M, planning_horizon + 1)


TASK_DESCRIPTION = """\
The agent's task, a CAT-MTL formula: text, or the same formula as a JSON tree.

Text grammar, loosest to tightest binding: `phi -> phi` (right-associative), `phi | phi`, `phi & phi`,
`phi U[a,b] phi` (right-associative), then the prefix operators `!phi`, `F[a,b] phi`, `G[a,b] phi`; also
`true`, `false` and `(phi)`. A CAT is `<label>`, `<label, {capability,count}>` or
`<label, {capability,count}, {capability,count}>`; `<!label, ...>` negates the label; `{}` leaves a part out.
Labels and capabilities are identifiers or double-quoted strings (`<"Village 1">`). Aliases: `&&` `∧`,
`||` `∨`, `~` `¬`, `=>` `→`, `◇` for F, `□` for G.

JSON tree: every node is an object with an `op`: `{"op": "true"}`, `{"op": "false"}`,
`{"op": "cat", "label": L, "negated": false, "aug": {"capability": C, "count": N}, "al": {...}}`,
`{"op": "not", "arg": X}`, `{"op": "and" | "or", "args": [X, Y, ...]}`, `{"op": "implies", "args": [X, Y]}`,
`{"op": "eventually" | "always", "interval": [a, b], "arg": X}`,
`{"op": "until", "interval": [a, b], "args": [X, Y]}`."""


class GridSpec(BaseModel):
    """A ``rows`` x ``cols`` grid; node ids are ``"row,col"`` (0-based); moves go to the 4 neighbours."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    rows: JsonInt = Field(
        ge=1, description='Number of rows; node ids are `"row,col"`, 0-based.', examples=[5]
    )
    cols: JsonInt = Field(ge=1, description="Number of columns.", examples=[5])


class GraphSpec(BaseModel):
    """An explicit graph: string node ids and directed edges (self-transitions are always present)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    nodes: list[str] = Field(min_length=1, description="Node ids, unique.", examples=[["depot", "a", "b"]])
    edges: list[tuple[str, str]] = Field(
        default_factory=list,
        description="Directed edges `[from, to]`; staying at a node is always allowed and needs no edge.",
        examples=[[["depot", "a"], ["a", "b"]]],
    )
    undirected: JsonBool = Field(
        default=False, description="If true every edge also gets its reverse.", examples=[True]
    )


ONE_SHAPE = "give exactly one of 'grid' or 'graph'"


class EnvironmentSpec(BaseModel):
    """The environment: exactly one of ``grid`` or ``graph``, and the labels its nodes carry."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    grid: GridSpec | None = Field(
        default=None,
        description="A rows x cols grid with moves to the 4 neighbours (give this or `graph`).",
        examples=[{"rows": 5, "cols": 5}],
    )
    graph: GraphSpec | None = Field(
        default=None,
        description="An explicit graph (give this or `grid`).",
        examples=[{"nodes": ["depot", "a", "b"], "edges": [["depot", "a"], ["a", "b"]], "undirected": True}],
    )
    labels: dict[str, list[str]] = Field(
        default_factory=dict,
        description="Label name to the node ids that carry it; a node may carry several.",
        examples=[{"Goal": ["0,2", "0,3"], "Water": ["1,2"], "Scenic": ["0,0"]}],
    )

    @model_validator(mode="after")
    def _one_shape(self) -> EnvironmentSpec:
        if (self.grid is None) == (self.graph is None):
            raise ValueError(ONE_SHAPE)
        return self


class AgentSpec(BaseModel):
    """One agent: its id, capabilities, start node and task (formula text or JSON tree)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    id: str = Field(min_length=1, max_length=128, description="Unique agent id.", examples=["ground1"])
    capabilities: list[str] = Field(
        default_factory=list,
        description="Capability names, matched exactly (case matters) against the CATs of every task.",
        examples=[["WiFi", "wheels"]],
    )
    start: str = Field(description="Start node id (the agent's node at time 0).", examples=["2,2"])
    task: str | dict[str, Any] = Field(
        description=TASK_DESCRIPTION,
        examples=[
            "F[0,10] <Goal> & G[0,10] <!Water, {carry,1}, {wheels,1}>",
            {"op": "eventually", "interval": [0, 10], "arg": {"op": "cat", "label": "Goal"}},
        ],
    )
    history: list[str] | None = Field(
        default=None,
        min_length=1,
        description="What was executed (docs/design.md §9): the agent's observed node ids at times "
        "`joins`..k (from 0 unless it joined later), fixed in every plan. `history[0]` is `start`; "
        "consecutive nodes are equal or adjacent; every agent with a history ends it at the same time k, "
        "except one that departed earlier (its history ends at `departs`).",
        examples=[["2,2", "1,2"]],
    )
    departs: OptionalJsonInt = Field(
        default=None,
        ge=0,
        description="The agent is present at times 0..departs and absent from departs + 1 on: nowhere, "
        "helping and counted by no one; its task is judged on its trace, no atom of its own holding at "
        "absent steps. At most T_p.",
        examples=[4],
    )
    joins: OptionalJsonInt = Field(
        default=None,
        ge=0,
        description="The agent is absent at times before `joins` and at `start` at time `joins`. At most "
        "T_p; its task is still judged from time 0 (no atom of its own holds before it joins).",
        examples=[3],
    )
    required: JsonBool = Field(
        default=False,
        description="If true, a plan must satisfy this agent's task (docs/design.md §10.3); see "
        "`team_tasks[].required`.",
        examples=[False],
    )


TEAM_TASK_DESCRIPTION = """\
A team task's formula (docs/design.md §10.1): the operators of an agent's task over team atoms instead of
CATs. `count(capability @ label) >= m`: on some node carrying the label stand at least m agents with the
capability; `count(capability @ label) <= m`: on every such node at most m (`!label` for the nodes without
it); `agent(id @ label)`: that agent is on a node carrying the label. JSON tree: `{"op": "count",
"capability": C, "label": L, "negated": false, "at_least": m}` (or `"at_most": m`) and `{"op": "agent",
"agent": A, "label": L}` beside the operators of an agent's task."""


class TeamTaskSpec(BaseModel):
    """A task of the whole team (docs/design.md §10): an id, a formula over team atoms, a weight."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    id: str = Field(
        min_length=1,
        max_length=128,
        description="Unique among the team tasks and the agents' ids (a conflict names tasks by these ids).",
        examples=["inspect-first"],
    )
    task: str | dict[str, Any] = Field(
        description=TEAM_TASK_DESCRIPTION,
        examples=["count(wheels @ Bridge) <= 0 U[0,12] count(inspect @ Bridge) >= 1"],
    )
    weight: OptionalJsonInt = Field(
        default=None,
        ge=1,
        le=MAX_WEIGHT,
        description="What satisfying it is worth: the task adds `weight * rho` to the objective. Omitted: "
        "M, which exceeds any one agent's motion cost. At most 1,000,000.",
        examples=[50],
    )
    required: JsonBool = Field(
        default=False,
        description="If true, a plan must satisfy it; when the required tasks cannot all hold the status is "
        "`infeasible` and `conflict` names a small set of them that cannot hold together.",
        examples=[False],
    )


class _SolveOptions(BaseModel):
    """The options a problem sent and a problem solved share (every one has a default)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    collaboration: JsonBool = Field(
        default=True,
        description="If false, every CAT is judged by its label alone (the paper's baseline).",
        examples=[True],
    )
    time_limit_s: JsonFloat = Field(
        default=30.0,
        gt=0,
        le=86_400,
        allow_inf_nan=False,  # NaN was refused as "less than or equal to 86400", which misled
        description="Solver time limit in seconds; the best plan found by then is returned.",
        examples=[10],
    )
    encoding: Encoding = Field(
        default="cpsat", description="'cpsat' (fast) or 'paper' (the paper's MIP).", examples=["cpsat"]
    )
    random_seed: JsonInt = Field(
        default=0, ge=0, le=2**31 - 1, description="Solver random seed.", examples=[0]
    )
    num_workers: OptionalJsonInt = Field(
        default=None,
        ge=1,
        le=64,
        description="Solver threads. Default: 1 for up to 5 agents, for required tasks and for `paper`; 2 "
        "for larger teams with `cpsat` (measured on 2 cores; the server may cap it).",
        examples=[1],
    )
    allow_similar_names: JsonBool = Field(
        default=False,
        description="Allow capability or label names that differ only in case or separators (`_`, `-`, "
        "spaces) from another name in the problem, such as `WiFi` and `wifi`. Off: such a name is an error "
        "with a did-you-mean, since it is almost always a typo.",
        examples=[False],
    )


class OptionsSpec(_SolveOptions):
    """Solve options as a problem sends them; every field has a default."""

    M: OptionalJsonInt = Field(
        default=None,
        ge=1,
        le=MAX_WEIGHT,
        description="Weight of satisfaction in each agent's performance `M * rho - J`; must exceed the "
        "planning horizon T_p, and is at most 1,000,000. Omitted: the smallest valid value at least 50, "
        "`max(50, T_p + 1)` (the plan reports the M used).",
        examples=[50],
    )


class Options(_SolveOptions):
    """Solve options as a problem is solved with them: M decided (see :func:`default_m`)."""

    M: JsonInt = Field(
        default=DEFAULT_M,
        ge=1,
        le=MAX_WEIGHT,
        description="Weight of satisfaction; exceeds the planning horizon, at most 1,000,000.",
    )


class ProblemSpec(BaseModel):
    """A planning problem as clients send it (docs/design.md §2)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    environment: EnvironmentSpec = Field(description="The labelled grid or graph the agents move on.")
    agents: list[AgentSpec] = Field(description="The team; at least one agent, ids unique.")
    team_tasks: list[TeamTaskSpec] = Field(
        default_factory=list,
        description="Tasks of the whole team (docs/design.md §10), beside each agent's own task.",
    )
    options: OptionsSpec = Field(
        default_factory=OptionsSpec, description="Solve options; every field has a default."
    )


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
    history: tuple[int, ...] = ()
    """The executed prefix (docs/design.md §9): node indices at times ``joins .. joins + len - 1``."""
    departs: int | None = None
    """Present at times ``joins .. departs``, absent after (None: present to the horizon)."""
    joins: int = 0
    """Absent before this time; at ``start`` at this time."""
    required: bool = False
    """The plan must satisfy this task (docs/design.md §10.3)."""

    def present(self, k: int) -> bool:
        """Whether the agent is in the team at time ``k`` (docs/design.md §9)."""
        return self.joins <= k and (self.departs is None or k <= self.departs)

    @property
    def anchor(self) -> tuple[int, int]:
        """(time, node) of the last fixed position: the history's end, else the start at ``joins``."""
        if self.history:
            return self.joins + len(self.history) - 1, self.history[-1]
        return self.joins, self.start

    def stay_path(self, horizon: int) -> list[int]:
        """The trajectory of the agent following its history, then staying put (padded where absent)."""
        path: list[int] = []
        for k in range(horizon + 1):
            fixed = self.fixed(k)
            path.append(fixed if fixed is not None else path[-1] if path else self.start)
        return path

    def fixed(self, k: int) -> int | None:
        """The node the history (or the join) fixes at time ``k``, or None where the plan decides."""
        first, _ = self.anchor
        if self.joins <= k <= first:
            return self.history[k - self.joins] if self.history else self.start
        return None


@dataclass(frozen=True)
class TeamTask:
    """A validated team task (docs/design.md §10): its formula holds count(...) and agent(...) atoms only."""

    id: str
    task: Formula
    weight: int | None = None
    """None: the problem's M (see :meth:`Problem.team_weight`)."""
    required: bool = False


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
    team_tasks: tuple[TeamTask, ...] = ()
    """The team tasks (docs/design.md §10), in problem order."""

    def team_weight(self, task: TeamTask) -> int:
        """The weight a team task is scored with: its own, or M (docs/design.md §10.2)."""
        return self.options.M if task.weight is None else task.weight

    def named(self, trajectories: Sequence[Sequence[int]]) -> dict[str, list[str]]:
        """Node-index trajectories (one per agent, in ``agents`` order) as the evaluator and plans take them:
        node ids by agent id."""
        return {
            agent.id: [self.nodes[q] for q in path]
            for agent, path in zip(self.agents, trajectories, strict=True)
        }

    def required_ids(self) -> list[str]:
        """The ids of the required tasks: agents' (by agent id), then team tasks', in problem order."""
        return [a.id for a in self.agents if a.required] + [t.id for t in self.team_tasks if t.required]

    @property
    def executed_until(self) -> int | None:
        """The time k up to which histories fix the plan (docs/design.md §9), or None without any."""
        ends = [agent.anchor[0] for agent in self.agents if agent.history]
        return max(ends) if ends else None

    def carries(self, node: int, label: str) -> bool:
        """Whether ``node`` carries ``label`` (a label nobody declared is carried by no node)."""
        return node in self.labels.get(label, frozenset())

    def with_options(self, **changes: Any) -> Problem:
        """The same problem with some options replaced (validated again, e.g. M against the horizon).

        Raises :class:`ProblemError` naming each bad option (``options.time_limit_s``, ...)."""
        try:
            options = Options.model_validate({**self.options.model_dump(), **changes})
        except ValidationError as exc:
            raise ProblemError(issues_from_validation_error(exc, "options", Options)) from exc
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
            team_tasks=self.team_tasks,
        )


def _m_message(m: int, horizon_value: int) -> str:
    # Advice that holds where M was inherited too: a replan's M is its parent's, not in the request, which
    # "leave M out" could not be followed in; null is what leaving it out means.
    return (
        f"M = {m} must be larger than the planning horizon T_p = {horizon_value} "
        f"(M must exceed any possible motion cost): set M to at least {horizon_value + 1}, or to null for "
        f"the default, {default_m(horizon_value)}, as when a problem leaves M out"
    )


def _loc(parts: Iterable[int | str]) -> str:
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(root)"


def _under(prefix: str, path: str) -> str:
    if not prefix:
        return path
    if path == "(root)":
        return prefix
    return prefix + path if path.startswith("[") else f"{prefix}.{path}"


# ---- messages: did-you-mean, and Pydantic's errors in the planner's words -------------------------------

_SEPARATORS = re.compile(r"[\s_\-]+")


def name_key(name: str) -> str:
    """What two names that differ only in case or separators (``_``, ``-``, spaces) have in common."""
    return _SEPARATORS.sub("", name).casefold()


HINT_CANDIDATES_MAX = 2_000
"""Above this many candidates :func:`closest` offers no guess: each guess compares the name with every
candidate, and a problem may name hundreds of unknown labels (40,000 labels took over a minute)."""


def closest(name: str, candidates: Collection[str]) -> str | None:
    """The candidate ``name`` was most likely meant to be, or None (same key first, then spelling; none among
    more than :data:`HINT_CANDIDATES_MAX` candidates)."""
    if len(candidates) > HINT_CANDIDATES_MAX:
        return None
    pool = [c for c in dict.fromkeys(candidates) if c != name]
    same = [c for c in pool if name_key(c) == name_key(name)]
    if same:
        return same[0]
    found = difflib.get_close_matches(name, pool, n=1, cutoff=0.6)
    return found[0] if found else None


def unknown_field_message(name: str, fields: Sequence[str]) -> str:
    """``unknown field 'time_limit': did you mean 'time_limit_s'?`` (or the fields allowed there)."""
    guess = closest(name, fields)
    if guess is not None:
        return f"unknown field {name!r}: did you mean {guess!r}?"
    return f"unknown field {name!r}" + (f" (allowed here: {', '.join(fields)})" if fields else "")


def _submodel(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        found = _submodel(arg)
        if found is not None:
            return found
    return None


def _model_at(model: type[BaseModel] | None, loc: Sequence[int | str]) -> type[BaseModel] | None:
    """The model whose fields sit at ``loc`` below ``model`` (list indices and union tags skipped)."""
    current = model
    for part in loc:
        if current is None:
            return None
        if isinstance(part, str) and part in current.model_fields:
            current = _submodel(current.model_fields[part].annotation)
    return current


def validation_message(error: Mapping[str, Any], model: type[BaseModel] | None = None) -> str:
    """One Pydantic error as a sentence: no library prefix, a did-you-mean for an unknown field.

    ``model`` is the model that was validated (to know which fields an unknown one may have meant).
    """
    kind = error.get("type", "")
    loc = tuple(error.get("loc", ()))
    if kind == "extra_forbidden" and loc:
        owner = _model_at(model, loc[:-1])
        fields = list(owner.model_fields) if owner is not None else []
        return unknown_field_message(str(loc[-1]), fields)
    if kind in ("value_error", "assertion_error"):
        cause = (error.get("ctx") or {}).get("error")
        if cause is not None:
            return str(cause)
    if kind == "missing":
        return "required field is missing"
    return str(error.get("msg", "invalid"))


_UNION_TAGS = {"str", "dict[str,any]"}


def issues_from_validation_error(
    exc: ValidationError, prefix: str = "", model: type[BaseModel] | None = None
) -> list[Issue]:
    """Pydantic's errors as Issues with dotted field paths such as ``agents[0].start``, under ``prefix``."""
    found = []
    for err in exc.errors(include_url=False):
        loc = [p for p in err["loc"] if not (isinstance(p, str) and p in _UNION_TAGS)]
        found.append(Issue(_under(prefix, _loc(loc)), validation_message(err, model)))
    return found


_SURROGATE = re.compile("[\ud800-\udfff]")
"""A surrogate in decoded JSON text: always an unpaired one, as the decoder joins an escaped pair into one."""

MAX_SURROGATE_ISSUES = 10
"""At most this many unpaired surrogates (or repeated keys, :func:`decode_json`) are named at once (a
document may hold thousands)."""

_Trail = tuple[Any, str | int] | None
"""Where a value is in a document: None at the root, else (the parent's trail, the key or index in it)."""


def unpaired_surrogates(data: Any) -> list[Issue]:
    """An issue for each string of decoded JSON ``data``, key or value, that holds an unpaired UTF-16
    surrogate, with its field path; in document order, at most :data:`MAX_SURROGATE_ISSUES`.

    ``json.loads`` reads an escaped lone surrogate (``"\\ud800"``), but no UTF-8 text can hold one, so
    whatever prints, stores or answers it later fails; the CLI and the API refuse such a document with these
    issues. A key that holds one is reported at the path of its object, since its own path could not be
    written. Walked with a stack, not recursion: the decoder reads JSON nested deeper than Python recurses.
    """
    issues: list[Issue] = []
    # (a value or a key, where it is, whether it is a key): a key is checked just before its value.
    stack: list[tuple[Any, _Trail, bool]] = [(data, None, False)]
    while stack and len(issues) < MAX_SURROGATE_ISSUES:
        value, trail, is_key = stack.pop()
        if isinstance(value, str):
            found = _SURROGATE.search(value)
            if found is None:
                continue
            what = "the string"
            if is_key:
                # Escaped, so that the message can be encoded; cut, as a key can be as long as the document.
                shown = value[:40].encode("utf-8", "backslashreplace").decode() + "..." * (len(value) > 40)
                what = f"the key '{shown}'"
            issues.append(Issue(_trail_path(trail), _surrogate_message(what, found)))
        elif isinstance(value, dict):
            entries: list[tuple[Any, _Trail, bool]] = []
            for key, child in value.items():
                entries.append((key, trail, True))
                if _SURROGATE.search(key) is None:  # else its value's path could not be written either
                    entries.append((child, (trail, key), False))
            stack.extend(reversed(entries))
        elif isinstance(value, list):
            stack.extend((value[i], (trail, i), False) for i in reversed(range(len(value))))
    return issues


def _surrogate_message(what: str, found: re.Match[str]) -> str:
    return (
        f"{what} holds an unpaired UTF-16 surrogate (\\u{ord(found.group()):04x}), which is not a character: "
        "send the character itself, or both halves of its surrogate pair"
    )


def decode_json(text: str | bytes) -> tuple[Any, list[Issue]]:
    """``json.loads(text)``, and an issue for each key that occurs more than once in one object, at the key's
    field path, in document order, at most :data:`MAX_SURROGATE_ISSUES`.

    JSON (RFC 8259 §4) leaves open what a repeated name means; Python keeps the last value, other readers the
    first or both. A problem with ``"task"`` twice in an agent, or an agent twice in ``positions``, would be
    planned on one of them with no word of the other, so the CLI and the API refuse the document with these
    issues. Malformed text raises as ``json.loads`` does (``RecursionError`` too, for deep nesting).
    """
    repeated: dict[int, tuple[dict[str, Any], dict[str, int]]] = {}

    def build(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        built = dict(pairs)
        if len(built) < len(pairs):
            counted: dict[str, int] = {}
            for key, _ in pairs:
                counted[key] = counted.get(key, 0) + 1
            # The object is kept in the entry, so its id is not reused by another while this runs.
            repeated[id(built)] = (built, {key: n for key, n in counted.items() if n > 1})
        return built

    data = json.loads(text, object_pairs_hook=build)
    issues: list[Issue] = []
    stack: list[tuple[Any, _Trail]] = [(data, None)] if repeated else []
    while stack and len(issues) < MAX_SURROGATE_ISSUES:
        value, trail = stack.pop()
        if isinstance(value, dict):
            entry = repeated.get(id(value))
            if entry is not None and entry[0] is value:
                issues += [
                    Issue(
                        _trail_path((trail, key)),
                        f"the key {key!r} occurs {n} times in one object, and JSON does not say which one "
                        "counts: keep one",
                    )
                    for key, n in entry[1].items()
                ]
            stack.extend(reversed([(child, (trail, key)) for key, child in value.items()]))
        elif isinstance(value, list):
            stack.extend((value[i], (trail, i)) for i in reversed(range(len(value))))
    return data, issues[:MAX_SURROGATE_ISSUES]


def _trail_path(trail: _Trail) -> str:
    """A trail of :func:`unpaired_surrogates` as a field path (:func:`_loc`): ``agents[0].task``."""
    parts: list[str | int] = []
    while trail is not None:
        trail, part = trail
        parts.append(part)
    return _loc(reversed(parts))


# ---- loading -------------------------------------------------------------------------------------------


def load_problem(data: ProblemSpec | Mapping[str, Any], limits: Limits = DEFAULT_LIMITS) -> Problem:
    """Validate a problem (a dict from JSON, or a :class:`ProblemSpec`) and compile it.

    Raises :class:`ProblemError` listing every error found, each with its field path, and the warnings.
    """
    raw = data.model_dump() if isinstance(data, ProblemSpec) else data
    return _Compiler(raw, limits).compile()


@dataclass
class _AgentDraft:
    """What could be read of one agent: each field None where it is missing or invalid."""

    id: str | None
    capabilities: list[str] | None
    start: str | None
    task: str | dict[str, Any] | None
    history: list[str] | None = None
    departs: int | None = None
    joins: int | None = None
    required: bool = False


_M = TypeVar("_M", bound=BaseModel)
_LABELS: TypeAdapter[dict[str, list[str]]] = TypeAdapter(dict[str, list[str]])


class _Compiler:
    """Reads every part of a problem it can, recording every issue, then builds the Problem."""

    def __init__(self, data: Mapping[str, Any], limits: Limits) -> None:
        self.data = data
        self.limits = limits
        self.errors: list[Issue] = []
        self.warnings: list[Issue] = []
        self.graph_ids = False
        self.similar: set[str] = set()
        """Names already reported as differing only in case or separators (no second warning for them)."""

    def error(self, path: str, message: str, position: int | None = None, snippet: str | None = None) -> None:
        self.errors.append(Issue(path, message, position, snippet))

    # -- reading the JSON, part by part

    def _read(self, model: type[_M], value: Any, path: str) -> tuple[_M | None, set[str]]:
        """``value`` as ``model``, or None and the names of its fields that are wrong (errors recorded)."""
        try:
            return model.model_validate(value), set()
        except ValidationError as exc:
            self.errors.extend(issues_from_validation_error(exc, path, model))
            return None, {str(e["loc"][0]) for e in exc.errors() if e["loc"]}

    def _top(self) -> None:
        for key in self.data:
            if key not in ProblemSpec.model_fields:
                self.error(str(key), unknown_field_message(str(key), list(ProblemSpec.model_fields)))
        for key in ("environment", "agents"):
            if key not in self.data:
                self.error(key, "required field is missing")

    def _read_environment(self) -> tuple[GridSpec | GraphSpec | None, dict[str, list[str]] | None]:
        raw = self.data.get("environment")
        if raw is None and "environment" not in self.data:
            return None, None
        env, bad = self._read(EnvironmentSpec, raw, "environment")
        if env is not None:
            return env.grid or env.graph, env.labels
        if not isinstance(raw, Mapping):
            return None, None
        labels = _quiet(_LABELS.validate_python, raw.get("labels", {})) if "labels" not in bad else None
        given = [key for key in ("grid", "graph") if raw.get(key) is not None]
        if len(given) != 1 and bad:
            # The "exactly one" check is the model's after-validator, which pydantic skips once a field
            # failed (``bad`` is empty only when that check itself is what failed, and it reported then).
            self.error("environment", ONE_SHAPE)
        if len(given) != 1 or given[0] in bad:
            return None, labels
        shape: GridSpec | GraphSpec | None = _quiet(
            (GridSpec if given[0] == "grid" else GraphSpec).model_validate, raw[given[0]]
        )
        return shape, labels

    def _read_agents(self) -> list[_AgentDraft]:
        raw = self.data.get("agents")
        if "agents" not in self.data:
            return []
        if not isinstance(raw, list):
            self.error("agents", f"should be a list of agents, not {json_type(raw)}")
            return []
        drafts = []
        for i, item in enumerate(raw):
            spec, bad = self._read(AgentSpec, item, f"agents[{i}]")
            if spec is not None:
                drafts.append(
                    _AgentDraft(
                        spec.id,
                        list(spec.capabilities),
                        spec.start,
                        spec.task,
                        spec.history,
                        spec.departs,
                        spec.joins,
                        spec.required,
                    )
                )
                continue
            fields = item if isinstance(item, Mapping) else {}

            def ok(name: str, fields: Mapping[str, Any] = fields, bad: set[str] = bad) -> Any:
                return fields.get(name) if name in fields and name not in bad else None

            capabilities = [] if "capabilities" not in fields else ok("capabilities")
            drafts.append(
                _AgentDraft(
                    ok("id"),
                    capabilities,
                    ok("start"),
                    ok("task"),
                    ok("history"),
                    ok("departs"),
                    ok("joins"),
                    ok("required") is True,
                )
            )
        return drafts

    def _read_options(self) -> OptionsSpec:
        """The options, with defaults in place of the fields that are wrong (their errors recorded)."""
        raw = self.data.get("options", {})
        options, bad = self._read(OptionsSpec, raw, "options")
        if options is not None:
            return options
        fields = raw if isinstance(raw, Mapping) else {}
        usable = {k: v for k, v in fields.items() if k in OptionsSpec.model_fields and k not in bad}
        return _quiet(OptionsSpec.model_validate, usable) or OptionsSpec()

    # -- compiling

    def compile(self) -> Problem:
        self._top()
        shape, raw_labels = self._read_environment()
        self.graph_ids = isinstance(shape, GraphSpec)
        nodes, successors, grid = self._environment(shape)
        index: dict[str, int] | None = {name: i for i, name in enumerate(nodes)} if shape else None
        labels = self._labels(raw_labels, index)
        drafts = self._read_agents()
        agents, tasks = self._agents(drafts, index)
        team_tasks = self._team_tasks(drafts)
        tasks.extend((f"team_tasks[{i}].task", t.task) for i, t in team_tasks)
        options = self._read_options()
        tasks_horizon = max((horizon(task) for _, task in tasks), default=0)
        self._check_sizes(options, len(drafts), len(nodes), tasks_horizon)
        if index is not None and len(drafts) <= self.limits.max_agents:
            # Over the cap no task was read, so T_p would be 0 and every history and join "out of range".
            agents = self._presence(drafts, agents, index, nodes, successors, tasks_horizon)
        if not options.allow_similar_names:
            self._similar_names(raw_labels, drafts, tasks)
        # An environment refused whole (over the node cap) has no nodes: nothing can be said of its labels.
        self._warnings(drafts, tasks, labels if index else None, options.collaboration)
        if self.errors:
            raise ProblemError(_in_file_order(self.errors), _in_file_order(self.warnings))
        m = options.M if options.M is not None else default_m(tasks_horizon)
        return Problem(
            nodes=nodes,
            successors=successors,
            labels=labels,
            agents=tuple(agents),
            options=Options(**options.model_dump(exclude={"M"}), M=m),
            horizon=tasks_horizon,
            grid=grid,
            warnings=tuple(self.warnings),
            index=index or {},
            team_tasks=tuple(t for _, t in team_tasks),
        )

    def _presence(
        self,
        drafts: list[_AgentDraft],
        agents: list[Agent],
        index: Mapping[str, int],
        nodes: Sequence[str],
        successors: Sequence[Sequence[int]],
        tasks_horizon: int,
    ) -> list[Agent]:
        """Check and attach each agent's ``history``, ``departs`` and ``joins`` (docs/design.md §9)."""
        by_id = {agent.id: agent for agent in agents}
        ends: list[tuple[int, int, bool]] = []
        """(agent position, last time of its history, whether it departed by then), in agent order."""
        out: dict[str, Agent] = {}
        for i, draft in enumerate(drafts):
            path = f"agents[{i}]"
            joins, departs = draft.joins or 0, draft.departs
            bad = False
            for name, value in (("joins", draft.joins), ("departs", departs)):
                if value is not None and value > tasks_horizon:
                    self.error(
                        f"{path}.{name}",
                        f"{name} = {value} is out of range: times run 0..T_p = {tasks_horizon}",
                    )
                    bad = True
            if departs is not None and joins > departs:
                self.error(f"{path}.joins", f"joins at {joins}, after the agent departs at {departs}")
                bad = True
            history = self._history(path, draft, index, nodes, successors)
            if history is not None and not bad:
                end = joins + len(history) - 1
                if end > tasks_horizon:
                    self.error(
                        f"{path}.history",
                        f"history of {len(history)} nodes from time {joins} reaches time {end}, longer than "
                        f"the horizon: times run 0..T_p = {tasks_horizon}",
                    )
                    bad = True
                elif departs is not None and end > departs:
                    self.error(
                        f"{path}.history",
                        f"history reaches time {end}, after the agent departs at {departs}",
                    )
                    bad = True
                else:
                    ends.append((i, end, departs is not None and end == departs))
            agent = by_id.get(draft.id) if draft.id is not None else None
            if agent is not None and not bad:
                out[agent.id] = dataclasses.replace(
                    agent, history=tuple(history or ()), departs=departs, joins=joins
                )
        self._same_k(ends, drafts)
        return [out.get(agent.id, agent) for agent in agents]

    def _history(
        self,
        path: str,
        draft: _AgentDraft,
        index: Mapping[str, int],
        nodes: Sequence[str],
        successors: Sequence[Sequence[int]],
    ) -> list[int] | None:
        """The history as node indices, or None (absent, or an error recorded at its field path)."""
        if draft.history is None:
            return None
        found: list[int] = []
        for t, name in enumerate(draft.history):
            q = index.get(name)
            if q is None:
                self.error(f"{path}.history[{t}]", self._unknown_node(name, index))
                return None
            found.append(q)
        start = index.get(draft.start) if draft.start is not None else None
        if start is not None and found[0] != start:
            when = f"time {draft.joins}, when it joins" if draft.joins else "time 0"
            self.error(
                f"{path}.history[0]",
                f"history starts at {draft.history[0]!r} but the agent starts at {draft.start!r} ({when})",
            )
            return None
        for t in range(1, len(found)):
            if found[t] not in successors[found[t - 1]]:
                first = draft.joins or 0
                self.error(
                    f"{path}.history[{t}]",
                    f"step from {nodes[found[t - 1]]!r} at time {first + t - 1} to {nodes[found[t]]!r} at "
                    f"time {first + t} is neither a stay nor along an edge",
                )
                return None
        return found

    def _same_k(self, ends: list[tuple[int, int, bool]], drafts: list[_AgentDraft]) -> None:
        """Every history ends at the same time k, but one that ends where its agent departed."""
        staying = [(i, end) for i, end, departed in ends if not departed]
        if not staying:
            return
        # k is the time the first history of an agent present from 0 ends at (else the first history's).
        ref, k = next(((i, end) for i, end in staying if not drafts[i].joins), staying[0])
        for i, end, departed in ends:
            if end == k or (departed and end < k):
                continue
            first = drafts[i].joins or 0
            joined = f"joins at {first}, so its history " if first else "history "
            self.error(
                f"agents[{i}].history",
                f"{joined}covers times {first}..{end}, but agents[{ref}]'s history ends at time k = {k}: "
                "every history ends at the same k (an agent that departed earlier, at its departure)",
            )

    def _read_team_tasks(self) -> list[tuple[int, TeamTaskSpec]]:
        """The team task objects that read (their errors recorded), with their positions in the list."""
        raw = self.data.get("team_tasks", [])
        if not isinstance(raw, list):
            self.error("team_tasks", f"should be a list of team tasks, not {json_type(raw)}")
            return []
        read = []
        for i, item in enumerate(raw):
            spec, bad = self._read(TeamTaskSpec, item, f"team_tasks[{i}]")
            if spec is None and bad and bad <= {"weight", "required"}:
                # Their errors are recorded; the id and the formula are still checked (every error at once),
                # the problem being refused anyway.
                rest = {key: value for key, value in item.items() if key not in bad}
                spec = _quiet(TeamTaskSpec.model_validate, rest)
            read.append((i, spec))
        return [(i, spec) for i, spec in read if spec is not None]

    def _team_tasks(self, drafts: list[_AgentDraft]) -> list[tuple[int, TeamTask]]:
        """The team tasks that compiled (docs/design.md §10.1): ids unique beside the agents' ids, formulas
        over team atoms naming known agents."""
        agent_ids = {d.id: i for i, d in enumerate(drafts) if d.id is not None}
        seen: dict[str, int] = {}
        compiled = []
        for i, spec in self._read_team_tasks():
            path = f"team_tasks[{i}]"
            if spec.id in agent_ids:
                self.error(
                    f"{path}.id",
                    f"team task id {spec.id!r} is also the id of agents[{agent_ids[spec.id]}]: a conflict "
                    "names tasks by id, so they must differ",
                )
            elif spec.id in seen:
                self.error(
                    f"{path}.id", f"duplicate team task id {spec.id!r} (first at team_tasks[{seen[spec.id]}])"
                )
            seen.setdefault(spec.id, i)
            task = self._task(path, spec.task, team=True)
            if task is None:
                continue
            self._check_formula(path, task)
            for atom in team_atoms(task):
                if isinstance(atom, AgentAt) and atom.agent not in agent_ids:
                    self.error(
                        f"{path}.task",
                        f"unknown agent {atom.agent!r} in agent(...){_hint(atom.agent, agent_ids)}",
                    )
            compiled.append((i, TeamTask(spec.id, task, spec.weight, spec.required)))
        return compiled

    def _unknown_node(self, name: str, index: Mapping[str, int]) -> str:
        # A close match is offered among an explicit graph's ids, not among a grid's "row,col" ones.
        guess = closest(name, index) if self.graph_ids else None
        return f"unknown node {name!r}" + (f": did you mean {guess!r}?" if guess is not None else "")

    def _environment(
        self, shape: GridSpec | GraphSpec | None
    ) -> tuple[tuple[str, ...], tuple[tuple[int, ...], ...], tuple[int, int] | None]:
        limit = self.limits.max_nodes
        if isinstance(shape, GridSpec):
            rows, cols = shape.rows, shape.cols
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
        if shape is None:
            return (), (), None
        graph = shape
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
                    self.error(f"environment.graph.edges[{i}][{j}]", self._unknown_node(end, index))
                    bad = True
            if bad:
                continue
            out_sets[index[a]][index[b]] = None
            if graph.undirected:
                out_sets[index[b]][index[a]] = None
        return nodes, tuple(tuple(s) for s in out_sets), None

    def _labels(
        self, raw: Mapping[str, list[str]] | None, index: Mapping[str, int] | None
    ) -> dict[str, frozenset[int]]:
        labels: dict[str, frozenset[int]] = {}
        if raw is None or index is None:
            return labels
        for label, members in raw.items():
            found = set()
            for i, name in enumerate(members):
                if name in index:
                    found.add(index[name])
                elif index:
                    self.error(f"environment.labels.{label}[{i}]", self._unknown_node(name, index))
            labels[label] = frozenset(found)
        return labels

    def _agents(
        self, drafts: list[_AgentDraft], index: Mapping[str, int] | None
    ) -> tuple[list[Agent], list[tuple[str, Formula]]]:
        """The agents that compiled, and every task that parsed with its path (for the horizon and checks)."""
        if "agents" in self.data and isinstance(self.data["agents"], list) and not drafts:
            self.error("agents", "the team is empty: give at least one agent")
        if len(drafts) > self.limits.max_agents:
            self.error("agents", f"{len(drafts)} agents exceeds the limit {self.limits.max_agents}")
            return [], []
        seen: dict[str, int] = {}
        agents = []
        tasks: list[tuple[str, Formula]] = []
        for i, draft in enumerate(drafts):
            path = f"agents[{i}]"
            if draft.id is not None and draft.id in seen:
                self.error(
                    f"{path}.id", f"duplicate agent id {draft.id!r} (first at agents[{seen[draft.id]}])"
                )
            elif draft.id is not None:
                seen[draft.id] = i
            start = None
            if draft.start is not None and index is not None:
                start = index.get(draft.start)
                if start is None and index:
                    self.error(f"{path}.start", self._unknown_node(draft.start, index))
            task = self._task(path, draft.task)
            if task is not None:
                tasks.append((f"{path}.task", task))
                self._check_formula(path, task)
            if None not in (task, start, draft.id, draft.capabilities):
                assert task is not None and start is not None and draft.id is not None
                agents.append(
                    Agent(draft.id, frozenset(draft.capabilities or ()), start, task, required=draft.required)
                )
        return agents, tasks

    def _task(
        self, path: str, text_or_tree: str | dict[str, Any] | None, team: bool = False
    ) -> Formula | None:
        if text_or_tree is None:
            return None
        if isinstance(text_or_tree, str):
            if len(text_or_tree) > self.limits.max_formula_chars:
                self.error(
                    f"{path}.task",
                    f"formula text of {len(text_or_tree)} characters exceeds the limit "
                    f"{self.limits.max_formula_chars}",
                )
                return None
            try:
                return parse(text_or_tree, max_depth=self.limits.max_formula_depth, team=team)
            except FormulaSyntaxError as exc:
                self.error(f"{path}.task", exc.message, exc.position, exc.snippet)
                return None
        try:
            return formula_from_json(text_or_tree, max_depth=self.limits.max_formula_depth, team=team)
        except ProblemError as exc:
            for issue in exc.issues:
                self.error(_under(f"{path}.task", issue.path), issue.message)
            return None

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

    def _check_sizes(self, options: OptionsSpec, n_agents: int, n_nodes: int, tasks_horizon: int) -> None:
        if options.M is not None and options.M <= tasks_horizon:
            self.error("options.M", _m_message(options.M, tasks_horizon))
        cells = n_agents * n_nodes * (tasks_horizon + 1)
        if cells > self.limits.max_cells:
            self.error(
                "(root)",
                f"agents x nodes x (horizon + 1) = {cells} exceeds the limit {self.limits.max_cells}",
            )

    def _similar_names(
        self,
        raw_labels: Mapping[str, list[str]] | None,
        drafts: list[_AgentDraft],
        tasks: list[tuple[str, Formula]],
    ) -> None:
        """Names that differ from another name of their kind only in case or separators are errors."""
        label_uses: list[tuple[str, str]] = [
            (name, f"environment.labels.{name}") for name in raw_labels or {}
        ]
        cap_uses: list[tuple[str, str]] = [
            (cap, f"agents[{i}].capabilities[{k}]")
            for i, draft in enumerate(drafts)
            for k, cap in enumerate(draft.capabilities or ())
        ]
        for path, task in tasks:
            labels, caps = _names(task)
            label_uses.extend((label, path) for label in labels)
            cap_uses.extend((cap, path) for cap in caps)
        self._report_similar("label", label_uses)
        self._report_similar("capability", cap_uses)

    def _report_similar(self, kind: str, uses: list[tuple[str, str]]) -> None:
        groups: dict[str, dict[str, list[str]]] = {}
        for name, path in uses:
            groups.setdefault(name_key(name), {}).setdefault(name, [])
            if path not in groups[name_key(name)][name]:
                groups[name_key(name)][name].append(path)
        for spellings in groups.values():
            if len(spellings) < 2:
                continue
            # The spelling used most is the one meant (the first one given, on a tie).
            meant = max(spellings, key=lambda name: len(spellings[name]))
            for name, paths in spellings.items():
                if name == meant:
                    continue
                self.similar.add(name)
                where = ", ".join(spellings[meant][:3]) + (", ..." if len(spellings[meant]) > 3 else "")
                for path in paths:
                    self.error(
                        path,
                        f"{kind} {name!r} differs only in case or separators from {meant!r} (used at "
                        f"{where}): did you mean {meant!r}? Names are matched exactly; set "
                        "options.allow_similar_names to true if both are meant",
                    )

    def _warnings(
        self,
        drafts: list[_AgentDraft],
        tasks: list[tuple[str, Formula]],
        labels: Mapping[str, frozenset[int]] | None,
        collaboration: bool,
    ) -> None:
        """Labels no node carries and capabilities no agent has (each only where it can be known)."""
        complete_team = all(d.capabilities is not None for d in drafts)
        team_caps = {cap for d in drafts for cap in d.capabilities or ()}
        carried = [] if labels is None else [name for name, members in labels.items() if members]
        for path, task in tasks:
            named_labels, named_caps = _names(task)
            helped = _helped_labels(path, task, drafts) if collaboration and complete_team else set()
            for label, negated in named_labels.items():
                if labels is not None and not labels.get(label) and label not in self.similar:
                    hint = _hint(label, carried)
                    # "It never holds" was said of `<!Lava>` too, which holds on every node (not always: an
                    # absent agent's atoms are false, §9).
                    holds = "it never holds"
                    if label in helped:
                        # `<Uplaod, {WiFi,1}>` still holds where the helpers are (docs/design.md §3.2).
                        holds = "it never holds by itself; a CAT naming it holds only where its helpers are"
                    if True in negated:
                        holds = f"!{label} holds on every node"
                        if False in negated:
                            holds = f"{label} never holds and {holds}"
                    self.warnings.append(Issue(path, f"label {label!r} is carried by no node: {holds}{hint}"))
            for cap, kinds in named_caps.items():
                if complete_team and cap not in team_caps and cap not in self.similar:
                    effects = []
                    if "part" in kinds:
                        effects.append(
                            f"no helper can ever meet a {{{cap},m}} part, and a {{{cap},m}} limit never binds"
                        )
                    if "count" in kinds:
                        effects.append(
                            f"count({cap} @ ...) is 0 at every node: '>= m' never holds for m >= 1"
                        )
                    said = "; ".join(effects) + _hint(cap, team_caps)
                    self.warnings.append(Issue(path, f"capability {cap!r} is held by no agent: {said}"))


def _helped_labels(path: str, task: Formula, drafts: Sequence[_AgentDraft]) -> set[str]:
    """The labels of agent ``path``'s un-negated CATs that can hold through helpers alone: an aug part
    ``{c,m}`` with at least m OTHER agents that have c (n_j counts the others, docs/design.md §3.2)."""
    match = re.fullmatch(r"agents\[(\d+)\]\.task", path)
    if match is None:  # a team task: its atoms are counts, not CATs
        return set()
    j = int(match.group(1))
    found = set()
    for cat in cats(task):
        if cat.aug is None or cat.negated:
            continue
        others = sum(cat.aug.capability in (d.capabilities or ()) for i, d in enumerate(drafts) if i != j)
        if others >= cat.aug.count:
            found.add(cat.label)
    return found


def _names(task: Formula) -> tuple[dict[str, set[bool]], dict[str, set[str]]]:
    """The labels a task names, each with how (negated or not), and the capabilities, each with where (a
    CAT ``part`` or a team ``count``), in order (CATs and team atoms alike)."""
    labels: dict[str, set[bool]] = {}
    caps: dict[str, set[str]] = {}
    for cat in cats(task):
        labels.setdefault(cat.label, set()).add(cat.negated)
        for part in (cat.aug, cat.al):
            if part is not None:
                caps.setdefault(part.capability, set()).add("part")
    for atom in team_atoms(task):
        labels.setdefault(atom.label, set()).add(atom.negated)
        if isinstance(atom, Count):
            caps.setdefault(atom.capability, set()).add("count")
    return labels, caps


def _in_file_order(issues: list[Issue]) -> list[Issue]:
    """The issues sorted by where they point: unknown top-level fields, the environment, each agent in
    turn, the options, the problem as a whole (stable, so each part keeps the order it was checked in)."""
    sections = {name: i for i, name in enumerate(ProblemSpec.model_fields)}

    def key(issue: Issue) -> tuple[int, int]:
        match = re.match(r"(\w+)(?:\[(\d+)\])?", issue.path)
        if match is None:  # "(root)": limits on the whole problem
            return len(sections), 0
        section = sections.get(match.group(1), -1)
        return section, int(match.group(2) or 0)

    return sorted(issues, key=key)


def _hint(name: str, candidates: Collection[str]) -> str:
    guess = closest(name, candidates)
    return f" (did you mean {guess!r}?)" if guess is not None else ""


def _quiet(read: Callable[[Any], Any], value: Any) -> Any:
    """``read(value)``, or None where it fails (its errors were recorded already)."""
    try:
        return read(value)
    except ValidationError:
        return None


def json_type(value: Any) -> str:
    """A parsed JSON value's type as a sentence names it: "an object", "a list", "a string", "null"..."""
    names = {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}
    return names.get(type(value), "a number")
