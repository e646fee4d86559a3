"""Formula text (docs/design.md §3.1): :func:`parse` text into a formula tree, :func:`to_text` back.

Grammar (docs/design.md §3.1, the paper's MTL grammar plus its Definition 1 for CATs)::

    phi  := 'true' | 'false' | cat | '!' phi | phi '&' phi | phi '|' phi | phi '->' phi
          | 'F' '[' a ',' b ']' phi | 'G' '[' a ',' b ']' phi | phi 'U' '[' a ',' b ']' phi | '(' phi ')'
    cat  := '<' ['!'] label [',' part [',' part]] '>'
    part := '{' '}' | '{' capability ',' count '}'

Precedence from loose to tight: ``->`` (right-associative: ``a -> b -> c`` is ``a -> (b -> c)``), ``|``
(left), ``&`` (left), ``U`` (right-associative: ``a U[0,1] b U[0,2] c`` is ``a U[0,1] (b U[0,2] c)``), then
the prefix operators ``! F G``, which bind tightest: ``F[0,2] <a> U[0,3] <b>`` is ``(F[0,2] <a>) U[0,3] <b>``
and ``!<a> & <b>`` is ``(!<a>) & <b>``.

Aliases: ``&&`` and ``∧`` for ``&``; ``||`` and ``∨`` for ``|``; ``~`` and ``¬`` for ``!`` (also as the
negation inside a CAT, ``<~Water>``); ``=>`` and ``→`` for ``->``; ``◇`` for ``F``; ``□`` for ``G``.

Labels and capabilities are identifiers (letters, digits and ``_``, not starting with a digit) or
double-quoted strings with the escapes ``\\"`` and ``\\\\`` (``<"Village 1">``); they may not be empty.
``true``, ``false``, ``F``, ``G`` and ``U`` are keywords only outside ``<...>``: ``<F>`` is the label ``F``
and ``{G,1}`` the capability ``G``. Interval bounds and counts are non-negative integers no larger than
:data:`MAX_NUMBER`, and an interval ``[a,b]`` needs ``a <= b``. A part written ``{}`` is absent:
``<Goal, {}, {wheels,1}>`` has no augmenting part and an availability-limiting part ``{wheels,1}``.

Team tasks (docs/design.md §10.1) have two more atoms, and no CATs: ``count(c @ pi) >= m`` and
``count(c @ pi) <= m`` (also ``≥``, ``≤``; ``!pi`` negates the label) and ``agent(a @ pi)``. ``count`` and
``agent`` are keywords only where a formula may start. ``parse(text, team=True)`` reads a team task; either
mode refuses the other's atoms with a positioned error.

Why lark's LALR(1) parser, with the transformer applied inline while parsing:

* exact error positions: every token carries its character offset, and an LALR parser detects an error at
  the first token that cannot continue any valid formula, so the position we report is exactly that token
  (and the set of tokens the parser would have accepted turns into a plain-words "expected ..." message);
* declarative precedence: the precedence and associativity above are the shape of the grammar below, one rule
  per level, instead of being spread through hand-written code;
* no recursion on deep input: the LALR parser keeps its stack in a list and the inline transformer builds
  each tree node the moment its rule is reduced, so ``"!" * 10000 + "<a>"`` never recurses in Python. Each
  node is built with its depth, and the depth limit is enforced right there, before the tree is ever handed
  to anything recursive (dataclass ``==`` and ``hash`` are recursive, and so are most consumers).

:func:`parse` raises only :class:`~planner.errors.FormulaSyntaxError`, for any ``str`` input: lark's
exceptions are translated at this boundary.

:func:`to_text` writes the canonical text (the plan JSON and the API use it), parenthesising only where
precedence or associativity demands, so that ``parse(to_text(f)) == f`` for every tree ``f``. It walks the
tree with an explicit stack, so it never recurses either.
"""

from __future__ import annotations

import contextvars
import re
import threading
from dataclasses import dataclass
from typing import Any, NoReturn

from lark import Lark, Token, Transformer
from lark.exceptions import LarkError, UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from planner.errors import FormulaSyntaxError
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
)

__all__ = ["DEFAULT_MAX_DEPTH", "KEYWORDS", "MAX_NUMBER", "parse", "quote_name", "to_text"]

DEFAULT_MAX_DEPTH = 100
"""Default cap on how deep a formula may nest (tree height, and separately parenthesis nesting)."""

