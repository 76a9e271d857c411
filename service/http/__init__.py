"""The HTTP room (FastAPI): DEM tiles in, blockers REST API, shaded and SH transfer tiles out.

URL shapes follow TiTiler (``/layers/{layer}/tiles/{tileMatrixSetId}/{z}/{x}/{y}.{format}``,
``tilejson.json``, ``/tileMatrixSets``); see README.md for the whole surface. The app composes the
job layer (:mod:`service.jobs`): routes resolve their dependencies (:mod:`service.http.state`),
make one call into it off the event loop (store look-ups in a worker thread, compute in the
bounded pool of :mod:`service.http.pool`, single flight per tile, 503 with ``Retry-After`` when
full) and answer. Failures map through the one table of :mod:`service.errors`.

A new endpoint goes into the router of its resource (:mod:`service.http.routers`).
"""

from __future__ import annotations

import asyncio
import gc
import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import xstatic.pkg.leaflet as xleaflet
from fastapi import APIRouter, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.staticfiles import StaticFiles

from terrashade.compute.runtime import backend as backend_mod
from terrashade.service import memory
from terrashade.service.http import errors
from terrashade.service.http.middleware import HotPathMiddleware
from terrashade.service.http.pool import ComputePool, lower_other_threads
from terrashade.service.http.routers import blockers, layers, light, operations, points, tiles, views, webmap
from terrashade.service.http.state import Service
from terrashade.service.jobs import code_version, ingest
from terrashade.service.settings import Settings
from terrashade.tiles.store import TileStore

log = logging.getLogger("terrashade")
CLIENT_DIR = Path(__file__).resolve().parents[1] / "static"
"""The browser client (relight.js) and the example pages, served under /static/terrashade."""

EXPOSED = ["ETag", "Retry-After", "X-Terrashade-Halo", "X-Terrashade-Max-Error-M", "Content-Length"]
"""Response headers a cross-origin page may read."""
DESCRIPTION = ("Soft terrain shadows from horizons and log-SH visibility, dynamic sphere blockers, shaded and SH "
               "transfer tiles on WebMercatorQuad. Angles in degrees (azimuths clockwise from true north), distances "
               "and heights in metres.")


def _lifespan(svc: Service):  # noqa: ANN202 - FastAPI's lifespan protocol
    settings = svc.settings

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        memory.tune()  # large blocks mapped on their own: freed memory goes back to the system
        store = TileStore(settings.store, cache_mb=settings.cache_mb,
                          keep_blocker_versions=settings.keep_blocker_versions,
                          keep_dem_versions=settings.keep_dem_versions)
        svc.backend = backend_mod.select(settings.backend, device=settings.device,
                                         allow_fallback=settings.allow_numpy_fallback)
        svc.pool = ComputePool(settings.compute_threads, settings.queue_size, settings.max_wait_s,
                               lanes={"view": settings.view_threads or max(1, settings.compute_threads // 2)})
        if settings.demo and not store.layers():
            from terrashade.tiles import demo_dem
            from terrashade.tiles.ingest import ingest as ingest_raster

            log.info("ingesting the demo DEM as layer 'sierra'")
            await asyncio.to_thread(ingest_raster, demo_dem(), store, "sierra", zooms=(10, 12))
            await asyncio.to_thread(memory.give_back)
        n = await asyncio.to_thread(ingest.fail_orphans, store)
        if n:
            log.warning("%d ingest job(s) left unfinished by a stopped process are marked failed", n)
        svc.store = store  # last: until now every route answers 503 "starting up"
        svc.ready = True
        gc.freeze()  # the start-up objects (modules, kernels, tables) leave the collector's scans
        # the event loop waits for the GIL behind compute threads at most this long (default 5 ms):
        # refusals and warm tiles under load answer in milliseconds, not seconds
        sys.setswitchinterval(0.0005)
        lower_other_threads()
        yield
        svc.ready = False
        svc.pool.close()
        store.close()

    return lifespan


async def _no_app(scope: Any, receive: Any, send: Any) -> None:
    """The app behind the CORS configuration the hot path reads (never called)."""


def _head_for_every_get(router: APIRouter) -> None:
    """Every GET route of a router answers HEAD with GET's headers (the routes whose GET builds something
    costly, tiles, views and Cesium terrain, have their own HEAD that builds nothing; the server sends no
    body). Idempotent: the routers are the modules' own, shared by every app."""
    from fastapi.routing import APIRoute

    routes = [r for r in router.routes if isinstance(r, APIRoute)]
    has_head = {r.path for r in routes if "HEAD" in (r.methods or ())}
    for r in routes:
        if "GET" in (r.methods or ()) and r.path not in has_head:
            router.add_api_route(r.path, r.endpoint, methods=["HEAD"], dependencies=r.dependencies,
                                 response_class=r.response_class, include_in_schema=False)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The terrashade FastAPI application."""
    settings = settings or Settings()
    svc = Service(settings)
    app = FastAPI(title="terrashade", version=code_version(), lifespan=_lifespan(svc), description=DESCRIPTION)
    app.state.service = svc
    # CORS on every answer: the routes' through the CORS middleware, and those the outer hot path makes
    # itself (warm tiles, their 304s, early 503s, 413s, 500s) with the same configuration
    cors: dict[str, Any] = {"allow_origins": settings.cors_origins, "allow_methods": settings.cors_methods,
                            "allow_headers": ["Authorization", "Content-Type", "If-None-Match"],
                            "expose_headers": EXPOSED}
    app.add_middleware(CORSMiddleware, **cors)
    app.add_middleware(HotPathMiddleware, service=svc, cors=CORSMiddleware(_no_app, **cors))
    errors.install(app, svc)
    for r in (operations, layers, blockers, tiles, points, views, webmap, light):
        _head_for_every_get(r.router)
        app.include_router(r.router)
    app.mount("/static/leaflet", StaticFiles(directory=xleaflet.BASE_DIR), name="leaflet")
    app.mount("/static/terrashade", StaticFiles(directory=CLIENT_DIR), name="client")
    plain = app.openapi

    def openapi() -> dict[str, Any]:
        """The generated document with the models of bodies read by hand (validated off the event loop)
        hoisted into its components, where their ``$ref``s point."""
        if app.openapi_schema is None:
            doc = plain()
            comps = doc.setdefault("components", {}).setdefault("schemas", {})
            for item in doc.get("paths", {}).values():
                for op in item.values():
                    body = op.get("requestBody", {}) if isinstance(op, dict) else {}
                    for media in body.get("content", {}).values():
                        schema = media.get("schema", {})
                        for name, d in schema.pop("$defs", {}).items():
                            comps.setdefault(name, d)
                        title = schema.get("title")
                        if title and "properties" in schema:  # the body model itself: a component too
                            comps.setdefault(title, dict(schema))
                            media["schema"] = {"$ref": f"#/components/schemas/{title}"}
            app.openapi_schema = doc
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


def app_from_env() -> FastAPI:
    """The app with settings from the environment (the factory of ``terrashade serve`` workers)."""
    return create_app(Settings())
