"""WebMercatorQuad tile math, geodesic ground spacing and tile frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from terrashade.compute.geometry import Grid
from terrashade.tiles import grid
from terrashade.tiles.errors import TileOutOfGrid
from tests.tolerances import GROUND_SPACING_CLOSED_FORM

WGS84_A = 6378137.0
WGS84_F = 1 / 298.257223563
E2 = WGS84_F * (2 - WGS84_F)

tiles_st = st.integers(0, 22).flatmap(
    lambda z: st.tuples(st.just(z), st.integers(0, (1 << z) - 1), st.integers(0, (1 << z) - 1)))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(tiles_st)
def test_parent_children_neighbours_round_trip(t) -> None:
    z, x, y = t
    if z < grid.MAX_ZOOM:
        kids = grid.children(z, x, y)
        assert len(kids) == 4 and all(grid.parent(*k) == (z, x, y) for k in kids)
    if z > 0:
        assert (z, x, y) in grid.children(*grid.parent(z, x, y))
    for (dx, dy), nb in grid.neighbours(z, x, y).items():
        if nb is None:
            assert not 0 <= y + dy < (1 << z)
        else:
            assert grid.neighbour(*nb, -dx, -dy) == (z, x, y)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(tiles_st)
def test_bounds_centre_maps_back_to_the_tile(t) -> None:
    w, s, e, n = grid.bounds(*t)
    assert w < e and s < n
    assert grid.tile_for((w + e) / 2, (s + n) / 2, t[0]) == t
    minx, miny, maxx, maxy = grid.xy_bounds(*t)
    assert maxx - minx == pytest.approx(2 * grid.ORIGIN_SHIFT / (1 << t[0]))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(0, 20), st.floats(-179.99, 179.99), st.floats(-85.0, 85.0), st.floats(-500, 9000))
def test_lonlat_pixel_and_local_round_trips(z, lon, lat, h) -> None:
    _, x, y = grid.tile_for(lon, lat, z)
    f = grid.TileFrame.for_tile(z, x, y, 256, halo=8)
    row, col = f.pixel(np.array([lon]), np.array([lat]))
    assert -0.5 + 8 - 1e-6 <= row[0] <= 255.5 + 8 + 1e-6
    lo, la = f.lonlat(row, col)
    assert lo[0] == pytest.approx(lon, abs=1e-7) and la[0] == pytest.approx(lat, abs=1e-7)
    back = f.from_local(f.to_local([lon], [lat], [h]))
    assert back[0, 0] == pytest.approx(lon, abs=1e-6) and back[0, 1] == pytest.approx(lat, abs=1e-6)
    assert back[0, 2] == h


def test_neighbours_wrap_the_antimeridian_and_stop_at_the_poles() -> None:
    assert grid.neighbour(3, 7, 4, 1, 0) == (3, 0, 4)
    assert grid.neighbour(3, 0, 4, -1, 0) == (3, 7, 4)
    assert grid.neighbour(3, 2, 0, 0, -1) is None
    assert grid.neighbours(0, 0, 0)[(1, 0)] == (0, 0, 0)


@pytest.mark.parametrize("bad", [(-1, 0, 0), (25, 0, 0), (3, 8, 0), (3, 0, -1), (2.5, 0, 0), (True, 0, 0)])
def test_tiles_off_the_grid_are_refused(bad) -> None:
    with pytest.raises(TileOutOfGrid):
        grid.check_tile(*bad)
    with pytest.raises(TileOutOfGrid):
        grid.ground_spacing(*bad)


def test_sizes_and_latitudes_off_the_grid_are_refused() -> None:
    with pytest.raises(TileOutOfGrid, match="256 or 512"):
        grid.ground_spacing(3, 0, 0, 300)
    with pytest.raises(TileOutOfGrid):
        grid.tile_for(0.0, 89.0, 3)
    with pytest.raises(TileOutOfGrid):
        grid.lonlat_to_global_pixel(3, np.array([0.0]), np.array([np.nan]))


def _closed_form(z: int, lat: float, size: int = 256) -> tuple[float, float]:
    """Ecosystem §4: E–W = res·cosφ·N/a, N–S = res·cosφ·M/a (independent of GeographicLib)."""
    res = 2 * math.pi * WGS84_A / (size * (1 << z))
    s2 = math.sin(math.radians(lat)) ** 2
    n = WGS84_A / math.sqrt(1 - E2 * s2)
    m = WGS84_A * (1 - E2) / (1 - E2 * s2) ** 1.5
    c = math.cos(math.radians(lat))
    return res * c * n / WGS84_A, res * c * m / WGS84_A


@pytest.mark.parametrize("z,cos_res,ew,ns", [(12, 38.2185, 38.2185, 37.9627), (12, 25.8262, 25.8733, 25.7939),
                                             (16, 1.9567, 1.9588, 1.9500), (8, 306.79, 307.56, 307.04)])
def test_ground_spacing_matches_the_published_table(z, cos_res, ew, ns) -> None:
    """ecosystem.md §4 table (GeographicLib between adjacent pixel centres); its latitude column is
    rounded (47.5° is 47.49°), so the row is found from its cos φ·res column."""
    lat = math.degrees(math.acos(min(cos_res / grid.pixel_size_m(z), 1.0)))
    _, x, y = grid.tile_for(10.0, lat + 1e-9, z)
    f = grid.TileFrame.for_tile(z, x, y)
    r, _ = f.pixel(np.array([10.0]), np.array([lat]))
    dx, dy = grid.ground_spacing(z, x, y)
    idx = np.arange(256)
    got_ew, got_ns = np.interp(r[0], idx, dx), np.interp(r[0] - 0.5, idx, dy)  # dy[r] spans rows r..r+1
    assert got_ew == pytest.approx(ew, rel=1e-4) and got_ns == pytest.approx(ns, rel=1e-4)


@pytest.mark.parametrize("z,x,y", [(12, 2048, 1365), (14, 8000, 5000), (10, 906, 404), (15, 100, 31000)])
def test_ground_spacing_per_row_against_the_closed_form(z, x, y) -> None:
    dx, dy = grid.ground_spacing(z, x, y, 512)
    assert dx.shape == dy.shape == (512,)
    rows = (y * 512 + np.arange(512) + 0.5)
    lat = grid.row_latitude(z, rows, 512)
    lat_mid = grid.row_latitude(z, rows + 0.5, 512)
    cf_ew = np.array([_closed_form(z, a, 512)[0] for a in lat])
    cf_ns = np.array([_closed_form(z, a, 512)[1] for a in lat_mid])
    assert np.max(np.abs(dx / cf_ew - 1)) < GROUND_SPACING_CLOSED_FORM
    assert np.max(np.abs(dy / cf_ns - 1)) < GROUND_SPACING_CLOSED_FORM
    assert np.all(np.diff(dx) * np.sign(lat[0]) > 0)  # poleward rows are shorter: dx grows towards the equator


def test_frame_is_the_compute_grid() -> None:
    f = grid.TileFrame.for_tile(12, 690, 1587, 256, halo=40)
    g = Grid.from_spacing(f.dx, f.dy, origin=f.origin, line_spacing=f.line_spacing)
    assert np.array_equal(g.ys, f.ys) and np.array_equal(g.dx, f.dx)
    assert f.origin == (1587 * 256 - 40, 690 * 256 - 40)
    assert f.line_spacing[0] == f.line_spacing[1]
    # a pixel centre lands on its grid position
    lon, lat = f.lonlat(np.array([17.0]), np.array([101.0]))
    p = f.to_local(lon, lat, [0.0])[0]
    x, y = g.positions(f.cols)
    assert p[0] == pytest.approx(x[17, 101], abs=1e-6) and p[1] == pytest.approx(y[17, 101], abs=1e-6)


def test_enu_frame_agrees_with_the_grid_frame_near_the_centre() -> None:
    """Within a tile the grid frame is the ENU frame up to Earth curvature (d²/2R) and the
    small rotation of meridians; round trips are exact."""
    f = grid.TileFrame.for_tile(13, 1400, 3100, 256)
    lon0, lat0 = f.centre_lonlat
    lon = lon0 + np.array([0.0, 0.01, -0.02, 0.015])
    lat = lat0 + np.array([0.0, 0.01, 0.005, -0.01])
    h = np.array([0.0, 100.0, 2000.0, 50.0])
    enu = f.to_enu(lon, lat, h)
    loc = f.to_local(lon, lat, h)
    d = np.hypot(loc[:, 0], loc[:, 1])
    assert np.all(np.abs(enu[:, :2] - loc[:, :2]) < (2.0 + 1e-3 * d)[:, None])
    assert np.allclose(enu[:, 2] - (h - d**2 / (2 * 6.371e6)), 0.0, atol=0.5)
    back = f.from_enu(enu)
    assert np.allclose(back, np.stack([lon, lat, h], axis=1), atol=1e-6)


def test_tiles_in_bbox() -> None:
    ts = grid.tiles_in_bbox(138.5, 35.2, 138.9, 35.45, 10)
    assert ts == [(10, 905, 404), (10, 906, 404), (10, 907, 404)]  # 906 spans 138.52-138.87 E
