"""The store backends the contract suite (``tests/tiles/test_store_contract.py``) runs against: each
opens the same store of one test at every call, so a second call is another process's view."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from terrashade.tiles.store import TileStore

BACKENDS = ["sqlite"]
"""Every backend behind :mod:`tiles.store.interfaces`."""


class StoreMaker:
    """Opens one test's store of ``backend`` (in ``folder``); :meth:`close` closes what it opened."""

    def __init__(self, backend: str, folder: Path) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"no store backend {backend!r}")
        self.backend, self.folder = backend, Path(folder)
        self.opened: list[Any] = []

    def __call__(self, **options: Any) -> TileStore:
        self.folder.mkdir(parents=True, exist_ok=True)
        s = TileStore(self.folder / "store.sqlite", **options)
        self.opened.append(s)
        return s

    def close(self) -> None:
        for s in self.opened:
            s.close()
