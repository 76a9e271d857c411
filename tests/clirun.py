"""Run the terrashade CLI in-process for the tests."""

from __future__ import annotations

from service import cli


def run(capsys, *argv: str) -> tuple[int, str, str]:
    """``terrashade ARGV``: exit code, stdout and stderr."""
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err
