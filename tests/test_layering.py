"""Pure core, thin edges: compute and tiles never import web code (nor service); compute never
imports tiles. Checked on the source, so it holds for lazy imports inside functions too."""

from __future__ import annotations

import ast

import pytest

from tests.conftest import ROOT

WEB = {"fastapi", "starlette", "uvicorn", "pydantic_settings", "prometheus_client", "xstatic", "httpx"}
FORBIDDEN = {"compute": WEB | {"service", "tiles", "distributed", "dask"}, "tiles": WEB | {"service", "compute"}}


def _imports(path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_core_packages_import_no_edge_code(package: str) -> None:
    bad = {str(p.relative_to(ROOT)): sorted(_imports(p) & FORBIDDEN[package])
           for p in (ROOT / package).rglob("*.py")}
    assert not {k: v for k, v in bad.items() if v}
