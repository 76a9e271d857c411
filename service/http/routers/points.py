"""Shading points on meshes: SH visibility and ao from the terrain and the layer's blockers."""

from __future__ import annotations

import asyncio
import uuid

from fastapi import APIRouter, Request
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from terrashade.service import facts
from terrashade.service.errors import TooLarge
from terrashade.service.http.body import read_body
from terrashade.service.http.models import PointsIn
from terrashade.service.http.state import Layer, Read, Store, Svc, pooled
from terrashade.service.jobs import points as jobs

router = APIRouter(tags=["tiles"])


@router.post("/layers/{layer}/points", dependencies=[Read],
             summary="SH visibility and ao of shading points on meshes (terrain and blockers)",
             openapi_extra={"requestBody": {"required": True, "content": {"application/json": {
                 "schema": PointsIn.model_json_schema()}}}})
async def points(request: Request, svc: Svc, st: Store, layer: Layer) -> dict:
    """Points shaded in the compute pool (the body parsed off the event loop; its work bounded first)."""
    body = await read_body(request, min(svc.settings.max_upload_bytes, facts.POINTS_BODY_BYTES))
    try:
        doc = await asyncio.to_thread(PointsIn.model_validate_json, body)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_context=False, include_input=False)  # no raw bytes
        raise RequestValidationError(errors) from None
    work = len(doc.points) * doc.directions
    if work > svc.settings.max_point_work:
        raise TooLarge(f"{len(doc.points)} points x {doc.directions} directions = {work} is more than the "
                       f"{svc.settings.max_point_work} one request may ask for (TERRASHADE_MAX_POINT_WORK); "
                       "split the request")
    await asyncio.to_thread(st.layer, layer)
    backend = svc.backend
    assert backend is not None
    return await pooled(svc, f"points:{uuid.uuid4().hex}", lambda: jobs.shade_in_store(st, layer, doc, backend),
                        request)