MAX_NUMBER = 2**31 - 1
"""Largest interval bound or count accepted (keeps every number a 32-bit integer for the solvers)."""

KEYWORDS = frozenset({"true", "false", "F", "G", "U"})
"""Words that are keywords outside ``<...>``; :func:`to_text` quotes names spelled like them."""

_IDENTIFIER = re.compile(r"[^\W\d]\w*")
"""A plain name: a letter or ``_`` first, then letters, digits and ``_`` (Unicode letters included)."""

# Grammar of docs/design.md §3.1, one rule per precedence level (loosest first). Each terminal is named so the
# parser's "expected" sets can be turned into plain words (see _TERMINAL_WORDS) and so the callbacks see the
# operator tokens, whose positions they need.
_GRAMMAR = r"""
    ?start: implies

    ?implies: disj
            | disj IMPLIES implies         -> implies_op
    ?disj: conj
         | disj OR conj                    -> or_op
    ?conj: until
         | conj AND until                  -> and_op
    ?until: prefix
          | prefix UNTIL interval until    -> until_op
    ?prefix: atom
           | NOT prefix                    -> not_op
           | EVENTUALLY interval prefix    -> eventually_op
           | ALWAYS interval prefix        -> always_op
    ?atom: TRUE                            -> true_op
         | FALSE                           -> false_op
         | cat
         | count
         | agent_at
         | LPAR implies RPAR               -> group

    cat: LANGLE NOT? name (COMMA part (COMMA part)?)? RANGLE
    count: COUNT LPAR name AT NOT? name RPAR COMPARE NUMBER
    agent_at: AGENT LPAR name AT NOT? name RPAR
    part: LBRACE RBRACE
        | LBRACE name COMMA NUMBER RBRACE
    name: IDENT | STRING
    interval: LBRACKET NUMBER COMMA NUMBER RBRACKET

    IMPLIES: "->" | "=>" | "→"
    OR: "||" | "|" | "∨"
    AND: "&&" | "&" | "∧"
    NOT: "!" | "~" | "¬"
    UNTIL: "U"
    EVENTUALLY: "F" | "◇"
    ALWAYS: "G" | "□"
    TRUE: "true"
    COUNT: "count"
    AGENT: "agent"
    AT: "@"
    COMPARE: ">=" | "<=" | "≥" | "≤"
    FALSE: "false"
    LPAR: "("
    RPAR: ")"
    LANGLE: "<"
    RANGLE: ">"
    LBRACE: "{"
    RBRACE: "}"
    LBRACKET: "["
    RBRACKET: "]"
    COMMA: ","
    NUMBER: /[0-9]+/
    IDENT: /[^\W\d]\w*/
    STRING: /"(?:[^"\\]|\\["\\])*"/

    %ignore /\s+/
"""

# Terminals that can start a formula: when the parser expects any of them, we say "a formula".
_FORMULA_STARTS = frozenset(
    {"NOT", "EVENTUALLY", "ALWAYS", "TRUE", "FALSE", "LANGLE", "LPAR", "COUNT", "AGENT"}
)
_BINARY_OPERATORS = frozenset({"IMPLIES", "OR", "AND", "UNTIL"})
_TERMINAL_WORDS = {
    "RPAR": "')'",
    "RANGLE": "'>'",
    "LBRACE": "'{'",
    "RBRACE": "'}'",
    "LBRACKET": "'['",
    "RBRACKET": "']'",
    "COMMA": "','",
    "NUMBER": "a non-negative integer",
    "NOT": "'!'",
    "AT": "'@'",
    "COMPARE": "'>=' or '<='",
    "LPAR": "'('",
}
_TOKEN_WORDS = {
    "IDENT": "name",
    "STRING": "quoted string",
    "NUMBER": "number",
}

_max_depth: contextvars.ContextVar[int] = contextvars.ContextVar("planner_syntax_max_depth")
"""The depth limit of the parse in progress (the inline transformer is shared by every parse)."""
_team: contextvars.ContextVar[bool] = contextvars.ContextVar("planner_syntax_team", default=False)
"""Whether the parse in progress reads a team task (count/agent atoms) or an agent's task (CATs)."""

_TEAM_ATOMS_ELSEWHERE = (
    "{what} counts the team, so it belongs in a team task (team_tasks[].task), not in an agent's task"
)
_CAT_IN_TEAM_TASK = (
    "a CAT <...> is judged for one agent, so it cannot stand in a team task; a team task's atoms are "
    "count(capability @ label) >= m, count(capability @ label) <= m and agent(id @ label)"
)


