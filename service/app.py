"""The HTTP service (FastAPI): DEM tiles in, blockers REST API, shaded and SH transfer tiles out.

URL shapes follow TiTiler (``/layers/{layer}/tiles/{tileMatrixSetId}/{z}/{x}/{y}.{format}``,
``tilejson.json``, ``/tileMatrixSets``); see README.md for the whole surface. The app composes
:mod:`tiles` (store, codecs, halos) and :mod:`compute` through :mod:`service.tilejobs`; compute
runs off the event loop in a bounded pool with single flight per tile, and answers 503 with
``Retry-After`` when the queue is full.
"""

from __future__ import annotations

import asyncio
import hmac
import inspect
import logging
import secrets
import sys
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Discriminator, Field, Tag, ValidationError

from service import blockerset, tilejobs
from service.settings import Settings
from tiles import codecs, grid
from tiles.errors import BadTileData, CorruptTile, IngestTooLarge, StoreError, TileError, TileNotFound, TileOutOfGrid
from tiles.meshes import MeshTooCostly
from tiles.store import TileStore, check_name, union_box

log = logging.getLogger("terrashade")

TMS_ID = "WebMercatorQuad"
EXPOSED = ["ETag", "Retry-After", "X-Terrashade-Halo", "Content-Length"]
"""Response headers a cross-origin page may read."""
PRODUCT_FORMATS = {**tilejobs.TILE_FORMATS}


LayerName = Annotated[str, PathParam(description="DEM layer name: 1-64 letters, digits, '_', '.' or '-'")]
DemEncoding = Literal["mapbox", "terrarium", "float", "float32", "gray16", "exr"]


class QueueFull(Exception):
    """Too many jobs waiting, or the queue's expected wait is past the bound: answer 503 now."""


class Abandoned(Exception):
    """A queued job that was dropped before it ran: every client asking for it had gone, or it
    waited past the bound."""


COMPUTE_NICE = 10
"""CPU priority (nice) of compute threads: below the event loop's, so that under load refusals and
warm tiles are answered in milliseconds while tiles shade on every cycle the loop leaves."""


def _lower_priority(tids: list[int] | None = None) -> None:
    """Lower the CPU priority of the calling thread (or of threads ``tids``) to :data:`COMPUTE_NICE`
    (Linux, where nice is per thread); elsewhere nothing."""
    import os

    for tid in tids or [threading.get_native_id()]:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, max(os.getpriority(os.PRIO_PROCESS, tid), COMPUTE_NICE))
        except (AttributeError, OSError):
            return


def _lower_other_threads() -> None:
    """Lower every thread of the process but the event loop's (the OpenCL driver's workers, made at
    start-up, included); threads made later by compute threads inherit the lower priority."""
    import os

    me = threading.get_native_id()
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task") if int(t) != me]
    except OSError:
        return
    _lower_priority(tids)


class _Flight:
    """One job in the pool and the requests waiting for it. ``counted``: the job holds a place in
    the queue (given back when it ends, or at once when it is abandoned before it starts)."""

    def __init__(self, deadline: float) -> None:
        self.future: asyncio.Future | None = None
        self.waiters = 0
        self.deadline = deadline
        self.abandoned = False
        self.started = False
        self.counted = True


class ComputePool:
    """Jobs off the event loop: a thread pool, a bound on waiting jobs and on their wait, single
    flight per key, and queued jobs dropped when every client asking for them has gone.

    A request is refused at once (:class:`QueueFull`) when ``limit`` jobs are waiting or running,
    or when the expected wait (jobs ahead × the mean job time / threads) passes ``max_wait_s``; a
    job that has not started ``max_wait_s`` after it was queued is dropped (:class:`Abandoned`).
    """

    def __init__(self, threads: int, limit: int, max_wait_s: float = 30.0) -> None:
        self.executor = ThreadPoolExecutor(threads, thread_name_prefix="terrashade-compute",
                                           initializer=_lower_priority)
        self.threads = threads
        self.limit = limit
        self.max_wait_s = max_wait_s
        self.pending = 0
        self.reserved = 0
        self.mean_s = 0.2
        """Moving mean of a job's run time, seconds (for the expected wait)."""
        self.dropped = 0
        self._flights: dict[str, _Flight] = {}
        self._lock = threading.Lock()

    @property
    def expected_wait_s(self) -> float:
        """Seconds a job queued now would wait before it starts (an estimate)."""
        return max(self.pending - self.threads + 1, 0) * self.mean_s / self.threads

    @property
    def full(self) -> bool:
        """Whether the jobs queued plus the requests still looking up their tile fill the queue."""
        return self.pending + self.reserved >= self.limit

    def check(self) -> None:
        """:class:`QueueFull` when a new job would not be admitted."""
        if self.pending >= self.limit or self.expected_wait_s > self.max_wait_s:
            raise QueueFull

    def reserve(self) -> None:
        """Hold a place for a request that may need a job once its look-ups are done (:meth:`release`
        it before :meth:`run`): a burst is refused at its first step, not after its look-ups."""
        if self.full or self.expected_wait_s > self.max_wait_s:
            raise QueueFull
        self.reserved += 1

    def release(self) -> None:
        """Give back a place held by :meth:`reserve`."""
        self.reserved -= 1

    async def run(self, key: str, fn: Any, gone: Any = None, poll_s: float = 0.25) -> Any:
        """``fn()`` in the pool; concurrent calls with one key share one run. ``gone`` is an async
        callable telling whether this caller's client has disconnected: a job whose callers have all
        gone before it starts is not run (and gives its queue place back at once)."""
        flight = self._flights.get(key)
        if flight is not None and flight.abandoned and not self._revive(flight):
            flight = None
        if flight is None:
            self.check()
            flight = self._submit(key, fn)
        flight.waiters += 1
        try:
            while True:
                assert flight.future is not None
                done, _ = await asyncio.wait({flight.future}, timeout=poll_s if gone is not None else None)
                if done:
                    return flight.future.result()
                if await gone():
                    if flight.waiters == 1:
                        self._abandon(flight)
                    raise Abandoned("the client went away")
        finally:
            flight.waiters -= 1

    def _abandon(self, flight: _Flight) -> None:
        """Drop a flight nobody waits for: unstarted, it never runs and frees its place now."""
        with self._lock:
            flight.abandoned = True
            if not flight.started and flight.counted:
                flight.counted = False
                self.pending -= 1

    def _revive(self, flight: _Flight) -> bool:
        """Take back an abandoned flight that has not started (a client asks for it again)."""
        with self._lock:
            if flight.started or self.pending >= self.limit:
                return False
            flight.abandoned = False
            if not flight.counted:
                flight.counted = True
                self.pending += 1
            return True

    def _submit(self, key: str, fn: Any) -> _Flight:
        loop = asyncio.get_running_loop()
        flight = _Flight(time.monotonic() + self.max_wait_s)

        def job() -> Any:
            with self._lock:
                late = time.monotonic() > flight.deadline
                if flight.abandoned or late:
                    self.dropped += 1
                    raise Abandoned(f"waited more than {self.max_wait_s:g} s in the queue" if late and
                                    not flight.abandoned else "every client asking for it went away")
                flight.started = True
            t0 = time.perf_counter()
            try:
                return fn()
            finally:
                self.mean_s = 0.8 * self.mean_s + 0.2 * (time.perf_counter() - t0)

        self.pending += 1
        fut = flight.future = loop.run_in_executor(self.executor, job)
        self._flights[key] = flight

        def finished(f: asyncio.Future) -> None:
            with self._lock:
                if flight.counted:
                    flight.counted = False
                    self.pending -= 1
            if self._flights.get(key) is flight:
                del self._flights[key]
            if not f.cancelled():
                f.exception()  # retrieved: a dropped job is no "exception never retrieved"

        fut.add_done_callback(finished)
        return flight

    def close(self) -> None:
        """Stop the threads (running jobs finish, queued ones are dropped)."""
        self.executor.shutdown(wait=True, cancel_futures=True)


class Metrics:
    """Prometheus metrics of one app (own registry, so tests can build many apps)."""

    def __init__(self) -> None:
        from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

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


