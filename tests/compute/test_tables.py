"""The generated device header is what `python -m compute.tables` writes today."""

from __future__ import annotations

from compute import tables


def test_generated_header_is_current() -> None:
    assert tables.HEADER.read_text() == tables.render_header(), "run `python -m compute.tables`"


def test_check_mode(capsys) -> None:
    assert tables.main(["--check"]) == 0
    assert "up to date" in capsys.readouterr().out
