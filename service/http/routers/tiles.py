"""Shaded, transfer, svf, ao and vis tiles (ETag, 304, single flight), and TileJSON."""

from __future__ import annotations

import asyncio
import time
from typing import TYPE_CHECKING, Annotated, Literal

from fastapi import APIRouter, Depends, Path as PathParam, Query, Request
from fastapi.responses import Response

from terrashade.compute.errors import InvalidParameter
from terrashade.service import facts
from terrashade.service.errors import OutsideData, UsageError
from terrashade.service.http.caching import etag_matches, strip_token
from terrashade.service.http.models import TileFormat, TileQuery, tile_query
from terrashade.service.http.state import Layer, Read, Service, Store, Svc, TileLayer, pooled
from terrashade.service.jobs import tile_requests, tiles as jobs, webmap
from terrashade.tiles import grid
from terrashade.tiles.errors import TileOutOfGrid
from terrashade.tiles.store import TileStore

router = APIRouter(tags=["tiles"])
if TYPE_CHECKING:
    TileJSONFormat = str
else:  # the formats facts.TILEJSON_FORMATS names, whatever they become
    TileJSONFormat = Literal[facts.TILEJSON_FORMATS]
TILE_PATH = "/layers/{layer}/tiles/{tileMatrixSetId}/{z}/{x}/{y}.{fmt}"


def _checked(q: TileQuery, tms: str, z: int, x: int, y: int, fmt: str) -> None:
    if tms != facts.TMS_ID:
        raise OutsideData(f"unknown tile matrix set {tms!r}; this service serves {facts.TMS_ID}")
    try:
        grid.check_tile(z, x, y)
    except TileOutOfGrid as exc:
        raise OutsideData(str(exc)) from None
    if fmt == "jpg" and "jpg" not in facts.tile_product(q.product).formats:
        raise InvalidParameter(f"format: jpg is lossy and for shaded pictures only, not {q.product}")
    webmap.check_format(q.product, fmt)


def directions_of(svc: Service, q: TileQuery) -> int:
    """A request's directions: its own, else the horizon tiles' or the settings' (the sky's)."""
    return q.directions or jobs.default_directions(q.product, svc.settings.directions)


def _ask(svc: Service, q: TileQuery, fmt: str) -> tile_requests.TileAsk:
    """The request in domain words."""
    return tile_requests.TileAsk(q.product, fmt, light=q.light, directions=directions_of(svc, q),
                                 radius_m=q.radius_m or svc.settings.radius_m, exposure=q.exposure,
                                 blockers=q.blockers, tilesize=q.tilesize)


class _Held:
    """The ETags an ``If-None-Match`` header holds (weak tags and ``*`` included), as a container."""

    def __init__(self, if_none_match: str | None) -> None:
        self.header = if_none_match

    def __contains__(self, etag: object) -> bool:
        return isinstance(etag, str) and etag_matches(self.header, etag)


async def _look_up(request: Request, svc: Service, st: TileStore, layer: str, z: int, x: int, y: int,
                   q: TileQuery, fmt: str) -> tile_requests.Found:
    pool = svc.pool
    assert pool is not None
    pool.reserve()  # refused before any look-up: overload answers fast
    try:
        found = await asyncio.to_thread(
            tile_requests.look_up, st, layer, z, x, y, _ask(svc, q, fmt), backend_id=svc.backend_id,
            max_work=svc.settings.max_tile_work, held=_Held(request.headers.get("if-none-match")))
    finally:
        pool.release()
    if found is None:
        raise OutsideData(f"layer {layer!r} has no DEM tile {z}/{x}/{y}")
    return found


@router.get(TILE_PATH, dependencies=[Read],
            summary="a shaded, transfer, svf or ao tile (ETag; If-None-Match gives 304; HEAD renders nothing)",
            responses={200: {"content": {"image/png": {}, "image/webp": {}, "image/x-exr": {},
                                         "application/x-npy": {}}}, 304: {"description": "not modified"}})