class HotTiles:
    """The most recently served tiles in memory, valid while the store's clock stands still: a warm
    request then costs one clock read instead of the version queries, the key hash and a blob read."""

    def __init__(self, size: int = 2048) -> None:
        from collections import OrderedDict

        self.size = size
        self._d: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple, clock: int) -> tuple[str, str, bytes] | None:
        """``(etag, media type, data)`` when cached at this clock."""
        with self._lock:
            hit = self._d.get(key)
            if hit is None or hit[0] != clock:
                return None
            self._d.move_to_end(key)
            return hit[1:]

    def put(self, key: tuple, clock: int, etag: str, media: str, data: bytes) -> None:
        """Remember a served tile."""
        with self._lock:
            self._d[key] = (clock, etag, media, data)
            self._d.move_to_end(key)
            while len(self._d) > self.size:
                self._d.popitem(last=False)


class _TooLarge(Exception):
    """A request body past the upload limit."""


async def _send_json(send: Any, status: int, detail: str, extra: list | None = None) -> None:
    import json

    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *(extra or []),
               (b"cache-control", b"no-store")]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


class HotPathMiddleware:
    """Pure ASGI: request metrics for every route, the upload limit for every body (413 before the
    body is read when its length is declared, as soon as it passes the limit when streamed), and
    warm tiles answered from :class:`HotTiles` before routing (one clock read, nothing else)."""

    def __init__(self, app: Any, service: Service, cors: CORSMiddleware | None = None) -> None:
        self.app = app
        self.svc = service
        self.cors = cors
        simple = {} if cors is None else cors.simple_headers
        self._simple = [(k.lower().encode(), v.encode()) for k, v in simple.items()]

    def cors_headers(self, scope: dict) -> list[tuple[bytes, bytes]]:
        """The CORS headers the CORS middleware (inside) would add, for answers made here: the same
        configuration, without its per-request wrapping (the hot path answers in microseconds)."""
        cors = self.cors
        if cors is None:
            return []
        origin = next((v for k, v in scope["headers"] if k == b"origin"), None)
        if origin is None:
            return [(b"vary", b"Origin")]
        out = list(self._simple)
        if not cors.allow_all_origins and cors.is_allowed_origin(origin.decode("latin-1")):
            out += [(b"access-control-allow-origin", origin)]
        return [*out, (b"vary", b"Origin")]

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        """The ASGI entry point."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = {"code": 500}
        svc = self.svc
        path = scope["path"]
        if scope["method"] in ("GET", "HEAD") and "/tiles/" in path and svc.store is not None:
            query = scope["query_string"].decode("latin-1")
            try:
                hot = svc.hot.get((path, _strip_token(query)), svc.store.clock)
            except Exception:  # noqa: BLE001 - a store that does not answer: the route answers (503)
                hot = None
            if hot is not None and svc.settings.read_token is not None and not svc.may_read(_scope_token(scope, query)):
                hot = None  # the route answers 401/403
            if hot is not None:
                etag, media, data = hot
                inm = next((v.decode("latin-1") for k, v in scope["headers"] if k == b"if-none-match"), None)
                same = inm is not None and any(t.strip() in (etag, f"W/{etag}", "*") for t in inm.split(","))
                headers = [(b"etag", etag.encode()), (b"cache-control", svc.cache_control.encode()),
                           (b"vary", b"Accept-Encoding"), *self.cors_headers(scope)]
                m = svc.metrics
                if same:
                    m.hot_304.inc()
                    await send({"type": "http.response.start", "status": 304, "headers": headers})
                    await send({"type": "http.response.body", "body": b""})
                    m.hot_304_s.observe(time.perf_counter() - t0)
                else:
                    m.hot_hit.inc()
                    headers += [(b"content-type", media.encode()), (b"content-length", str(len(data)).encode())]
                    await send({"type": "http.response.start", "status": 200, "headers": headers})
                    await send({"type": "http.response.body", "body": b"" if scope["method"] == "HEAD" else data})
                    m.hot_200_s.observe(time.perf_counter() - t0)
                return
            pool = svc.pool
            if pool is not None and pool.full and scope["method"] == "GET":
                # a full queue refuses a tile that is not in memory before any routing or look-up
                retry = str(svc.settings.retry_after_s).encode()
                await _send_json(send, 503, "too many tiles in the queue; retry",
                                 extra=[(b"retry-after", retry), *self.cors_headers(scope)])
                svc.metrics.latency.labels("GET", "refused (queue full)", "503").observe(time.perf_counter() - t0)
                return

        limit = svc.settings.max_upload_bytes
        if scope["method"] in ("POST", "PUT", "PATCH"):
            cl = next((v for k, v in scope["headers"] if k == b"content-length"), None)
            if cl is not None and cl.isdigit() and int(cl) > limit:
                await _send_json(send, 413, f"the body of {int(cl)} bytes exceeds the {limit} byte limit",
                                 extra=self.cors_headers(scope))
                svc.metrics.latency.labels(scope["method"], "too large", "413").observe(time.perf_counter() - t0)
                return
        seen = {"bytes": 0}

        async def receive_limited() -> dict:
            message = await receive()
            if message["type"] == "http.request":
                seen["bytes"] += len(message.get("body", b""))
                if seen["bytes"] > limit:
                    raise _TooLarge
            return message

        async def send_wrapper(message: dict) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                if message["status"] >= 400 and not any(k == b"cache-control" for k, _ in message["headers"]):
                    message["headers"] = [*message["headers"], (b"cache-control", b"no-store")]
            await send(message)

        try:
            await self.app(scope, receive_limited, send_wrapper)
        except _TooLarge:
            if status["code"] == 500:  # nothing sent yet
                status["code"] = 413
                await _send_json(send, 413, f"the body exceeds the {limit} byte limit", extra=self.cors_headers(scope))
        except Exception:  # noqa: BLE001 - answered here, inside CORS (Starlette's 500 answers outside it)
            log.exception("unexpected error on %s %s", scope["method"], path)
            if status["code"] == 500:
                await _send_json(send, 500, "internal error", extra=self.cors_headers(scope))
        finally:
            route = scope.get("route")
            svc.metrics.latency.labels(scope["method"], getattr(route, "path", "unmatched"),
                                       str(status["code"])).observe(time.perf_counter() - t0)


def _private_if(cache_control: str, private: bool) -> str:
    if not private:
        return cache_control
    parts = [p.strip() for p in cache_control.split(",") if p.strip().lower() != "public"]
    return ", ".join(["private", *[p for p in parts if p.lower() != "private"]])


class Service:
    """Everything the endpoints share."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.store: TileStore | None = None
        self.backend: Any = None
        self.pool: ComputePool | None = None
        self.metrics = Metrics()
        self.write_token = settings.write_token or secrets.token_urlsafe(24)
        self.generated_token = settings.write_token is None
        self.ready = False
        self._places: dict[str, tuple[float, float, np.ndarray]] = {}
        self._place_lock = threading.Lock()
        self.hot = HotTiles()
        self.cache_control = _private_if(settings.cache_control, settings.read_token is not None)
        """Cache-Control of tiles: ``public`` becomes ``private`` when reads need a token (a shared
        cache must not hand a token-protected tile to anyone)."""
        self.missing_cache_control = _private_if(settings.missing_cache_control, settings.read_token is not None)

    def place(self, layer: str) -> tuple[float, float, np.ndarray]:
        """Where a layer's sun is computed: the centre of its bounds (one sun for all its tiles, so
        neighbouring tiles never differ in lighting), with heights near it for the altitude."""
        with self._place_lock:
            if layer not in self._places:
                s = self.store.layer_summary(layer)  # type: ignore[union-attr]
                if not s["tiles"]:
                    raise TileNotFound(f"layer {layer!r} has no tiles")
                w, so, e, n = s["bounds"]
                lon, lat = (w + e) / 2, (so + n) / 2
                t = grid.tile_for(lon, max(min(lat, 85.0), -85.0), s["maxzoom"])
                h = self.store.dem_heights(layer, *t)  # type: ignore[union-attr]
                if h is None:
                    h = np.zeros((4, 4), np.float32)
                self._places[layer] = (lon, lat, h)
            return self._places[layer]

    def may_read(self, token: str | None) -> bool:
        """Whether a token may read: anyone when no read token is set, else the read or the write token."""
        rt = self.settings.read_token
        if rt is None:
            return True
        if token is None:
            return False
        t = token.encode()
        return hmac.compare_digest(t, rt.encode()) | hmac.compare_digest(t, self.write_token.encode())

    def forget_place(self, layer: str) -> None:
        """Recompute a layer's sun place after its tiles change."""
        with self._place_lock:
            self._places.pop(layer, None)


