"""Tables for the formula text syntax (docs/design.md §3.1): every operator and alias, names, precedence,
associativity, whitespace, the printer's exact output, and every error kind with its exact position."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from lark import Lark

from planner import syntax
from planner.errors import FormulaSyntaxError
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
    cats,
    depth,
    signed_cats,
)
from planner.problem import load_problem
from planner.syntax import parse, quote_name, to_text
from tests.conftest import FIXTURES

A, B, C, D = Cat("a"), Cat("b"), Cat("c"), Cat("d")
CASE_STUDIES = sorted(FIXTURES.glob("case_study_*_agents_*.json"))


OPERATORS = [
    ("true", TrueF()),
    ("false", FalseF()),
    ("<a>", A),
    ("!<a>", Not(A)),
    ("~<a>", Not(A)),
    ("¬<a>", Not(A)),
    ("<a> & <b>", And(A, B)),
    ("<a> && <b>", And(A, B)),
    ("<a> ∧ <b>", And(A, B)),
    ("<a> | <b>", Or(A, B)),
    ("<a> || <b>", Or(A, B)),
    ("<a> ∨ <b>", Or(A, B)),
    ("<a> -> <b>", Implies(A, B)),
    ("<a> => <b>", Implies(A, B)),
    ("<a> → <b>", Implies(A, B)),
    ("F[0,2] <a>", Eventually(0, 2, A)),
    ("◇[0,2] <a>", Eventually(0, 2, A)),
    ("G[1,3] <a>", Always(1, 3, A)),
    ("□[1,3] <a>", Always(1, 3, A)),
    ("<a> U[0,4] <b>", Until(0, 4, A, B)),
    ("(<a>)", A),
    ("((true))", TrueF()),
    ("F[3,3] <a>", Eventually(3, 3, A)),
    ("G[0,2147483647] <a>", Always(0, 2**31 - 1, A)),
    ("F[007,010] <a>", Eventually(7, 10, A)),
]


@pytest.mark.parametrize(("text", "expected"), OPERATORS)
def test_operators_and_aliases(text: str, expected: Formula) -> None:
    assert parse(text) == expected


CATS = [
    ("<Water>", Cat("Water")),
    ("<!Water>", Cat("Water", negated=True)),
    ("<~Water>", Cat("Water", negated=True)),
    ("<¬Water>", Cat("Water", negated=True)),
    ("<Upload, {WiFi,1}>", Cat("Upload", aug=Part("WiFi", 1))),
    ("<!Water, {carry,1}, {wheels,1}>", Cat("Water", True, Part("carry", 1), Part("wheels", 1))),
    ("<Goal, {}, {wheels,1}>", Cat("Goal", aug=None, al=Part("wheels", 1))),
    ("<Goal, {carry,2}, {}>", Cat("Goal", aug=Part("carry", 2))),
    ("<Goal, {}, {}>", Cat("Goal")),
    ("<Goal, {}>", Cat("Goal")),
    ("<Goal, {wheels,0}>", Cat("Goal", aug=Part("wheels", 0))),
    ('<"Village 1">', Cat("Village 1")),
    ('<"say \\"hi\\"">', Cat('say "hi"')),
    ('<"back\\\\slash">', Cat("back\\slash")),
    ('<"\\\\\\"">', Cat('\\"')),
    ('<"a,b>{}">', Cat("a,b>{}")),
    ('<x, {"my cap",2}>', Cat("x", aug=Part("my cap", 2))),
    ('<"true">', Cat("true")),
    ("<Wässer>", Cat("Wässer")),
    ("<_x1>", Cat("_x1")),
    ("<x_1_>", Cat("x_1_")),
]


@pytest.mark.parametrize(("text", "expected"), CATS)
def test_cats(text: str, expected: Cat) -> None:
    assert parse(text) == expected


def test_signed_cats_gives_each_occurrence_its_polarity() -> None:
    """Hand-worked: a negation flips the sign, so does the left side of ``->``; temporal operators and both
    sides of ``U`` keep it."""
    formula = parse("!<a> & (<b> -> G[0,2] <c, {x,1}>) | (<d> U[0,1] !!<e>) & !(<f> -> <g>)")
    assert [(cat.label, positive) for cat, positive in signed_cats(formula)] == [
        ("a", False),
        ("b", False),
        ("c", True),
        ("d", True),
        ("e", True),
        ("f", True),
        ("g", False),
    ]
    assert [cat for cat, _ in signed_cats(formula)] == list(cats(formula))


KEYWORDS_AS_NAMES = [
    ("<F>", Cat("F")),
    ("<G>", Cat("G")),
    ("<U>", Cat("U")),
    ("<true>", Cat("true")),
    ("<false>", Cat("false")),
    ("<!true>", Cat("true", negated=True)),
    ("<a, {G,1}, {F,2}>", Cat("a", aug=Part("G", 1), al=Part("F", 2))),
    ("<U, {U,1}>", Cat("U", aug=Part("U", 1))),
    ("<true, {false,0}>", Cat("true", aug=Part("false", 0))),
    ("F[0,1] <F> U[0,2] <U>", Until(0, 2, Eventually(0, 1, Cat("F")), Cat("U"))),
    ("<Fa> & <Ga>", And(Cat("Fa"), Cat("Ga"))),
    ("<trueish>", Cat("trueish")),
]


@pytest.mark.parametrize(("text", "expected"), KEYWORDS_AS_NAMES)
def test_keywords_are_names_inside_a_cat(text: str, expected: Formula) -> None:
    assert parse(text) == expected


PRECEDENCE = [
    ("!<a> & <b>", And(Not(A), B)),
    ("F[0,2] <a> U[0,3] <b>", Until(0, 3, Eventually(0, 2, A), B)),
    ("<a> U[0,3] F[0,2] <b>", Until(0, 3, A, Eventually(0, 2, B))),
    ("!<a> U[0,1] <b>", Until(0, 1, Not(A), B)),
    ("!(<a> U[0,1] <b>)", Not(Until(0, 1, A, B))),
    ("<a> & <b> | <c>", Or(And(A, B), C)),
    ("<a> | <b> & <c>", Or(A, And(B, C))),
    ("<a> -> <b> | <c>", Implies(A, Or(B, C))),
    ("<a> | <b> -> <c>", Implies(Or(A, B), C)),
    ("<a> & <b> -> <c> & <d>", Implies(And(A, B), And(C, D))),
    ("<a> & <b> U[0,1] <c>", And(A, Until(0, 1, B, C))),
    ("<a> U[0,1] <b> & <c>", And(Until(0, 1, A, B), C)),
    ("<a> U[0,1] <b> | <c>", Or(Until(0, 1, A, B), C)),
    ("F[0,1] <a> & <b>", And(Eventually(0, 1, A), B)),
    ("F[0,1] (<a> & <b>)", Eventually(0, 1, And(A, B))),
    ("G[0,1] <a> -> <b>", Implies(Always(0, 1, A), B)),
    ("!F[0,1] <a>", Not(Eventually(0, 1, A))),
    ("G[0,1] !<a>", Always(0, 1, Not(A))),
    ("F[0,1] G[2,3] <a>", Eventually(0, 1, Always(2, 3, A))),
    ("!!<a>", Not(Not(A))),
    ("(<a> | <b>) & <c>", And(Or(A, B), C)),
    (
        "F[0,10] <Goal> & G[0,10] <!Water, {carry,1}, {wheels,1}>",
        And(
            Eventually(0, 10, Cat("Goal")),
            Always(0, 10, Cat("Water", True, Part("carry", 1), Part("wheels", 1))),
        ),
    ),
    (
        "F[0,6] (<Scenic> & F[0,4] <Upload, {WiFi,1}>)",
        Eventually(0, 6, And(Cat("Scenic"), Eventually(0, 4, Cat("Upload", aug=Part("WiFi", 1))))),
    ),
]


@pytest.mark.parametrize(("text", "expected"), PRECEDENCE)
def test_precedence(text: str, expected: Formula) -> None:
    assert parse(text) == expected


ASSOCIATIVITY = [
    ("<a> & <b> & <c>", And(And(A, B), C)),
    ("<a> & (<b> & <c>)", And(A, And(B, C))),
    ("<a> | <b> | <c>", Or(Or(A, B), C)),
    ("<a> | (<b> | <c>)", Or(A, Or(B, C))),
    ("<a> -> <b> -> <c>", Implies(A, Implies(B, C))),
    ("(<a> -> <b>) -> <c>", Implies(Implies(A, B), C)),
    ("<a> U[0,1] <b> U[0,2] <c>", Until(0, 1, A, Until(0, 2, B, C))),
    ("(<a> U[0,1] <b>) U[0,2] <c>", Until(0, 2, Until(0, 1, A, B), C)),
    ("<a> && <b> ∧ <c>", And(And(A, B), C)),
    ("<a> => <b> → <c>", Implies(A, Implies(B, C))),
]


@pytest.mark.parametrize(("text", "expected"), ASSOCIATIVITY)
def test_associativity(text: str, expected: Formula) -> None:
    assert parse(text) == expected


WHITESPACE = [
    ("  <a>  ", A),
    ("<a>&<b>", And(A, B)),
    ("\t<\na\n>\t", A),
    ("F [ 0 , 2 ] < a , { c , 1 } >", Eventually(0, 2, Cat("a", aug=Part("c", 1)))),
    ("F[0,2]<a>", Eventually(0, 2, A)),
    ("<a>U[0,1]<b>", Until(0, 1, A, B)),
    ("<a>->(<b>)", Implies(A, B)),
    ("!\n!\r\n<a>", Not(Not(A))),
    ("<a,{},{c,1}>", Cat("a", al=Part("c", 1))),
    ('< "a b" >', Cat("a b")),
    ("<a>\u00a0&\u2003<b>", And(A, B)),
]


@pytest.mark.parametrize(("text", "expected"), WHITESPACE)
def test_whitespace_between_tokens(text: str, expected: Formula) -> None:
    assert parse(text) == expected


def test_whitespace_inside_a_quoted_name_is_kept() -> None:
    assert parse('<"  a\tb  ">') == Cat("  a\tb  ")


# --- printer ------------------------------------------------------------------------------------------------

PRINTED = [
    (TrueF(), "true"),
    (FalseF(), "false"),
    (Cat("Water"), "<Water>"),
    (Cat("Water", True, Part("carry", 1), Part("wheels", 1)), "<!Water, {carry,1}, {wheels,1}>"),
    (Cat("Upload", aug=Part("WiFi", 1)), "<Upload, {WiFi,1}>"),
    (Cat("Goal", al=Part("wheels", 1)), "<Goal, {}, {wheels,1}>"),
    (Cat("Village 1"), '<"Village 1">'),
    (Cat("true"), '<"true">'),
    (Cat("F", aug=Part("G", 1)), '<"F", {"G",1}>'),
    (Cat('say "hi"'), '<"say \\"hi\\"">'),
    (Cat("a\\b"), '<"a\\\\b">'),
    (Cat("1abc"), '<"1abc">'),
    (Cat("x", aug=Part("my cap", 2)), '<x, {"my cap",2}>'),
    (Cat("Wässer"), "<Wässer>"),
    (Not(A), "!<a>"),
    (And(A, B), "<a> & <b>"),
    (Or(A, B), "<a> | <b>"),
    (Implies(A, B), "<a> -> <b>"),
    (Eventually(0, 6, A), "F[0,6] <a>"),
    (Always(0, 10, A), "G[0,10] <a>"),
    (Until(0, 10, A, B), "<a> U[0,10] <b>"),
    (And(And(A, B), C), "<a> & <b> & <c>"),
    (And(A, And(B, C)), "<a> & (<b> & <c>)"),
    (Or(Or(A, B), C), "<a> | <b> | <c>"),
    (Or(A, Or(B, C)), "<a> | (<b> | <c>)"),
    (Implies(A, Implies(B, C)), "<a> -> <b> -> <c>"),
    (Implies(Implies(A, B), C), "(<a> -> <b>) -> <c>"),
    (Until(0, 1, A, Until(0, 2, B, C)), "<a> U[0,1] <b> U[0,2] <c>"),
    (Until(0, 2, Until(0, 1, A, B), C), "(<a> U[0,1] <b>) U[0,2] <c>"),
    (Or(And(A, B), C), "<a> & <b> | <c>"),
    (And(Or(A, B), C), "(<a> | <b>) & <c>"),
    (Implies(Or(A, B), And(C, D)), "<a> | <b> -> <c> & <d>"),
    (Or(Implies(A, B), C), "(<a> -> <b>) | <c>"),
    (And(A, Until(0, 1, B, C)), "<a> & <b> U[0,1] <c>"),
    (Until(0, 1, And(A, B), C), "(<a> & <b>) U[0,1] <c>"),
    (Until(0, 1, Not(A), Eventually(0, 2, B)), "!<a> U[0,1] F[0,2] <b>"),
    (Not(And(A, B)), "!(<a> & <b>)"),
    (Not(Not(A)), "!!<a>"),
    (Not(Eventually(0, 1, A)), "!F[0,1] <a>"),
    (Eventually(0, 1, Until(0, 2, A, B)), "F[0,1] (<a> U[0,2] <b>)"),
    (Always(0, 1, Not(TrueF())), "G[0,1] !true"),
]


@pytest.mark.parametrize(("tree", "text"), PRINTED)
def test_printer_exact_format(tree: Formula, text: str) -> None:
    assert to_text(tree) == text
    assert parse(text) == tree


@pytest.mark.parametrize("text", [text for text, _ in OPERATORS + CATS + PRECEDENCE + ASSOCIATIVITY])
def test_printed_text_parses_back(text: str) -> None:
    tree = parse(text)
    assert parse(to_text(tree)) == tree


def test_design_example_prints_as_written() -> None:
    text = "F[0,10] <Goal> & G[0,10] <!Water, {carry,1}, {wheels,1}>"
    assert to_text(parse(text)) == text


@pytest.mark.parametrize(
    ("name", "written"),
    [("Water", "Water"), ("_", "_"), ("x9", "x9"), ("U", '"U"'), ("false", '"false"'), ("", '""')],
)
def test_quote_name(name: str, written: str) -> None:
    assert quote_name(name) == written


def test_printer_handles_a_2000_deep_tree_without_recursion() -> None:
    tree: Formula = A
    for _ in range(1000):
        tree = And(A, Not(tree))  # right operands nest: every level needs parentheses
    text = to_text(tree)
    assert text.startswith("<a> & !(<a> & !(") and text.endswith("<a>" + ")" * 999)
    back = parse(text, max_depth=3000)
    assert depth(back) == depth(tree) == 2001
    assert to_text(back) == text


# --- errors -------------------------------------------------------------------------------------------------

ERRORS = [
    ("", 0, "empty formula"),
    ("   ", 0, "empty formula"),
    ("$", 0, "unexpected character '$': expected a formula"),
    ("<a> # <b>", 4, "unexpected character '#': expected an operator or the end of input"),
    ("<a$>", 2, "unexpected character '$'"),
    ("F[-1,2] <a>", 2, "unexpected character '-': expected a non-negative integer"),
    ("<a> & ", 6, "unexpected end of input: expected a formula"),
    ("!", 1, "unexpected end of input: expected a formula"),
    ("F[0,1", 5, "unexpected end of input: expected ']'"),
    ("F[0,1]", 6, "unexpected end of input: expected a formula"),
    ("<a", 2, "unexpected end of input: expected ',' or '>'"),
    ("(<a>", 4, "unexpected end of input: expected an operator or ')'"),
    ("<a, {", 5, "unexpected end of input: expected a capability or '}'"),
    ("<a> <b>", 4, "unexpected '<': expected an operator or the end of input"),
    ("(<a> <b>", 5, "unexpected '<': expected an operator or ')'"),
    ("<a>)", 3, "unexpected ')': expected an operator or the end of input"),
    ("()", 1, "unexpected ')': expected a formula"),
    ("<a> & & <b>", 6, "unexpected '&': expected a formula"),
    ("true false", 5, "unexpected 'false': expected an operator or the end of input"),
    ("<a> F[0,1] <b>", 4, "unexpected 'F': expected an operator or the end of input"),
    ("<a> ! <b>", 4, "unexpected '!': expected an operator or the end of input"),
    ("<<a>>", 1, "unexpected '<': expected a label"),
    ("<a, {c,1} {d,2}>", 10, "unexpected '{': expected ',' or '>'"),
    ("F[0,1]]", 6, "unexpected ']': expected a formula"),
    ("F[0,٣] <a>", 4, "unexpected character '٣': expected a non-negative integer"),
    ("<a>\u200b", 3, "unexpected character '\\u200b'"),
    ("F <a>", 2, "unexpected '<': expected '['"),
    ("<a> U <b>", 6, "unexpected '<': expected '['"),
    ("F[0 2] <a>", 4, "unexpected number '2': expected ','"),
    ("F[0,2 <a>", 6, "expected ']'"),
    ("<>", 1, "unexpected '>': expected a label"),
    ("<1a>", 1, "unexpected number '1': expected a label"),
    ("<a, {b}>", 6, "unexpected '}': expected ','"),
    ("<a, {b,}>", 7, "unexpected '}': expected a non-negative integer"),
    ("<a, b>", 4, "unexpected name 'b': expected '{'"),
    ("<a, {b,1}, {c,2}, {d,3}>", 16, "unexpected ',': expected '>'"),
    ("Water", 0, "unexpected name 'Water': expected a formula (a label goes inside <...>, as in <Water>)"),
    ("F[0,1] Water", 7, "a label goes inside <...>"),
    ('"abc"', 0, "unexpected quoted string"),
    ('"abc', 0, "unterminated quoted string"),
    ('<"abc>', 1, "unterminated quoted string"),
    ('<a> & <"b\\">', 7, "unterminated quoted string"),
    ('<"a\\x">', 3, "invalid escape in quoted string"),
    ('<"a\\', 3, "invalid escape in quoted string"),
    ("F[3,1] <a>", 2, "interval start 3 is larger than its end 1"),
    ("<a> U[5,4] <b>", 6, "interval start 5 is larger than its end 4"),
    ("G[ 10 ,9] <a>", 3, "interval start 10 is larger than its end 9"),
    ('<"">', 1, "a name cannot be empty"),
    ('<a, {"",1}>', 5, "a name cannot be empty"),
    ("F[0,2147483648] <a>", 4, "number 2147483648 is larger than the limit 2147483647"),
    ("<a, {c," + "9" * 5000 + "}>", 7, "is larger than the limit"),
    ("!" * 100 + "<a>", 0, "formula nests more than 100 deep"),
    ("(" * 101 + "<a>" + ")" * 101, 0, "parentheses nest more than 100 deep"),
]


@pytest.mark.parametrize(("text", "position", "fragment"), ERRORS)
def test_error_position_and_message(text: str, position: int, fragment: str) -> None:
    with pytest.raises(FormulaSyntaxError) as caught:
        parse(text)
    error = caught.value
    assert error.position == position
    assert fragment in error.message
    assert error.text == text


@pytest.mark.parametrize(("text", "position", "fragment"), [case for case in ERRORS if len(case[0]) < 40])
def test_snippet_caret_is_under_the_offending_character(text: str, position: int, fragment: str) -> None:
    with pytest.raises(FormulaSyntaxError) as caught:
        parse(text)
    line, caret = caught.value.snippet.split("\n")
    assert line == text
    assert caret == " " * position + "^"


def test_snippet_of_a_long_text_keeps_the_caret_under_the_character() -> None:
    text = "<a> & " * 30 + "#" + " & <b>" * 30
    with pytest.raises(FormulaSyntaxError) as caught:
        parse(text)
    assert caught.value.position == text.index("#")
    line, caret = caught.value.snippet.split("\n")
    assert line.startswith("...") and line.endswith("...")
    assert line[caret.index("^")] == "#"


def test_depth_limit_boundaries() -> None:
    assert depth(parse("!" * 99 + "<a>")) == 100
    assert depth(parse("(" * 100 + "<a>" + ")" * 100)) == 1
    assert depth(parse("<a>" + " & <a>" * 99)) == 100
    with pytest.raises(FormulaSyntaxError, match="nests more than 100 deep") as caught:
        parse("<a>" + " & <a>" * 100)
    assert caught.value.position == 0
    with pytest.raises(FormulaSyntaxError, match="nests more than 3 deep"):
        parse("F[0,1] G[0,1] !<a>", max_depth=3)
    assert parse("G[0,1] !<a>", max_depth=3) == Always(0, 1, Not(A))


@pytest.mark.parametrize(
    "text",
    [
        "!" * 10_000 + "<a>",
        "(" * 10_000 + "<a>" + ")" * 10_000,
        "F[0,1] " * 2_000 + "<a>",
        "<a> -> " * 2_000 + "<a>",
    ],
)
def test_deep_input_is_refused_quickly_without_recursion(text: str) -> None:
    start = time.perf_counter()
    with pytest.raises(FormulaSyntaxError, match="nest") as caught:
        parse(text)
    assert time.perf_counter() - start < 2.0  # a few milliseconds in practice; generous for a shared machine
    assert 0 <= caught.value.position < len(text)


def test_deep_input_parses_with_a_raised_limit() -> None:
    assert depth(parse("!" * 499 + "<a>", max_depth=500)) == 500
    assert depth(parse("(" * 500 + "<a>" + ")" * 500, max_depth=500)) == 1
    assert depth(parse("<a> U[0,1] " * 499 + "<a>", max_depth=500)) == 500


def test_a_failed_parse_does_not_leak_its_limit_into_the_next() -> None:
    with pytest.raises(FormulaSyntaxError):
        parse("!!<a>", max_depth=1)
    assert depth(parse("!" * 50 + "<a>")) == 51


def test_unclosed_deep_input_reports_the_end() -> None:
    text = "(" * 5000
    with pytest.raises(FormulaSyntaxError, match="unexpected end of input: expected a formula") as caught:
        parse(text)
    assert caught.value.position == len(text)


# --- the case-study fixtures --------------------------------------------------------------------------------


def test_all_four_case_studies_are_checked() -> None:
    assert len(CASE_STUDIES) == 4


@pytest.mark.parametrize("path", CASE_STUDIES, ids=lambda p: p.stem)
def test_fixture_tasks_parse_and_print_as_written(path: Path) -> None:
    data = json.loads(path.read_text())
    problem = load_problem(data)
    assert problem.horizon == 10
    for spec, agent in zip(data["agents"], problem.agents, strict=True):
        assert agent.task == parse(spec["task"])
        assert to_text(agent.task) == spec["task"]


@pytest.mark.parametrize(
    ("text", "position"),
    [("\x00", 0), ("<a>\x00", 3), ("<\ud800>", 1), ("<a> & \U0001f600", 6), ("\ufeff<a>", 0)],
)
def test_odd_characters_are_syntax_errors(text: str, position: int) -> None:
    with pytest.raises(FormulaSyntaxError, match="unexpected character") as caught:
        parse(text)
    assert caught.value.position == position


def test_any_character_may_be_quoted() -> None:
    assert parse('<"\ud800\x00\U0001f600">') == Cat("\ud800\x00\U0001f600")
    assert to_text(Cat("\x00")) == '<"\x00">'


def test_the_parser_is_built_once_when_threads_parse_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """Threads that parse their first formula together (the API's request threads just after it starts)
    share one build of the parser: lark reads its grammar with ``ast.literal_eval``, which two threads must
    not run together on CPython 3.11 (a fresh-clone run answered a valid formula with 422 for it). The build
    is slowed down here so that all four threads arrive while it runs."""
    real = Lark
    builds: list[int] = []

    def slow_lark(*args: Any, **kwargs: Any) -> Any:
        builds.append(1)
        time.sleep(0.2)
        return real(*args, **kwargs)

    monkeypatch.setattr(syntax, "Lark", slow_lark)
    monkeypatch.setattr(syntax, "_built_parser", [])
    barrier = threading.Barrier(4)
    parsed: list[Formula] = []
    errors: list[BaseException] = []

    def first_parse() -> None:
        barrier.wait()
        try:
            parsed.append(parse("F[0,5] <Goal> & G[0,5] <!Water, {carry,1}, {wheels,1}>"))
        except BaseException as error:
            errors.append(error)

    threads = [threading.Thread(target=first_parse) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == [] and builds == [1]
    assert len(parsed) == 4 and all(formula == parsed[0] for formula in parsed)
