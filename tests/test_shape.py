"""Every room stays small: no module over 400 lines, no function over 60 (the bar of issue 14;
McCabe ≤ 15 is ruff's C901 in ``make lint``), in ``service``, ``compute`` and ``tiles`` (issue 26).

The modules and functions of ``compute`` and ``tiles`` that were over the bar when it came to them are
listed with their size: they may shrink, never grow, and no other may join them (a ratchet). Splitting
one (the store by aggregate, the horizons by route) removes its line here.
"""

from __future__ import annotations

import ast

from tests.conftest import ROOT

MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60
PACKAGES = ("service", "compute", "tiles")
OVER = {
    "compute/render/frame.py": 496, "compute/horizon/sweeps.py": 699,  # (the marches left for multires.py)
    "compute/runtime/stages.py": 432,  # (+12: the exact stages' block of receivers, issue 28 D9)
    "compute/render/view.py": 460,  # (+4 to +6 lines in three: their imports under the one import name, issue 26)
    "compute/horizon/sweeps.py:far_reference": 61, "compute/shading/shade.py:shade_opencl": 61,
    "compute/blockers/sky.py:occlusion": 61,
    "tiles/archives.py": 415, "tiles/images.py": 401,
    "tiles/codecs.py:encode": 70, "tiles/meshes.py:gltf_cost": 69, "tiles/meshes.py:check_mesh_bytes": 68,
}
"""Sizes over the bar, as they stood (lines): the most each may have."""


def sizes() -> dict[str, int]:
    """Every module's and function's length in lines, ``path`` and ``path:function``."""
    out = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            text = p.read_text()
            name = str(p.relative_to(ROOT))
            out[name] = len(text.splitlines())
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    out[f"{name}:{node.name}"] = (node.end_lineno or node.lineno) - node.lineno + 1
    return out


def too_long(found: dict[str, int]) -> dict[str, int]:
    """What passes its bar: the listed size for :data:`OVER`, else 400 lines a module, 60 a function."""
    def bar(name: str) -> int:
        return OVER.get(name, MAX_FUNCTION_LINES if ":" in name else MAX_MODULE_LINES)

    return {k: v for k, v in found.items() if v > bar(k)}


def test_no_long_module_or_function() -> None:
    assert too_long(sizes()) == {}


def test_the_ratchet_holds_only_what_is_still_over() -> None:
    """A listed module or function that is back under the bar leaves the list."""
    found = sizes()
    limit = {k: MAX_FUNCTION_LINES if ":" in k else MAX_MODULE_LINES for k in OVER}
    assert [k for k in OVER if found.get(k, 0) <= limit[k]] == []


def test_the_bar_catches_growth() -> None:
    assert too_long({"service/x.py": 401, "compute/horizon/sweeps.py": 700, "tiles/y.py:f": 61}) == {
        "service/x.py": 401, "compute/horizon/sweeps.py": 700, "tiles/y.py:f": 61}
    assert too_long({"compute/horizon/sweeps.py": 699, "tiles/y.py:f": 60}) == {}


MAX_CLASS_METHODS = 24


def test_no_class_owns_more_than_a_room_of_methods() -> None:
    """Issue 26 D7: the store was one class of 54 methods over six aggregates; now no class defines more
    than :data:`MAX_CLASS_METHODS` (the store's aggregates are classes of their own)."""
    big = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(p.read_text())):
                if isinstance(node, ast.ClassDef):
                    n = sum(isinstance(b, ast.FunctionDef | ast.AsyncFunctionDef) for b in node.body)
                    if n > MAX_CLASS_METHODS:
                        big[f"{p.relative_to(ROOT)}:{node.name}"] = n
    assert big == {}
