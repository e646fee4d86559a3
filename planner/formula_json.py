"""The JSON tree form of a formula (docs/design.md §2: a task may be "the same formula as a JSON tree").

Clients that build formulas programmatically send this form instead of text; :func:`formula_to_json` and
:func:`formula_from_json` convert both ways, and ``formula_from_json(formula_to_json(f)) == f`` for every
tree.

The form
--------

Every node is a JSON object with an ``"op"`` key; the other keys depend on the op, and no other key is
allowed::

    {"op": "true"}
    {"op": "false"}
    {"op": "cat", "label": "Water", "negated": true,
     "aug": {"capability": "carry", "count": 1}, "al": {"capability": "wheels", "count": 1}}
    {"op": "not", "arg": X}
    {"op": "and", "args": [X, Y, ...]}              also "or"
    {"op": "implies", "args": [X, Y]}               X -> Y
    {"op": "eventually", "interval": [a, b], "arg": X}   F[a,b] X; also "always" (G)
    {"op": "until", "interval": [a, b], "args": [X, Y]}  X U[a,b] Y

* ``cat`` is the CAT ``<label, {aug}, {al}>`` of the paper's Definition 1. ``label`` is a non-empty string.
  ``negated`` (default ``false``) is a boolean; ``aug`` and ``al`` are optional (``null`` also means absent),
  each an object with exactly ``capability`` (a non-empty string) and ``count`` (an integer >= 0).
* A team task (docs/design.md §10.1; ``formula_from_json(obj, team=True)``) has, instead of ``cat``::

    {"op": "count", "capability": "inspect", "label": "Bridge", "negated": false, "at_least": 1}
    {"op": "count", "capability": "wheels", "label": "Bridge", "at_most": 0}
    {"op": "agent", "agent": "drone", "label": "Bridge", "negated": false}

  ``count`` has exactly one of ``at_least`` and ``at_most`` (an integer >= 0); ``negated`` defaults to
  ``false``. Either mode refuses the other's atoms with an issue at ``op``.
* ``and`` / ``or`` take two or more ``args``, folded to the left: ``[a, b, c]`` is ``(a & b) & c``.
  ``implies`` and ``until`` take exactly two.
* ``interval`` is ``[a, b]``: two integers with ``0 <= a <= b``.
* Every integer is at most :data:`planner.syntax.MAX_NUMBER`; ``true``/``false`` are not integers.
* Op aliases accepted on input: ``"F"`` (eventually), ``"G"`` (always), ``"U"`` (until), ``"!"`` (not),
  ``"&"`` (and), ``"|"`` (or), ``"->"`` (implies).

On output, ops are always the long names, ``negated`` is always present, ``aug`` / ``al`` only when the part
exists, and ``and`` / ``or`` always have exactly two ``args`` (the tree is binary).

Errors: :func:`formula_from_json` raises one :class:`~planner.errors.ProblemError` listing every problem
found, each :class:`~planner.errors.Issue` with a path relative to the tree's root, such as ``op``,
``args[1].interval``, ``args[0].arg.aug.count``, or ``(root)`` for the root object itself. Both functions walk
the tree with explicit stacks, and the depth of the resulting tree is checked while walking, so a 10,000-deep
JSON tree earns an issue, never a ``RecursionError``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from planner.errors import Issue, ProblemError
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
    children,
)
from planner.syntax import DEFAULT_MAX_DEPTH, MAX_NUMBER

__all__ = ["OPS", "OP_ALIASES", "formula_from_json", "formula_to_json"]

OP_ALIASES = {
    "F": "eventually",
    "G": "always",
    "U": "until",
    "!": "not",
    "&": "and",
    "|": "or",
    "->": "implies",
}
"""Short op names accepted on input, and the long name each stands for."""

OPS: Mapping[str, frozenset[str]] = {
    "true": frozenset({"op"}),
    "false": frozenset({"op"}),
    "cat": frozenset({"op", "label", "negated", "aug", "al"}),
    "count": frozenset({"op", "capability", "label", "negated", "at_least", "at_most"}),
    "agent": frozenset({"op", "agent", "label", "negated"}),
    "not": frozenset({"op", "arg"}),
    "and": frozenset({"op", "args"}),
    "or": frozenset({"op", "args"}),
    "implies": frozenset({"op", "args"}),
    "eventually": frozenset({"op", "interval", "arg"}),
    "always": frozenset({"op", "interval", "arg"}),
    "until": frozenset({"op", "interval", "args"}),
}
"""Every op and the keys its node may have."""

_REQUIRED: Mapping[str, tuple[str, ...]] = {
    "true": (),
    "false": (),
    "cat": ("label",),
    "count": ("capability", "label"),
    "agent": ("agent", "label"),
    "not": ("arg",),
    "and": ("args",),
    "or": ("args",),
    "implies": ("args",),
    "eventually": ("interval", "arg"),
    "always": ("interval", "arg"),
    "until": ("interval", "args"),
}


# --- to JSON ----------------------------------------------------------------------------------------------


def _part_json(part: Part) -> dict[str, Any]:
    return {"capability": part.capability, "count": part.count}


def _node_json(node: Formula, kids: list[dict[str, Any]]) -> dict[str, Any]:
    match node:
        case TrueF():
            return {"op": "true"}
        case FalseF():
            return {"op": "false"}
        case Cat(label, negated, aug, al):
            out: dict[str, Any] = {"op": "cat", "label": label, "negated": negated}
            if aug is not None:
                out["aug"] = _part_json(aug)
            if al is not None:
                out["al"] = _part_json(al)
            return out
        case Count(capability, label, count, at_most, negated):
            bound = "at_most" if at_most else "at_least"
            return {"op": "count", "capability": capability, "label": label, "negated": negated, bound: count}
        case AgentAt(agent, label, negated):
            return {"op": "agent", "agent": agent, "label": label, "negated": negated}
        case Not():
            return {"op": "not", "arg": kids[0]}
        case And():
            return {"op": "and", "args": kids}
        case Or():
            return {"op": "or", "args": kids}
        case Implies():
            return {"op": "implies", "args": kids}
        case Eventually(a, b, _):
            return {"op": "eventually", "interval": [a, b], "arg": kids[0]}
        case Always(a, b, _):
            return {"op": "always", "interval": [a, b], "arg": kids[0]}
        case Until(a, b, _, _):
            return {"op": "until", "interval": [a, b], "args": kids}
    raise TypeError(f"not a formula node: {node!r}")  # pragma: no cover - the Formula union is closed


def formula_to_json(formula: Formula) -> dict[str, Any]:
    """The JSON tree form of ``formula`` (see the module docstring); iterative, so safe on any depth."""
    # Pre-order list of (node, indices of its children in the list); built in reverse, children first.
    order: list[tuple[Formula, list[int]]] = []
    stack: list[tuple[Formula, int | None]] = [(formula, None)]
    while stack:
        node, parent = stack.pop()
        index = len(order)
        order.append((node, []))
        if parent is not None:
            order[parent][1].append(index)
        stack.extend((child, index) for child in reversed(children(node)))
    built: list[dict[str, Any]] = [{} for _ in order]
    for index in range(len(order) - 1, -1, -1):
        node, kid_indices = order[index]
        built[index] = _node_json(node, [built[k] for k in kid_indices])
    return built[0]


# --- from JSON --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Path:
    """A location in the JSON tree, kept as a link to its parent so that walking a deep tree costs O(1) per
    node; only the paths of issues are ever rendered."""

    parent: _Path | None = None
    key: str | int = ""

    def join(self, key: str | int) -> _Path:
        return _Path(self, key)

    def render(self) -> str:
        """``args[0].arg.aug.count``; ``(root)`` for the root itself."""
        keys: list[str | int] = []
        node: _Path | None = self
        while node is not None and node.parent is not None:
            keys.append(node.key)
            node = node.parent
        out = ""
        for key in reversed(keys):
            out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else key)
        return out or "(root)"


_ROOT = _Path()


def _json_type(value: object) -> str:
    """The JSON name of a value's type, for messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list | tuple):
        return "array"
    if isinstance(value, Mapping):
        return "object"
    return type(value).__name__


