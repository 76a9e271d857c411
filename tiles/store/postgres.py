"""The PostgreSQL engine: one database that several processes and machines share (replicas of the
service, batch workers).

psycopg 3 with a connection pool (``psycopg_pool``): reads run on any pooled connection in autocommit, each
write in one transaction on one connection; the aggregates' SQL is the SQLite engine's, its ``?``
parameters passed as psycopg's. Versions come from the one clock row, locked by every write until it
commits, so versions are strictly increasing and commit in order on every replica. The schema is plain
SQL in ``migrations/`` (one file per version), applied once under an advisory lock when a store is opened
for writing (``create=True``) or by ``terrashade db upgrade``; a database whose schema is newer than this
code is refused. Credentials come from the URL, the ``PG*`` environment variables or a password file
(libpq's own rules); :attr:`PgBase.location` and every message carry the URL without its password.
"""

from __future__ import annotations

import contextlib
import functools
import os
import re
import time
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from terrashade.tiles.errors import DiskFull, StoreBusy, StoreError
from terrashade.tiles.store.base import Connection, StoreBase

MIGRATIONS = Path(__file__).with_name("migrations")
MIGRATION_LOCK = 0x7465727261  # pg_advisory_xact_lock key: "terra"
_REFUSALS = ("does not exist", "authentication failed", "no password supplied", "not permitted to log in",
             "invalid connection option", "invalid URI")
"""Connection errors that a retry cannot mend (a wrong database, role or password)."""
POOL_ENV = "TERRASHADE_PG_POOL"
WAIT_S = 3.0
"""The longest a statement waits for a pooled connection (the database away, or every connection busy)."""
"""Connections a process keeps open at most (default 8)."""


def redacted(url: str) -> str:
    """A database URL without its password (in the user part or the query), for messages and logs."""
    scheme, sep, rest = url.partition("://")
    if not sep:
        return url
    netloc, slash, tail = rest.partition("/")
    if "@" in netloc:
        user, _, hosts = netloc.rpartition("@")
        netloc = f"{user.split(':', 1)[0]}:***@{hosts}" if ":" in user else netloc
    tail = re.sub(r"(?i)(password=)[^&]*", r"\1***", tail)
    return f"{scheme}://{netloc}{slash}{tail}"


def migrations() -> list[tuple[int, str, str]]:
    """``(version, name, sql)`` of every schema migration, in order."""
    out = []
    for p in sorted(MIGRATIONS.glob("[0-9][0-9][0-9][0-9]_*.sql")):
        out.append((int(p.name[:4]), p.stem, p.read_text()))
    return out


@functools.lru_cache(maxsize=512)
def _pg(sql: str) -> str:
    """The aggregates' SQL with psycopg's parameters (none of it holds a literal ``?`` or ``%``)."""
    return sql.replace("%", "%%").replace("?", "%s")


class _Rows:
    """Fetched rows of a statement and its row count (a cursor's part the aggregates read)."""

    def __init__(self, rows: list[Any], rowcount: int) -> None:
        self._rows, self.rowcount = rows, rowcount

    def fetchone(self) -> Any:
        return self._rows[0] if self._rows else None

    def fetchall(self) -> list[Any]:
        return list(self._rows)

    def __iter__(self) -> Iterator[Any]:
        return iter(self._rows)


class _Tx:
    """An open transaction on one pooled connection."""

    def __init__(self, store: PgBase, con: Any) -> None:
        self._store, self._con = store, con

    def execute(self, sql: str, parameters: Any = (), /) -> _Rows:
        with self._store._errors():
            cur = self._con.execute(_pg(sql), tuple(parameters))
            return _Rows(cur.fetchall() if cur.description else [], cur.rowcount)

    def executemany(self, sql: str, parameters: Iterable[Any], /) -> None:
        rows = [tuple(p) for p in parameters]
        if rows:
            with self._store._errors(), self._con.cursor() as cur:
                cur.executemany(_pg(sql), rows)


class _Reader:
    """Reads, each on any pooled connection (autocommit)."""

    def __init__(self, store: PgBase) -> None:
        self._store = store

    def execute(self, sql: str, parameters: Any = (), /) -> _Rows:
        with self._store._errors(), self._store._pool.connection() as con:
            cur = con.execute(_pg(sql), tuple(parameters))
            return _Rows(cur.fetchall() if cur.description else [], cur.rowcount)

    def executemany(self, sql: str, parameters: Iterable[Any], /) -> None:
        with self._store._tx() as tx:
            tx.executemany(sql, parameters)