@dataclass(frozen=True, slots=True)
class _Built:
    """A formula built during the parse, with what the depth check needs: its height, its parenthesis
    nesting and the position where its text starts."""

    formula: Formula
    depth: int
    parens: int
    position: int


@dataclass(frozen=True, slots=True)
class _Name:
    value: str
    position: int


class _BuildError(Exception):
    """Raised by a callback for an error the grammar cannot express (a > b, too deep, empty name)."""

    def __init__(self, message: str, position: int) -> None:
        super().__init__(message)
        self.message = message
        self.position = position


def _number(token: Token) -> int:
    # Checked on the digit string first: int() of a string longer than ~4300 digits raises ValueError.
    digits = str(token).lstrip("0") or "0"
    if len(digits) > len(str(MAX_NUMBER)) or int(digits) > MAX_NUMBER:
        raise _BuildError(f"number {_shorten(str(token))} is larger than the limit {MAX_NUMBER}", _pos(token))
    return int(digits)


def _pos(token: Token) -> int:
    start = token.start_pos
    return start if isinstance(start, int) else 0


def _shorten(text: str, limit: int = 20) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def _unescape(token: Token) -> str:
    """The value of a quoted name: strip the quotes, undo ``\\"`` and ``\\\\`` (the only escapes)."""
    return re.sub(r"\\(.)", r"\1", str(token)[1:-1], flags=re.DOTALL)


class _Build(Transformer[Token, Any]):
    """The inline transformer: one callback per grammar rule, each building one tree node.

    Every node records its height and the callback refuses a node that would exceed the parse's depth limit,
    so no tree deeper than the limit is ever completed (DESIGN: refuse deep input before it reaches anything
    recursive). Parentheses add no tree node, but their nesting is capped the same way.
    """

    @staticmethod
    def _node(formula: Formula, position: int, *kids: _Built) -> _Built:
        depth = 1 + max((kid.depth for kid in kids), default=0)
        nesting = max((kid.parens for kid in kids), default=0)
        limit = _max_depth.get()
        if depth > limit:
            raise _BuildError(f"formula nests more than {limit} deep", position)
        return _Built(formula, depth, nesting, position)

    def true_op(self, items: list[Any]) -> _Built:
        return self._node(TrueF(), _pos(items[0]))

    def false_op(self, items: list[Any]) -> _Built:
        return self._node(FalseF(), _pos(items[0]))

    def group(self, items: list[Any]) -> _Built:
        inner: _Built = items[1]
        parens = inner.parens + 1
        limit = _max_depth.get()
        if parens > limit:
            raise _BuildError(f"parentheses nest more than {limit} deep", _pos(items[0]))
        # The group keeps the position of its "(" so that errors about an enclosing node point at the text
        # the reader sees, but it is the same tree node as its content.
        return _Built(inner.formula, inner.depth, parens, _pos(items[0]))

    def name(self, items: list[Token]) -> _Name:
        token = items[0]
        value = _unescape(token) if token.type == "STRING" else str(token)
        if not value:
            raise _BuildError("a name cannot be empty", _pos(token))
        return _Name(value, _pos(token))

    def part(self, items: list[Any]) -> Part | None:
        if len(items) == 2:  # '{' '}': the part is absent
            return None
        capability: _Name = items[1]
        return Part(capability.value, _number(items[3]))

    def interval(self, items: list[Token]) -> tuple[int, int]:
        a, b = _number(items[1]), _number(items[3])
        if a > b:
            raise _BuildError(f"interval start {a} is larger than its end {b}", _pos(items[1]))
        return a, b

    def cat(self, items: list[Any]) -> _Built:
        negated = isinstance(items[1], Token) and items[1].type == "NOT"
        label = next(item for item in items if isinstance(item, _Name))
        parts = [item for item in items if isinstance(item, Part) or item is None]
        aug = parts[0] if parts else None
        al = parts[1] if len(parts) > 1 else None
        if _team.get():
            raise _BuildError(_CAT_IN_TEAM_TASK, _pos(items[0]))
        return self._node(Cat(label.value, negated, aug, al), _pos(items[0]))

    @staticmethod
    def _team_atom(items: list[Any], what: str) -> tuple[str, str, bool]:
        """The (subject, label, negated) of ``count(...)`` or ``agent(...)``, refused outside a team task."""
        if not _team.get():
            raise _BuildError(_TEAM_ATOMS_ELSEWHERE.format(what=what), _pos(items[0]))
        subject, label = (item for item in items if isinstance(item, _Name))
        negated = any(isinstance(item, Token) and item.type == "NOT" for item in items)
        return subject.value, label.value, negated

    def count(self, items: list[Any]) -> _Built:
        capability, label, negated = self._team_atom(items, "count(...)")
        compare = str(items[-2])
        at_most = compare in ("<=", "≤")
        return self._node(Count(capability, label, _number(items[-1]), at_most, negated), _pos(items[0]))

    def agent_at(self, items: list[Any]) -> _Built:
        agent, label, negated = self._team_atom(items, "agent(...)")
        return self._node(AgentAt(agent, label, negated), _pos(items[0]))

    def not_op(self, items: list[Any]) -> _Built:
        child: _Built = items[1]
        return self._node(Not(child.formula), _pos(items[0]), child)

    def eventually_op(self, items: list[Any]) -> _Built:
        (a, b), child = items[1], items[2]
        return self._node(Eventually(a, b, child.formula), _pos(items[0]), child)

    def always_op(self, items: list[Any]) -> _Built:
        (a, b), child = items[1], items[2]
        return self._node(Always(a, b, child.formula), _pos(items[0]), child)

    def until_op(self, items: list[Any]) -> _Built:
        left, (a, b), right = items[0], items[2], items[3]
        return self._node(Until(a, b, left.formula, right.formula), left.position, left, right)

    def and_op(self, items: list[Any]) -> _Built:
        left, right = items[0], items[2]
        return self._node(And(left.formula, right.formula), left.position, left, right)

    def or_op(self, items: list[Any]) -> _Built:
        left, right = items[0], items[2]
        return self._node(Or(left.formula, right.formula), left.position, left, right)

    def implies_op(self, items: list[Any]) -> _Built:
        left, right = items[0], items[2]
        return self._node(Implies(left.formula, right.formula), left.position, left, right)


