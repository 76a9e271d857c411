"""What the HTTP endpoints share (:class:`Service`) and the dependencies that hand it out."""

from __future__ import annotations

import hmac
import secrets
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Depends, Path as PathParam, Request
from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

from terrashade.compute.runtime.backend import Backend
from terrashade.service.errors import Forbidden, OutsideData, StartingUp, Unauthorized
from terrashade.service.http.caching import HotTiles, private_if
from terrashade.service.http.pool import ComputePool
from terrashade.service.jobs.tiles import backend_id
from terrashade.service.settings import Settings
from terrashade.tiles.errors import BadParameter, TileNotFound
from terrashade.tiles.store import SqliteStore, TileStore, check_name


class Metrics:
    """Prometheus metrics of one app (own registry, so tests can build many apps)."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.latency = Histogram("terrashade_request_seconds", "HTTP request latency", ["method", "route", "status"],
                                 registry=self.registry,
                                 buckets=(0.002, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10))
        self.compute = Histogram("terrashade_compute_seconds", "tile compute time", ["product"],
                                 registry=self.registry, buckets=(0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10))
        self.cache = Counter("terrashade_tile_cache_total", "tile requests by cache outcome", ["outcome"],
                             registry=self.registry)
        self.queue = Gauge("terrashade_queue_depth", "tile jobs waiting or running", registry=self.registry)
        self.dropped = Gauge("terrashade_jobs_dropped", "queued jobs dropped unrun (clients gone, or waited too long)",
                             registry=self.registry)
        # the hot path's series, bound once (a labels() look-up per request costs more than the rest)
        self.hot_hit = self.cache.labels("hit")
        self.hot_304 = self.cache.labels("not_modified")
        self.hot_200_s = self.latency.labels("GET", "tile (memory)", "200")
        self.hot_304_s = self.latency.labels("GET", "tile (memory)", "304")


class Service:
    """Everything the endpoints share: settings, store, backend, pool, hot tiles, metrics, sun places."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.store: TileStore | None = None
        self.backend: Backend | None = None
        self.pool: ComputePool | None = None
        self.metrics = Metrics()
        self.write_token = settings.write_token or secrets.token_urlsafe(24)
        self.generated_token = settings.write_token is None
        self.ready = False
        self.hot = HotTiles(max_bytes=int(settings.hot_cache_mb * (1 << 20)))
        self.cache_control = private_if(settings.cache_control, settings.read_token is not None)
        """Cache-Control of tiles: ``public`` becomes ``private`` when reads need a token (a shared
        cache must not hand a token-protected tile to anyone)."""
        self.missing_cache_control = private_if(settings.missing_cache_control, settings.read_token is not None)

    @property
    def store_is_remote(self) -> bool:
        """Whether the store is a database (its reads are network round trips, kept off the event loop)."""
        return self.store is not None and not isinstance(self.store, SqliteStore)

    @property
    def backend_id(self) -> str:
        """The backend and device results are computed on (part of every cache key)."""
        return backend_id(self.backend)

    def may_read(self, token: str | None) -> bool:
        """Whether a token may read: anyone when no read token is set, else the read or the write token."""
        rt = self.settings.read_token
        if rt is None:
            return True
        if token is None:
            return False
        t = token.encode()
        return hmac.compare_digest(t, rt.encode()) | hmac.compare_digest(t, self.write_token.encode())


# --- dependencies (async: no worker-thread hop per request) ---------------------------------

async def get_service(request: Request) -> Service:
    """The app's :class:`Service`."""
    return request.app.state.service


async def get_store(svc: Annotated[Service, Depends(get_service)]) -> TileStore:
    """The tile store (503 while starting up)."""
    if svc.store is None:
        raise StartingUp("starting up")
    return svc.store


def bearer(request: Request) -> str | None:
    """The bearer token of a request."""
    h = request.headers.get("authorization", "")
    return h[7:].strip() if h.lower().startswith("bearer ") else None


async def require_write(request: Request, svc: Annotated[Service, Depends(get_service)]) -> None:
    """Writes need the write token."""
    tok = bearer(request)
    if tok is None:
        raise Unauthorized("this write needs 'Authorization: Bearer <token>'")
    if not hmac.compare_digest(tok.encode(), svc.write_token.encode()):
        raise Forbidden("wrong token")


async def require_read(request: Request, svc: Annotated[Service, Depends(get_service)]) -> None:
    """Reads need the read (or write) token when one is set."""
    if svc.settings.read_token is None:
        return
    tok = bearer(request) or request.query_params.get("access_token")
    if tok is None:
        raise Unauthorized("reads need 'Authorization: Bearer <token>' or ?access_token=<token>")
    if not svc.may_read(tok):
        raise Forbidden("wrong token")


LayerPath = Annotated[str, PathParam(description="DEM layer name: 1-64 letters, digits, '_', '.' or '-'")]


async def layer_name(layer: LayerPath) -> str:
    """A layer name from the path (404 for names no layer can have)."""
    try:
        return check_name(layer, "layer")
    except BadParameter as exc:
        raise TileNotFound(str(exc)) from None


async def tile_layer_name(layer: LayerPath) -> str:
    """A layer name from a tile's path: its 404 is one a cache may keep (no layer can have it)."""
    try:
        return check_name(layer, "layer")
    except BadParameter as exc:
        raise OutsideData(str(exc)) from None


Svc = Annotated[Service, Depends(get_service)]
Store = Annotated[TileStore, Depends(get_store)]
Layer = Annotated[str, Depends(layer_name)]
TileLayer = Annotated[str, Depends(tile_layer_name)]
Read = Depends(require_read)
Write = Depends(require_write)


async def pooled(svc: Service, key: str, fn: Callable[..., Any], request: Request, stoppable: bool = False,
                 lane: str | None = None) -> Any:
    """``fn()`` in the compute pool (single flight per ``key``), dropped while queued if the client
    disconnects (:class:`service.errors.Abandoned`); ``stoppable``: called as ``fn(stop)`` and stopped at
    its checkpoints once the client has gone; ``lane``: a pool lane, such as ``"view"``
    (:meth:`service.http.pool.ComputePool.run`)."""
    if svc.pool is None:
        raise StartingUp("starting up")
    return await svc.pool.run(key, fn, gone=request.is_disconnected, stoppable=stoppable, lane=lane)
