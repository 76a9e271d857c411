"""The sun: its apparent position by date and place (NREL SPA through pvlib) or by angles.

Positions are in the local east-north-up frame of compute/README.md: compass azimuth clockwise
from (grid) north, elevation above the horizontal, atmospheric refraction included. The disc's
angular radius follows the Earth–Sun distance of the date (0.2666° at 1 AU).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime
from functools import lru_cache

import numpy as np

from terrashade.compute.errors import InvalidParameter

SUN_SEMIDIAMETER_1AU_DEG = 959.63 / 3600.0
VALID_YEARS = (1900, 2200)
"""Years the sun model (SPA with pvlib's ΔT polynomial) is used for."""
"""Apparent angular radius of the solar disc at 1 AU (959.63″, IAU nominal solar radius)."""

STANDARD_PRESSURE_PA = 101_325.0
STANDARD_TEMPERATURE_C = 12.0


@dataclass(frozen=True)
class SunPosition:
    """Apparent sun position: compass azimuth and elevation (degrees), disc angular radius (degrees)."""

    azimuth_deg: float
    elevation_deg: float
    angular_radius_deg: float = SUN_SEMIDIAMETER_1AU_DEG

    def __post_init__(self) -> None:
        if not math.isfinite(self.azimuth_deg):
            raise InvalidParameter(f"sun azimuth must be a finite number of degrees, got {self.azimuth_deg}")
        if not (math.isfinite(self.elevation_deg) and -90.0 <= self.elevation_deg <= 90.0):
            raise InvalidParameter(f"sun elevation must be within [-90, 90] degrees, got {self.elevation_deg}")
        if not (math.isfinite(self.angular_radius_deg) and 0.0 < self.angular_radius_deg < 10.0):
            raise InvalidParameter(f"sun angular radius must be in (0, 10) degrees, got {self.angular_radius_deg}")
        object.__setattr__(self, "azimuth_deg", float(self.azimuth_deg) % 360.0)

    @property
    def direction(self) -> np.ndarray:
        """Unit vector towards the disc's centre, (east, north, up)."""
        a, e = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        return np.array([math.sin(a) * math.cos(e), math.cos(a) * math.cos(e), math.sin(e)])

    @property
    def below_horizon(self) -> bool:
        """True when the whole disc is below the horizontal plane (night)."""
        return self.elevation_deg + self.angular_radius_deg <= 0.0

    def rotated(self, degrees: float) -> SunPosition:
        """The same sun with its azimuth turned clockwise by ``degrees`` (true north to grid north)."""
        return SunPosition(self.azimuth_deg + degrees, self.elevation_deg, self.angular_radius_deg)


def parse_datetime(text: str) -> datetime:
    """An ISO-8601 date and time with a UTC offset (``Z`` or ``±HH:MM``); naive times are refused."""
    s = text.strip()
    if s.endswith(("Z", "z")):
        s = s[:-1] + "+00:00"
    try:
        when = datetime.fromisoformat(s)
    except ValueError:
        raise InvalidParameter(f"not an ISO-8601 date and time: {text!r} (e.g. 2026-06-21T14:30:00+02:00)") from None
    if when.tzinfo is None or when.utcoffset() is None:
        raise InvalidParameter(f"the date and time {text!r} needs a UTC offset, e.g. {text}Z or {text}+02:00")
    return when


@lru_cache(maxsize=64)
def _delta_t(year: int, month: int) -> float:
    """ΔT (TT − UT), seconds, by pvlib's polynomial for a month: the value ``spa_python`` computes for
    ``delta_t=None`` (nine tenths of its time), kept per month."""
    from pvlib.spa import calculate_deltat

    return float(calculate_deltat(year, month))


def solar_position(
    when: datetime,
    latitude: float,
    longitude: float,
    altitude_m: float = 0.0,
    *,
    pressure_pa: float | None = None,
    temperature_c: float = STANDARD_TEMPERATURE_C,
) -> SunPosition:
    """The apparent sun at ``when`` (timezone-aware) seen from a place, by NREL's SPA (pvlib).

    Refraction uses the pressure (default: the standard atmosphere at ``altitude_m``) and the
    temperature; ΔT (TT − UT) comes from pvlib's polynomial for the date.
    """
    import pandas as pd
    from pvlib import solarposition

    if when.tzinfo is None or when.utcoffset() is None:
        raise InvalidParameter("the date and time needs a UTC offset")
    if not (math.isfinite(latitude) and -90.0 <= latitude <= 90.0):
        raise InvalidParameter(f"latitude must be within [-90, 90] degrees, got {latitude}")
    if not (math.isfinite(longitude) and -180.0 <= longitude <= 360.0):
        raise InvalidParameter(f"longitude must be within [-180, 360] degrees, got {longitude}")
    if not (math.isfinite(altitude_m) and -1000.0 <= altitude_m <= 12_000.0):
        raise InvalidParameter(f"altitude must be within [-1000, 12000] m, got {altitude_m}")
    if not (VALID_YEARS[0] <= when.year <= VALID_YEARS[1]):
        raise InvalidParameter(f"the date {when.isoformat()} is outside the years {VALID_YEARS[0]}-{VALID_YEARS[1]} "
                               "this model is valid for")
    if pressure_pa is None:
        from pvlib.atmosphere import alt2pres

        pressure_pa = float(alt2pres(altitude_m))
    t = pd.DatetimeIndex([pd.Timestamp(when)])
    utc = t.tz_convert("UTC") if t.tz is not None else t
    res = solarposition.spa_python(
        t, latitude, longitude, altitude=altitude_m, pressure=pressure_pa, temperature=temperature_c,
        delta_t=_delta_t(int(utc.year[0]), int(utc.month[0])),
    )
    dist_au = float(np.asarray(solarposition.nrel_earthsun_distance(t))[0])
    radius = math.degrees(math.asin(math.sin(math.radians(SUN_SEMIDIAMETER_1AU_DEG)) / dist_au))
    return SunPosition(float(res["azimuth"].iloc[0]), float(res["apparent_elevation"].iloc[0]), radius)


def disc_fraction_above(elevation_gap_deg: np.ndarray | float, radius_deg: float) -> np.ndarray:
    """Visible fraction of a disc of angular radius r whose centre is ``gap`` above a straight horizon.

    The horizon is locally a straight line across the disc: with d = gap / r clipped to [−1, 1],
    the fraction is the circular segment ``1 − (acos d − d √(1 − d²)) / π``.
    """
    d = np.clip(np.asarray(elevation_gap_deg, dtype=np.float64) / radius_deg, -1.0, 1.0)
    return 1.0 - (np.arccos(d) - d * np.sqrt(1.0 - d * d)) / math.pi


def disc_overlap_fraction(separation: np.ndarray, sun_radius: float, blocker_radius: np.ndarray) -> np.ndarray:
    """Fraction of the sun's disc (angular radius ``sun_radius``) covered by a disc of angular radius
    ``blocker_radius`` whose centre is ``separation`` away (all radians, small-angle flat geometry)."""
    d = np.asarray(separation, dtype=np.float64)
    r, b = float(sun_radius), np.asarray(blocker_radius, dtype=np.float64)
    d, b = np.broadcast_arrays(d, b)
    out = np.zeros(d.shape)
    inside = d <= np.abs(b - r)
    out = np.where(inside & (b >= r), 1.0, out)
    out = np.where(inside & (b < r), (b / r) ** 2, out)
    part = (d < b + r) & ~inside
    with np.errstate(invalid="ignore", divide="ignore"):
        c1 = np.clip((d * d + r * r - b * b) / (2 * d * r), -1.0, 1.0)
        c2 = np.clip((d * d + b * b - r * r) / (2 * d * b), -1.0, 1.0)
        lens = r * r * np.arccos(c1) + b * b * np.arccos(c2) - 0.5 * np.sqrt(
            np.maximum((-d + r + b) * (d + r - b) * (d - r + b) * (d + r + b), 0.0))
    return np.where(part, lens / (math.pi * r * r), out)
