"""Pure core, thin edges, rooms that keep to themselves.

* ``compute`` and ``tiles`` never import web code (nor ``service``); ``compute`` never imports ``tiles``;
* the job layer (``service.jobs``) imports no web and no CLI code;
* the HTTP room (``service.http``) and the CLI room (``service.cli``) never import each other;
* the service's shared modules (facts, errors, settings) import no room;
* the device has one door: no module outside ``compute`` imports pyopencl, the OpenCL runtime or the
  stages (the backend, which holds the device's lock, is the only way in; issue 26);
* no import cycle anywhere.

Checked on the source, so it holds for lazy imports inside functions too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import ROOT

WEB = {"fastapi", "starlette", "uvicorn", "pydantic_settings", "prometheus_client", "xstatic", "httpx"}
PACKAGES = ("compute", "tiles", "service")
T = "terrashade."
RULES = {
    T + "compute": WEB | {T + "service", T + "tiles", "distributed", "dask"},
    T + "tiles": WEB | {T + "service", T + "compute", "pyopencl"},
    T + "service.jobs": WEB | {"argparse", T + "service.http", T + "service.cli"},
    T + "service.http": {T + "service.cli", "argparse"},
    T + "service.cli": {T + "service.http", "fastapi", "starlette"},
    T + "service.facts": WEB | {T + "service.jobs", T + "service.http", T + "service.cli"},
    T + "service.errors": WEB | {T + "service.jobs", T + "service.http", T + "service.cli"},
    T + "service.settings": {T + "service.jobs", T + "service.http", T + "service.cli"},
    T + "service": {"pyopencl", T + "compute.runtime.opencl", T + "compute.runtime.stages"},
}
"""Module (or package) prefix → what it may not import (top-level names or dotted prefixes)."""


def _module(path: Path) -> str:
    """The import name of a source file: ``terrashade.`` and its path (tests: the path alone)."""
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
    return name if parts[0] == "tests" else T + name


def _imports(path: Path) -> set[str]:
    """Every module a file imports (absolute names; ``from a import b`` counts ``a`` and ``a.b``)."""
    tree = ast.parse(path.read_text(), str(path))
    me = _module(path)
    pkg = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1] + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def _files() -> list[Path]:
    return [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


def _hits(imported: set[str], banned: set[str]) -> list[str]:
    return sorted(m for m in imported if any(m == b or m.startswith(b + ".") for b in banned))


@pytest.mark.parametrize("prefix", sorted(RULES))
def test_rooms_import_only_what_they_may(prefix: str) -> None:
    files = [p for p in _files() if _module(p) == prefix or _module(p).startswith(prefix + ".")]
    assert files, prefix
    bad = {_module(p): _hits(_imports(p), RULES[prefix]) for p in files}
    assert not {k: v for k, v in bad.items() if v}


def test_the_rules_catch_a_crossing() -> None:
    assert _hits({"terrashade.service.http.state", "numpy"}, RULES["terrashade.service.cli"]) == \
        ["terrashade.service.http.state"]
    assert _hits({"terrashade.service.httpx"}, {"terrashade.service.http"}) == []


def _graph() -> dict[str, set[str]]:
    mods = {_module(p): p for p in _files()}
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        deps = set()
        for m in _imports(path):
            while m and m not in mods:  # `from a.b import name`: the module is a.b
                m = m.rpartition(".")[0]
            if m and m != name and not name.startswith(m + "."):  # a package's own __init__ is no cycle
                deps.add(m)
        graph[name] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle() -> None:
    assert _cycles(_graph()) == []


def test_the_cycle_finder_finds_one() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_one_import_name() -> None:
    """Issue 26 D8: the project is imported as ``terrashade.compute``, ``terrashade.tiles`` and
    ``terrashade.service`` everywhere (the tests and benchmarks too); no file imports the folders' bare
    names, which an installed terrashade does not provide (``tests/test_packaging.py``)."""
    files = _files() + sorted((ROOT / "tests").rglob("*.py")) + sorted((ROOT / "docs").rglob("*.py"))
    bare = {str(p.relative_to(ROOT)): _hits(_imports(p), set(PACKAGES)) for p in files}
    assert not {k: v for k, v in bare.items() if v}
