"""A throwaway PostgreSQL server for the tests: ``TERRASHADE_TEST_PG_URL`` when set (``.ci/run`` starts
one), else a cluster of our own (Debian's ``postgresql``: initdb and pg_ctl, as the ``postgres`` user when
we are root) on a free loopback port, stopped at exit. :func:`server` is None, with :data:`WHY`, when no
server can start; the PostgreSQL tests then skip with that reason."""

from __future__ import annotations

import atexit
import contextlib
import glob
import os
import shutil
import subprocess
import tempfile
import uuid
from pathlib import Path

from tests.served import free_port

URL_ENV = "TERRASHADE_TEST_PG_URL"
REQUIRE_ENV = "TERRASHADE_REQUIRE_PG"
"""Set (CI): a server that cannot start fails the tests instead of skipping them."""
WHY = ""
_URL: str | None = None
_TRIED = False


def _bindir() -> Path | None:
    found = shutil.which("pg_ctl")
    if found:
        return Path(found).resolve().parent
    dirs = sorted(glob.glob("/usr/lib/postgresql/*/bin"))
    return Path(dirs[-1]) if dirs else None


class Cluster:
    """A PostgreSQL cluster of our own in a temporary folder (as the ``postgres`` user when root)."""

    def __init__(self) -> None:
        bindir = _bindir()
        if bindir is None or not (bindir / "initdb").exists():
            raise RuntimeError("no PostgreSQL server binaries (Debian: apt-get install postgresql)")
        self.bindir = bindir
        self.root = Path(tempfile.mkdtemp(prefix="terrashade-pg-"))
        self.data, self.sock = self.root / "data", self.root / "sock"
        self.sock.mkdir()
        self.prefix: list[str] = []
        if os.geteuid() == 0:  # initdb refuses root: the postgres user runs the cluster
            if shutil.which("runuser") is None:
                raise RuntimeError("running as root without runuser to start PostgreSQL as the postgres user")
            shutil.chown(self.root, "postgres")
            shutil.chown(self.sock, "postgres")
            self.prefix = ["runuser", "-u", "postgres", "--"]
        self.port = free_port()
        self.url = f"postgresql://postgres@127.0.0.1:{self.port}/postgres"
        self._run("initdb", "-D", str(self.data), "-U", "postgres", "-A", "trust", "--no-sync")
        self.start()
        atexit.register(self.remove)

    def _run(self, tool: str, *args: str) -> None:
        subprocess.run([*self.prefix, str(self.bindir / tool), *args], check=True, capture_output=True, timeout=120)

    def start(self) -> None:
        """Start (or start again) on the same port."""
        self._run("pg_ctl", "-D", str(self.data), "-w", "-l", str(self.root / "log"), "-o",
                  f"-p {self.port} -k {self.sock} -c listen_addresses=127.0.0.1 -c fsync=off "
                  "-c max_connections=200", "start")

    def stop(self, mode: str = "fast") -> None:
        """Stop the server (``immediate``: as a crash would)."""
        self._run("pg_ctl", "-D", str(self.data), "-m", mode, "-w", "stop")

    def remove(self) -> None:
        """Stop and delete the cluster."""
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            self.stop("immediate")
        shutil.rmtree(self.root, ignore_errors=True)


def _start() -> str | None:
    global WHY
    try:
        return Cluster().url
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        WHY = f"PostgreSQL did not start ({exc})"
        return None


def server() -> str | None:
    """The URL of the test server's ``postgres`` database, started on first use (None: :data:`WHY`)."""
    global _URL, _TRIED, WHY
    if not _TRIED:
        _TRIED = True
        _URL = os.environ.get(URL_ENV) or _start()
        if _URL is not None:
            try:
                import psycopg

                psycopg.connect(_URL, connect_timeout=10, autocommit=True).close()
            except Exception as exc:  # noqa: BLE001 - any failure means: skip, with the reason
                WHY, _URL = f"PostgreSQL at {_URL} does not answer ({exc})", None
    if _URL is None and os.environ.get(REQUIRE_ENV):
        raise RuntimeError(f"{REQUIRE_ENV} is set and {WHY}")
    return _URL


def new_database() -> str:
    """The URL of a new, empty database on the test server (one per test)."""
    import psycopg

    url = server()
    assert url is not None, WHY
    name = f"t_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(url, autocommit=True) as con:
        con.execute(f"CREATE DATABASE {name}")
    return url.rsplit("/", 1)[0] + "/" + name


def drop_database(url: str) -> None:
    """Drop a test database (its connections first)."""
    import psycopg

    name = url.rsplit("/", 1)[1]
    admin = server()
    assert admin is not None
    with contextlib.suppress(psycopg.Error), psycopg.connect(admin, autocommit=True) as con:
        con.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")
