"""``CpsatConfig`` rejects a value outside its range (naming the field) and keeps every value inside it."""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import replace
from typing import Any

import pytest

from planner.encodings import cpsat_config
from planner.encodings.cpsat_config import DEFAULT_CONFIG, CpsatConfig


def test_the_defaults_and_every_setting_the_benchmarks_and_the_solve_use_are_valid() -> None:
    import bench.team_scale
    import bench.tune_cpsat

    # Each module's table of settings is built at import (a setting out of range would have raised there);
    # each entry is a CpsatConfig that passed the checks.
    configs = [*bench.team_scale.ENCODINGS.values(), *(s.config for s in bench.tune_cpsat.SETTINGS.values())]
    assert all(isinstance(config, CpsatConfig) for config in configs) and len(configs) > 20
    assert CpsatConfig() == DEFAULT_CONFIG


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"team_model_square_from": 0.0}, "team_model_square_from must be a number above 0 or None, not 0.0"),
        ({"team_model_square_from": -5.0}, "team_model_square_from must be a number above 0 or None"),
        ({"polish_share": 1.5}, "polish_share must be a number from 0 to 1, not 1.5"),
        ({"polish_share": -0.1}, "polish_share must be a number from 0 to 1"),
        ({"neighbourhood_share": 2}, "neighbourhood_share must be a number from 0 to 1, not 2"),
        ({"relaxed_share": math.nan}, "relaxed_share must be a number from 0 to 1, not nan"),
        ({"neighbourhood_size": 0}, "neighbourhood_size must be an integer of at least 1, not 0"),
        ({"neighbourhood_size": 2.5}, "neighbourhood_size must be an integer of at least 1, not 2.5"),
        (
            {"neighbourhood_max_size": True},
            "neighbourhood_max_size must be an integer of at least 1, not True",
        ),
        ({"relaxed_max_cells": -1}, "relaxed_max_cells must be an integer of at least 0, not -1"),
        (
            {"relaxed_first_min_agents": 0},
            "relaxed_first_min_agents must be an integer of at least 1 or None",
        ),
        (
            {"presolve_max_variables": "many"},
            "presolve_max_variables must be an integer of at least 0 or None",
        ),
        (
            {"neighbourhoods_alone_above": -1.0},
            "neighbourhoods_alone_above must be a number of at least 0 or None",
        ),
        ({"polish_above": -1.0}, "polish_above must be a number of at least 0 or None, not -1.0"),
        ({"relaxed_agent_s": 0.0}, "relaxed_agent_s must be a number above 0, not 0.0"),
        ({"neighbourhood_solve_s": 0}, "neighbourhood_solve_s must be a number above 0, not 0"),
        ({"neighbourhood_solve_det": -1.0}, "neighbourhood_solve_det must be a number above 0"),
        ({"quick_solve_s": None}, "quick_solve_s must be a number of at least 0, not None"),
        ({"all_satisfied_share": 1.01}, "all_satisfied_share must be a number from 0 to 1"),
        ({"neighbourhood_min_agents": 0}, "neighbourhood_min_agents must be an integer of at least 1, not 0"),
        ({"helpers": "pairs"}, "helpers must be one of ['count', 'pairwise'], not 'pairs'"),
        ({"transitions": "sideways"}, "transitions must be one of ['backward', 'both', 'forward']"),
        ({"symmetry": "lex"}, "symmetry must be one of ['none', 'performance'], not 'lex'"),
        ({"helpers": ["count"]}, "helpers must be one of ['count', 'pairwise'], not ['count']"),
        (
            {"portfolio": {0: "core"}},
            "portfolio must map worker counts (1 or more) to CP-SAT subsolver names",
        ),
        (
            {"portfolio": {2: ["core"]}},
            "portfolio must map worker counts (1 or more) to CP-SAT subsolver names",
        ),
        ({"portfolio": {2: ""}}, "portfolio must map worker counts"),
        ({"portfolio": None}, "portfolio must map worker counts (1 or more) to CP-SAT subsolver names"),
        (
            {"neighbourhood_size": 3, "neighbourhood_max_size": 2},
            "neighbourhood_size (3) must not exceed neighbourhood_max_size (2)",
        ),
        ({"decompose": "no"}, "decompose must be True or False, not 'no'"),
        ({"polarity": 1}, "polarity must be True or False, not 1"),
    ],
)
def test_a_value_out_of_range_is_rejected_with_the_field_and_its_range(
    changes: dict[str, Any], message: str
) -> None:
    with pytest.raises(ValueError) as raised:
        replace(DEFAULT_CONFIG, **changes)
    assert str(raised.value).startswith(f"CpsatConfig.{message}"), str(raised.value)
    with pytest.raises(ValueError):
        CpsatConfig(**changes)  # built directly too, not only through replace