_built_parser: list[Lark] = []
_parser_lock = threading.Lock()


def _parser() -> Lark:
    """The one parser instance, built on first use (grammar analysis takes a few milliseconds).

    Built under a lock: the API's request threads parse at once as soon as it starts, and lark reads its
    grammar with ``ast.literal_eval``, which two threads must not run together on CPython 3.11 (the AST
    recursion-depth count is shared: "SystemError: AST constructor recursion depth mismatch", CPython
    gh-106905). A fresh-clone run of the test suite met it: a valid formula answered with 422.
    """
    if not _built_parser:
        with _parser_lock:
            if not _built_parser:
                built = Lark(
                    _GRAMMAR,
                    parser="lalr",
                    lexer="contextual",
                    transformer=_Build(),
                    maybe_placeholders=False,
                )
                _built_parser.append(built)
    return _built_parser[0]


def parse(text: str, *, max_depth: int = DEFAULT_MAX_DEPTH, team: bool = False) -> Formula:
    """Parse formula text (docs/design.md §3.1) into a formula tree.

    ``team`` reads a team task (docs/design.md §10.1): ``count(...)`` and ``agent(...)`` atoms, no CATs.

    ``max_depth`` caps the tree's height (an atom has height 1) and, separately, how deep parentheses nest.
    Raises :class:`~planner.errors.FormulaSyntaxError`, with the exact 0-based character position, for every
    text that is not a formula; no other exception escapes for ``str`` input.
    """
    if not text.strip():
        raise FormulaSyntaxError("empty formula: expected a formula", text, 0)
    token = _max_depth.set(max_depth)
    mode = _team.set(team)
    try:
        built = _parser().parse(text)
    except _BuildError as exc:
        raise FormulaSyntaxError(exc.message, text, exc.position) from exc
    except UnexpectedInput as exc:
        _translate(exc, text)
    except LarkError as exc:  # pragma: no cover - lark's other errors mean a bug in the grammar above
        raise FormulaSyntaxError(f"cannot parse the formula ({exc})", text, 0) from exc
    finally:
        _max_depth.reset(token)
        _team.reset(mode)
    if not isinstance(built, _Built):  # pragma: no cover - every start rule builds a node
        raise FormulaSyntaxError("expected a formula", text, 0)
    return built.formula


