"""The ``terrashade`` command line: a thin edge over the job layer (:mod:`service.jobs`).

Commands live by topic: :mod:`service.cli.shade` (``shade``, ``points``, ``devices``),
:mod:`service.cli.tiles` (``ingest``, ``export``, ``tiles``), :mod:`service.cli.serve`
(``serve``); their shared option groups in :mod:`service.cli.options`. A new command goes into the
module of its topic (its parser in ``add_parsers``, its function in ``COMMANDS``).

Exit codes come from the one table of :mod:`service.errors`: 0 success, 2 bad usage, 3 bad input
data (unreadable or unsupported DEM, out-of-range parameter), 4 no usable OpenCL device, 130
interrupted, 1 anything else (a one-line message; set ``TERRASHADE_DEBUG=1`` for the traceback of
an unexpected error). Outputs are written atomically: a failed run leaves no file behind.
"""

from __future__ import annotations

import argparse
import logging
import os
import sqlite3
import sys

log = logging.getLogger("terrashade")


def _topics() -> tuple:
    """The command modules, each with ``add_parsers(sub, common)`` and ``COMMANDS``."""
    from terrashade.service.cli import render, serve, shade, tiles

    return (shade, tiles, render, serve)


def version() -> str:
    """The installed distribution's version (``terrashade --version``)."""
    from importlib.metadata import PackageNotFoundError, version as dist_version

    try:
        return dist_version("terrashade")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown (not installed)"


COMMANDS_HELP = (
    ("shade", "compute a terrain product of a DEM raster"),
    ("points", "shade 3-D points on meshes above a DEM"),
    ("devices", "list OpenCL devices"),
    ("ingest", "cut a DEM raster into a tile pyramid in a tile store"),
    ("export", "write a layer's DEM tiles to PMTiles, MBTiles or z/x/y"),
    ("tiles", "shade a tile pyramid into PMTiles, MBTiles or z/x/y"),
    ("render", "render perspective frames of a DEM and animated meshes"),
    ("serve", "run the HTTP tile service (FastAPI on uvicorn)"),
    ("db", "set up or upgrade a tile store's schema (a PostgreSQL database)"),
)
"""The commands and their one-line help, in the parser's order: ``terrashade --help`` prints them without
importing the commands' modules (``test_cli.py`` checks that both parsers print the same help)."""


def _root_parser() -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    ap = argparse.ArgumentParser(prog="terrashade", description="Soft terrain shadowing with log-SH visibility.",
                                 parents=[common])
    ap.add_argument("--version", action="version", version=f"terrashade {version()}")
    return ap, common


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for the docs and the tests)."""
    ap, common = _root_parser()
    sub = ap.add_subparsers(dest="command", required=True)
    for m in _topics():
        m.add_parsers(sub, common)
    return ap


def help_parser() -> argparse.ArgumentParser:
    """The parser of ``terrashade --help`` alone: the commands from :data:`COMMANDS_HELP`, none imported."""
    ap, common = _root_parser()
    sub = ap.add_subparsers(dest="command", required=True)
    for name, text in COMMANDS_HELP:
        sub.add_parser(name, help=text, parents=[common])
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``terrashade`` console script."""
    args_in = sys.argv[1:] if argv is None else argv
    if args_in == ["--version"]:  # answered before any import of the pipeline (start-up, issue 24)
        print(f"terrashade {version()}")
        return 0
    if args_in in (["--help"], ["-h"]):  # likewise: the commands' one-line help needs none of their modules
        help_parser().print_help()
        return 0
    from pydantic import ValidationError

    from terrashade.service import facts
    from terrashade.service.errors import EXIT_INTERRUPTED, EXIT_USAGE
    from terrashade.service.settings import Settings

    # GDAL's block cache defaults to 5 % of RAM (1.2 GB on 24 GB), outside any budget of ours
    os.environ.setdefault("GDAL_CACHEMAX", str(facts.GDAL_CACHE_MB))
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="terrashade: %(message)s")
    logging.getLogger("pyopencl").setLevel(logging.WARNING)
    try:
        settings = Settings()
    except ValidationError as exc:
        e = exc.errors()[0]
        print(f"terrashade: error: TERRASHADE_{str(e['loc'][0]).upper()}: {e['msg']}", file=sys.stderr)
        return EXIT_USAGE
    commands = {name: fn for m in _topics() for name, fn in m.COMMANDS.items()}
    try:
        return commands[args.command](args, settings)
    except KeyboardInterrupt:
        print("terrashade: interrupted; no output written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - every failure is a message and an exit code, never a traceback
        return _fail(exc, settings.debug)


def _fail(exc: Exception, debug: bool) -> int:
    """The exit code of a failure (the one table), with a one-line message."""
    from terrashade.service.errors import EXIT_FAILURE, in_words_of, outcome

    o = outcome(exc)
    if debug and (o is None or o.status >= 500):  # a bug, a build log, a device: the traceback helps
        raise exc
    if o is not None:
        print(f"terrashade: error: {in_words_of(str(exc), 'cli')}", file=sys.stderr)
        return o.exit
    if isinstance(exc, sqlite3.Error):
        print(f"terrashade: error: tile store: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    if isinstance(exc, OSError | MemoryError):  # the machine's, not a bug: a message and 1
        print(f"terrashade: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    if log.isEnabledFor(logging.INFO):  # -v: the traceback too
        log.error("unexpected %s", type(exc).__name__, exc_info=exc)
    print(f"terrashade: error: internal error ({type(exc).__name__}: {exc}); set TERRASHADE_DEBUG=1 for the "
          "traceback", file=sys.stderr)
    return EXIT_FAILURE


if __name__ == "__main__":
    raise SystemExit(main())