@dataclass
class _Entry:
    """One node of the JSON tree met in the walk: its op, its scalar fields and its children's entries."""

    op: str
    kids: list[int] = field(default_factory=list)
    cat: Cat | Count | AgentAt | None = None
    """The atom of a ``cat``, ``count`` or ``agent`` node."""
    interval: tuple[int, int] = (0, 0)


@dataclass
class _Reader:
    """Walks a JSON tree iteratively, recording every issue, then builds the formula bottom-up."""

    max_depth: int
    team: bool = False
    """Reading a team task: ``count`` and ``agent`` atoms, no ``cat`` (docs/design.md §10.1)."""
    issues: list[Issue] = field(default_factory=list)
    entries: list[_Entry] = field(default_factory=list)
    too_deep: bool = False

    def issue(self, path: _Path, message: str) -> None:
        self.issues.append(Issue(path.render(), message))

    def read(self, obj: object) -> Formula:
        # Work items: (JSON value, path, depth of the node in the resulting tree, parent entry index).
        stack: list[tuple[object, _Path, int, int | None]] = [(obj, _ROOT, 1, None)]
        while stack:
            value, path, level, parent = stack.pop()
            if level > self.max_depth:
                if not self.too_deep:  # one issue is enough: every deeper node is the same problem
                    self.too_deep = True
                    self.issue(path, f"formula nests more than {self.max_depth} deep")
                continue
            entry = self.node(value, path)
            index = len(self.entries)
            self.entries.append(entry)
            if parent is not None:
                self.entries[parent].kids.append(index)
            kids = self.kids(value, path, entry.op) if isinstance(value, Mapping) and entry.op != "?" else []
            # An n-ary and/or folds to the left: args 0 and 1 sit n-1 levels down, arg i >= 2 sits n-i down.
            n = len(kids)
            for i in range(n - 1, -1, -1):
                child, child_path = kids[i]
                offset = max(1, n - max(i, 1)) if entry.op in {"and", "or"} else 1
                stack.append((child, child_path, level + offset, index))
        if self.issues:
            raise ProblemError(self.issues)
        return self.build()

    def node(self, value: object, path: _Path) -> _Entry:
        """Check one node's op, keys and scalar fields; its children are checked when popped."""
        bad = _Entry("?")
        if not isinstance(value, Mapping):
            self.issue(path, f"expected a formula object with an 'op' key, got {_json_type(value)}")
            return bad
        if "op" not in value:
            self.issue(path.join("op"), "missing key 'op'")
            return bad
        raw_op = value["op"]
        if not isinstance(raw_op, str):
            self.issue(path.join("op"), f"expected a string, got {_json_type(raw_op)}")
            return bad
        op = OP_ALIASES.get(raw_op, raw_op)
        if op not in OPS:
            names = ", ".join(OPS)
            aliases = ", ".join(OP_ALIASES)
            self.issue(
                path.join("op"), f"unknown op {raw_op!r}: expected one of {names} (or an alias: {aliases})"
            )
            return bad
        allowed = OPS[op]
        for key in value:
            if key not in allowed:
                self.issue(path.join(str(key)), f"unknown key {key!r} for op {op!r}")
        ok = True
        for key in _REQUIRED[op]:
            if key not in value:
                self.issue(path.join(key), f"missing key {key!r} for op {op!r}")
                ok = False
        entry = _Entry(op)
        if (op == "cat") == self.team and op in ("cat", "count", "agent"):
            self.issue(path.join("op"), _wrong_atom(op))
            return bad
        if op == "cat":
            entry.cat = self.cat(value, path) if ok else None
        elif op in ("count", "agent"):
            entry.cat = self.team_atom(value, path, op) if ok else None
        if "interval" in allowed and "interval" in value:
            entry.interval = self.interval(value["interval"], path.join("interval"))
        return entry

    def kids(self, value: Mapping[Any, Any], path: _Path, op: str) -> list[tuple[object, _Path]]:
        """The children of a node whose op is valid, with their paths; checks the arity of ``args``."""
        if "arg" in OPS[op] and "arg" in value:
            return [(value["arg"], path.join("arg"))]
        if "args" not in OPS[op] or "args" not in value:
            return []
        args = value["args"]
        args_path = path.join("args")
        if not isinstance(args, list | tuple):
            self.issue(args_path, f"expected an array of formulas, got {_json_type(args)}")
            return []
        if op in {"and", "or"} and len(args) < 2:
            self.issue(args_path, f"'{op}' needs at least 2 args, got {len(args)}")
        elif op in {"implies", "until"} and len(args) != 2:
            self.issue(args_path, f"'{op}' needs exactly 2 args, got {len(args)}")
        return [(arg, args_path.join(i)) for i, arg in enumerate(args)]

    def number(self, value: object, path: _Path, what: str) -> int | None:
        if not isinstance(value, int) or isinstance(value, bool):  # JSON true/false are not integers
            self.issue(path, f"{what} must be an integer, got {_json_type(value)}")
            return None
        if value < 0:
            self.issue(path, f"{what} must be non-negative, got {value}")
            return None
        if value > MAX_NUMBER:
            self.issue(path, f"{what} {value} is larger than the limit {MAX_NUMBER}")
            return None
        return value

    def name(self, value: object, path: _Path, what: str) -> str | None:
        if not isinstance(value, str):
            self.issue(path, f"{what} must be a string, got {_json_type(value)}")
            return None
        if not value:
            self.issue(path, f"{what} cannot be empty")
            return None
        return value

    def interval(self, value: object, path: _Path) -> tuple[int, int]:
        if not isinstance(value, list | tuple) or len(value) != 2:
            shown = f"an array of {len(value)}" if isinstance(value, list | tuple) else _json_type(value)
            self.issue(path, f"an interval must be an array [a, b] of two integers, got {shown}")
            return (0, 0)
        a = self.number(value[0], path.join(0), "an interval bound")
        b = self.number(value[1], path.join(1), "an interval bound")
        if a is None or b is None:
            return (0, 0)
        if a > b:
            self.issue(path, f"interval start {a} is larger than its end {b}")
        return (a, b)

    def part(self, value: object, path: _Path) -> Part | None:
        if value is None:
            return None
        if not isinstance(value, Mapping):
            self.issue(path, f"a part must be an object {{capability, count}}, got {_json_type(value)}")
            return None
        for key in value:
            if key not in {"capability", "count"}:
                self.issue(path.join(str(key)), f"unknown key {key!r} in a part")
        for key in ("capability", "count"):
            if key not in value:
                self.issue(path.join(key), f"missing key {key!r} in a part")
        capability = count = None
        if "capability" in value:
            capability = self.name(value["capability"], path.join("capability"), "a capability")
        if "count" in value:
            count = self.number(value["count"], path.join("count"), "a count")
        if capability is None or count is None:
            return None
        return Part(capability, count)

    def cat(self, value: Mapping[Any, Any], path: _Path) -> Cat | None:
        label = self.name(value["label"], path.join("label"), "a label")
        negated = value.get("negated", False)
        if not isinstance(negated, bool):
            self.issue(path.join("negated"), f"'negated' must be true or false, got {_json_type(negated)}")
        aug = self.part(value.get("aug"), path.join("aug"))
        al = self.part(value.get("al"), path.join("al"))
        if label is None:
            return None
        return Cat(label, negated is True, aug, al)

    def team_atom(self, value: Mapping[Any, Any], path: _Path, op: str) -> Count | AgentAt | None:
        """A ``count`` or ``agent`` node's atom (docs/design.md §10.1), or None with its issues recorded."""
        subject_key = "capability" if op == "count" else "agent"
        subject = self.name(value[subject_key], path.join(subject_key), f"an {op} atom's {subject_key}")
        label = self.name(value["label"], path.join("label"), "a label")
        negated = value.get("negated", False)
        if not isinstance(negated, bool):
            self.issue(path.join("negated"), f"'negated' must be true or false, got {_json_type(negated)}")
        if op == "agent":
            return None if subject is None or label is None else AgentAt(subject, label, negated is True)
        bounds = [key for key in ("at_least", "at_most") if key in value]
        if len(bounds) != 1:
            self.issue(path, "a count atom needs exactly one of 'at_least' and 'at_most'")
            return None
        count = self.number(value[bounds[0]], path.join(bounds[0]), "a count")
        if subject is None or label is None or count is None:
            return None
        return Count(subject, label, count, bounds[0] == "at_most", negated is True)

    def build(self) -> Formula:
        """Turn the checked entries into formula nodes, children first (the entries are in pre-order)."""
        built: list[Formula | None] = [None] * len(self.entries)
        for index in range(len(self.entries) - 1, -1, -1):
            entry = self.entries[index]
            kids = [built[k] for k in entry.kids]
            built[index] = _build_node(entry, [kid for kid in kids if kid is not None])
        result = built[0]
        assert result is not None
        return result


