"""Blocker sets per scene (SQL both engines run), versioned on the store-wide clock; each change records the
box it touched (the union of the old and new spheres' footprints), and the newest
``keep_blocker_versions`` sets are kept (renders in flight read the version they were keyed at)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from typing import Any

from terrashade.tiles.errors import TileNotFound
from terrashade.tiles.store.base import Connection, StoreBase
from terrashade.tiles.store.model import Box, check_name, union_box


class SqlBlockers(StoreBase):
    """The blocker aggregate (:class:`tiles.store.interfaces.Blockers`) in the SQL both engines speak."""


    def _newest_blockers(self, cols: str, scene: str, version: int | None = None,
                         con: Connection | None = None) -> Any:
        """Columns ``cols`` of a scene's newest blocker set (or of ``version``); None when none."""
        q = f"SELECT {cols} FROM blocker_sets WHERE scene = ?"
        args: tuple = (scene,)
        if version is not None:
            q += " AND version = ?"
            args += (int(version),)
        return (con if con is not None else self._conn()).execute(q + " ORDER BY version DESC LIMIT 1", args).fetchone()

    def put_blockers(self, scene: str, spheres: list[dict], footprints: Iterable[Box]) -> int:
        """Store a scene's new blocker set; ``footprints`` are the boxes the change touched (old and
        new footprints of every sphere that moved, appeared or went). Returns the new version."""
        return self.edit_blockers(scene, lambda cur: (spheres, list(footprints)))[0]

    def edit_blockers(self, scene: str,
                      edit: Callable[[list[dict]], tuple[list[dict], list[Box]]]) -> tuple[int, list[dict]]:
        """Read-modify-write of a scene's blocker set in one transaction (safe across processes):
        ``edit(current) -> (new set, footprints touched)``; returns ``(new version, new set)``.
        An exception in ``edit`` writes nothing. Versions older than the newest
        ``keep_blocker_versions`` are deleted (renders in flight read the version they were keyed at)."""
        check_name(scene, "scene")
        with self._tx() as con:
            v = self._tick(con)  # first: the clock's lock makes the read-modify-write one at a time everywhere
            row = self._newest_blockers("spheres", scene, con=con)
            new, fps = edit(json.loads(row[0]) if row else [])
            box = union_box((f[0], f[1], f[2], f[3]) for f in fps)
            con.execute("INSERT INTO blocker_sets VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        (scene, v, json.dumps(new, sort_keys=True), *(box or (None,) * 4), time.time()))
            con.execute("DELETE FROM blocker_sets WHERE scene = ? AND version < (SELECT MIN(version) FROM "
                        "(SELECT version FROM blocker_sets WHERE scene = ? ORDER BY version DESC LIMIT ?) AS newest)",
                        (scene, scene, self.keep_blocker_versions))
        return v, new

    def get_blockers(self, scene: str, version: int | None = None) -> tuple[int, list[dict]]:
        """``(version, spheres)`` of a scene's newest (or given, while kept) blocker set; ``(0, [])`` when none."""
        row = self._newest_blockers("version, spheres", scene, version)
        if row is None:
            if version is not None:
                raise TileNotFound(f"scene {scene!r} has no blocker version {version} (or no longer keeps it)")
            return 0, []
        return int(row[0]), json.loads(row[1])

    def blockers_head(self, scene: str) -> int:
        """The newest blocker version of a scene (0: none); no set is read."""
        row = self._newest_blockers("version", scene)
        return 0 if row is None else int(row[0])

    def blocker_versions(self, scene: str) -> int:
        """How many blocker sets of a scene are kept."""
        return int(self._conn().execute("SELECT COUNT(*) FROM blocker_sets WHERE scene = ?", (scene,)).fetchone()[0])