# --- request models --------------------------------------------------------------------------

class SphereIn(BaseModel):
    """A sphere blocker."""

    id: str | None = Field(None, min_length=1, max_length=64, description="identifier (made when absent)")
    kind: Literal["sphere"] = "sphere"
    lon: float = Field(..., ge=-180, le=180, description="longitude of the centre, degrees")
    lat: float = Field(..., ge=-85.05, le=85.05, description="latitude of the centre, degrees")
    height_m: float = Field(..., ge=-12_000, le=60_000, description="height of the centre, metres (DEM datum)")
    radius_m: float = Field(..., gt=0, le=5_000, description="radius, metres")


class MeshIn(BaseModel):
    """A mesh blocker as spheres in its own frame (x east, y north, z up at identity orientation)."""

    id: str | None = Field(None, min_length=1, max_length=64, description="identifier (made when absent)")
    kind: Literal["mesh"] = "mesh"
    lon: float = Field(..., ge=-180, le=180, description="longitude of the mesh origin, degrees")
    lat: float = Field(..., ge=-85.05, le=85.05, description="latitude of the mesh origin, degrees")
    height_m: float = Field(..., ge=-12_000, le=60_000, description="height of the mesh origin, metres")
    orientation: list[float] = Field([1.0, 0.0, 0.0, 0.0], min_length=4, max_length=4,
                                     description="rotation quaternion [w, x, y, z] of the mesh frame")
    scale: float = Field(1.0, gt=0, le=1000, description="uniform scale")
    spheres: list[list[float]] = Field(..., min_length=1, max_length=256,
                                       description="spheres [x, y, z, r] in the mesh frame, metres")


def _kind(v: Any) -> str:
    return v.get("kind", "sphere") if isinstance(v, dict) else getattr(v, "kind", "sphere")


Blocker = Annotated[Annotated[SphereIn, Tag("sphere")] | Annotated[MeshIn, Tag("mesh")], Discriminator(_kind)]
"""A sphere (``kind`` may be left out) or a mesh blocker."""


class BlockersIn(BaseModel):
    """A list of blockers."""

    blockers: list[Blocker] = Field(..., max_length=blockerset.MAX_BLOCKERS)


class BlockerEdit(BaseModel):
    """An edit of one blocker: new fields, a translation, or (meshes) per-sphere updates."""

    model_config = {"extra": "forbid"}
    lon: float | None = Field(None, ge=-180, le=180, description="degrees")
    lat: float | None = Field(None, ge=-85.05, le=85.05, description="degrees")
    height_m: float | None = Field(None, ge=-12_000, le=60_000, description="metres")
    radius_m: float | None = Field(None, gt=0, le=5_000, description="metres (spheres)")
    orientation: list[float] | None = Field(None, min_length=4, max_length=4, description="quaternion [w, x, y, z]")
    scale: float | None = Field(None, gt=0, le=1000, description="uniform scale (meshes)")
    translate_m: list[float] | None = Field(None, min_length=3, max_length=3, description="[east, north, up], metres")
    sphere_updates: list[dict] | None = Field(None, max_length=256,
                                              description="meshes: [{index, centre?: [x, y, z], radius?}]")


class BatchOp(BaseModel):
    """One operation of a batch: upsert a blocker, edit one, or delete one."""

    model_config = {"extra": "forbid"}
    op: Literal["upsert", "patch", "delete"]
    id: str | None = Field(None, min_length=1, max_length=64)
    blocker: Blocker | None = None
    edit: BlockerEdit | None = None


class BatchIn(BaseModel):
    """Many blocker updates in one version (one frame of a simulation)."""

    ops: list[BatchOp] = Field(..., min_length=1, max_length=blockerset.MAX_BLOCKERS)


class PointIn(BaseModel):
    """A shading point on a mesh."""

    lon: float = Field(..., ge=-180, le=180, description="degrees")
    lat: float = Field(..., ge=-85.05, le=85.05, description="degrees")
    height_m: float = Field(..., ge=-12_000, le=60_000, description="metres (DEM datum)")
    normal: list[float] = Field([0.0, 0.0, 1.0], min_length=3, max_length=3, description="[east, north, up]")


class PointsIn(BaseModel):
    """Shading points and options."""

    points: list[PointIn] = Field(..., min_length=1, max_length=65_536)
    blockers: bool = Field(True, description="include the layer's blockers")
    radius_m: float = Field(5_000.0, gt=0, le=20_000, description="terrain search radius, metres")
    directions: int = Field(16, ge=4, le=64, description="horizon directions")


# --- helpers ---------------------------------------------------------------------------------

def _binary_body(*media: str) -> dict:
    """OpenAPI of a raw binary request body (``application/octet-stream`` is accepted as well)."""
    binary = {"schema": {"type": "string", "format": "binary"}}
    return {"requestBody": {"required": True, "content": {"application/octet-stream": binary,
                                                          **{m: binary for m in media}}}}


