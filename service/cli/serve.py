"""``terrashade serve``: the HTTP tile service (:mod:`service.http`) on uvicorn."""

from __future__ import annotations

import argparse
import os
import secrets
from pathlib import Path

from pydantic import ValidationError

from terrashade.service.cli import options as opt
from terrashade.service.errors import EXIT_OK, UsageError
from terrashade.service.settings import Settings
from terrashade.tiles.store import TileStore, is_database_url


def add_parsers(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    """``serve``."""
    sv = sub.add_parser("serve", parents=[common], help="run the HTTP tile service (FastAPI on uvicorn)",
                        description="Serve shaded and SH transfer tiles, DEM tiles and the blockers REST API; "
                                    "settings come from TERRASHADE_* environment variables (see README).")
    sv.add_argument("--host", default=None, help="address to listen on (default 127.0.0.1)")
    sv.add_argument("--port", type=int, default=None, help="port (default 8000)")
    sv.add_argument("--store", type=opt.store_location, default=None,
                    help="tile store: a SQLite file (default terrashade.sqlite) or a postgresql:// URL")
    sv.add_argument("--no-demo", action="store_true", help="do not ingest the demo DEM into an empty store")
    db = sub.add_parser("db", parents=[common], help="set up or upgrade a tile store's schema (a PostgreSQL database)",
                        description="Apply the schema migrations a store lacks, once (under an advisory lock), and "
                                    "print its schema version; serve and ingest do it too when they open a store.")
    db.add_argument("action", choices=["upgrade"], help="upgrade: apply the migrations the store lacks")
    db.add_argument("--store", type=opt.store_location, default=None,
                    help="tile store (default $TERRASHADE_STORE, else terrashade.sqlite)")
    concurrency = os.environ.get("WEB_CONCURRENCY", "1")
    sv.add_argument("--workers", type=opt.positive_int, default=int(concurrency) if concurrency.isdigit() else 1,
                    help="worker processes, each with its own OpenCL context and hot-tile cache, sharing the "
                         "store (default $WEB_CONCURRENCY or 1)")


def cmd_serve(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade serve``."""
    import uvicorn

    over = {k: v for k, v in (("host", args.host), ("port", args.port), ("store", args.store)) if v is not None}
    if args.no_demo:
        over["demo"] = False
    try:
        settings = Settings(**{**settings.model_dump(), **over})
    except ValidationError as exc:
        raise UsageError(f"settings: {exc.errors()[0]['loc'][0]}: {exc.errors()[0]['msg']}") from None
    token, generated, token_file = settings.write_token, False, None
    if token is None and is_database_url(settings.store):  # every replica reads the one the first made
        with TileStore(settings.store) as st:
            token, generated = st.kept_value("write_token", secrets.token_urlsafe(24))
        token_file = f"the store ({st.location})"
    elif token is None:
        path = Path(f"{settings.store}.token")
        token, generated = write_token(path, secrets.token_urlsafe(24))
        token_file = str(path)
    # every worker process builds its app from the environment: pass the command line and the token on
    os.environ.update({"TERRASHADE_HOST": settings.host, "TERRASHADE_PORT": str(settings.port),
                       "TERRASHADE_STORE": str(settings.store), "TERRASHADE_DEMO": str(settings.demo).lower(),
                       "TERRASHADE_WRITE_TOKEN": token})
    if settings.demo and args.workers > 1:
        _prepare_demo(settings)  # once, before the workers race for it
    host = settings.host if ":" not in settings.host else f"[{settings.host}]"
    print(f"terrashade: viewer at http://{host}:{settings.port}/ (API docs at /docs); store {_shown(settings.store)}; "
          f"{args.workers} worker process{'es' if args.workers > 1 else ''}", flush=True)
    if generated:  # shown once, when made; never logged
        print(f"terrashade: write token (made now, kept in {token_file}, set TERRASHADE_WRITE_TOKEN to choose one): "
              f"{token}", flush=True)
    elif token_file is not None:
        print(f"terrashade: write token in {token_file}", flush=True)
    uvicorn.run("terrashade.service.http:app_from_env", factory=True, host=settings.host, port=settings.port,
                workers=args.workers, log_level="warning" if not args.verbose else "info", **settings.uvicorn_options())
    return EXIT_OK


def _shown(location: object) -> str:
    """A store as messages show it: a database URL without its password."""
    from terrashade.tiles.store.postgres import redacted

    return redacted(str(location)) if is_database_url(location) else str(location)


def write_token(path: Path, fresh: str) -> tuple[str, bool]:
    """The write token kept in ``path`` (owner-only), made from ``fresh`` when absent; and whether it was made."""
    try:
        return path.read_text().strip(), False
    except FileNotFoundError:
        pass
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(fresh + "\n")
    return fresh, True


def _prepare_demo(settings: Settings) -> None:
    from terrashade.tiles import demo_dem
    from terrashade.tiles.ingest import ingest

    st = TileStore(settings.store)
    if not st.layers():
        ingest(demo_dem(), st, "sierra", zooms=(10, 12))
    st.close()


def cmd_db(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade db upgrade``: open the store for writing (which applies what its schema lacks)."""
    location = args.store or settings.store
    with TileStore(location) as st:
        version = st.schema_version()
    print(f"{st.location}: store schema {version} (up to date)")
    return EXIT_OK


COMMANDS = {"serve": cmd_serve, "db": cmd_db}
