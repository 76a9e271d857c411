"""Ingest of a georeferenced raster into a DEM tile pyramid."""

from __future__ import annotations

import sqlite3
import warnings

import numpy as np
import pytest
import rasterio
from rasterio.warp import transform
from scipy.ndimage import map_coordinates

from terrashade.tiles import demo_dem, grid
from terrashade.tiles.errors import HeightsOutOfRange, UnreadableDEM, UnsupportedDEM
from terrashade.tiles.ingest import ingest, native_zoom, parse_zooms
from terrashade.tiles.store import TileStore
from tests.rasters import write_tif


@pytest.fixture(scope="module")
def sierra(tmp_path_factory) -> TileStore:
    s = TileStore(tmp_path_factory.mktemp("ingest") / "s.sqlite")
    rep = ingest(demo_dem(), s, "sierra", zooms=(10, 12))
    assert (rep.minzoom, rep.maxzoom, rep.written) == (10, 12, rep.tiles)
    return s


@pytest.fixture
def sierra_copy(sierra, tmp_path) -> TileStore:
    """A copy of the module's store, for a test that writes (the shared one stays as built)."""
    dst = sqlite3.connect(tmp_path / "copy.sqlite")
    try:
        sierra._conn().backup(dst)
    finally:
        dst.close()
    return TileStore(tmp_path / "copy.sqlite")


def test_native_zoom_of_the_demo_dem() -> None:
    with rasterio.open(demo_dem()) as ds:
        assert native_zoom(ds, 256) == 12  # 30 m at 37.4 N; z12 pixels are 30.4 m there
        assert native_zoom(ds, 512) == 11


def test_finest_zoom_samples_the_source(sierra) -> None:
    """Tile pixels vs an independent cubic-spline sample of the source at the pixel centres' lon/lat
    (GDAL's bilinear, blurred on this grid turned 14° from the tiles', misses by a median 0.6 m,
    p99 5.2 m; its cubic by 0.22 m, p99 2.2 m)."""
    with rasterio.open(demo_dem()) as ds:
        src = ds.read(1).astype(np.float64)
        src[src == ds.nodata] = np.nan
        crs, inv = ds.crs, ~ds.transform
    f = grid.TileFrame.for_tile(12, 691, 1587)
    h = sierra.dem_heights("sierra", 12, 691, 1587)
    r, c = np.meshgrid(np.arange(256.0), np.arange(256.0), indexing="ij")
    lon, lat = f.lonlat(r.ravel(), c.ravel())
    x, y = transform("EPSG:4326", crs, lon.tolist(), lat.tolist())
    col, row = inv * (np.array(x), np.array(y))
    want = map_coordinates(src, [row - 0.5, col - 0.5], order=3, cval=np.nan).reshape(256, 256)
    d = np.abs(h - want)
    assert np.isfinite(d).mean() > 0.99
    assert np.nanmedian(d) < 0.4 and np.nanpercentile(d, 99) < 3.5


def _rotated_waves(tmp_path, turn: float = 14.0):
    """A GeoTIFF of three smooth waves (5-9 px wavelengths) on an EPSG:3857 grid turned ``turn``
    degrees, its pixels 0.995 of z12's, around z12 tile (x, y) near 10° E, 5° N; and the heights
    as a function of Web Mercator metres."""
    from affine import Affine

    _, x, y = grid.tile_for(10.0, 5.0, 12)
    res = grid.pixel_size_m(12)
    cx = (x * 256 + 128) * res - grid.ORIGIN_SHIFT
    cy = grid.ORIGIN_SHIFT - (y * 256 + 128) * res
    n = 400
    t = Affine.translation(cx, cy) * Affine.rotation(turn) * Affine.scale(0.995 * res, -0.995 * res) * \
        Affine.translation(-n / 2, -n / 2)
    waves = [(7.0, 20.0, 40.0), (5.0, 110.0, 15.0), (9.0, 65.0, 25.0)]  # wavelength (px), heading (°), amplitude

    def height(mx, my):
        out = np.full(np.shape(mx), 1000.0)
        for lam, d, a in waves:
            k = 2 * np.pi / (lam * res)
            out += a * np.sin(k * (np.cos(np.radians(d)) * mx + np.sin(np.radians(d)) * my))
        return out

    c, r = np.meshgrid(np.arange(n) + 0.5, np.arange(n) + 0.5)
    mx, my = t * (c, r)
    path = write_tif(tmp_path / "waves.tif", height(mx, my).astype(np.float32), crs="EPSG:3857", transform=t)
    return path, (x, y), height


