"""Run the terrashade CLI in-process for the tests."""

from __future__ import annotations

from terrashade.service import cli


def run(capsys, *argv: str) -> tuple[int, str, str]:
    """``terrashade ARGV``: exit code, stdout and stderr (argparse's usage errors exit 2)."""
    try:
        code = cli.main(list(argv))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
    out = capsys.readouterr()
    return code, out.out, out.err