@pytest.mark.parametrize(
    "changes",
    [
        {"team_model_square_from": None},
        {"team_model_square_from": 1e-9},
        {"neighbourhoods_alone_above": 0.0},  # the bench's search-alone: every problem to the search
        {"neighbourhoods_alone_above": None, "polish_above": None},
        {"polish_share": 0.0},
        {"polish_share": 1.0},
        {"neighbourhood_share": 1},
        {"relaxed_first_min_agents": None},
        {"presolve_max_variables": None},
        {"presolve_max_variables": 0},
        {"quick_solve_s": 0},
        {"relaxed_max_cells": 0},
        {"neighbourhood_size": 1, "neighbourhood_max_size": 1},
        {"relaxed_share": 0.0, "all_satisfied_share": 1.0},
        {"neighbourhood_size": 3, "neighbourhood_max_size": 3},
        {"portfolio": {}},
        {"portfolio": {1: "core", 8: "default_lp"}},
    ],
)
def test_every_value_at_the_ends_of_its_range_is_kept(changes: dict[str, Any]) -> None:
    config = replace(DEFAULT_CONFIG, **changes)
    assert all(getattr(config, name) == value for name, value in changes.items())


def test_every_numeric_field_has_a_range_and_every_named_one_its_choices() -> None:
    """A numeric field added later must be given its range in ``_RANGES``, or it goes unchecked; the named
    fields' choices and the True/False fields are read from the annotations."""
    hints = typing.get_type_hints(CpsatConfig)
    numeric = {
        f.name
        for f in dataclasses.fields(CpsatConfig)
        if hints[f.name] in (int, float, int | None, float | None)
    }
    assert numeric == set(cpsat_config._RANGES)
    assert cpsat_config._CHOICES == {
        "helpers": {"count", "pairwise"},
        "transitions": {"backward", "forward", "both"},
        "symmetry": {"none", "performance"},
    }


def test_every_true_or_false_field_takes_only_true_or_false() -> None:
    hints = typing.get_type_hints(CpsatConfig)
    flags = [f.name for f in dataclasses.fields(CpsatConfig) if hints[f.name] is bool]
    assert len(flags) > 10
    for name in flags:
        for value in (True, False):
            kept: dict[str, Any] = {name: value}
            assert getattr(replace(DEFAULT_CONFIG, **kept), name) is value
        wrong: dict[str, Any] = {name: "yes"}
        with pytest.raises(ValueError, match=f"^CpsatConfig.{name} must be True or False, not 'yes'$"):
            replace(DEFAULT_CONFIG, **wrong)


def test_the_search_alone_on_a_team_smaller_than_the_first_neighbourhood_still_searches() -> None:
    """The search alone grows its neighbourhoods up to the whole team. On a team smaller than the first size
    the team's size would be below it, which CpsatConfig rejects: the first size is kept as the largest
    (the search itself starts at the team's size)."""
    from planner.encodings.cpsat import solve_with_config
    from planner.encodings.cpsat_config import SearchStats
    from planner.problem import load_problem
    from tests.planner.test_cpsat import brute_force_optimum, params_for

    problem = load_problem(
        {
            "environment": {"grid": {"rows": 1, "cols": 3}, "labels": {"Goal": ["0,2"]}},
            "agents": [{"id": "r", "capabilities": [], "start": "0,0", "task": "F[0,3] <Goal>"}],
        }
    )
    config = replace(
        DEFAULT_CONFIG, relaxed_bounds=False, neighbourhoods_alone_above=0.0, neighbourhood_size=2
    )
    stats = SearchStats()
    raw = solve_with_config(problem, params_for(problem, time_limit_s=5), config, None, None, stats)
    assert stats.phases[:1] == ["neighbourhoods-alone"] and stats.phases[1] != "neighbourhoods:0", (
        stats.phases
    )
    assert raw.status == "optimal" and raw.objective == brute_force_optimum(problem)
