"""DEM layers: listing, DEM tiles in and out, GeoTIFF ingest jobs."""

from __future__ import annotations

import asyncio
from typing import Literal, get_args

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response

from terrashade.service import facts
from terrashade.service.errors import in_words_of
from terrashade.service.http.body import read_body
from terrashade.service.http.caching import etag_matches
from terrashade.service.http.models import binary_body
from terrashade.service.http.state import Layer, Read, Store, Svc, Write
from terrashade.service.jobs import ingest, layers
from terrashade.tiles.errors import BadParameter, TileNotFound
from terrashade.tiles.ingest import parse_zooms

router = APIRouter(tags=["layers"])
DemEncoding = Literal["mapbox", "terrarium", "float", "float32", "gray16", "exr"]
assert set(get_args(DemEncoding)) == set(facts.DEM_ENCODINGS)


@router.get("/layers", summary="DEM layers", dependencies=[Read], name="layers")  # (the operationId of before)
async def list_layers(st: Store) -> dict:
    """Every layer with its summary."""
    return await asyncio.to_thread(layers.describe_all, st)


@router.get("/layers/{layer}", summary="a layer: bounds, zooms, versions", dependencies=[Read])
async def layer_info(st: Store, layer: Layer) -> dict:
    """One layer's summary."""
    return await asyncio.to_thread(layers.describe, st, layer)


@router.put("/layers/{layer}/dem/{z}/{x}/{y}", status_code=201, dependencies=[Write],
            summary="upload a DEM tile (201 created, 200 replaced)",
            openapi_extra=binary_body("image/png", "image/webp", "image/tiff"))
async def put_dem(request: Request, svc: Svc, st: Store, layer: Layer, z: int, x: int, y: int,
                  encoding: DemEncoding = Query(..., description="how the body encodes heights (float = float32 "
                                                                   "TIFF)")) -> JSONResponse:
    """Store one DEM tile; the results it changes go stale."""
    body = await read_body(request)
    doc, created = await asyncio.to_thread(layers.put_dem, st, layer, z, x, y, body, encoding)
    return JSONResponse(doc, status_code=201 if created else 200)


@router.get("/layers/{layer}/dem/{z}/{x}/{y}", dependencies=[Read],
            summary="a DEM tile, re-encoded (MapLibre raster-dem reads mapbox or terrarium)",
            responses={200: {"content": {"image/png": {}, "image/webp": {}, "image/tiff": {}}}})
async def get_dem(request: Request, svc: Svc, st: Store, layer: Layer, z: int, x: int, y: int,
                  encoding: DemEncoding = Query("mapbox", description="tile encoding"),
                  format: Literal["png", "webp"] | None = Query(None, description="container of RGB encodings")
                  ) -> Response:
    """A DEM tile with its ETag (304 when it matches)."""
    t = await asyncio.to_thread(layers.dem_tile, st, layer, z, x, y, encoding, format)
    headers = {"ETag": t.etag, "Cache-Control": svc.cache_control}
    if etag_matches(request.headers.get("if-none-match"), t.etag):
        return Response(status_code=304, headers=headers)
    return Response(await asyncio.to_thread(t.data), media_type=t.media_type, headers=headers)


@router.post("/layers/{layer}/dem", status_code=202, dependencies=[Write],
             summary="upload a GeoTIFF/COG for tiled ingest (a job; poll /jobs/{id})",
             openapi_extra=binary_body("image/tiff"))
async def post_dem(request: Request, svc: Svc, st: Store, layer: Layer,
                   zooms: str | None = Query(None, pattern=r"^\d{1,2}(-\d{1,2})?$",
                                             description="zoom range, e.g. 8-12 (default: native and 4 coarser)"),
                   tile_size: Literal[256, 512] = Query(256, description="tile size, pixels")) -> JSONResponse:
    """Check and plan the upload (413 past the tile budget), then ingest it in a job."""
    zr = parse_zooms(zooms, 0) if zooms else None
    body = await read_body(request)
    if not body:
        raise BadParameter("the body must be a GeoTIFF")
    job = await asyncio.to_thread(ingest.start, st, layer, body, zr, tile_size, svc.settings.max_ingest_tiles)
    return JSONResponse(job, status_code=202, headers={"Location": f"/jobs/{job['id']}"})


@router.get("/jobs/{job_id}", summary="an ingest job: state, progress, result", dependencies=[Read])
async def get_job(st: Store, job_id: str) -> dict:
    """A job as it stands."""
    job = await asyncio.to_thread(ingest.status, st, job_id)
    if job is None:
        raise TileNotFound(f"no job {job_id!r}")
    return {**job, "error": in_words_of(job["error"], "http")} if job.get("error") else job