def _translate(exc: UnexpectedInput, text: str) -> NoReturn:
    """Turn one of lark's parse errors into a FormulaSyntaxError with a plain-words message."""
    if isinstance(exc, UnexpectedToken):
        token = exc.token
        expected = _expected_words(_acceptable(exc, exc.expected))
        if token.type == "$END":
            raise FormulaSyntaxError(f"unexpected end of input: {expected}", text, len(text)) from exc
        what = _describe_token(token)
        hint = ""
        if token.type in {"IDENT", "STRING"} and "a formula" in expected:
            hint = f" (a label goes inside <...>, as in <{_shorten(str(token))}>)"
        raise FormulaSyntaxError(f"unexpected {what}: {expected}{hint}", text, _pos(token)) from exc
    if isinstance(exc, UnexpectedCharacters):
        position = exc.pos_in_stream if isinstance(exc.pos_in_stream, int) else 0
        char = text[position] if 0 <= position < len(text) else ""
        if char == '"':
            _quoted_string_error(text, position, exc)
        expected = _expected_words(_acceptable(exc, exc.allowed or set()))
        raise FormulaSyntaxError(f"unexpected character {char!r}: {expected}", text, position) from exc
    raise FormulaSyntaxError("unexpected end of input: expected more", text, len(text)) from exc


def _acceptable(exc: UnexpectedInput, fallback: set[str] | frozenset[str]) -> set[str]:
    """The terminals that could really come next.

    An LALR state's lookahead set is a superset (states are merged, so ``)`` shows up even with no ``(``
    open), so we ask lark's interactive parser, which tries each terminal on a copy of the parser's stacks
    with the callbacks switched off.
    """
    interactive = getattr(exc, "interactive_parser", None)
    if interactive is None:
        return set(fallback)
    try:
        found = set(interactive.accepts())
    except LarkError:  # pragma: no cover - accepts() only feeds terminals the state itself lists
        return set(fallback)
    if found and found <= {"$END", "RPAR"}:
        # The parser has already reduced a complete (sub-)formula on the bad lookahead; before that reduction
        # a binary operator could have continued it, so say so.
        found |= _BINARY_OPERATORS
    return found


def _quoted_string_error(text: str, start: int, exc: Exception) -> NoReturn:
    """Say what is wrong with the quoted string opened at ``start`` (the lexer only knows it failed)."""
    i = start + 1
    while i < len(text):
        char = text[i]
        if char == '"':
            break
        if char == "\\":
            if i + 1 < len(text) and text[i + 1] in '"\\':
                i += 2
                continue
            escaped = text[i + 1] if i + 1 < len(text) else "end of input"
            raise FormulaSyntaxError(
                f'invalid escape in quoted string: only \\" and \\\\ are allowed, not \\{escaped}', text, i
            ) from exc
        i += 1
    else:
        raise FormulaSyntaxError("unterminated quoted string", text, start) from exc
    # pragma: no cover - unreachable: the scan above accepts exactly what the STRING terminal matches, and a
    # matching string where none may stand is reported by the lexer as an unexpected token instead.
    raise FormulaSyntaxError("unexpected quoted string: a label goes inside <...>", text, start) from exc


def _expected_words(names: set[str] | frozenset[str]) -> str:
    """The parser's set of acceptable terminals, in plain words: ``expected a formula``, ``expected ']'``."""
    names = set(names)
    words: list[str] = []
    if names & _FORMULA_STARTS and {"TRUE", "LANGLE"} <= names:
        words.append("a formula")
        names -= _FORMULA_STARTS
    if names & {"IDENT", "STRING"}:
        words.append("a capability or '}'" if "RBRACE" in names else "a label")
        names -= {"IDENT", "STRING", "RBRACE"}
        names.discard("NOT")  # '<' may be followed by '!' or a label: "a label" says enough
    if names & _BINARY_OPERATORS:
        words.append("an operator")
        names -= _BINARY_OPERATORS
    closing = "$END" in names
    names.discard("$END")
    words.extend(_TERMINAL_WORDS.get(name, name) for name in sorted(names, key=_word_order))
    if closing:
        words.append("the end of input")
    if not words:
        return "expected nothing more"
    if len(words) == 1:
        return f"expected {words[0]}"
    return "expected " + ", ".join(words[:-1]) + " or " + words[-1]


def _word_order(name: str) -> tuple[int, str]:
    return (0 if name == "RPAR" else 1, name)


