"""Solar position (NREL SPA via pvlib) against the SPA paper and a second implementation; disc geometry."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta, timezone

import numpy as np
import pytest

from terrashade.compute.shading import sun
from tests.tolerances import QUAD_EXACT, SUN_POSITION_DEG


def test_spa_paper_test_vector() -> None:
    """Reda & Andreas (2004), table A4.1: 2003-10-17 12:30:30 −7 h, Golden CO, 820 mbar, 11 °C."""
    when = datetime(2003, 10, 17, 12, 30, 30, tzinfo=timezone(timedelta(hours=-7)))
    # the paper uses ΔT = 67 s; pvlib's polynomial gives 64.6 s for 2003: 2.4 s of Earth rotation is 0.01°
    # of hour angle at most, so compare within the tolerance
    p = sun.solar_position(when, 39.742476, -105.1786, 1830.14, pressure_pa=82_000.0, temperature_c=11.0)
    assert abs(p.elevation_deg - (90.0 - 50.11162)) < SUN_POSITION_DEG
    assert abs(p.azimuth_deg - 194.34024) < SUN_POSITION_DEG


def test_against_second_implementation(rng) -> None:
    """Random dates 1950–2100 and places against the independent ``sunposition`` SPA code."""
    sunposition = pytest.importorskip("sunposition")
    worst = 0.0
    for _ in range(40):
        when = datetime(1950, 1, 1, tzinfo=UTC) + timedelta(seconds=float(rng.uniform(0, 150 * 365.25 * 86400)))
        lat, lon, alt = rng.uniform(-70, 70), rng.uniform(-180, 180), rng.uniform(0, 3000)
        p = sun.solar_position(when, lat, lon, alt, pressure_pa=101_325.0, temperature_c=12.0)
        from pvlib.spa import calculate_deltat

        dt = float(calculate_deltat(when.year, when.month))
        az, zen = sunposition.sunpos(np.datetime64(when.replace(tzinfo=None)), lat, lon, alt, 12.0, 1013.25, None,
                                     dt)[:2]
        elev = 90.0 - float(zen)
        if elev < -1.0:  # refraction models differ below the horizon; the shader ignores that sun anyway
            continue
        worst = max(worst, abs(p.elevation_deg - elev), abs((p.azimuth_deg - float(az) + 180) % 360 - 180)
                    * math.cos(math.radians(p.elevation_deg)))
    assert worst < SUN_POSITION_DEG


def test_refraction_lifts_the_low_sun() -> None:
    when = datetime(2026, 6, 21, 4, 5, tzinfo=UTC)  # near sunrise in central Europe
    wet = sun.solar_position(when, 48.0, 11.0, 0.0)
    vac = sun.solar_position(when, 48.0, 11.0, 0.0, pressure_pa=0.0)
    h = vac.elevation_deg  # Bennett's refraction (arcminutes) at the standard atmosphere, 10 °C
    bennett = 1.02 / math.tan(math.radians(h + 10.3 / (h + 5.11))) / 60.0 * (283.0 / 285.0)
    assert wet.elevation_deg - vac.elevation_deg == pytest.approx(bennett, abs=SUN_POSITION_DEG)


def test_disc_radius_follows_the_distance() -> None:
    jan = sun.solar_position(datetime(2026, 1, 3, 12, tzinfo=UTC), 0.0, 0.0)
    jul = sun.solar_position(datetime(2026, 7, 4, 12, tzinfo=UTC), 0.0, 0.0)
    assert jan.angular_radius_deg == pytest.approx(0.2710, abs=2e-4)  # perihelion
    assert jul.angular_radius_deg == pytest.approx(0.2621, abs=2e-4)  # aphelion


def test_direction_convention() -> None:
    assert np.allclose(sun.SunPosition(90.0, 0.0).direction, [1, 0, 0], atol=1e-15)  # east
    assert np.allclose(sun.SunPosition(0.0, 0.0).direction, [0, 1, 0], atol=1e-15)  # north
    assert np.allclose(sun.SunPosition(123.0, 90.0).direction, [0, 0, 1], atol=1e-15)
    assert sun.SunPosition(10, -0.2).below_horizon is False and sun.SunPosition(10, -0.3).below_horizon is True


@pytest.mark.parametrize("bad", ["2026-06-21T12:00", "yesterday", "2026-13-01T00:00Z"])
def test_parse_datetime_refuses(bad: str) -> None:
    with pytest.raises(ValueError, match="UTC offset|ISO-8601"):
        sun.parse_datetime(bad)


def test_parse_datetime_accepts_z() -> None:
    assert sun.parse_datetime("2026-06-21T12:00Z").utcoffset() == timedelta(0)


@pytest.mark.parametrize(("az", "el", "r"), [(float("nan"), 10, 0.27), (0, 91, 0.27), (0, 10, 0.0), (0, 10, 20)])
def test_bad_positions(az: float, el: float, r: float) -> None:
    with pytest.raises(ValueError):
        sun.SunPosition(az, el, r)


def test_disc_fraction_against_sampling(rng) -> None:
    """The circular segment against Monte Carlo over the disc."""
    r = 0.27
    pts = rng.uniform(-r, r, (200_000, 2))
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= r]
    for gap in (-0.3, -0.2, -0.05, 0.0, 0.1, 0.26, 0.3):
        mc = np.mean(pts[:, 1] + gap > 0)
        assert sun.disc_fraction_above(gap, r) == pytest.approx(mc, abs=4e-3)


def test_disc_overlap_limits_and_sampling(rng) -> None:
    r = 0.01
    assert sun.disc_overlap_fraction(0.5, r, 0.1) == 0.0
    assert sun.disc_overlap_fraction(0.0, r, 0.1) == 1.0
    assert sun.disc_overlap_fraction(0.0, r, 0.005) == pytest.approx(0.25, abs=QUAD_EXACT)
    pts = rng.uniform(-r, r, (200_000, 2))
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= r]
    for d, b in ((0.012, 0.008), (0.02, 0.015), (0.1, 0.095)):
        mc = np.mean(np.hypot(pts[:, 0] - d, pts[:, 1]) <= b)
        assert float(sun.disc_overlap_fraction(d, r, b)) == pytest.approx(mc, abs=4e-3)
