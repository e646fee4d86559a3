"""Tables for the JSON tree form of formulas: every op and alias, the exact output shape, and every error
kind with its path relative to the tree's root."""

from __future__ import annotations

import time
from typing import Any

import pytest

from planner.errors import ProblemError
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
    depth,
)
from planner.formula_json import formula_from_json, formula_to_json
from planner.syntax import parse

A, B, C = Cat("a"), Cat("b"), Cat("c")


def cat(label: object, **extra: Any) -> dict[str, Any]:
    return {"op": "cat", "label": label, **extra}


JA, JB, JC = cat("a"), cat("b"), cat("c")

READ = [
    ({"op": "true"}, TrueF()),
    ({"op": "false"}, FalseF()),
    (cat("Water"), Cat("Water")),
    (cat("Water", negated=True), Cat("Water", negated=True)),
    (cat("Water", negated=False), Cat("Water")),
    (
        cat(
            "Water",
            negated=True,
            aug={"capability": "carry", "count": 1},
            al={"capability": "wheels", "count": 1},
        ),
        Cat("Water", True, Part("carry", 1), Part("wheels", 1)),
    ),
    (cat("Goal", al={"capability": "wheels", "count": 0}), Cat("Goal", al=Part("wheels", 0))),
    (cat("Goal", aug=None, al=None), Cat("Goal")),
    (cat("Village 1"), Cat("Village 1")),
    ({"op": "not", "arg": JA}, Not(A)),
    ({"op": "!", "arg": JA}, Not(A)),
    ({"op": "and", "args": [JA, JB]}, And(A, B)),
    ({"op": "&", "args": [JA, JB]}, And(A, B)),
    ({"op": "and", "args": [JA, JB, JC]}, And(And(A, B), C)),
    ({"op": "or", "args": [JA, JB]}, Or(A, B)),
    ({"op": "|", "args": [JA, JB, JC]}, Or(Or(A, B), C)),
    ({"op": "implies", "args": [JA, JB]}, Implies(A, B)),
    ({"op": "->", "args": [JA, JB]}, Implies(A, B)),
    ({"op": "eventually", "interval": [0, 6], "arg": JA}, Eventually(0, 6, A)),
    ({"op": "F", "interval": [2, 2], "arg": JA}, Eventually(2, 2, A)),
    ({"op": "always", "interval": [0, 10], "arg": JA}, Always(0, 10, A)),
    ({"op": "G", "interval": [1, 3], "arg": JA}, Always(1, 3, A)),
    ({"op": "until", "interval": [0, 4], "args": [JA, JB]}, Until(0, 4, A, B)),
    ({"op": "U", "interval": [0, 4], "args": [JA, JB]}, Until(0, 4, A, B)),
    ({"op": "until", "interval": (0, 4), "args": (JA, JB)}, Until(0, 4, A, B)),
]


@pytest.mark.parametrize(("obj", "expected"), READ)
def test_read(obj: dict[str, Any], expected: Formula) -> None:
    assert formula_from_json(obj) == expected


WRITTEN = [
    (TrueF(), {"op": "true"}),
    (FalseF(), {"op": "false"}),
    (Cat("Water"), {"op": "cat", "label": "Water", "negated": False}),
    (
        Cat("Water", True, Part("carry", 1), Part("wheels", 1)),
        {
            "op": "cat",
            "label": "Water",
            "negated": True,
            "aug": {"capability": "carry", "count": 1},
            "al": {"capability": "wheels", "count": 1},
        },
    ),
    (
        Cat("Goal", al=Part("wheels", 1)),
        {"op": "cat", "label": "Goal", "negated": False, "al": {"capability": "wheels", "count": 1}},
    ),
    (Not(A), {"op": "not", "arg": formula_to_json(A)}),
    (
        And(And(A, B), C),
        {
            "op": "and",
            "args": [
                {"op": "and", "args": [JA | {"negated": False}, JB | {"negated": False}]},
                JC | {"negated": False},
            ],
        },
    ),
    (Or(A, B), {"op": "or", "args": [JA | {"negated": False}, JB | {"negated": False}]}),
    (Implies(A, B), {"op": "implies", "args": [JA | {"negated": False}, JB | {"negated": False}]}),
    (Eventually(0, 6, A), {"op": "eventually", "interval": [0, 6], "arg": JA | {"negated": False}}),
    (Always(1, 2, A), {"op": "always", "interval": [1, 2], "arg": JA | {"negated": False}}),
    (
        Until(0, 3, A, B),
        {"op": "until", "interval": [0, 3], "args": [JA | {"negated": False}, JB | {"negated": False}]},
    ),
]


