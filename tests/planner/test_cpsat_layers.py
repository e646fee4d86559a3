"""The ``cpsat`` encoding's modules import one another in one direction only.

``planner/encodings/cpsat.py`` is the solve flow; its parts sit below it in the order its docstring gives:
the choices and shared records (``cpsat_config``), the model builder (``cpsat_model``), one CP-SAT solve
(``cpsat_run``), then the decoupled bound and the neighbourhood search (``cpsat_bounds``,
``cpsat_neighbourhoods``, side by side). A module may import only modules of lower rank, so the builder never
reaches up into the solve flow that drives it. Imports inside functions count.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.test_service_layers import cycles, graph

ENCODINGS = ROOT / "planner" / "encodings"

RANK: dict[str, int] = {
    "planner.encodings.cpsat_config": 0,
    "planner.encodings.cpsat_model": 1,
    "planner.encodings.cpsat_run": 2,
    "planner.encodings.cpsat_bounds": 3,
    "planner.encodings.cpsat_neighbourhoods": 3,
    "planner.encodings.cpsat": 4,
}

MODULES: dict[str, Path] = {f"planner.encodings.{p.stem}": p for p in sorted(ENCODINGS.glob("cpsat*.py"))}


def cpsat_imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    return graph(modules, set(RANK) | set(modules))


def upward(modules: dict[str, Path]) -> list[tuple[str, str]]:
    """Every (importer, imported) pair whose imported module is not of a lower rank."""
    edges = cpsat_imports(modules)
    return sorted((a, b) for a, targets in edges.items() for b in targets if RANK[b] >= RANK[a])


def test_every_cpsat_module_has_a_rank() -> None:
    assert set(MODULES) == set(RANK)


@pytest.mark.parametrize("module", sorted(RANK), ids=str)
def test_a_cpsat_module_imports_only_lower_ranks(module: str) -> None:
    bad = [b for a, b in upward(MODULES) if a == module]
    assert not bad, f"{module} (rank {RANK[module]}) imports {bad}"


def test_the_solve_flow_imports_every_part() -> None:
    # What the layering is for: the parts are below the flow, and the flow uses each of them.
    assert cpsat_imports(MODULES)["planner.encodings.cpsat"] == set(RANK) - {"planner.encodings.cpsat"}


def test_the_rank_check_sees_an_import_upward_inside_a_function(tmp_path: Path) -> None:
    model = tmp_path / "cpsat_model.py"
    model.write_text("def f():\n    from planner.encodings.cpsat import solve_cpsat\n")
    bounds = tmp_path / "cpsat_bounds.py"
    bounds.write_text("from planner.encodings.cpsat_neighbourhoods import _neighbourhoods\n")
    neighbourhoods = tmp_path / "cpsat_neighbourhoods.py"
    neighbourhoods.write_text("from planner.encodings.cpsat_bounds import visit_facts\n")
    modules = {
        "planner.encodings.cpsat_model": model,
        "planner.encodings.cpsat_bounds": bounds,
        "planner.encodings.cpsat_neighbourhoods": neighbourhoods,
    }
    assert upward(modules) == [
        ("planner.encodings.cpsat_bounds", "planner.encodings.cpsat_neighbourhoods"),
        ("planner.encodings.cpsat_model", "planner.encodings.cpsat"),
        ("planner.encodings.cpsat_neighbourhoods", "planner.encodings.cpsat_bounds"),
    ]
    assert cycles(cpsat_imports(modules)) == [
        ["planner.encodings.cpsat_bounds", "planner.encodings.cpsat_neighbourhoods"]
    ]
