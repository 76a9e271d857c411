"""The store's aggregates as small interfaces: what the jobs need of a store, whatever keeps it.

:class:`tiles.store.TileStore` (SQLite, embedded) implements all of them; a second backend (PostgreSQL,
for replicas that share one store) implements the same, and ``tests/tiles/test_store_contract.py``
runs one suite against every backend. Versions come from one store-wide clock: every write of any
aggregate takes its next value, so versions are monotonic and comparable across aggregates.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from contextlib import AbstractContextManager
from typing import Any, Protocol, runtime_checkable

import numpy as np

from terrashade.tiles.store.model import Box, DemTile, Layer, StaleResult


@runtime_checkable
class Clocked(Protocol):
    """A store's identity (part of every cache key and ETag) and its clock (the newest version)."""

    identity: str

    @property
    def clock(self) -> int: ...

    def ping(self) -> bool: ...

    def close(self) -> None: ...


@runtime_checkable
class DemTiles(Protocol):
    """DEM layers and their tiles, versioned; a delete is a tombstone version."""

    def create_layer(self, name: str, *, tile_size: int = 256, encoding: str = "float32",
                     attrs: dict | None = None, exist_ok: bool = False) -> Layer: ...

    def layer(self, name: str) -> Layer: ...

    def layers(self) -> list[Layer]: ...

    def layer_summary(self, name: str) -> dict: ...

    def put_dem(self, layer: str, z: int, x: int, y: int, data: bytes | np.ndarray, encoding: str | None = None,
                *, allow_nodata: bool = False, skip_unchanged: bool = False) -> int | None: ...

    def bulk(self) -> AbstractContextManager[Any]: ...

    def delete_dem(self, layer: str, z: int, x: int, y: int) -> int: ...

    def get_dem(self, layer: str, z: int, x: int, y: int, version: int | None = None) -> DemTile | None: ...

    def dem_range(self, layer: str, z: int, x: int, y: int) -> tuple[float, float]: ...

    def has_dem(self, layer: str, z: int, x: int, y: int) -> bool: ...

    def dem_heights(self, layer: str, z: int, x: int, y: int) -> np.ndarray | None: ...

    def dem_tiles(self, layer: str, zoom: int | None = None) -> list[tuple[int, int, int]]: ...

    def fetcher(self, layer: str) -> Callable[[int, int, int], np.ndarray | None]: ...

    def dem_version(self, layer: str, box: Box, max_zoom: int | None = None) -> int: ...

    def layer_version(self, layer: str) -> int: ...

    def prune(self, layer: str, keep: int = 1) -> int: ...


@runtime_checkable
class Blockers(Protocol):
    """Blocker sets per scene, versioned; each change records the boxes it touched."""

    def put_blockers(self, scene: str, spheres: list[dict], footprints: Iterable[Box]) -> int: ...

    def edit_blockers(self, scene: str,
                      edit: Callable[[list[dict]], tuple[list[dict], list[Box]]]) -> tuple[int, list[dict]]: ...

    def get_blockers(self, scene: str, version: int | None = None) -> tuple[int, list[dict]]: ...

    def blockers_head(self, scene: str) -> int: ...

    def blocker_versions(self, scene: str) -> int: ...


@runtime_checkable
class Results(Protocol):
    """Encoded results by key, with the window each was shaded from (for invalidation), in a budget."""

    def put_result(self, key: str, *, layer: str, z: int, x: int, y: int, product: str, phash: str,
                   inputs: dict, code_version: str, media_type: str, data: bytes, window: Box,
                   scene: str | None = None, scene_version: int = 0,
                   sun: tuple[float, float] | None = None) -> None: ...

    def get_result(self, key: str) -> tuple[str, bytes] | None: ...

    def stale_for_dem(self, layer: str, z: int, x: int, y: int) -> list[StaleResult]: ...

    def stale_for_blockers(self, scene: str, footprints: Iterable[Box],
                           shadows: Callable[[float, float], Iterable[Box]] | None = None) -> list[StaleResult]: ...

    def purge(self, keys: Iterable[str]) -> int: ...

    def result_count(self) -> int: ...

    def cache_bytes(self) -> int: ...

    def evict(self, limit_bytes: int, keep: float = 0.8) -> int: ...

    def flush_touches(self) -> None: ...


@runtime_checkable
class Arrays(Protocol):
    """Per-tile float arrays by tag, valid at the DEM version they came from."""

    def put_array(self, layer: str, z: int, x: int, y: int, phash: str, dem_version: int,
                  logsh: np.ndarray) -> None: ...

    def get_array(self, layer: str, z: int, x: int, y: int, phash: str, dem_version: int) -> np.ndarray | None: ...


@runtime_checkable
class Jobs(Protocol):
    """Background job records (JSON documents) every process on the store sees."""

    def put_job(self, job_id: str, doc: dict) -> None: ...

    def jobs(self, states: Iterable[str] | None = None) -> list[dict]: ...

    def get_job(self, job_id: str) -> dict | None: ...


AGGREGATES: tuple[type, ...] = (Clocked, DemTiles, Blockers, Results, Arrays, Jobs)
"""Every interface a complete store implements."""
