"""Web maps: a layer's DEM as a standard TileJSON (MapLibre ``raster-dem``) and a ready MapLibre style.

The product TileJSON (``/layers/{layer}/tilejson.json``) is the tiles router's; these link to it.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Any, Literal, get_args

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import Response

from terrashade.compute.errors import InvalidParameter
from terrashade.service import facts
from terrashade.service.http.caching import etag_matches
from terrashade.service.http.models import TileQuery, tile_query
from terrashade.service.http.routers.tiles import document_cache, public_base
from terrashade.service.http.state import Layer, Read, Store, Svc, pooled
from terrashade.service.jobs import cesium, webmap, wmts

router = APIRouter(tags=["web maps"])
MapDemEncoding = Literal["mapbox", "terrarium"]
assert get_args(MapDemEncoding) == facts.MAP_DEM_ENCODINGS


@router.get("/layers/{layer}/dem/tilejson.json", dependencies=[Read],
            summary="TileJSON 3.0 of a layer's DEM tiles (a MapLibre raster-dem source's url)")
async def dem_tilejson(request: Request, response: Response, svc: Svc, st: Store, layer: Layer,
                       encoding: MapDemEncoding = Query("mapbox", description="DEM tile encoding, as MapLibre "
                                                                              "spells it")) -> dict:
    """TileJSON of the DEM tiles in ``encoding`` (``tiles``, ``encoding``, ``tileSize``, zooms, bounds)."""
    document_cache(request, response, svc)
    base = public_base(request, svc)
    pairs = request.query_params.multi_items()
    return await asyncio.to_thread(webmap.dem_tilejson, st, layer, base, encoding, pairs)


@router.get("/layers/{layer}/style.json", dependencies=[Read],
            summary="a MapLibre style (v8): the shaded tiles draped on the DEM as terrain")
async def style(request: Request, response: Response, svc: Svc, st: Store, layer: Layer,
                q: Annotated[TileQuery, Depends(tile_query)]) -> dict:
    """A style whose shaded source is the product TileJSON of PNG tiles with this request's query
    (lighting: ``datetime`` or ``sun_azimuth``/``sun_elevation``, ``sky``, ...; ``product`` shaded,
    svf or ao); 422 for a query its tiles would refuse."""
    document_cache(request, response, svc)
    base = public_base(request, svc)
    webmap.check_style_product(q.product)
    pairs = request.query_params.multi_items()
    return await asyncio.to_thread(webmap.style, st, layer, base, pairs)


_XML: dict[int | str, dict[str, Any]] = {200: {"content": {"application/xml": {}},
                                               "description": "WMTS 1.0.0 capabilities"}}


@router.get("/layers/{layer}/wmts/1.0.0/WMTSCapabilities.xml", dependencies=[Read], responses=_XML,
            response_class=Response, summary="OGC WMTS 1.0.0 capabilities of a layer (QGIS, ArcGIS, OpenLayers)")
async def wmts_capabilities(request: Request, svc: Svc, st: Store, layer: Layer) -> Response:
    """The layer's pictures (``{layer}-shaded``, ``-svf``, ``-ao``) and its DEM (``{layer}-dem``) as
    WMTS layers of RESTful PNG tiles on WebMercatorQuad; the request's query (lighting, ``sky``,
    ``access_token``, …) is carried into every tile template."""
    base = public_base(request, svc)
    pairs = request.query_params.multi_items()
    body = await asyncio.to_thread(wmts.capabilities, st, layer, base, pairs)
    out = Response(body, media_type="application/xml")
    document_cache(request, out, svc)
    return out


@router.get("/layers/{layer}/wmts", dependencies=[Read], responses=_XML, response_class=Response,
            summary="WMTS key-value requests: SERVICE=WMTS&REQUEST=GetCapabilities")
async def wmts_kvp(request: Request, svc: Svc, st: Store, layer: Layer) -> Response:
    """``GetCapabilities`` in key-value form (what a client given the service URL asks first); tiles
    are RESTful only (the capabilities' ``ResourceURL``)."""
    q = {k.lower(): v for k, v in request.query_params.items()}
    if q.get("service", "WMTS").upper() != "WMTS" or q.get("request", "GetCapabilities").lower() != "getcapabilities":
        raise InvalidParameter("request: this WMTS answers SERVICE=WMTS&REQUEST=GetCapabilities; its tiles are "
                               "RESTful (the capabilities' ResourceURL templates)")
    return await wmts_capabilities(request, svc, st, layer)


@router.get("/layers/{layer}/cesium/layer.json", dependencies=[Read],
            summary="Cesium terrain: the layer.json of the layer's quantized-mesh tiles (CesiumTerrainProvider)")
async def cesium_layer(request: Request, response: Response, svc: Svc, st: Store, layer: Layer) -> dict:
    """Levels 0 to the finest stored zoom on Web Mercator, XYZ rows, vertex normals; ``available``
    where the data is; the tile URLs carry the layer's DEM version (and an ``access_token``)."""
    document_cache(request, response, svc)
    base = public_base(request, svc)
    return await asyncio.to_thread(cesium.layer_json, st, layer, base, request.query_params.multi_items())


@router.get("/layers/{layer}/cesium/{z}/{x}/{y}.terrain", dependencies=[Read], response_class=Response,
            responses={200: {"content": {cesium.MEDIA_TYPE: {}}}, 304: {"description": "not modified"}},
            summary="a quantized-mesh-1.0 terrain tile (octvertexnormals), XYZ rows")
async def cesium_tile(request: Request, svc: Svc, st: Store, layer: Layer, z: int, x: int, y: int) -> Response:
    """The DEM of tile z/x/y as a simplified mesh, its error stated in ``X-Terrashade-Max-Error-M``;
    ETag by the DEM version of its window."""
    def look() -> tuple[str, float]:
        return cesium.etag(st, layer, z, x, y), cesium.max_error_m(z, y, st.layer(layer).tile_size)

    tag, err = await asyncio.to_thread(look)
    headers = {"ETag": tag, "Cache-Control": svc.cache_control, "X-Terrashade-Max-Error-M": f"{err:.3f}"}
    if etag_matches(request.headers.get("if-none-match"), tag):
        return Response(status_code=304, headers=headers)
    kept = cesium.kept_tile(tag)
    if request.method == "HEAD" and kept is None:  # the headers a GET would have; nothing is built for a HEAD
        r = Response(b"", media_type=cesium.MEDIA_TYPE, headers=headers)
        del r.headers["content-length"]  # unknown until built
        return r
    if kept is not None:  # (the server sends no body for a HEAD, but its true Content-Length)
        return Response(kept, media_type=cesium.MEDIA_TYPE, headers=headers)
    # the mesh in the compute pool: one build per tile at a time, 503 when the queue is full, kept by ETag
    body = await pooled(svc, f"qm:{tag}", lambda: cesium.cached_tile(st, layer, z, x, y, tag), request)
    return Response(body, media_type=cesium.MEDIA_TYPE, headers=headers)


router.add_api_route("/layers/{layer}/cesium/{z}/{x}/{y}.terrain", cesium_tile, methods=["HEAD"], dependencies=[Read],
                     include_in_schema=False)
