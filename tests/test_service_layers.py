"""service/ is three layers with dependencies in one direction, and no module imports itself in a circle.

``service.http`` (the FastAPI app) -> ``service.jobs`` (tables, migrations, the store, the use cases)
<- ``service.runtime`` (server, supervisor, worker, CLI), which may also build the app. ``service.settings``
is read by all three and imports none of them. Imports inside functions count: they are where cycles hide.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import ROOT

SERVICE = ROOT / "service"

ALLOWED: dict[str, set[str]] = {
    "settings": set(),
    "jobs": {"settings"},
    "http": {"jobs", "settings"},
    "runtime": {"http", "jobs", "settings"},
}
"""Which layers each layer may import (besides itself)."""


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES: dict[str, Path] = {module_name(p): p for p in sorted(SERVICE.rglob("*.py"))}


def imports_of(path: Path, known: set[str]) -> Iterator[str]:
    """The service modules ``path`` imports, anywhere in the file (``from a import b`` counts ``a.b``
    if that is a module, else ``a``)."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in known:
                    yield alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                full = f"{node.module}.{alias.name}"
                if full in known:
                    yield full
                elif node.module in known:
                    yield node.module


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "(package)"


def graph(modules: dict[str, Path], known: set[str] | None = None) -> dict[str, set[str]]:
    """Each module's imports among ``known`` (by default: ``modules`` themselves), itself left out."""
    known = set(modules) if known is None else known
    return {name: set(imports_of(path, known)) - {name} for name, path in modules.items()}


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(edges.get(node, ())):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return found


def test_every_service_module_is_in_a_layer() -> None:
    assert {layer(m) for m in MODULES} <= {*ALLOWED, "(package)"}


@pytest.mark.parametrize("module", sorted(MODULES), ids=str)
def test_service_module_imports_only_lower_layers(module: str) -> None:
    own = layer(module)
    allowed = ALLOWED.get(own, set()) | {own}
    bad = sorted(m for m in graph(MODULES)[module] if layer(m) not in allowed)
    assert not bad, f"{module} ({own}) imports {bad}; {own} may import only {sorted(allowed)}"


def test_service_has_no_import_cycles() -> None:
    assert cycles(graph(MODULES)) == []


def test_the_layer_check_sees_function_level_imports_and_cycles(tmp_path: Path) -> None:
    pkg = tmp_path / "service"
    (pkg / "jobs").mkdir(parents=True)
    (pkg / "http").mkdir()
    (pkg / "jobs" / "store.py").write_text("def f():\n    from service.http import app\n")
    (pkg / "http" / "app.py").write_text("from service.jobs.store import f\n")
    modules = {
        "service.jobs.store": pkg / "jobs" / "store.py",
        "service.http.app": pkg / "http" / "app.py",
    }
    edges = graph(modules)
    assert edges["service.jobs.store"] == {"service.http.app"}
    assert "http" not in ALLOWED["jobs"]
    assert cycles(edges) == [["service.http.app", "service.jobs.store"]]