class PgBase(StoreBase):
    """The PostgreSQL engine of a store at ``url`` (``postgresql://user@host:port/database``)."""

    def __init__(self, url: str, *, create: bool = True, timeout_s: float = 30.0, cache_mb: float | None = None,
                 keep_blocker_versions: int = 16, keep_dem_versions: int = 16, pool_size: int | None = None) -> None:
        try:
            import psycopg
            from psycopg_pool import ConnectionPool
        except ImportError as exc:  # (a dependency: only a broken install lacks it)
            raise StoreError(f"a PostgreSQL store needs psycopg and psycopg_pool ({exc})") from None
        self.url = url
        self.location = redacted(url)
        self.timeout_s = timeout_s
        self._options(cache_mb, keep_blocker_versions, keep_dem_versions)
        self._psycopg = psycopg
        try:  # a first connection of our own: its error says why (the pool's would only time out)
            psycopg.connect(url, connect_timeout=max(1, int(timeout_s)), autocommit=True).close()
        except psycopg.OperationalError as exc:
            reason = self._reason(exc)
            if any(w in reason for w in _REFUSALS):  # the URL is wrong, not the server down: no retry
                raise StoreError(f"tile store {self.location}: {reason}") from None
            raise StoreBusy(f"tile store {self.location} is unreachable ({reason})") from None
        except psycopg.Error as exc:
            raise StoreError(f"tile store {self.location}: {self._reason(exc)}") from None
        size = pool_size or int(os.environ.get(POOL_ENV, "8"))
        wait = min(timeout_s, WAIT_S)  # a database away is a quick 503, not a request held for the busy timeout
        self._pool = ConnectionPool(url, min_size=1, max_size=max(size, 1), timeout=wait, open=False,
                                    check=ConnectionPool.check_connection,  # (after a database restart)
                                    kwargs={"autocommit": True, "connect_timeout": max(1, int(wait)),
                                            # a write behind a long one (an ingest) gives up as SQLite's does
                                            "options": f"-c lock_timeout={int(timeout_s * 1000)}"},
                                    name=f"terrashade-{uuid.uuid4().hex[:6]}")
        self._pool.open(wait=False)
        try:
            self._migrate(create)
            self.identity = self._read_identity()
        except BaseException:
            self._pool.close()
            raise

    @staticmethod
    def _reason(exc: Exception) -> str:
        """A psycopg error's first line, without a password it might quote."""
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return re.sub(r"password=\S+", "password=***", text)

    @contextlib.contextmanager
    def _errors(self) -> Iterator[None]:
        """psycopg's errors as the store's: the database down or restarting is :class:`StoreBusy` (a 503
        with Retry-After: retry), a full disk :class:`DiskFull`."""
        pg = self._psycopg
        from psycopg_pool import PoolTimeout

        try:
            yield
        except pg.errors.DiskFull as exc:
            raise DiskFull(self.location, self._reason(exc)) from None
        except (pg.OperationalError, pg.InterfaceError, pg.errors.ReadOnlySqlTransaction, PoolTimeout) as exc:
            # down, restarting, failed over to a standby, or every connection busy: retry
            raise StoreBusy(f"tile store {self.location} is unreachable or busy ({self._reason(exc)})") from None

    def _migrate(self, create: bool) -> None:
        """Apply the schema migrations this database lacks, once, under an advisory lock (many replicas
        may start at once); refuse a schema newer than this code, and a database never set up unless
        ``create``."""
        known = migrations()
        if self._conn().execute("SELECT to_regclass('schema_migrations')").fetchone()[0] is not None:
            newest = self._conn().execute("SELECT MAX(version) FROM schema_migrations").fetchone()[0]
            if newest is not None and int(newest) >= known[-1][0]:
                if int(newest) > known[-1][0]:
                    raise StoreError(f"{self.location} has store schema {newest}; this terrashade reads up to "
                                     f"{known[-1][0]} (upgrade terrashade)")
                return  # up to date: no DDL, no lock (a role that may only read and write is enough)
        with self._tx() as tx:
            tx.execute("SELECT pg_advisory_xact_lock(?)", (MIGRATION_LOCK,))
            tx.execute("CREATE TABLE IF NOT EXISTS schema_migrations (version INTEGER PRIMARY KEY, name TEXT NOT NULL, "
                       "applied DOUBLE PRECISION NOT NULL)")
            done = {int(v) for (v,) in tx.execute("SELECT version FROM schema_migrations")}
            if done and max(done) > known[-1][0]:
                raise StoreError(f"{self.location} has store schema {max(done)}; this terrashade reads up to "
                                 f"{known[-1][0]} (upgrade terrashade)")
            todo = [m for m in known if m[0] not in done]
            if todo and not done and not create:
                raise StoreError(f"no tile store in {self.location} (run `terrashade db upgrade` or an ingest first)")
            for version, name, sql in todo:
                with self._errors():
                    tx._con.execute(sql)  # (a file of statements, no parameters)
                tx.execute("INSERT INTO schema_migrations VALUES (?, ?, ?)", (version, name, time.time()))
            tx.execute("INSERT INTO meta VALUES ('identity', ?) ON CONFLICT (key) DO NOTHING", (uuid.uuid4().hex,))

    def schema_version(self) -> int:
        """The newest migration applied."""
        return int(self._conn().execute("SELECT MAX(version) FROM schema_migrations").fetchone()[0])

    def _conn(self) -> Connection:
        return _Reader(self)

    @contextlib.contextmanager
    def _tx(self) -> Iterator[_Tx]:
        with self._errors(), self._pool.connection() as con, con.transaction():
            yield _Tx(self, con)

    def ping(self) -> bool:
        """Whether the database answers a query."""
        try:
            self._conn().execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()
            return True
        except (StoreError, self._psycopg.Error):
            return False

    def close(self) -> None:
        """Close the pool (every connection of this process)."""
        with contextlib.suppress(Exception):
            self._pool.close()
