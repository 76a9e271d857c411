"""The store backends the contract suite (``tests/tiles/test_store_contract.py``) runs against: each
opens the same store of one test at every call, so a second call is another process's view."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from terrashade.tiles.store import TileStore
from tests import pg

BACKENDS = ["sqlite", "postgres"]
"""Every backend behind :mod:`tiles.store.interfaces`."""


class StoreMaker:
    """Opens one test's store of ``backend`` (a file in ``folder``, or a new database on the test server);
    :meth:`close` closes what it opened (and drops the database)."""

    def __init__(self, backend: str, folder: Path) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"no store backend {backend!r}")
        self.backend, self.folder = backend, Path(folder)
        self.opened: list[Any] = []
        self.url: str | None = None
        if backend == "postgres":
            if pg.server() is None:
                pytest.skip(pg.WHY)
            self.url = pg.new_database()

    @property
    def location(self) -> str:
        """The store's path or URL."""
        return self.url or str(self.folder / "store.sqlite")

    def __call__(self, **options: Any) -> TileStore:
        self.folder.mkdir(parents=True, exist_ok=True)
        s = TileStore(self.location, **options)
        self.opened.append(s)
        return s

    def close(self) -> None:
        for s in self.opened:
            s.close()
        if self.url is not None:
            pg.drop_database(self.url)
