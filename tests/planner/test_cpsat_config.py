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
        ({"portfolio": {0: "core"}}, "portfolio's keys must be worker counts (1 or more), not [0]"),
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
        {"portfolio": {}},
        {"portfolio": {1: "core", 8: "default_lp"}},
    ],
)
def test_every_value_at_the_ends_of_its_range_is_kept(changes: dict[str, Any]) -> None:
    config = replace(DEFAULT_CONFIG, **changes)
    assert all(getattr(config, name) == value for name, value in changes.items())


def test_every_numeric_field_has_a_range_and_every_named_one_its_choices() -> None:
    """A field added later must be given its range (or its choices) here, or it goes unchecked."""
    hints = typing.get_type_hints(CpsatConfig)
    numeric = {
        f.name
        for f in dataclasses.fields(CpsatConfig)
        if hints[f.name] in (int, float, int | None, float | None)
    }
    named = {
        f.name for f in dataclasses.fields(CpsatConfig) if typing.get_origin(hints[f.name]) is typing.Literal
    }
    assert numeric == set(cpsat_config._RANGES)
    assert named == set(cpsat_config._CHOICES)
    for name in named:
        assert set(typing.get_args(hints[name])) == cpsat_config._CHOICES[name], name