def _slope_stats(h: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Relative RMS error of the slope field (central differences, per pixel) and its roughness
    (energy of second differences along both diagonals) over the truth's."""
    def slope(a):
        gy, gx = np.gradient(a.astype(np.float64))
        return np.hypot(gx, gy)[4:-4, 4:-4]

    def rough(s):
        c = s[1:-1, 1:-1]
        return float(np.mean((s[2:, 2:] - 2 * c + s[:-2, :-2]) ** 2 + (s[2:, :-2] - 2 * c + s[:-2, 2:]) ** 2))

    s, t = slope(h), slope(truth)
    return float(np.sqrt(np.mean((s - t) ** 2) / np.mean(t ** 2))), rough(s) / rough(t)


def test_tiles_keep_the_slopes_of_a_turned_source_grid(tmp_path) -> None:
    """Smooth waves on a grid turned 14° against the tiles' at nearly their resolution: the stored
    tile's slope field matches the one of the exact heights (relative RMS error 0.02, roughness
    0.97), where GDAL's bilinear blurs and cross-hatches it (0.105, 0.83)."""
    from terrashade.tiles.ingest import open_raster, reproject_window

    path, (x, y), height = _rotated_waves(tmp_path)
    res = grid.pixel_size_m(12)
    j, i = np.meshgrid(np.arange(256) + 0.5, np.arange(256) + 0.5)
    truth = height((x * 256 + j) * res - grid.ORIGIN_SHIFT, grid.ORIGIN_SHIFT - (y * 256 + i) * res)
    s = TileStore(tmp_path / "s.sqlite")
    ingest(path, s, "waves", zooms=(12, 12))
    err, rough = _slope_stats(s.dem_heights("waves", 12, x, y), truth)
    assert err < 0.05 and 0.93 < rough < 1.07, (err, rough)
    with open_raster(path) as ds:
        err, rough = _slope_stats(reproject_window(ds, grid.TileFrame.for_tile(12, x, y), resampling="bilinear"),
                                  truth)
    assert err > 0.08 and rough < 0.9, (err, rough)  # what the bounds catch


def test_coarser_zooms_average_their_children(sierra) -> None:
    p = sierra.dem_heights("sierra", 11, 345, 793)
    m = np.full((256, 256), np.nan)
    for x in (690, 691):
        for y in (1586, 1587):
            a = sierra.dem_heights("sierra", 12, x, y)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN blocks outside the raster
                m[(y - 1586) * 128:(y - 1585) * 128, (x - 690) * 128:(x - 689) * 128] = \
                    np.nanmean(a.reshape(128, 2, 128, 2), axis=(1, 3))
    assert np.allclose(p, m, equal_nan=True, atol=1e-3)


def test_re_ingest_writes_nothing_new(sierra_copy) -> None:
    clock = sierra_copy.clock
    rep = ingest(demo_dem(), sierra_copy, "sierra", zooms=(10, 12))
    assert rep.written == 0 and rep.unchanged == rep.tiles and sierra_copy.clock == clock


def test_layer_covers_the_raster(sierra) -> None:
    s = sierra.layer_summary("sierra")
    w, so, e, n = s["bounds"]
    assert w <= -119.47 and e >= -119.02 and so <= 37.27 and n >= 37.62
    assert (s["minzoom"], s["maxzoom"]) == (10, 12)


def test_bad_rasters_write_nothing(tmp_path) -> None:
    s = TileStore(tmp_path / "s.sqlite")
    with pytest.raises(UnreadableDEM):
        ingest(tmp_path / "missing.tif", s, "x", zooms=(5, 6))
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"II*\x00garbage" * 10)
    with pytest.raises(UnreadableDEM):
        ingest(junk, s, "x", zooms=(5, 6))
    plain = write_tif(tmp_path / "plain.tif", np.zeros((8, 8), np.float32), crs=None)
    with pytest.raises(UnsupportedDEM, match="georeference"):
        ingest(plain, s, "x", zooms=(5, 6))
    absurd = write_tif(tmp_path / "absurd.tif", np.full((64, 64), 20000.0, np.float32))
    with pytest.raises(HeightsOutOfRange):
        ingest(absurd, s, "y", zooms=(10, 12))
    empty = write_tif(tmp_path / "empty.tif", np.full((64, 64), -9999.0, np.float32), nodata=-9999.0)
    with pytest.raises(UnsupportedDEM, match="nodata"):
        ingest(empty, s, "z", zooms=(10, 11))
    assert s.layers() == []
    assert s.clock == 0


def test_parse_zooms() -> None:
    assert parse_zooms("8-12", 0) == (8, 12) and parse_zooms("9", 0) == (9, 9) and parse_zooms(None, 12) == (8, 12)
    for bad in ("12-8", "a", "1-2-3", "30"):
        with pytest.raises(ValueError):
            parse_zooms(bad, 0)


def test_512_pixel_tiles_ingest_and_shade(tmp_path, cl_backend) -> None:
    from terrashade.compute.pipeline.terrain import TerrainParams
    from terrashade.service.jobs import tiles as tilejobs

    s = TileStore(tmp_path / "s.sqlite")
    rep = ingest(demo_dem(), s, "big", zooms=(10, 11), tile_size=512)
    assert s.layer("big").tile_size == 512 and rep.tiles == len(s.dem_tiles("big"))
    z, x, y = max(s.dem_tiles("big", 11), key=lambda t: np.isfinite(s.dem_heights("big", *t)).mean())
    job = tilejobs.TileJob("svf", TerrainParams(directions=8), radius_m=3000.0)
    res = tilejobs.render_tile(tilejobs.tile_task(s, "big", z, x, y, job), cl_backend)
    assert res.media_type == "image/png" and res.data[:4] == b"\x89PNG"
    assert res.meta["tile_size"] == 512