def _error(status: int, detail: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"detail": detail}, status_code=status, headers=headers)


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refused with 413 past ``limit`` bytes (before reading it all)."""
    cl = request.headers.get("content-length")
    if cl is not None and cl.isdigit() and int(cl) > limit:
        raise HTTPException(413, f"the body of {int(cl)} bytes exceeds the {limit} byte limit")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise HTTPException(413, f"the body exceeds the {limit} byte limit")
        chunks.append(chunk)
    return b"".join(chunks)


def _bearer(request: Request) -> str | None:
    h = request.headers.get("authorization", "")
    return h[7:].strip() if h.lower().startswith("bearer ") else None


def _layer_name(layer: str) -> str:
    try:
        return check_name(layer, "layer")
    except ValueError as exc:
        raise HTTPException(404, str(exc)) from exc


def create_app(settings: Settings | None = None) -> FastAPI:
    """The terrashade FastAPI application."""
    settings = settings or Settings()
    svc = Service(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):  # noqa: ANN202 - FastAPI's lifespan protocol
        from compute import backend as backend_mod

        svc.store = TileStore(settings.store, cache_mb=settings.cache_mb,
                              keep_blocker_versions=settings.keep_blocker_versions)
        svc.backend = backend_mod.select(settings.backend, device=settings.device)
        svc.pool = ComputePool(settings.compute_threads, settings.queue_size, settings.max_wait_s)
        if settings.demo and not svc.store.layers():
            from tiles import demo_dem
            from tiles.ingest import ingest

            log.info("ingesting the demo DEM as layer 'sierra'")
            await asyncio.to_thread(ingest, demo_dem(), svc.store, "sierra", zooms=(10, 12))
        n = await asyncio.to_thread(_fail_orphans, svc.store)
        if n:
            log.warning("%d ingest job(s) left unfinished by a stopped process are marked failed", n)
        svc.ready = True
        import gc

        gc.freeze()  # the start-up objects (modules, kernels, tables) leave the collector's scans
        # the event loop waits for the GIL behind compute threads at most this long (default 5 ms):
        # refusals and warm tiles under load answer in milliseconds, not seconds
        sys.setswitchinterval(0.0005)
        _lower_other_threads()
        yield
        svc.ready = False
        svc.pool.close()
        svc.store.close()

    app = FastAPI(title="terrashade", version=tilejobs.code_version(), lifespan=lifespan,
                  description="Soft terrain shadows from horizons and log-SH visibility, dynamic sphere blockers, "
                              "shaded and SH transfer tiles on WebMercatorQuad. Angles in degrees (azimuths clockwise "
                              "from true north), distances and heights in metres.")
    app.state.service = svc
    # CORS on every answer: the routes' through the CORS middleware, and those the outer hot path makes
    # itself (warm tiles, their 304s, early 503s, 413s, 500s) with the same configuration
    cors = {"allow_origins": settings.cors_origins, "allow_methods": settings.cors_methods,
            "allow_headers": ["Authorization", "Content-Type", "If-None-Match"], "expose_headers": EXPOSED}
    app.add_middleware(CORSMiddleware, **cors)
    app.add_middleware(HotPathMiddleware, service=svc, cors=CORSMiddleware(None, **cors))  # type: ignore[arg-type]

    # errors: JSON with a detail, never a traceback; the first matching class decides the status
    statuses = ((IngestTooLarge, 413, False), (MeshTooCostly, 413, False),
                (CorruptTile, 400, False), (TileOutOfGrid, 404, False), (TileNotFound, 404, False),
                (BadTileData, 422, False), (StoreError, 503, True), (TileError, 422, False), (ValueError, 422, False))

    async def _known(request: Request, exc: Exception) -> JSONResponse:
        status, retry = next((st, r) for cls, st, r in statuses if isinstance(exc, cls))
        return _error(status, str(exc), {"Retry-After": str(settings.retry_after_s)} if retry else None)

    for cls, _, _ in statuses:
        app.add_exception_handler(cls, _known)

    @app.exception_handler(QueueFull)
    async def _full(request: Request, exc: Exception) -> JSONResponse:
        return _error(503, "too many tiles in the queue; retry", {"Retry-After": str(settings.retry_after_s)})

    @app.exception_handler(Exception)
    async def _any(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        return _error(500, f"internal error ({type(exc).__name__})")

    # auth
    async def require_write(request: Request) -> None:
        tok = _bearer(request)
        if tok is None:
            raise HTTPException(401, "this write needs 'Authorization: Bearer <token>'",
                                headers={"WWW-Authenticate": "Bearer"})
        if not hmac.compare_digest(tok.encode(), svc.write_token.encode()):
            raise HTTPException(403, "wrong token")

    async def require_read(request: Request) -> None:
        if settings.read_token is None:
            return
        tok = _bearer(request) or request.query_params.get("access_token")
        if tok is None:
            raise HTTPException(401, "reads need 'Authorization: Bearer <token>' or ?access_token=<token>",
                                headers={"WWW-Authenticate": "Bearer"})
        if not svc.may_read(tok):
            raise HTTPException(403, "wrong token")

    Write = Depends(require_write)
    Read = Depends(require_read)

    def store() -> TileStore:
        if svc.store is None:
            raise HTTPException(503, "starting up", headers={"Retry-After": "1"})
        return svc.store

    # --- operations --------------------------------------------------------------------

    @app.get("/healthz", tags=["operations"], summary="health: versions, OpenCL device, store")
    def healthz() -> dict:
        import pyopencl

        ok = svc.store is not None and svc.store.ping()
        b = svc.backend
        return {"status": "ok" if ok and b is not None else "degraded", "version": tilejobs.code_version(),
                "backend": getattr(b, "name", None), "device": getattr(b, "device", None),
                "pyopencl": pyopencl.VERSION_TEXT, "store": {"path": str(settings.store), "reachable": ok}}

    @app.get("/readyz", tags=["operations"], summary="ready to serve tiles")
    def readyz() -> JSONResponse:
        if not svc.ready:
            return _error(503, "starting up", {"Retry-After": "1"})
        return JSONResponse({"ready": True, "queue": svc.pool.pending if svc.pool else 0})

    @app.get("/metrics", tags=["operations"], summary="Prometheus metrics")
    def metrics() -> Response:
        from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

        svc.metrics.queue.set(svc.pool.pending if svc.pool else 0)
        svc.metrics.dropped.set(svc.pool.dropped if svc.pool else 0)
        return Response(generate_latest(svc.metrics.registry), media_type=CONTENT_TYPE_LATEST)

    @app.get("/tileMatrixSets", tags=["tiles"], summary="tile matrix sets served")
    def tms_list() -> dict:
        return {"tileMatrixSets": [{"id": TMS_ID, "title": "Google Maps Compatible for the World",
                                    "links": [{"rel": "self", "href": f"/tileMatrixSets/{TMS_ID}"}]}]}

    @app.get("/tileMatrixSets/{tms}", tags=["tiles"], summary="a tile matrix set (OGC 2D-TMS JSON)")
    def tms_one(tms: str) -> Response:
        if tms != TMS_ID:
            raise HTTPException(404, f"unknown tile matrix set {tms!r}; this service serves {TMS_ID}")
        return Response(grid.tms().model_dump_json(exclude_none=True), media_type="application/json")

    @app.get("/sh/convention", tags=["tiles"], summary="SH basis, index and frame of transfer tiles")
    def sh_convention() -> dict:
        from tiles.images import SH_BASIS_NOTE, transfer_channel_names

        return {"basis": SH_BASIS_NOTE, "channels": transfer_channel_names(),
                "frame": "x east, y north, z up (ENU of the tile); azimuths clockwise from true north",
                "transfer": "T = V * max(n.w, 0): irradiance = <L, T> with L the SH radiance",
                "units": "relative: a sky by its horizontal irradiance, the sun by its normal irradiance"}

    # --- layers and DEM tiles ------------------------------------------------------------

    def _layer_doc(st: TileStore, name: str) -> dict:
        lay = st.layer(name)
        s = st.layer_summary(name)
        v, _ = st.get_blockers(name)
        return {"name": name, "tile_size": lay.tile_size, "encoding": lay.encoding, **s, "blockers_version": v,
                "tilejson": f"/layers/{name}/tilejson.json"}

    @app.get("/layers", tags=["layers"], summary="DEM layers", dependencies=[Read])
    def layers() -> dict:
        st = store()
        return {"layers": [_layer_doc(st, lay.name) for lay in st.layers()]}

    @app.get("/layers/{layer}", tags=["layers"], summary="a layer: bounds, zooms, versions", dependencies=[Read])
    def layer_info(layer: LayerName) -> dict:
        return _layer_doc(store(), _layer_name(layer))

    @app.put("/layers/{layer}/dem/{z}/{x}/{y}", tags=["layers"], status_code=201, dependencies=[Write],
             summary="upload a DEM tile (201 created, 200 replaced)",
             openapi_extra=_binary_body("image/png", "image/webp", "image/tiff"))
    async def put_dem(request: Request, layer: LayerName, z: int, x: int, y: int,
                      encoding: DemEncoding = Query(..., description="how the body encodes heights (float = "
                                                                       "float32 TIFF)")) -> JSONResponse:
        st = store()
        name = _layer_name(layer)
        grid.check_tile(z, x, y)
        body = await read_body(request, settings.max_upload_bytes)
        enc = "float32" if encoding == "float" else encoding
        heights = codecs.decode(body, enc)  # validate before anything is created

        def write() -> tuple[int, bool, bool, int]:
            st.create_layer(name, tile_size=heights.shape[0], exist_ok=True) if _no_layer(st, name) else None
            old = st.get_dem(name, z, x, y)
            v = st.put_dem(name, z, x, y, body, enc, skip_unchanged=True)
            if v is None:  # the same heights: no new version, nothing goes stale
                return old.version, True, True, 0  # type: ignore[union-attr]
            return v, old is not None, False, len(st.stale_for_dem(name, z, x, y))

        v, existed, same, stale = await asyncio.to_thread(write)
        if not same:
            svc.forget_place(name)
        return JSONResponse({"layer": name, "z": z, "x": x, "y": y, "version": v, "unchanged": same,
                             "stale_results": stale}, status_code=200 if existed else 201)

    @app.get("/layers/{layer}/dem/{z}/{x}/{y}", tags=["layers"], dependencies=[Read],
             summary="a DEM tile, re-encoded (MapLibre raster-dem reads mapbox or terrarium)",
             responses={200: {"content": {"image/png": {}, "image/webp": {}, "image/tiff": {}}}})
    def get_dem(request: Request, layer: LayerName, z: int, x: int, y: int,
                encoding: DemEncoding = Query("mapbox", description="tile encoding"),
                format: Literal["png", "webp"] | None = Query(None, description="container of RGB encodings")
                ) -> Response:
        st = store()
        name = _layer_name(layer)
        t = st.get_dem(name, *grid.check_tile(z, x, y))
        if t is None:
            raise HTTPException(404, f"layer {name!r} has no DEM tile {z}/{x}/{y}",
                                headers={"Cache-Control": svc.missing_cache_control})
        enc = codecs.resolve("float32" if encoding == "float" else encoding, format)
        etag = f'"dem-{st.identity[:12]}-{t.version}-{enc.name}-{enc.container}"'
        headers = {"ETag": etag, "Cache-Control": svc.cache_control}
        if _etag_match(request, etag):
            return Response(status_code=304, headers=headers)
        h = t.heights()
        nodata = bool(np.isnan(h).any())
        data = t.data if enc.name == t.encoding and enc.container in ("tiff", "exr") else \
            codecs.encode(h, enc, allow_nodata=nodata and enc.name != "gray16")
        return Response(data, media_type=enc.media_type, headers=headers)

    @app.post("/layers/{layer}/dem", tags=["layers"], status_code=202, dependencies=[Write],
              summary="upload a GeoTIFF/COG for tiled ingest (a job; poll /jobs/{id})",
              openapi_extra=_binary_body("image/tiff"))
    async def post_dem(request: Request, layer: LayerName,
                       zooms: str | None = Query(None, pattern=r"^\d{1,2}(-\d{1,2})?$",
                                                 description="zoom range, e.g. 8-12 (default: native and 4 coarser)"),
                       tile_size: Literal[256, 512] = Query(256, description="tile size, pixels")) -> JSONResponse:
        from tiles.ingest import parse_zooms

        st = store()
        name = _layer_name(layer)
        zr = parse_zooms(zooms, 0) if zooms else None
        body = await read_body(request, settings.max_upload_bytes)
        if not body:
            raise HTTPException(422, "the body must be a GeoTIFF")
        planned = await asyncio.to_thread(_plan_upload, body, zr, tile_size, settings.max_ingest_tiles)
        job_id = uuid.uuid4().hex[:16]
        job = {"id": job_id, "layer": name, "state": "queued", "progress": 0, "total": planned, "result": None,
               "error": None, **_job_owner()}
        st.put_job(job_id, job)
        threading.Thread(target=_ingest_job, args=(svc, st, job, body, zr, tile_size), daemon=True).start()
        return JSONResponse(job, status_code=202, headers={"Location": f"/jobs/{job_id}"})

    @app.get("/jobs/{job_id}", tags=["layers"], summary="an ingest job: state, progress, result", dependencies=[Read])
    def get_job(job_id: str) -> dict:
        st = store()
        job = st.get_job(job_id) if len(job_id) <= 64 else None
        if job is None:
            raise HTTPException(404, f"no job {job_id!r}")
        if _orphaned(job):
            job = _fail_orphan(st, job)
        return job

    # --- blockers --------------------------------------------------------------------------

    def _blocker_response(name: str, version: int, blockers: list[dict], stale: int, status: int = 200,
                          extra: dict | None = None) -> JSONResponse:
        return JSONResponse({"layer": name, "version": version, "count": len(blockers), "stale_tiles": stale,
                             **(extra or {})}, status_code=status)

    async def _edit(name: str, fn: Any) -> tuple[int, list[dict], int]:
        """Read-modify-write of a layer's blockers (``fn(current) -> (new, blockers touched)``); the
        stale tiles counted from the touched blockers' sky footprints and sun shadows."""
        st = store()
        st.layer(name)
        touched: list = []

        def edit(cur: list[dict]) -> tuple[list[dict], list]:
            new, changed = fn(cur)
            touched.extend(blockerset.flatten(changed))
            return new, tilejobs.blocker_footprints(touched)

        def run() -> tuple[int, list[dict], int]:
            v, new = st.edit_blockers(name, edit)
            if not touched:
                return v, new, 0
            def shadows(az: float, el: float) -> list:  # one box per sun: one stale query each
                b = union_box(tilejobs.shadow_boxes(touched, az, el))
                return [] if b is None else [b]

            stale = st.stale_for_blockers(name, tilejobs.blocker_footprints(touched), shadows)
            return v, new, len(stale)

        return await asyncio.to_thread(run)

    def _dump(b: BaseModel) -> dict:
        return blockerset.check(b.model_dump(exclude_none=True))

    @app.get("/layers/{layer}/blockers", tags=["blockers"], summary="the layer's blockers", dependencies=[Read])
    def get_blockers(layer: LayerName) -> dict:
        name = _layer_name(layer)
        store().layer(name)
        v, bl = store().get_blockers(name)
        return {"layer": name, "version": v, "blockers": bl}

    @app.post("/layers/{layer}/blockers", tags=["blockers"], status_code=201, dependencies=[Write],
              summary="add blockers (JSON), or a mesh upload fitted with sphere_count spheres",
              openapi_extra={"requestBody": {"content": {
                  "application/json": {"schema": BlockersIn.model_json_schema(ref_template="#/components/schemas/"
                                                                                             "{model}")},
                  "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}})
    async def post_blockers(request: Request, layer: LayerName,
                            sphere_count: int = Query(32, ge=1, le=256, description="mesh upload: spheres to fit"),
                            mesh_format: Literal["obj", "ply", "stl", "glb", "gltf"] | None = Query(
                                None, description="mesh upload: file format (the body is the file)"),
                            lon: float | None = Query(None, ge=-180, le=180, description="mesh upload: degrees"),
                            lat: float | None = Query(None, ge=-85.05, le=85.05, description="mesh upload: degrees"),
                            height_m: float | None = Query(None, ge=-12_000, le=60_000,
                                                           description="mesh upload: origin height, metres"),
                            id: str | None = Query(None, min_length=1, max_length=64,
                                                   description="mesh upload: identifier")) -> JSONResponse:
        name = _layer_name(layer)
        body = await read_body(request, settings.max_upload_bytes)
        if mesh_format is not None:
            if lon is None or lat is None or height_m is None:
                raise HTTPException(422, "a mesh upload needs lon, lat and height_m")
            spheres = await _pooled(svc, f"mesh:{uuid.uuid4().hex}", lambda: blockerset.fit_mesh_bytes(
                body, mesh_format, sphere_count, settings.max_mesh_faces), request)
            new_items = [blockerset.check({"id": id, "kind": "mesh", "lon": lon, "lat": lat, "height_m": height_m,
                                           "spheres": spheres})]
        else:
            try:
                doc = BlockersIn.model_validate_json(body)
            except ValidationError as exc:
                raise RequestValidationError(exc.errors(include_url=False, include_context=False)) from None
            new_items = [_dump(b) for b in doc.blockers]

        def fn(cur: list[dict]) -> tuple[list[dict], list]:
            ids = {b["id"] for b in cur}
            dup = [b["id"] for b in new_items if b["id"] in ids]
            if dup or len({b["id"] for b in new_items}) != len(new_items):
                raise blockerset.BlockerError(f"blocker id(s) already exist: {sorted(set(dup))}; use PUT or PATCH")
            if len(cur) + len(new_items) > blockerset.MAX_BLOCKERS:
                raise blockerset.BlockerError(f"a layer holds at most {blockerset.MAX_BLOCKERS} blockers")
            return cur + new_items, new_items

        v, bl, stale = await _edit(name, fn)
        return _blocker_response(name, v, bl, stale, 201, {"ids": [b["id"] for b in new_items]})

    @app.put("/layers/{layer}/blockers", tags=["blockers"], dependencies=[Write], summary="replace every blocker")
    async def put_blockers(layer: LayerName, doc: BlockersIn) -> JSONResponse:
        name = _layer_name(layer)
        items = [_dump(b) for b in doc.blockers]
        if len({b["id"] for b in items}) != len(items):
            raise HTTPException(422, "blocker ids must be unique")

        def fn(cur: list[dict]) -> tuple[list[dict], list]:
            return items, cur + items

        v, bl, stale = await _edit(name, fn)
        return _blocker_response(name, v, bl, stale)

    @app.patch("/layers/{layer}/blockers/{blocker_id}", tags=["blockers"], dependencies=[Write],
               summary="move or change one blocker (fields, translate_m, per-sphere updates)")
    async def patch_blocker(layer: LayerName, blocker_id: str, edit: BlockerEdit) -> JSONResponse:
        name = _layer_name(layer)

        def fn(cur: list[dict]) -> tuple[list[dict], list]:
            return _apply(cur, [BatchOp(op="patch", id=blocker_id, edit=edit)])

        v, bl, stale = await _edit(name, fn)
        return _blocker_response(name, v, bl, stale)

    @app.delete("/layers/{layer}/blockers/{blocker_id}", tags=["blockers"], dependencies=[Write],
                summary="remove one blocker")
    async def delete_blocker(layer: LayerName, blocker_id: str) -> JSONResponse:
        name = _layer_name(layer)

        def fn(cur: list[dict]) -> tuple[list[dict], list]:
            return _apply(cur, [BatchOp(op="delete", id=blocker_id)])

        v, bl, stale = await _edit(name, fn)
        return _blocker_response(name, v, bl, stale)

    @app.post("/layers/{layer}/blockers:batch", tags=["blockers"], dependencies=[Write],
              summary="many blocker updates as one version (a frame)")
    async def batch_blockers(layer: LayerName, doc: BatchIn) -> JSONResponse:
        name = _layer_name(layer)
        v, bl, stale = await _edit(name, lambda cur: _apply(cur, doc.ops))
        return _blocker_response(name, v, bl, stale, extra={"ops": len(doc.ops)})

    # --- tiles -------------------------------------------------------------------------------

    tile_path = "/layers/{layer}/tiles/{tileMatrixSetId}/{z}/{x}/{y}.{fmt}"

    @app.get(tile_path, tags=["tiles"], dependencies=[Read],
             summary="a shaded, transfer, svf or ao tile (ETag; If-None-Match gives 304; HEAD renders nothing)",
             responses={200: {"content": {"image/png": {}, "image/webp": {}, "image/x-exr": {},
                                          "application/x-npy": {}}}, 304: {"description": "not modified"}})
    async def tile(request: Request, layer: LayerName,
                   tileMatrixSetId: Annotated[str, PathParam(description="tile matrix set; WebMercatorQuad")],  # noqa: N803
                   z: Annotated[int, PathParam(ge=0, le=24, description="zoom")],
                   x: Annotated[int, PathParam(ge=0, description="column")],
                   y: Annotated[int, PathParam(ge=0, description="row (XYZ, from the north)")],
                   fmt: Annotated[Literal["png", "webp", "jpg", "exr", "npy", "tif"], PathParam(
                       description="png/webp: shaded, svf, ao; jpg: shaded (lossy, no alpha); exr/npy/tif: "
                                   "transfer, vis (half-float channels)")],
                   q: Annotated[TileQuery, Depends(tile_query)]) -> Response:
        st = store()
        missing = {"Cache-Control": svc.missing_cache_control}  # 404s outside the data are cacheable
        try:
            name = check_name(layer, "layer")
            if tileMatrixSetId != TMS_ID:
                raise TileNotFound(f"unknown tile matrix set {tileMatrixSetId!r}; this service serves {TMS_ID}")
            grid.check_tile(z, x, y)
        except (ValueError, TileError) as exc:
            raise HTTPException(404, str(exc), headers=missing) from None
        if fmt == "jpg" and q.product != "shaded":
            raise HTTPException(422, f"format: jpg is lossy and for shaded pictures only, not {q.product}")
        if fmt not in PRODUCT_FORMATS[q.product]:
            raise HTTPException(422, f"format: {q.product} tiles are {', '.join(PRODUCT_FORMATS[q.product])}, "
                                     f"not {fmt}")
        hot_key = (request.url.path, _public_query(request))
        scene = name if q.blockers else None

        def lookup() -> tuple[int, tilejobs.TileJob, tilejobs.KeyedTile, str, tuple[str, bytes] | None] | None:
            """Store look-ups, in one worker thread: the job, its key and ETag, the cached result."""
            clock = st.clock
            try:
                lay = st.layer(name)
            except TileNotFound as exc:
                raise HTTPException(404, str(exc), headers=missing) from None
            if q.tilesize is not None and q.tilesize != lay.tile_size:
                raise HTTPException(422, f"tilesize: layer {name!r} has {lay.tile_size}-px tiles, not {q.tilesize}")
            if not st.has_dem(name, z, x, y):
                return None
            job = _job(svc, name, q, fmt)
            size, halo_px = tilejobs.halo_radius(st, name, z, y, job)
            work = (size + 2 * halo_px) ** 2 * job.params.directions
            if work > settings.max_tile_work:
                raise HTTPException(422, f"radius_m/directions: a {job.radius_m:g} m halo at zoom {z} with "
                                         f"{job.params.directions} directions is {work} pixel-directions, more than "
                                         f"the {settings.max_tile_work} a tile may shade (TERRASHADE_MAX_TILE_WORK)")
            keyed = tilejobs.keyed(st, name, z, x, y, job, scene)
            etag = f'"{keyed.key[:40]}"'
            return clock, job, keyed, etag, None if _etag_match(request, etag) else st.get_result(keyed.key)

        pool = svc.pool
        pool.reserve()  # type: ignore[union-attr]  # refused before any look-up: overload answers fast
        try:
            found = await asyncio.to_thread(lookup)
        finally:
            pool.release()  # type: ignore[union-attr]
        if found is None:
            raise HTTPException(404, f"layer {name!r} has no DEM tile {z}/{x}/{y}", headers=missing)
        clock, job, keyed, etag, hit = found
        key = keyed.key
        headers = {"ETag": etag, "Cache-Control": svc.cache_control, "Vary": "Accept-Encoding"}
        if _etag_match(request, etag):
            svc.metrics.cache.labels("not_modified").inc()
            return Response(status_code=304, headers=headers)
        if hit is not None:  # (the server sends no body for a HEAD, but its true Content-Length)
            svc.metrics.cache.labels("hit").inc()
            svc.hot.put(hot_key, clock, etag, hit[0], hit[1])
            return Response(hit[1], media_type=hit[0], headers=headers)
        if request.method == "HEAD":  # the headers a GET would have; nothing is rendered for a HEAD
            r = Response(b"", media_type=MEDIA_TYPES[fmt], headers=headers)
            del r.headers["content-length"]  # unknown until rendered
            return r
        svc.metrics.cache.labels("miss").inc()

        def work() -> tilejobs.TileResult:
            t0 = time.perf_counter()
            r = tilejobs.render_tile(st, name, z, x, y, job, svc.backend, scene=scene, key=keyed)
            svc.metrics.compute.labels(q.product).observe(time.perf_counter() - t0)
            return r

        res = await _pooled(svc, key, work, request)
        if not res.meta.get("complete", True):
            headers["X-Terrashade-Halo"] = "incomplete"
        else:
            svc.hot.put(hot_key, clock, etag, res.media_type, res.data)
        return Response(res.data, media_type=res.media_type, headers=headers)

    app.add_api_route(tile_path, tile, methods=["HEAD"], dependencies=[Read], include_in_schema=False)

    @app.get("/layers/{layer}/tilejson.json", tags=["tiles"], summary="TileJSON 3.0 of a layer's tiles",
             dependencies=[Read])
    def tilejson(request: Request, layer: LayerName, fmt: Literal["png", "webp", "exr", "npy"] = Query(
            "png", alias="format", description="tile format in the template")) -> dict:
        st = store()
        name = _layer_name(layer)
        lay = st.layer(name)
        s = st.layer_summary(name)
        if not s["tiles"]:
            raise HTTPException(404, f"layer {name!r} has no tiles")
        qs = "&".join(f"{k}={v}" for k, v in request.query_params.items() if k != "format")
        base = _public_base(request, settings)
        w, so, e, n = s["bounds"]
        return {"tilejson": "3.0.0", "name": name, "scheme": "xyz", "tileSize": lay.tile_size,
                "tiles": [f"{base}/layers/{name}/tiles/{TMS_ID}/{{z}}/{{x}}/{{y}}.{fmt}" + (f"?{qs}" if qs else "")],
                "minzoom": s["minzoom"], "maxzoom": s["maxzoom"], "bounds": [w, so, e, n],
                "center": [(w + e) / 2, (so + n) / 2, s["maxzoom"]], "attribution": "terrashade",
                "dem": {"tiles": [f"{base}/layers/{name}/dem/{{z}}/{{x}}/{{y}}?encoding=mapbox"], "encoding": "mapbox"}}

    @app.post("/layers/{layer}/points", tags=["tiles"], dependencies=[Read],
              summary="SH visibility and ao of shading points on meshes (terrain and blockers)",
              openapi_extra={"requestBody": {"required": True, "content": {"application/json": {
                  "schema": PointsIn.model_json_schema()}}}})
    async def points(request: Request, layer: LayerName) -> dict:
        name = _layer_name(layer)
        st = store()
        body = await read_body(request, min(settings.max_upload_bytes, POINTS_BODY_BYTES))
        try:  # parsed off the event loop: a large body never stalls warm tiles
            doc = await asyncio.to_thread(PointsIn.model_validate_json, body)
        except ValidationError as exc:
            raise RequestValidationError(exc.errors(include_url=False, include_context=False)) from None
        work = len(doc.points) * doc.directions
        if work > settings.max_point_work:
            raise HTTPException(413, f"{len(doc.points)} points x {doc.directions} directions = {work} is more than "
                                     f"the {settings.max_point_work} one request may ask for "
                                     "(TERRASHADE_MAX_POINT_WORK); split the request")
        await asyncio.to_thread(st.layer, name)
        return await _pooled(svc, f"points:{uuid.uuid4().hex}", lambda: _shade_points(svc, st, name, doc), request)

    # --- viewer ------------------------------------------------------------------------------

    import xstatic.pkg.leaflet as xleaflet

    app.mount("/static/leaflet", StaticFiles(directory=xleaflet.BASE_DIR), name="leaflet")

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def viewer() -> HTMLResponse:
        html = (Path(__file__).with_name("viewer.html")).read_text()
        return HTMLResponse(html)

    return app


def app_from_env() -> FastAPI:
    """The app with settings from the environment (the factory of ``terrashade serve`` workers)."""
    return create_app(Settings())


# --- tile query ------------------------------------------------------------------------------

class TileQuery:
    """Query parameters of a tile (units in every description)."""

    def __init__(
        self,
        product: Literal["shaded", "transfer", "svf", "ao", "vis", "logvis"] = Query(
            "shaded", description="shaded: sRGB picture (or linear EXR); transfer: 16 SH channels; svf; ao; vis"),
        datetime: str | None = Query(None, max_length=40, description="ISO-8601 with UTC offset: place the sun "
                                                                      "(SPA at the layer's centre)"),
        sun_azimuth: float | None = Query(None, ge=0, le=360, description="degrees clockwise from true north"),
        sun_elevation: float | None = Query(None, ge=-90, le=90, description="degrees above the horizon"),
        sky: str = Query("cie:12", pattern=r"^(none|uniform|cie:([1-9]|1[0-5]))$",
                         description="none, uniform or the CIE standard general sky cie:1..15"),
        sky_irradiance: float = Query(0.25, ge=0, le=100, description="horizontal irradiance of the sky (relative)"),
        sun_irradiance: float = Query(1.0, ge=0, le=100, description="sun irradiance at normal incidence (relative)"),
        albedo: float = Query(0.5, ge=0, le=1, description="diffuse albedo"),
        exposure: float = Query(0.0, ge=-20, le=20, description="stops, for 8-bit formats"),
        blockers: bool = Query(True, description="include the layer's blockers"),
        tilesize: Literal[256, 512] | None = Query(None, description="pixels; must be the layer's"),
        radius_m: float | None = Query(None, gt=0, le=50_000, description="halo, metres (default from settings)"),
        directions: int | None = Query(None, ge=4, le=64, description="horizon directions (default from settings)"),
    ) -> None:
        self.product = product
        self.datetime = datetime
        self.sun_azimuth = sun_azimuth
        self.sun_elevation = sun_elevation
        self.sky = sky
        self.sky_irradiance = sky_irradiance
        self.sun_irradiance = sun_irradiance
        self.albedo = albedo
        self.exposure = exposure
        self.blockers = blockers
        self.tilesize = tilesize
        self.radius_m = radius_m
        self.directions = directions
        if datetime is not None and (sun_azimuth is not None or sun_elevation is not None):
            raise HTTPException(422, "give either datetime or sun_azimuth/sun_elevation, not both")
        if datetime is not None:
            from compute.sun import parse_datetime

            try:
                parse_datetime(datetime)
            except ValueError as exc:
                raise HTTPException(422, f"datetime: {exc}") from exc


async def tile_query(**kw: Any) -> TileQuery:
    """:class:`TileQuery` as an async dependency: built on the event loop (a sync dependency would
    hop to a worker thread on every tile request, which under load queues the refusals too)."""
    return TileQuery(**kw)


tile_query.__signature__ = inspect.signature(TileQuery).replace(return_annotation=TileQuery)  # type: ignore[attr-defined]


@lru_cache(maxsize=256)
def _lighting(light_key: tuple, place: tuple[float, float, float]) -> tuple[Any, Any]:
    from service import lights
    from service.tilecli import TilePlace

    (az, el, dt, sky, sky_e, sun_e, albedo) = light_key
    opts = lights.LightOptions(sun_azimuth=az, sun_elevation=el, datetime=dt, sun_irradiance=np.full(3, sun_e),
                               sky=sky, sky_irradiance=np.full(3, sky_e))
    lon, lat, alt = place
    lighting = lights.build_lighting(opts, TilePlace(lon, lat, np.full((4, 4), alt, np.float32)))
    material = lights.build_material(str(albedo), None, 32.0, None, "log")
    return lighting, material


def _job(svc: Service, layer: str, q: TileQuery, fmt: str) -> tilejobs.TileJob:
    from compute.terrain import TerrainParams

    s = svc.settings
    params = TerrainParams(directions=q.directions or s.directions,
                           vis_domain="log" if q.product in ("vis", "logvis") else "primal")
    radius = q.radius_m or s.radius_m
    lighting = material = None
    describe: dict = {}
    if q.product in tilejobs.RENDER_PRODUCTS:
        lon, lat, h = svc.place(layer)
        alt = float(np.nanmean(h)) if np.isfinite(h).any() else 0.0
        place = (round(lon, 6), round(lat, 6), round(alt, 1))
        key = (q.sun_azimuth, q.sun_elevation, q.datetime, q.sky, q.sky_irradiance, q.sun_irradiance, q.albedo)
        lighting, material = _lighting(key, place)
        describe = {"light": list(key), "place": list(place)}
    describe["backend"] = f"{getattr(svc.backend, 'name', None)}:{getattr(svc.backend, 'device', None)}"
    return tilejobs.TileJob(q.product, params, lighting, material, radius_m=radius, fmt=fmt, exposure=q.exposure,
                            describe=describe)


MEDIA_TYPES = {"png": "image/png", "webp": "image/webp", "jpg": "image/jpeg", "exr": "image/x-exr",
               "npy": "application/x-npy", "tif": "image/tiff"}


def _public_base(request: Request, settings: Settings) -> str:
    """The base URL of links the service hands out: ``public_url``, else the request's own when its
    Host is allowed (400 otherwise: a forged Host never reaches a TileJSON a cache may keep)."""
    if settings.public_url:
        return settings.public_url.rstrip("/")
    host = request.headers.get("host", "")
    name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
    allowed = set(settings.allowed_hosts)
    if settings.host not in ("0.0.0.0", "::", ""):
        allowed.add(settings.host if ":" not in settings.host else f"[{settings.host}]")
    if "*" not in allowed and name not in allowed:
        raise HTTPException(400, f"Host {host!r} is not among the allowed hosts; set TERRASHADE_PUBLIC_URL (or "
                                 "TERRASHADE_ALLOWED_HOSTS) to the name clients use")
    return str(request.base_url).rstrip("/")


def _strip_token(query: str) -> str:
    """A query string without the access token (the hot cache's key: one entry whatever the token)."""
    if "access_token" not in query:
        return query
    return "&".join(p for p in query.split("&") if not p.startswith("access_token="))


def _public_query(request: Request) -> str:
    return _strip_token(request.url.query)


def _scope_token(scope: dict, query: str) -> str | None:
    """The bearer token of a raw ASGI request, else its ``access_token`` query parameter."""
    from urllib.parse import parse_qs

    for k, v in scope["headers"]:
        if k == b"authorization" and v[:7].lower() == b"bearer ":
            return v[7:].decode("latin-1").strip()
    got = parse_qs(query).get("access_token")
    return got[0] if got else None


async def _pooled(svc: Service, key: str, fn: Any, request: Request) -> Any:
    """``fn()`` in the compute pool, dropped while queued if the client disconnects."""
    try:
        return await svc.pool.run(key, fn, gone=request.is_disconnected)  # type: ignore[union-attr]
    except Abandoned as exc:
        raise HTTPException(503, f"not computed: {exc}; retry",
                            headers={"Retry-After": str(svc.settings.retry_after_s)}) from None


def _etag_match(request: Request, etag: str) -> bool:
    inm = request.headers.get("if-none-match")
    if not inm:
        return False
    tags = [t.strip() for t in inm.split(",")]
    return "*" in tags or etag in tags or f"W/{etag}" in tags


def _no_layer(st: TileStore, name: str) -> bool:
    try:
        st.layer(name)
        return False
    except TileNotFound:
        return True


def _apply(cur: list[dict], ops: list[Any]) -> tuple[list[dict], list]:
    """Apply batch operations to a blocker list; returns the new list and the blockers touched (old and new)."""
    by_id = {b["id"]: b for b in cur}
    order = [b["id"] for b in cur]
    touched: list[dict] = []
    for op in ops:
        if op.op == "upsert":
            if op.blocker is None:
                raise blockerset.BlockerError("upsert needs a blocker")
            b = blockerset.check(op.blocker.model_dump(exclude_none=True))
            if b["id"] in by_id:
                touched.append(by_id[b["id"]])
            else:
                order.append(b["id"])
            by_id[b["id"]] = b
            touched.append(b)
            continue
        if op.id is None or op.id not in by_id:
            raise TileNotFound(f"no blocker {op.id!r}")
        old = by_id[op.id]
        touched.append(old)
        if op.op == "delete":
            del by_id[op.id]
            order.remove(op.id)
        else:
            if op.edit is None:
                raise blockerset.BlockerError("patch needs an edit")
            new = blockerset.patch(old, op.edit.model_dump(exclude_none=True))
            by_id[op.id] = new
            touched.append(new)
    if len(by_id) > blockerset.MAX_BLOCKERS:
        raise blockerset.BlockerError(f"a layer holds at most {blockerset.MAX_BLOCKERS} blockers")
    return [by_id[i] for i in order], touched


JOB_STALE_S = 120.0
"""A queued or running job whose heartbeat is older than this is reported failed (its process died)."""
HEARTBEAT_S = 5.0


def _job_owner() -> dict:
    import os
    import socket

    return {"owner": f"{socket.gethostname()}:{os.getpid()}", "heartbeat": time.time()}


def _orphaned(job: dict, at_start: bool = False) -> bool:
    """Whether a queued or running job has lost its process: a dead pid on this host, or no heartbeat."""
    import os
    import socket

    if job.get("state") not in ("queued", "running"):
        return False
    host, _, pid = str(job.get("owner", "")).rpartition(":")
    if at_start and host == socket.gethostname() and pid.isdigit() and int(pid) != os.getpid():
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            pass
    return time.time() - float(job.get("heartbeat", 0.0)) > JOB_STALE_S


def _fail_orphan(st: TileStore, job: dict) -> dict:
    job = {**job, "state": "failed", "error": "interrupted: the process running it stopped (a restart?); "
                                               "upload again"}
    st.put_job(job["id"], job)
    return job


def _fail_orphans(st: TileStore) -> int:
    """Mark failed every queued or running job whose process is gone; returns how many."""
    n = 0
    for job in st.jobs(states=("queued", "running")):
        if _orphaned(job, at_start=True):
            _fail_orphan(st, job)
            n += 1
    return n


def _plan_upload(body: bytes, zooms: tuple[int, int] | None, tile_size: int, max_tiles: int) -> int:
    """Check an upload before its job starts: a GeoTIFF (GTiff driver only) within the tile budget."""
    from tiles.ingest import native_zoom, open_upload, parse_zooms, plan_tiles

    with open_upload(body) as ds:
        zr = zooms if zooms is not None else parse_zooms(None, native_zoom(ds, tile_size))
        n = plan_tiles(ds, zr)
    eq = n * (tile_size // 256) ** 2
    if eq > max_tiles:
        raise IngestTooLarge(f"zooms {zr[0]}-{zr[1]} of this raster would make up to {n} tiles ({eq} of 256 px), "
                             f"more than the limit of {max_tiles} (TERRASHADE_MAX_INGEST_TILES); ingest fewer or "
                             "coarser zooms")
    return n


def _ingest_job(svc: Service, st: TileStore, job: dict, body: bytes, zooms: tuple[int, int] | None,
                tile_size: int) -> None:
    from tiles.ingest import ingest, open_upload

    job["state"] = "running"
    st.put_job(job["id"], job)
    last = [time.monotonic()]
    lock = threading.Lock()
    done = threading.Event()

    def beat() -> None:
        while not done.wait(HEARTBEAT_S):
            with lock:
                job["heartbeat"] = time.time()
                st.put_job(job["id"], job)

    threading.Thread(target=beat, daemon=True).start()
    try:
        def progress(n: int) -> None:
            job["progress"] += n
            if time.monotonic() - last[0] > 0.5:
                last[0] = time.monotonic()
                with lock:
                    job["heartbeat"] = time.time()
                    st.put_job(job["id"], job)

        with open_upload(body) as ds:
            rep = ingest(ds, st, job["layer"], zooms=zooms, tile_size=tile_size, progress=progress,
                         max_tiles=svc.settings.max_ingest_tiles, name="the upload")
        job["total"] = job["progress"]
        job["result"] = {"minzoom": rep.minzoom, "maxzoom": rep.maxzoom, "tiles": rep.tiles, "written": rep.written,
                         "unchanged": rep.unchanged, "bounds": list(rep.bounds)}
        job["state"] = "done"
        svc.forget_place(job["layer"])
    except (TileError, ValueError, OSError) as exc:
        job["state"] = "failed"
        job["error"] = str(exc)
    except Exception as exc:  # noqa: BLE001 - a job reports, never crashes the server
        log.exception("ingest job %s failed", job["id"])
        job["state"] = "failed"
        job["error"] = f"internal error ({type(exc).__name__})"
    finally:
        done.set()
        with lock:
            job["heartbeat"] = time.time()
            st.put_job(job["id"], job)


MAX_POINT_TILES = 16
POINTS_BODY_BYTES = 8 << 20
"""Largest body of a points request (65 536 points fit in about 5 MiB of JSON)."""
BELOW_TERRAIN_M = 1.0
"""A shading point deeper than this under the terrain surface gets a warning."""


def below_terrain(heights: np.ndarray, g: Any, pts: np.ndarray) -> np.ndarray:
    """How far each point lies under the terrain, metres (≤ 0 above; 0 off the raster)."""
    from compute.points import below_terrain as below

    return np.nan_to_num(below(heights, g, pts), nan=0.0)


def _shade_points(svc: Service, st: TileStore, name: str, doc: PointsIn) -> dict:
    from tiles import halo

    lay = st.layer(name)
    s = st.layer_summary(name)
    if not s["tiles"]:
        raise TileNotFound(f"layer {name!r} has no tiles")
    z = s["maxzoom"]
    lon = np.array([p.lon for p in doc.points])
    lat = np.array([p.lat for p in doc.points])
    ts = [grid.tile_for(a, b, z) for a, b in zip(lon, lat, strict=True)]
    xs, ys = [t[1] for t in ts], [t[2] for t in ts]
    nx, ny = max(xs) - min(xs) + 1, max(ys) - min(ys) + 1
    if nx * ny > MAX_POINT_TILES:
        raise ValueError(f"points: they spread over {nx} x {ny} zoom-{z} tiles; at most {MAX_POINT_TILES} per request")
    r = halo.halo_pixels(doc.radius_m, z, min(ys), lay.tile_size)
    w = halo.assemble(st.fetcher(name), z, min(xs), min(ys), size=lay.tile_size, radius_px=r, nx=nx, ny=ny)
    g = tilejobs.frame_grid(w.frame)
    pts = w.frame.to_local(lon, lat, np.array([p.height_m for p in doc.points]))
    nrm = np.array([p.normal for p in doc.points], dtype=np.float64)
    version = 0
    spheres = None
    if doc.blockers:
        version, bl = st.get_blockers(name)
        flat = blockerset.flatten(bl)
        spheres = tilejobs.spheres_in_frame(w.frame, flat) if flat else None
    vis, ao = svc.backend.points(w.heights, g, pts, nrm, spheres, directions=doc.directions, radius_m=doc.radius_m)
    below = below_terrain(w.heights, g, pts)
    warnings = []
    if np.any(below > BELOW_TERRAIN_M):
        n = int(np.sum(below > BELOW_TERRAIN_M))
        warnings.append(f"{n} point(s) lie more than {BELOW_TERRAIN_M:g} m under the terrain (up to "
                        f"{float(np.nanmax(below)):.1f} m): their vis and ao are those of a buried point")
    return {"layer": name, "zoom": z, "blockers_version": version, "warnings": warnings,
            "conventions": "vis: order-4 real SH (16, index l(l+1)+m, no Condon-Shortley phase, x east, y north, "
                           "z up); ao: cosine-weighted visible fraction about the normal",
            "points": [{"vis": [round(float(v), 7) for v in a], "ao": round(float(b), 7),
                        **({"below_terrain_m": round(float(d), 2)} if d > BELOW_TERRAIN_M else {})}
                       for a, b, d in zip(vis, ao, below, strict=True)],
            "halo": {"complete": w.meta["complete"], "missing": w.meta["missing"]}}