def _build_node(entry: _Entry, kids: list[Formula]) -> Formula:
    a, b = entry.interval
    match entry.op:
        case "true":
            return TrueF()
        case "false":
            return FalseF()
        case "cat" | "count" | "agent":
            assert entry.cat is not None  # an invalid atom recorded an issue, so build() is never reached
            return entry.cat
        case "not":
            return Not(kids[0])
        case "eventually":
            return Eventually(a, b, kids[0])
        case "always":
            return Always(a, b, kids[0])
        case "until":
            return Until(a, b, kids[0], kids[1])
        case "implies":
            return Implies(kids[0], kids[1])
    folded = kids[0]
    for kid in kids[1:]:  # and / or: fold to the left
        folded = And(folded, kid) if entry.op == "and" else Or(folded, kid)
    return folded


def _wrong_atom(op: str) -> str:
    if op == "cat":
        return (
            "a 'cat' is judged for one agent, so it cannot stand in a team task; a team task's atoms are "
            "'count' and 'agent'"
        )
    return f"the {op!r} atom counts the team, so it belongs in a team task (team_tasks[].task)"


def formula_from_json(obj: object, *, max_depth: int = DEFAULT_MAX_DEPTH, team: bool = False) -> Formula:
    """Read the JSON tree form (see the module docstring) into a formula tree (``team``: a team task's).

    ``max_depth`` caps the height of the resulting tree (an n-ary ``and`` counts as the n-1 binary nodes it
    folds into). Raises :class:`~planner.errors.ProblemError` listing every problem found, with paths relative
    to the tree's root. Iterative: no input depth can cause a ``RecursionError``.
    """
    return _Reader(max_depth, team).read(obj)
