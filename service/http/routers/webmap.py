"""Web maps: a layer's DEM as a standard TileJSON (MapLibre ``raster-dem``) and a ready MapLibre style.

The product TileJSON (``/layers/{layer}/tilejson.json``) is the tiles router's; these link to it.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Literal, get_args

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import Response

from terrashade.service import facts
from terrashade.service.http.models import TileQuery, tile_query
from terrashade.service.http.routers.tiles import document_cache, public_base
from terrashade.service.http.state import Layer, Read, Store, Svc
from terrashade.service.jobs import webmap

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
