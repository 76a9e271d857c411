"""Background job records (ingests) (SQL both engines run), as JSON documents every process on the store sees."""

from __future__ import annotations

import json
import time
from collections.abc import Iterable

from terrashade.tiles.store.base import StoreBase


class SqlJobs(StoreBase):
    """The job aggregate (:class:`tiles.store.interfaces.Jobs`) in the SQL both engines speak."""


    def put_job(self, job_id: str, doc: dict) -> None:
        """Record a background job's state (JSON), so every process serving the store sees it."""
        with self._tx() as con:
            con.execute("INSERT INTO jobs VALUES (?, ?, ?) ON CONFLICT (id) DO UPDATE SET doc = excluded.doc, "
                        "updated = excluded.updated", (job_id, json.dumps(doc), time.time()))

    def jobs(self, states: Iterable[str] | None = None) -> list[dict]:
        """Every recorded job (in ``states`` if given)."""
        docs = [json.loads(r[0]) for r in self._conn().execute("SELECT doc FROM jobs ORDER BY updated")]
        return docs if states is None else [d for d in docs if d.get("state") in set(states)]

    def get_job(self, job_id: str) -> dict | None:
        """A job's last recorded state, or None."""
        row = self._conn().execute("SELECT doc FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return None if row is None else json.loads(row[0])