async def tile(request: Request, svc: Svc, st: Store, layer: TileLayer,
               tileMatrixSetId: Annotated[str, PathParam(description="tile matrix set; WebMercatorQuad")],  # noqa: N803
               z: Annotated[int, PathParam(ge=0, le=facts.MAX_ZOOM, description="zoom")],
               x: Annotated[int, PathParam(ge=0, description="column")],
               y: Annotated[int, PathParam(ge=0, description="row (XYZ, from the north)")],
               fmt: Annotated[TileFormat, PathParam(
                   description="png/webp: shaded, svf, ao; jpg: shaded (lossy, no alpha); exr/npy/tif: "
                               "transfer, vis (half-float channels)")],
               q: Annotated[TileQuery, Depends(tile_query)]) -> Response:
    """A tile: 304 when the client's copy is fresh, the cached result, or shaded in the pool."""
    _checked(q, tileMatrixSetId, z, x, y, fmt)
    hot_key = (request.url.path, strip_token(request.url.query))
    found = await _look_up(request, svc, st, layer, z, x, y, q, fmt)
    headers = {"ETag": found.etag, "Cache-Control": svc.cache_control, "Vary": "Accept-Encoding"}
    if etag_matches(request.headers.get("if-none-match"), found.etag):
        svc.metrics.cache.labels("not_modified").inc()
        return Response(status_code=304, headers=headers)
    if found.hit is not None:  # (the server sends no body for a HEAD, but its true Content-Length)
        svc.metrics.cache.labels("hit").inc()
        svc.hot.put(hot_key, found.clock, found.etag, *found.hit)
        return Response(found.hit[1], media_type=found.hit[0], headers=headers)
    if request.method == "HEAD":  # the headers a GET would have; nothing is rendered for a HEAD
        r = Response(b"", media_type=facts.MEDIA_TYPES[fmt], headers=headers)
        del r.headers["content-length"]  # unknown until rendered
        return r
    svc.metrics.cache.labels("miss").inc()

    def work() -> jobs.TileResult:
        assert svc.backend is not None
        t0 = time.perf_counter()
        r = jobs.shade_tile(found.task, svc.backend)  # (looked up once, in look_up)
        svc.metrics.compute.labels(q.product).observe(time.perf_counter() - t0)
        return r

    res = await pooled(svc, found.task.key, work, request)
    if not res.meta.get("complete", True):
        headers["X-Terrashade-Halo"] = "incomplete"
    else:
        svc.hot.put(hot_key, found.clock, found.etag, res.media_type, res.data)
    return Response(res.data, media_type=res.media_type, headers=headers)


router.add_api_route(TILE_PATH, tile, methods=["HEAD"], dependencies=[Read], include_in_schema=False)


def document_cache(request: Request, response: Response, svc: Service) -> None:
    """Cache-Control of the JSON documents (TileJSON, style): one that carries an ``access_token`` in its
    links is ``private, no-store`` (no cache may keep a token); behind a read token ``private, no-cache``."""
    if "access_token" in request.query_params:
        response.headers["Cache-Control"] = "private, no-store"
    elif svc.settings.read_token is not None:
        response.headers["Cache-Control"] = "private, no-cache"


def public_base(request: Request, svc: Service) -> str:
    """The base URL of links the service hands out: ``public_url``, else the request's own when its
    Host is allowed (400 otherwise: a forged Host never reaches a TileJSON a cache may keep)."""
    settings = svc.settings
    if settings.public_url:
        return settings.public_url.rstrip("/")
    host = request.headers.get("host", "")
    name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
    allowed = set(settings.allowed_hosts)
    if settings.host not in ("0.0.0.0", "::", ""):
        allowed.add(settings.host if ":" not in settings.host else f"[{settings.host}]")
    if "*" not in allowed and name not in allowed:
        raise UsageError(f"Host {host!r} is not among the allowed hosts; set TERRASHADE_PUBLIC_URL (or "
                         "TERRASHADE_ALLOWED_HOSTS) to the name clients use")
    return str(request.base_url).rstrip("/")


@router.get("/layers/{layer}/tilejson.json", summary="TileJSON 3.0 of a layer's tiles of one product",
            dependencies=[Read])
async def tilejson(request: Request, response: Response, svc: Svc, st: Store, layer: Layer,
                   q: Annotated[TileQuery, Depends(tile_query)],
                   fmt: TileJSONFormat | None = Query(None, alias="format",
                                                      description="tile format in the template (default: the "
                                                                  "product's first)")) -> dict:
    """TileJSON whose tile URLs carry this request's query (but ``format``), encoded again; the
    product and format must go together (422 otherwise, as the tiles would)."""
    document_cache(request, response, svc)
    base = public_base(request, svc)
    fmt = webmap.check_format(q.product, fmt)
    pairs = [(k, v) for k, v in request.query_params.multi_items() if k not in ("format", "directions")]
    directions = directions_of(svc, q)
    if facts.tile_product(q.product).directions is not None or q.directions is not None:  # the layout depends on it
        pairs.append(("directions", str(directions)))
    return await asyncio.to_thread(webmap.tilejson, st, layer, base, q.product, fmt, pairs, directions)
