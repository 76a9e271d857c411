"""The light of a layer's shaded tiles, for clients that relight transfer and horizon tiles."""

from __future__ import annotations

import asyncio
import hashlib
import json
from typing import Annotated

from fastapi import APIRouter, Depends, Request
from fastapi.responses import Response

from terrashade.service.http.caching import etag_matches
from terrashade.service.http.models import LightQuery, light_query
from terrashade.service.http.state import Layer, Read, Store, Svc
from terrashade.service.jobs import code_version, lighting

router = APIRouter(tags=["light"])


@router.get("/layers/{layer}/light", dependencies=[Read],
            summary="the SH sky, sun and conventions the layer's shaded tiles use (one light, or a day of them)",
            responses={200: {"content": {"application/json": {}}}, 304: {"description": "not modified"}})
async def light(request: Request, svc: Svc, st: Store, layer: Layer,
                q: Annotated[LightQuery, Depends(light_query)]) -> Response:
    """The light document (ETag; 304 when it matches): with ``date``, a day of lights every
    ``step_minutes`` of the layer's local mean solar time."""

    def make() -> bytes:
        place = lighting.layer_place(st, layer).key()
        doc = (lighting.day_of_lights(q.light, place, q.date, q.step_minutes, q.exposure) if q.date is not None
               else lighting.light_document(q.light, place, q.exposure))  # (a day is kept: lru_cache)
        return json.dumps({**doc, "layer": layer}, separators=(",", ":"), allow_nan=False).encode()

    body = await asyncio.to_thread(make)
    etag = '"light-' + hashlib.sha256(body + code_version().encode()).hexdigest()[:24] + '"'
    headers = {"ETag": etag, "Cache-Control": svc.cache_control}
    if etag_matches(request.headers.get("if-none-match"), etag):
        return Response(status_code=304, headers=headers)
    return Response(body, media_type="application/json", headers=headers)