@pytest.mark.parametrize(("tree", "expected"), WRITTEN)
def test_write_exact_shape(tree: Formula, expected: dict[str, Any]) -> None:
    assert formula_to_json(tree) == expected
    assert formula_from_json(expected) == tree


def test_write_is_iterative_on_deep_trees() -> None:
    tree: Formula = A
    for _ in range(5000):
        tree = Not(tree)
    obj = formula_to_json(tree)
    levels = 0
    node: dict[str, Any] = obj
    while node["op"] == "not":
        node = node["arg"]
        levels += 1
    assert levels == 5000 and node == {"op": "cat", "label": "a", "negated": False}


def test_shared_subtrees_are_written_as_separate_objects() -> None:
    obj = formula_to_json(And(A, A))
    assert obj["args"][0] == obj["args"][1]
    assert obj["args"][0] is not obj["args"][1]


ERRORS: list[tuple[object, list[tuple[str, str]]]] = [
    (5, [("(root)", "expected a formula object with an 'op' key, got number")]),
    ([], [("(root)", "got array")]),
    ({}, [("op", "missing key 'op'")]),
    ({"op": 3}, [("op", "expected a string, got number")]),
    ({"op": "xor"}, [("op", "unknown op 'xor': expected one of true, false, cat")]),
    ({"op": "true", "arg": JA}, [("arg", "unknown key 'arg' for op 'true'")]),
    ({"op": "cat"}, [("label", "missing key 'label' for op 'cat'")]),
    (cat(""), [("label", "a label cannot be empty")]),
    (cat(7), [("label", "a label must be a string, got number")]),
    (cat("a", negated="yes"), [("negated", "'negated' must be true or false, got string")]),
    (cat("a", negated=1), [("negated", "got number")]),
    (cat("a", aug=3), [("aug", "a part must be an object")]),
    (cat("a", aug={"capability": "c"}), [("aug.count", "missing key 'count' in a part")]),
    (cat("a", al={"count": 1}), [("al.capability", "missing key 'capability' in a part")]),
    (cat("a", aug={"capability": "c", "count": 1, "x": 0}), [("aug.x", "unknown key 'x' in a part")]),
    (
        cat("a", aug={"capability": "c", "count": True}),
        [("aug.count", "a count must be an integer, got boolean")],
    ),
    (cat("a", aug={"capability": "c", "count": 1.0}), [("aug.count", "must be an integer, got number")]),
    (cat("a", aug={"capability": "c", "count": -1}), [("aug.count", "a count must be non-negative, got -1")]),
    (
        cat("a", aug={"capability": "c", "count": 2**31}),
        [("aug.count", "is larger than the limit 2147483647")],
    ),
    (cat("a", aug={"capability": "", "count": 1}), [("aug.capability", "a capability cannot be empty")]),
    ({"op": "not"}, [("arg", "missing key 'arg' for op 'not'")]),
    ({"op": "not", "arg": None}, [("arg", "got null")]),
    ({"op": "and", "args": [JA]}, [("args", "'and' needs at least 2 args, got 1")]),
    ({"op": "or", "args": []}, [("args", "'or' needs at least 2 args, got 0")]),
    ({"op": "and", "args": JA}, [("args", "expected an array of formulas, got object")]),
    ({"op": "implies", "args": [JA, JB, JC]}, [("args", "'implies' needs exactly 2 args, got 3")]),
    ({"op": "until", "interval": [0, 1], "args": [JA]}, [("args", "'until' needs exactly 2 args, got 1")]),
    ({"op": "F", "arg": JA}, [("interval", "missing key 'interval' for op 'eventually'")]),
    ({"op": "F", "interval": [3, 1], "arg": JA}, [("interval", "interval start 3 is larger than its end 1")]),
    ({"op": "G", "interval": [0], "arg": JA}, [("interval", "two integers, got an array of 1")]),
    ({"op": "G", "interval": "0,1", "arg": JA}, [("interval", "two integers, got string")]),
    (
        {"op": "G", "interval": [-1, 2], "arg": JA},
        [("interval[0]", "an interval bound must be non-negative")],
    ),
    ({"op": "G", "interval": [0, False], "arg": JA}, [("interval[1]", "must be an integer, got boolean")]),
    ({"op": "G", "interval": [0, 0.5], "arg": JA}, [("interval[1]", "must be an integer, got number")]),
    (
        {
            "op": "and",
            "args": [JA, {"op": "or", "args": [JB, cat("c", aug={"capability": "x", "count": "1"})]}],
        },
        [("args[1].args[1].aug.count", "got string")],
    ),
    (
        {
            "op": "not",
            "arg": {"op": "F", "interval": [0, 1], "arg": cat("a", al={"capability": "c", "count": -2})},
        },
        [("arg.arg.al.count", "non-negative")],
    ),
]


