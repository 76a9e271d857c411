"""Request models of the HTTP service: tile queries here; blockers (one model for the HTTP body and
the CLI scene file) and points in the job layer (:mod:`service.jobs.blockers`,
:mod:`service.jobs.points`)."""

from __future__ import annotations

import inspect
from typing import Any, Literal, get_args

from fastapi import Query

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.shading.sun import parse_datetime
from terrashade.service import facts
from terrashade.service.jobs.blockers import BatchDocument, BlockerDocument, BlockerEdit
from terrashade.service.jobs.lighting import STEP_MINUTES, TileLight
from terrashade.service.jobs.points import PointsIn

__all__ = ["BatchDocument", "BlockerDocument", "BlockerEdit", "PointsIn", "TileQuery", "tile_query", "TileProduct",
           "TileFormat", "binary_body", "LightQuery", "light_query"]

TileProduct = Literal["shaded", "transfer", "horizon", "svf", "ao", "vis", "logvis"]
TileFormat = Literal["png", "webp", "jpg", "exr", "npy", "tif"]
assert set(get_args(TileProduct)) == set(facts.TILE_PRODUCTS) and set(get_args(TileFormat)) == set(facts.MEDIA_TYPES)


def binary_body(*media: str) -> dict:
    """OpenAPI of a raw binary request body (``application/octet-stream`` is accepted as well)."""
    binary = {"schema": {"type": "string", "format": "binary"}}
    return {"requestBody": {"required": True, "content": {"application/octet-stream": binary,
                                                          **{m: binary for m in media}}}}


# the light's query parameters, shared by tile requests and the light endpoint
DATETIME = Query(None, max_length=40, description="ISO-8601 with UTC offset: place the sun (SPA at the layer's centre)")
SUN_AZIMUTH = Query(None, ge=0, le=360, description="degrees clockwise from true north")
SUN_ELEVATION = Query(None, ge=-90, le=90, description="degrees above the horizon")
SKY = Query(facts.SKY, pattern=facts.SKY_PATTERN, description="none, uniform or the CIE standard general sky cie:1..15")
SKY_IRRADIANCE = Query(facts.SKY_IRRADIANCE, ge=0, le=100, description="horizontal irradiance of the sky (relative)")
SUN_IRRADIANCE = Query(facts.SUN_IRRADIANCE, ge=0, le=100, description="sun irradiance at normal incidence (relative)")
ALBEDO = Query(facts.ALBEDO, ge=0, le=1, description="diffuse albedo")
EXPOSURE = Query(facts.EXPOSURE_EV, ge=-20, le=20, description="stops, for 8-bit formats")


def check_light(datetime: str | None, sun_azimuth: float | None, sun_elevation: float | None) -> None:
    """A datetime or sun angles, not both; a datetime that parses."""
    if datetime is not None and (sun_azimuth is not None or sun_elevation is not None):
        raise InvalidParameter("give either datetime or sun_azimuth/sun_elevation, not both")
    if datetime is not None:
        try:
            parse_datetime(datetime)
        except ValueError as exc:
            raise InvalidParameter(f"datetime: {exc}") from None


class TileQuery:
    """Query parameters of a tile (units in every description)."""

    def __init__(
        self,
        product: TileProduct = Query(
            "shaded", description="shaded: sRGB picture (or linear EXR); transfer: 16 SH channels (png/webp: "
                                  "packed with normals for clients); horizon: D horizon elevations (packed png/webp, "
                                  "or npy); svf; ao; vis"),
        datetime: str | None = DATETIME,
        sun_azimuth: float | None = SUN_AZIMUTH,
        sun_elevation: float | None = SUN_ELEVATION,
        sky: str = SKY,
        sky_irradiance: float = SKY_IRRADIANCE,
        sun_irradiance: float = SUN_IRRADIANCE,
        albedo: float = ALBEDO,
        exposure: float = EXPOSURE,
        blockers: bool = Query(True, description="include the layer's blockers"),
        tilesize: int | None = Query(None, description="pixels, 256 or 512; must be the layer's"),
        radius_m: float | None = Query(None, gt=0, le=facts.MAX_TILE_RADIUS_M,
                                        description="horizon range, metres (default: to a 1 deg sun's horizon)"),
        directions: int | None = Query(None, ge=facts.DIRECTIONS_RANGE[0], le=facts.DIRECTIONS_RANGE[1],
                                        description="horizon directions (default from settings)"),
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
        if tilesize is not None and tilesize not in facts.TILE_SIZES:
            raise InvalidParameter(f"tilesize must be one of {', '.join(map(str, facts.TILE_SIZES))}, got {tilesize}")
        self.tilesize = tilesize
        self.radius_m = radius_m
        self.directions = directions
        check_light(datetime, sun_azimuth, sun_elevation)

    @property
    def light(self) -> TileLight:
        """The lighting options of the query."""
        return TileLight(self.sun_azimuth, self.sun_elevation, self.datetime, self.sky, self.sky_irradiance,
                         self.sun_irradiance, self.albedo)


async def tile_query(**kw: Any) -> TileQuery:
    """:class:`TileQuery` as an async dependency: built on the event loop (a sync dependency would
    hop to a worker thread on every tile request, which under load queues the refusals too)."""
    return TileQuery(**kw)


setattr(tile_query, "__signature__", inspect.signature(TileQuery).replace(return_annotation=TileQuery))  # noqa: B010


class LightQuery:
    """Query parameters of the light endpoint: a tile request's light, or a day of them."""

    def __init__(
        self,
        datetime: str | None = DATETIME,
        sun_azimuth: float | None = SUN_AZIMUTH,
        sun_elevation: float | None = SUN_ELEVATION,
        sky: str = SKY,
        sky_irradiance: float = SKY_IRRADIANCE,
        sun_irradiance: float = SUN_IRRADIANCE,
        albedo: float = ALBEDO,
        exposure: float = EXPOSURE,
        date: str | None = Query(None, pattern=r"^\d{4}-\d{2}-\d{2}$",
                                 description="a day (YYYY-MM-DD) of lights in the layer's local solar time"),
        step_minutes: int = Query(10, ge=STEP_MINUTES[0], le=STEP_MINUTES[1],
                                  description="minutes between the lights of a day"),
    ) -> None:
        check_light(datetime, sun_azimuth, sun_elevation)
        if date is not None and (datetime is not None or sun_azimuth is not None or sun_elevation is not None):
            raise InvalidParameter("give either date (a day of lights) or datetime / sun angles, not both")
        self.light = TileLight(sun_azimuth, sun_elevation, datetime, sky, sky_irradiance, sun_irradiance, albedo)
        self.exposure = exposure
        self.date = date
        self.step_minutes = step_minutes


async def light_query(**kw: Any) -> LightQuery:
    """:class:`LightQuery` as an async dependency (as :func:`tile_query`)."""
    return LightQuery(**kw)


setattr(light_query, "__signature__", inspect.signature(LightQuery).replace(return_annotation=LightQuery))  # noqa: B010