def _describe_token(token: Token) -> str:
    kind = _TOKEN_WORDS.get(token.type)
    shown = _shorten(str(token))
    if token.type == "IDENT" and shown in KEYWORDS:
        # The error-reporting lexer, which knows every terminal at once, reads a lone 'F' as a name.
        return repr(shown)
    if token.type == "STRING":
        return f"{kind} {shown}"
    return f"{kind} {shown!r}" if kind else repr(shown)


# --- printing -----------------------------------------------------------------------------------------------

# Binding strength of each operator (docs/design.md §3.1, loosest first); atoms bind tightest of all.
_IMPLIES, _OR, _AND, _UNTIL, _PREFIX, _ATOM = range(1, 7)


def quote_name(name: str) -> str:
    """A label or capability as the text syntax writes it: bare if a plain identifier that is no keyword,
    otherwise double-quoted with ``"`` and ``\\`` escaped."""
    if _IDENTIFIER.fullmatch(name) and name not in KEYWORDS:
        return name
    return '"' + name.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _cat_text(cat: Cat) -> str:
    head = ("!" if cat.negated else "") + quote_name(cat.label)
    parts = [cat.aug, cat.al]
    while parts and parts[-1] is None:
        parts.pop()
    pieces = [head] + [
        "{}" if part is None else f"{{{quote_name(part.capability)},{part.count}}}" for part in parts
    ]
    return "<" + ", ".join(pieces) + ">"


def _team_atom_text(atom: Count | AgentAt) -> str:
    where = ("!" if atom.negated else "") + quote_name(atom.label)
    if isinstance(atom, AgentAt):
        return f"agent({quote_name(atom.agent)} @ {where})"
    return f"count({quote_name(atom.capability)} @ {where}) {'<=' if atom.at_most else '>='} {atom.count}"


def _strength(formula: Formula) -> int:
    match formula:
        case Implies():
            return _IMPLIES
        case Or():
            return _OR
        case And():
            return _AND
        case Until():
            return _UNTIL
        case Not() | Eventually() | Always():
            return _PREFIX
        case _:
            return _ATOM


def to_text(formula: Formula) -> str:
    """The canonical text of a formula (docs/design.md §3.1), which :func:`parse` reads back to an equal tree.

    Format: ``true``, ``false``, ``<Water>``, ``<!Water, {carry,1}, {wheels,1}>``,
    ``<Goal, {}, {wheels,1}>``, ``<"Village 1">``, ``!<a>``, ``<a> & <b>``, ``<a> | <b>``, ``<a> -> <b>``,
    ``F[0,6] <a>``, ``G[0,10] <a>``, ``<a> U[0,10] <b>``. Parentheses appear only where precedence or
    associativity needs them. Iterative.
    """
    out: list[str] = []
    # Work items: a string to emit, or a sub-formula with the weakest binding it may have unparenthesised.
    stack: list[str | tuple[Formula, int]] = [(formula, _IMPLIES)]
    while stack:
        item = stack.pop()
        if isinstance(item, str):
            out.append(item)
            continue
        node, weakest = item
        pieces: list[str | tuple[Formula, int]]
        match node:
            case TrueF():
                pieces = ["true"]
            case FalseF():
                pieces = ["false"]
            case Cat():
                pieces = [_cat_text(node)]
            case Count() | AgentAt():
                pieces = [_team_atom_text(node)]
            case Not(child):
                pieces = ["!", (child, _PREFIX)]
            case Eventually(a, b, child):
                pieces = [f"F[{a},{b}] ", (child, _PREFIX)]
            case Always(a, b, child):
                pieces = [f"G[{a},{b}] ", (child, _PREFIX)]
            case Until(a, b, left, right):  # right-associative; the left operand is a prefix formula
                pieces = [(left, _PREFIX), f" U[{a},{b}] ", (right, _UNTIL)]
            case And(left, right):  # left-associative
                pieces = [(left, _AND), " & ", (right, _UNTIL)]
            case Or(left, right):  # left-associative
                pieces = [(left, _OR), " | ", (right, _AND)]
            case Implies(left, right):  # right-associative
                pieces = [(left, _OR), " -> ", (right, _IMPLIES)]
            case _:  # pragma: no cover - the Formula union is closed
                _unknown(node)
        if _strength(node) < weakest:
            pieces = ["(", *pieces, ")"]
        stack.extend(reversed(pieces))
    return "".join(out)


def _unknown(node: object) -> NoReturn:
    raise TypeError(f"not a formula node: {node!r}")