@pytest.mark.parametrize(("obj", "expected"), ERRORS)
def test_errors_name_the_path(obj: object, expected: list[tuple[str, str]]) -> None:
    with pytest.raises(ProblemError) as caught:
        formula_from_json(obj)
    issues = caught.value.issues
    assert [issue.path for issue in issues] == [path for path, _ in expected]
    for issue, (_, fragment) in zip(issues, expected, strict=True):
        assert fragment in issue.message


def test_every_problem_is_listed_in_document_order() -> None:
    obj = {
        "op": "and",
        "extra": 1,
        "args": [
            cat("", aug={"capability": "c", "count": True}),
            {"op": "F", "interval": [3, 1]},
            {"op": "zz"},
            5,
            {"op": "until", "interval": [1], "args": [{"op": "true", "x": 1}]},
        ],
    }
    with pytest.raises(ProblemError) as caught:
        formula_from_json(obj)
    assert [issue.path for issue in caught.value.issues] == [
        "extra",
        "args[0].label",
        "args[0].aug.count",
        "args[1].arg",
        "args[1].interval",
        "args[2].op",
        "args[3]",
        "args[4].interval",
        "args[4].args",
        "args[4].args[0].x",
    ]


def _nested_not(levels: int) -> dict[str, Any]:
    obj: dict[str, Any] = {"op": "true"}
    for _ in range(levels):
        obj = {"op": "not", "arg": obj}
    return obj


def test_depth_limit_boundary() -> None:
    assert depth(formula_from_json(_nested_not(99))) == 100
    with pytest.raises(ProblemError) as caught:
        formula_from_json(_nested_not(100))
    [issue] = caught.value.issues
    assert issue.path == ".".join(["arg"] * 100)
    assert issue.message == "formula nests more than 100 deep"


def test_ten_thousand_deep_json_is_refused_quickly_with_one_issue() -> None:
    obj = _nested_not(10_000)
    start = time.perf_counter()
    with pytest.raises(ProblemError) as caught:
        formula_from_json(obj)
    assert time.perf_counter() - start < 2.0  # about a millisecond in practice
    assert len(caught.value.issues) == 1
    assert "nests more than 100 deep" in caught.value.issues[0].message


def test_ten_thousand_deep_json_reads_with_a_raised_limit() -> None:
    assert depth(formula_from_json(_nested_not(10_000), max_depth=10_001)) == 10_001


def test_a_wide_and_counts_as_the_chain_it_folds_into() -> None:
    wide = {"op": "and", "args": [JA] * 150}
    with pytest.raises(ProblemError, match="nests more than 100 deep"):
        formula_from_json(wide)
    assert depth(formula_from_json(wide, max_depth=150)) == 150
    # Folding to the left: the first two args sit n - 1 levels down, arg i >= 2 sits n - i levels down.
    deep_last = {"op": "and", "args": [JA, JB, _nested_not(98)]}
    assert depth(formula_from_json(deep_last)) == 100
    deep_first = {"op": "and", "args": [_nested_not(97), JB, JC]}
    assert depth(formula_from_json(deep_first)) == 100
    with pytest.raises(ProblemError, match="nests more than 100 deep"):
        formula_from_json({"op": "and", "args": [_nested_not(98), JB, JC]})


def test_a_cyclic_structure_is_refused_not_looped_over() -> None:
    loop: dict[str, Any] = {"op": "not"}
    loop["arg"] = loop
    with pytest.raises(ProblemError, match="nests more than 100 deep"):
        formula_from_json(loop)
    single: dict[str, Any] = {"op": "and", "args": []}
    single["args"].append(single)  # one arg (an error) that is itself: must still terminate
    with pytest.raises(ProblemError):
        formula_from_json(single)


def test_json_and_text_forms_agree_on_the_case_study_tasks() -> None:
    for text in (
        "F[0,6] (<Scenic> & F[0,4] <Upload, {WiFi,1}>)",
        "F[0,10] <Goal> & G[0,10] <!Water, {carry,1}, {wheels,1}>",
    ):
        tree = parse(text)
        assert formula_from_json(formula_to_json(tree)) == tree
