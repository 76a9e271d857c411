"""Ingest of a georeferenced raster into a DEM tile pyramid."""

from __future__ import annotations

import sqlite3
import warnings

import numpy as np
import pytest
import rasterio
from rasterio.warp import transform
from scipy.ndimage import map_coordinates

from tests.rasters import write_tif
from tiles import demo_dem, grid
from tiles.errors import HeightsOutOfRange, UnreadableDEM, UnsupportedDEM
from tiles.ingest import ingest, native_zoom, parse_zooms
from tiles.store import TileStore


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
    """Tile pixels vs an independent bilinear sample of the source at the pixel centres' lon/lat."""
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
    want = map_coordinates(src, [row - 0.5, col - 0.5], order=1, cval=np.nan).reshape(256, 256)
    d = np.abs(h - want)
    assert np.isfinite(d).mean() > 0.99
    # GDAL widens its bilinear kernel slightly when the target is coarser (30.4 m vs 30 m)
    assert np.nanmedian(d) < 1.0 and np.nanpercentile(d, 99) < 5.0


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
    from compute.terrain import TerrainParams
    from service.jobs import tiles as tilejobs

    s = TileStore(tmp_path / "s.sqlite")
    rep = ingest(demo_dem(), s, "big", zooms=(10, 11), tile_size=512)
    assert s.layer("big").tile_size == 512 and rep.tiles == len(s.dem_tiles("big"))
    z, x, y = max(s.dem_tiles("big", 11), key=lambda t: np.isfinite(s.dem_heights("big", *t)).mean())
    res = tilejobs.render_tile(s, "big", z, x, y, tilejobs.TileJob("svf", TerrainParams(directions=8),
                                                                    radius_m=3000.0), cl_backend)
    assert res.media_type == "image/png" and res.data[:4] == b"\x89PNG"
    assert res.meta["tile_size"] == 512
