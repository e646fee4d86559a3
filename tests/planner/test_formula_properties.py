"""Hypothesis properties of the formula forms: text and JSON round trips, the horizon rules of docs/design.md
§3.2, and a parser fuzz (nothing but a FormulaSyntaxError with a valid position ever escapes ``parse``)."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import FormulaSyntaxError, ProblemError
from planner.formula import Always, And, Eventually, Formula, Implies, Not, Or, Until, horizon
from planner.formula_json import formula_from_json, formula_to_json
from planner.syntax import parse, to_text
from tests.planner.formula_strategies import formulas, intervals, mutated_texts

MODERATE = settings(max_examples=150, deadline=None)


@MODERATE
@given(formulas())
def test_text_round_trip(formula: Formula) -> None:
    text = to_text(formula)
    assert parse(text) == formula
    assert to_text(parse(text)) == text  # the printer's output is canonical


@MODERATE
@given(formulas(labels=["Water", "Goal"], capabilities=["carry", "wheels"], max_bound=3))
def test_text_round_trip_over_given_names(formula: Formula) -> None:
    assert parse(to_text(formula)) == formula


@MODERATE
@given(formulas())
def test_json_round_trip_through_json_text(formula: Formula) -> None:
    obj = formula_to_json(formula)
    assert formula_from_json(obj) == formula
    assert formula_from_json(json.loads(json.dumps(obj))) == formula


@settings(max_examples=100, deadline=None)
@given(formulas(max_leaves=4), formulas(max_leaves=4), intervals(max_bound=20))
def test_horizon_rules(f: Formula, g: Formula, window: tuple[int, int]) -> None:
    a, b = window
    assert horizon(Eventually(a, b, f)) == b + horizon(f)
    assert horizon(Always(a, b, f)) == b + horizon(f)
    assert horizon(Until(a, b, f, g)) == b + max(horizon(f), horizon(g))
    assert horizon(Not(f)) == horizon(f)
    for boolean in (And(f, g), Or(f, g), Implies(f, g)):
        assert horizon(boolean) == max(horizon(f), horizon(g))


def _parse_or_syntax_error(text: str) -> None:
    try:
        result = parse(text)
    except FormulaSyntaxError as exc:
        assert 0 <= exc.position <= len(text)
        assert exc.text == text
        assert exc.message
        return
    assert parse(to_text(result)) == result


@settings(max_examples=300, deadline=None)
@given(st.text())
def test_fuzz_arbitrary_text(text: str) -> None:
    _parse_or_syntax_error(text)


@settings(max_examples=300, deadline=None)
@given(mutated_texts())
def test_fuzz_mutated_formula_text(text: str) -> None:
    _parse_or_syntax_error(text)


@settings(max_examples=100, deadline=None)
@given(st.text(alphabet='!&|->~FGU[](){}<>,"\\ 019aztrue', max_size=40))
def test_fuzz_grammar_characters(text: str) -> None:
    _parse_or_syntax_error(text)


json_values: st.SearchStrategy[Any] = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-3, 3)
    | st.floats(allow_nan=False)
    | st.sampled_from(["", "a", "cat", "not", "and", "F", "U", "true", "op", "arg", "args"]),
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(
            st.sampled_from(
                ["op", "arg", "args", "label", "negated", "aug", "al", "interval", "capability", "count"]
            ),
            inner,
            max_size=5,
        )
    ),
    max_leaves=20,
)


@settings(max_examples=200, deadline=None)
@given(json_values)
def test_fuzz_json_tree(obj: Any) -> None:
    try:
        formula = formula_from_json(obj)
    except ProblemError as exc:
        assert exc.issues
        assert all(issue.path and issue.message for issue in exc.issues)
        return
    assert formula_from_json(formula_to_json(formula)) == formula
