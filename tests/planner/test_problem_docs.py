"""docs/problem-format.md is the problem format's reference: generated from openapi.json, never stale."""

from __future__ import annotations

import copy
import json
from typing import Any

import pytest

from planner.problem_docs import main, models, render
from tests.conftest import ROOT

DOCUMENT: dict[str, Any] = json.loads((ROOT / "openapi.json").read_text(encoding="utf-8"))
PAGE = ROOT / "docs" / "problem-format.md"
SCHEMAS = DOCUMENT["components"]["schemas"]


def test_the_page_is_what_openapi_json_gives() -> None:
    assert PAGE.read_text(encoding="utf-8") == render(DOCUMENT), (
        "docs/problem-format.md is stale: run `make openapi`"
    )


def test_a_changed_description_makes_the_page_stale() -> None:
    changed = copy.deepcopy(DOCUMENT)
    changed["components"]["schemas"]["GridSpec"]["properties"]["rows"]["description"] = "Something else."
    assert render(changed) != PAGE.read_text(encoding="utf-8")


def test_the_page_covers_every_model_of_the_problem() -> None:
    assert set(models(SCHEMAS)) == {
        "ProblemSpec",
        "EnvironmentSpec",
        "GridSpec",
        "GraphSpec",
        "AgentSpec",
        "TeamTaskSpec",
        "OptionsSpec",
    }


@pytest.mark.parametrize(
    ("model", "name"),
    [(model, name) for model in models(SCHEMAS) for name in SCHEMAS[model]["properties"]],
)
def test_every_field_has_a_description_and_an_example(model: str, name: str) -> None:
    field = SCHEMAS[model]["properties"][name]
    assert field.get("description"), f"{model}.{name} has no description"
    assert f"**`{name}`**" in PAGE.read_text(encoding="utf-8")
    if model != "ProblemSpec":  # the top level's example is the whole problem, shown once
        assert field.get("examples"), f"{model}.{name} has no example"


def test_the_command_writes_the_page(tmp_path: Any) -> None:
    out = tmp_path / "page.md"
    assert main([str(ROOT / "openapi.json"), str(out)]) == 0
    assert out.read_text(encoding="utf-8") == PAGE.read_text(encoding="utf-8")
