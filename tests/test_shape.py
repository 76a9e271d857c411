"""The service's rooms stay small: no module over 400 lines, no function over 60 (the bar of
issue 14; McCabe ≤ 15 is ruff's C901 in ``make lint``)."""

from __future__ import annotations

import ast

from tests.conftest import ROOT

MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60


def test_no_long_module_or_function_in_service() -> None:
    long_modules, long_functions = {}, {}
    for p in sorted((ROOT / "service").rglob("*.py")):
        text = p.read_text()
        name = str(p.relative_to(ROOT))
        if len(text.splitlines()) > MAX_MODULE_LINES:
            long_modules[name] = len(text.splitlines())
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long_functions[f"{name}:{node.name}"] = n
    assert long_modules == {} and long_functions == {}
