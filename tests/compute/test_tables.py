"""The generated device headers are what `python -m terrashade.compute.runtime.tables` writes today."""

from __future__ import annotations

import re

import pytest

from terrashade.compute.runtime import layouts, tables
from terrashade.compute.runtime.opencl import kernel_dir


@pytest.mark.parametrize(("path", "render"), tables.GENERATED, ids=lambda v: getattr(v, "name", ""))
def test_generated_header_is_current(path, render) -> None:
    assert path.read_text() == render(), "run `python -m terrashade.compute.runtime.tables`"


def test_check_mode(capsys) -> None:
    assert tables.main(["--check"]) == 0
    out = capsys.readouterr().out
    assert out.count("up to date") == len(tables.GENERATED)


def test_check_mode_reports_a_stale_header(tmp_path, monkeypatch, capsys) -> None:
    stale = tmp_path / "layouts.h"
    stale.write_text(tables.render_layouts_header().replace("#define CAST_OUT_VIS 1", "#define CAST_OUT_VIS 2"))
    monkeypatch.setattr(tables, "GENERATED", ((stale, tables.render_layouts_header),))
    assert tables.main(["--check"]) == 1
    assert "stale" in capsys.readouterr().err


def test_layouts_header_holds_every_declaration() -> None:
    """Every enum member, constant and layout field of compute.runtime.layouts is #defined with its value."""
    defines = dict(re.findall(r"^#define (\w+) (\S+)$", tables.LAYOUTS_HEADER.read_text(), re.M))
    for prefix, enum in layouts.ENUMS:
        for m in enum:
            assert defines[f"{prefix}_{m.name}"] == str(int(m.value))
    for name, value in layouts.CONSTANTS:
        assert float(defines[name].strip("()").rstrip("f")) == value
    for prefix, dtype in layouts.LAYOUTS:
        for field, off in layouts.offsets(dtype).items():
            assert defines[f"{prefix}_{field.upper()}"] == str(off)
        assert defines[f"{prefix}_STRIDE"] == str(dtype.itemsize // 4)


def test_kernels_use_no_hand_copied_codes() -> None:
    """The codes live only in layouts.h: no kernel defines its own copy of an enum or constant."""
    generated = {f"{prefix}_{m.name}" for prefix, enum in layouts.ENUMS for m in enum}
    generated |= {name for name, _ in layouts.CONSTANTS}
    for path in sorted(kernel_dir().glob("*")):
        if path.name == tables.LAYOUTS_HEADER.name:
            continue
        own = set(re.findall(r"^\s*#define (\w+)", path.read_text(), re.M))
        assert not own & generated, f"{path.name} redefines {sorted(own & generated)}"
