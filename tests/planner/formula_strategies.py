"""Hypothesis strategies for random CAT-MTL formulas, shared by the syntax, JSON, evaluator and solver tests.

``formulas()`` draws trees over given labels and capabilities with small intervals, so solver tests can build
random tasks for a known environment; with the defaults it draws names that stress the printer (keywords,
names that need quoting, escapes, Unicode). ``formula_texts()`` and ``mutated_texts()`` feed the parser fuzz
tests.
"""

from __future__ import annotations

from collections.abc import Sequence

from hypothesis import strategies as st

from planner.formula import (
    Always,
    And,
    Cat,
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
from planner.syntax import to_text

TRICKY_NAMES = (
    "Water",
    "Goal",
    "_x1",
    "F",
    "G",
    "U",
    "true",
    "false",
    "Village 1",
    'say "hi"',
    "back\\slash",
    'both \\" mixed',
    "1abc",
    "a-b",
    "Wässer",
    "→",
    "{}",
    "<>",
    ",",
    " ",
)
"""Names chosen to break a careless printer: keywords, names that need quotes, escapes and Unicode."""

GRAMMAR_CHARACTERS = '!&|->=~FGU[](){}<>,"\\ 0123456789aztrue¬◇□∧∨→\t\n'
"""Characters the fuzzer inserts: every character the grammar gives a meaning to, and a few others."""


def names() -> st.SearchStrategy[str]:
    """Non-empty label or capability names, tricky ones often."""
    return st.one_of(st.sampled_from(TRICKY_NAMES), st.text(min_size=1, max_size=6))


def _name_strategy(given: Sequence[str] | st.SearchStrategy[str] | None) -> st.SearchStrategy[str]:
    if given is None:
        return names()
    if isinstance(given, st.SearchStrategy):
        return given
    if not given:
        raise ValueError("give at least one name")
    return st.sampled_from(list(given))


def intervals(max_bound: int = 5) -> st.SearchStrategy[tuple[int, int]]:
    """Intervals ``(a, b)`` with ``0 <= a <= b <= max_bound``."""
    return st.tuples(st.integers(0, max_bound), st.integers(0, max_bound)).map(lambda ab: (min(ab), max(ab)))


def cats(
    labels: Sequence[str] | st.SearchStrategy[str] | None = None,
    capabilities: Sequence[str] | st.SearchStrategy[str] | None = None,
    max_count: int = 3,
) -> st.SearchStrategy[Cat]:
    """CATs ``<[!]label, {aug}, {al}>`` with each part present or absent."""
    part = st.builds(Part, _name_strategy(capabilities), st.integers(0, max_count))
    return st.builds(
        Cat,
        _name_strategy(labels),
        st.booleans(),
        st.none() | part,
        st.none() | part,
    )


def formulas(
    max_leaves: int = 8,
    labels: Sequence[str] | st.SearchStrategy[str] | None = None,
    capabilities: Sequence[str] | st.SearchStrategy[str] | None = None,
    max_bound: int = 5,
    max_count: int = 3,
    constants: bool = True,
) -> st.SearchStrategy[Formula]:
    """Random formula trees with at most ``max_leaves`` atoms.

    ``labels`` / ``capabilities``: the names to draw from (a sequence or a strategy); by default, tricky names
    (see :data:`TRICKY_NAMES`) and random text. Intervals are ``[a, b]`` with ``b <= max_bound``, counts at
    most ``max_count``. ``constants=False`` leaves out ``true`` and ``false``.
    """
    leaf: st.SearchStrategy[Formula] = cats(labels, capabilities, max_count)
    if constants:
        leaf = st.one_of(leaf, st.just(TrueF()), st.just(FalseF()))
    window = intervals(max_bound)

    def extend(inner: st.SearchStrategy[Formula]) -> st.SearchStrategy[Formula]:
        return st.one_of(
            st.builds(Not, inner),
            st.builds(And, inner, inner),
            st.builds(Or, inner, inner),
            st.builds(Implies, inner, inner),
            st.builds(lambda ab, f: Eventually(ab[0], ab[1], f), window, inner),
            st.builds(lambda ab, f: Always(ab[0], ab[1], f), window, inner),
            st.builds(lambda ab, f, g: Until(ab[0], ab[1], f, g), window, inner, inner),
        )

    return st.recursive(leaf, extend, max_leaves=max_leaves)


def formula_texts(max_leaves: int = 8) -> st.SearchStrategy[str]:
    """The canonical text of random formulas."""
    return formulas(max_leaves).map(to_text)


_SMALL_TEXTS = formula_texts(max_leaves=5)
_EDITS = st.sampled_from(("delete", "insert", "replace"))
_CHARACTERS = st.sampled_from(GRAMMAR_CHARACTERS) | st.characters()


@st.composite
def mutated_texts(draw: st.DrawFn, max_edits: int = 4) -> str:
    """Valid formula text with a few characters deleted, inserted or replaced: mostly almost-formulas."""
    # The strategies are built once, above: building st.recursive anew on every draw is slow.
    text = draw(_SMALL_TEXTS)
    for _ in range(draw(st.integers(1, max_edits))):
        where = draw(st.integers(0, len(text)))
        kind = draw(_EDITS)
        char = draw(_CHARACTERS)
        if kind == "delete":
            text = text[:where] + text[where + 1 :]
        elif kind == "insert":
            text = text[:where] + char + text[where:]
        else:
            text = text[:where] + char + text[where + 1 :]
    return text
