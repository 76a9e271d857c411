"""Views: perspective frames of a layer's terrain and blockers from a camera (:mod:`service.jobs.view_requests`)."""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING, Annotated, Literal

from fastapi import APIRouter, Path as PathParam, Query, Request
from fastapi.responses import Response

from terrashade.compute.errors import InvalidParameter
from terrashade.service import facts
from terrashade.service.http.caching import etag_matches
from terrashade.service.http.models import (
    ALBEDO,
    DATETIME,
    EXPOSURE,
    SKY,
    SKY_IRRADIANCE,
    SUN_AZIMUTH,
    SUN_ELEVATION,
    SUN_IRRADIANCE,
    check_light,
)
from terrashade.service.http.state import Layer, Read, Store, Svc, pooled
from terrashade.service.jobs import view_requests as jobs
from terrashade.service.jobs.lighting import TileLight

router = APIRouter(tags=["views"])
if TYPE_CHECKING:
    ViewFormat = str
else:
    ViewFormat = Literal[facts.VIEW_FORMATS]
MEDIA = {"png": "image/png", "jpg": "image/jpeg", "exr": "image/x-exr"}


def _lon(d: str) -> object:
    return Query(..., ge=facts.LON_RANGE[0], le=facts.LON_RANGE[1], description=d)


def _lat(d: str) -> object:
    return Query(..., ge=facts.LAT_RANGE[0], le=facts.LAT_RANGE[1], description=d)


def _check_camera(looks: tuple, heading_deg: float | None, pitch_deg: float | None, pixels: int) -> None:
    """422s for a camera aimed twice or by half a look-at, and for a frame past the pixel bound."""
    if any(v is not None for v in looks) and not all(v is not None for v in looks):
        raise InvalidParameter("look_lon, look_lat and look_height_m go together")
    if looks[0] is not None and (heading_deg is not None or pitch_deg is not None):
        raise InvalidParameter("look_lon, look_lat and look_height_m aim the camera; leave out heading_deg and "
                               "pitch_deg with them")
    if pixels > facts.MAX_VIEW_PIXELS:
        raise InvalidParameter(f"width x height: {pixels} pixels, more than the {facts.MAX_VIEW_PIXELS} of one view")


@router.get("/layers/{layer}/views.{fmt}", dependencies=[Read],
            summary="a perspective frame of the layer's terrain and blockers (ETag; If-None-Match gives 304)",
            responses={200: {"content": {m: {} for m in MEDIA.values()}}, 304: {"description": "not modified"}})
async def view(request: Request, svc: Svc, st: Store, layer: Layer,
               fmt: Annotated[ViewFormat, PathParam(description="png, jpg (8-bit sRGB) or exr (linear)")],
               lon: Annotated[float, _lon("camera longitude, degrees")],
               lat: Annotated[float, _lat("camera latitude, degrees")],
               height_m: Annotated[float, Query(ge=facts.HEIGHT_RANGE[0], le=facts.HEIGHT_RANGE[1],
                                                description="camera height, metres (the DEM's datum)")],
               heading_deg: Annotated[float | None, Query(
                   ge=-360, le=360, description="compass, from true north (default 0; not with look_*)")] = None,
               pitch_deg: Annotated[float | None, Query(
                   ge=-90, le=90, description="degrees, negative down (default -15; not with look_*)")] = None,
               fov_deg: Annotated[float, Query(ge=1, le=150, description="vertical field of view")] = (
                   facts.RENDER_FOV_DEG),
               look_lon: Annotated[float | None, Query(ge=-180, le=180, description="look at (with look_lat, "
                                                                                     "look_height_m)")] = None,
               look_lat: Annotated[float | None, Query(ge=-90, le=90)] = None,
               look_height_m: Annotated[float | None, Query(ge=facts.HEIGHT_RANGE[0], le=facts.HEIGHT_RANGE[1])] = None,
               width: Annotated[int, Query(ge=16, le=4096, description="pixels")] = facts.RENDER_SIZE[0],
               height: Annotated[int, Query(ge=16, le=4096, description="pixels")] = facts.RENDER_SIZE[1],
               range_m: Annotated[float, Query(gt=0, le=facts.MAX_VIEW_RANGE_M,
                                               description="terrain read around the camera, metres")] = (
                   facts.VIEW_RANGE_M),
               blockers: Annotated[bool, Query(description="include the layer's blockers")] = True,
               directions: Annotated[int, Query(ge=facts.DIRECTIONS_RANGE[0], le=facts.DIRECTIONS_RANGE[1])] = (
                   facts.DIRECTIONS),
               exposure: float = EXPOSURE, datetime: str | None = DATETIME, sun_azimuth: float | None = SUN_AZIMUTH,
               sun_elevation: float | None = SUN_ELEVATION, sky: str = SKY, sky_irradiance: float = SKY_IRRADIANCE,
               sun_irradiance: float = SUN_IRRADIANCE, albedo: float = ALBEDO) -> Response:
    """A view: 304 when the client's copy is fresh, the kept bytes when these inputs were rendered before,
    else rendered in the compute pool's view lane (a burst of views leaves tiles their threads). A HEAD
    answers GET's headers and renders nothing."""
    check_light(datetime, sun_azimuth, sun_elevation)
    _check_camera((look_lon, look_lat, look_height_m), heading_deg, pitch_deg, width * height)
    req = jobs.ViewRequest(lon, lat, height_m, 0.0 if heading_deg is None else heading_deg,
                           -15.0 if pitch_deg is None else pitch_deg, fov_deg,
                           None if look_lon is None else (look_lon, look_lat, look_height_m),  # type: ignore[arg-type]
                           width, height, range_m, blockers, directions, exposure, fmt,
                           TileLight(sun_azimuth, sun_elevation, datetime, sky, sky_irradiance, sun_irradiance,
                                     albedo))
    prep = await asyncio.to_thread(jobs.prepare, st, layer, req, svc.backend_id)
    headers = {"ETag": prep.etag, "Cache-Control": svc.cache_control, "Vary": "Accept-Encoding"}
    if etag_matches(request.headers.get("if-none-match"), prep.etag):
        return Response(status_code=304, headers=headers)
    kept = await asyncio.to_thread(jobs.kept_or_checked, st, layer, req, prep)
    if kept is None and request.method == "HEAD":  # GET's headers; nothing is rendered for a HEAD
        r = Response(b"", media_type=MEDIA[fmt], headers=headers)
        del r.headers["content-length"]  # (unknown until rendered)
        return r
    if kept is not None:
        return Response(kept[1], media_type=kept[0], headers=headers)
    backend = svc.backend
    assert backend is not None
    media, data = await pooled(svc, prep.key, lambda: jobs.render_view(st, layer, req, prep, backend), request,
                               lane="view")
    return Response(data, media_type=media, headers=headers)


router.add_api_route("/layers/{layer}/views.{fmt}", view, methods=["HEAD"], dependencies=[Read],
                     include_in_schema=False)
