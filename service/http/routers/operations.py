"""Operations and conventions: health, readiness, metrics, tile matrix sets, the SH convention,
and the bundled viewer."""

from __future__ import annotations

import asyncio
from importlib import metadata
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import HTMLResponse, JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from terrashade.service import facts
from terrashade.service.errors import StartingUp
from terrashade.service.http.state import Svc
from terrashade.service.jobs import code_version
from terrashade.tiles import grid
from terrashade.tiles.errors import StoreBusy, TileNotFound
from terrashade.tiles.images import SH_BASIS_NOTE, transfer_channel_names

router = APIRouter()
VIEWER = Path(__file__).resolve().parents[2] / "viewer.html"


@router.get("/healthz", tags=["operations"], summary="health: versions, OpenCL device, store")
def healthz(svc: Svc) -> dict:
    """Versions, backend and device, and whether the store answers (public, for probes: nothing about
    where the store lives)."""
    ok = svc.store is not None and svc.store.ping()
    b = svc.backend
    return {"status": "ok" if ok and b is not None else "degraded", "version": code_version(),
            "backend": getattr(b, "name", None), "device": getattr(b, "device", None),
            "pyopencl": metadata.version("pyopencl"), "store": {"reachable": ok}}  # no path: it is public


@router.get("/readyz", tags=["operations"], summary="ready to serve tiles")
async def readyz(svc: Svc) -> JSONResponse:
    """200 once started and while the store answers (a database that is down: 503, retry), with the queue
    depth."""
    if not svc.ready:
        raise StartingUp("starting up")
    if svc.store is None or not await asyncio.to_thread(svc.store.ping):
        raise StoreBusy("the tile store does not answer")
    return JSONResponse({"ready": True, "queue": svc.pool.pending if svc.pool else 0})


@router.get("/metrics", tags=["operations"], summary="Prometheus metrics")
async def metrics(svc: Svc) -> Response:
    """The app's Prometheus metrics."""
    svc.metrics.queue.set(svc.pool.pending if svc.pool else 0)
    svc.metrics.dropped.set(svc.pool.dropped if svc.pool else 0)
    return Response(generate_latest(svc.metrics.registry), media_type=CONTENT_TYPE_LATEST)


@router.get("/tileMatrixSets", tags=["tiles"], summary="tile matrix sets served")
async def tms_list() -> dict:
    """The one tile matrix set served."""
    return {"tileMatrixSets": [{"id": facts.TMS_ID, "title": "Google Maps Compatible for the World",
                                "links": [{"rel": "self", "href": f"/tileMatrixSets/{facts.TMS_ID}"}]}]}


@router.get("/tileMatrixSets/{tms}", tags=["tiles"], summary="a tile matrix set (OGC 2D-TMS JSON)")
async def tms_one(tms: str) -> Response:
    """The OGC 2D-TMS document of WebMercatorQuad."""
    if tms != facts.TMS_ID:
        raise TileNotFound(f"unknown tile matrix set {tms!r}; this service serves {facts.TMS_ID}")
    return Response(grid.tms().model_dump_json(exclude_none=True), media_type="application/json")


@router.get("/sh/convention", tags=["tiles"], summary="SH basis, index and frame of transfer tiles")
async def sh_convention() -> dict:
    """How to read transfer and vis tiles."""
    return {"basis": SH_BASIS_NOTE, "channels": transfer_channel_names(),
            "frame": "x east, y north, z up (ENU of the tile); azimuths clockwise from true north",
            "transfer": "T = V * max(n.w, 0): irradiance = <L, T> with L the SH radiance",
            "units": "relative: a sky by its horizontal irradiance, the sun by its normal irradiance"}


@router.get("/", response_class=HTMLResponse, include_in_schema=False)
def viewer() -> HTMLResponse:
    """The bundled viewer."""
    return HTMLResponse(VIEWER.read_text())
