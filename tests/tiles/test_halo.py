"""Halo assembly: placement, wrap, poles, the missing-data rule, and seamless tile-by-tile shading."""

from __future__ import annotations

import numpy as np
import pytest

from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.service.jobs import tiles as tilejobs
from terrashade.tiles import demo_dem, grid, halo
from terrashade.tiles.errors import TileNotFound
from terrashade.tiles.ingest import ingest
from terrashade.tiles.store import TileStore
from tests.terrain import fractal
from tests.tolerances import TILE_SEAM_EXACT, TILE_SEAM_SVF_MAX, TILE_SEAM_SVF_MEAN

S = 256


def _world(z: int, rows: range, cols: range, rng: np.random.Generator, coarse: int = 2):
    """A global raster over tiles ``rows`` × ``cols`` of zoom z (plus coarser zooms by 2x2 means)."""
    n = len(rows) * S
    h = fractal(rng, max(n, len(cols) * S))[: len(rows) * S, : len(cols) * S].astype(np.float32)
    tiles = {}
    for j, ty in enumerate(rows):
        for i, tx in enumerate(cols):
            tiles[(z, tx, ty)] = h[j * S:(j + 1) * S, i * S:(i + 1) * S].copy()
    for k in range(1, coarse + 1):
        f = 1 << k
        for (zz, tx, ty), a in list(tiles.items()):
            if zz != z:
                continue
            px, py = tx >> k, ty >> k
            sub = a.reshape(S // f, f, S // f, f).mean(axis=(1, 3))
            key = (z - k, px, py)
            big = tiles.setdefault(key, np.full((S, S), np.nan, np.float32))
            oy, ox = (ty - (py << k)) * S // f, (tx - (px << k)) * S // f
            big[oy:oy + S // f, ox:ox + S // f] = sub
    return h, tiles


def test_near_tiles_are_placed_exactly(rng) -> None:
    z, rows, cols = 10, range(300, 305), range(500, 505)
    h, tiles = _world(z, rows, cols, rng, coarse=0)
    w = halo.assemble(lambda *t: tiles.get(t), z, 502, 302, size=S, radius_px=200)
    r0, c0 = (302 - 300) * S - 200, (502 - 500) * S - 200
    assert np.array_equal(w.heights, h[r0:r0 + S + 400, c0:c0 + S + 400])
    assert w.meta["complete"] and w.meta["far_zoom"] is None
    assert np.array_equal(w.crop(w.heights), tiles[(z, 502, 302)])


def test_far_field_comes_from_the_coarser_zoom(rng) -> None:
    """Beyond the near ring the window is the zoom z-2 data (4 x 4 means) upsampled bilinearly:
    checked against scipy's linear interpolation of the same means."""
    from scipy.ndimage import map_coordinates

    z, rows, cols = 10, range(296, 312), range(496, 512)  # aligned to zoom-8 tiles (4 x 4 each)
    h, tiles = _world(z, rows, cols, rng, coarse=2)
    w = halo.assemble(lambda *t: tiles.get(t), z, 502, 302, size=S, radius_px=700)
    assert w.meta["far_zoom"] == 8  # k = ceil(log2(700 / 256)) = 2
    r0, c0 = (302 - 296) * S - 700, (502 - 496) * S - 700
    truth = h[r0:r0 + S + 1400, c0:c0 + S + 1400]
    near = slice(700 - S, 700 + 2 * S)
    assert np.array_equal(w.heights[near, near], truth[near, near])  # the 3 x 3 block at full resolution
    means = h.reshape(h.shape[0] // 4, 4, h.shape[1] // 4, 4).mean(axis=(1, 3))
    rr = (r0 + np.arange(truth.shape[0]) + 0.5) / 4 - 0.5
    cc = (c0 + np.arange(truth.shape[1]) + 0.5) / 4 - 0.5
    want = map_coordinates(means.astype(np.float64), np.meshgrid(rr, cc, indexing="ij"), order=1)
    far = np.ones_like(truth, bool)
    far[near, near] = False
    assert np.isfinite(w.heights).all()
    assert np.max(np.abs(w.heights - want)[far]) < 1e-3


def test_missing_neighbours_fill_from_ancestors_then_nan(rng) -> None:
    z, rows, cols = 10, range(300, 305), range(500, 505)
    h, tiles = _world(z, rows, cols, rng, coarse=1)
    del tiles[(z, 503, 302)]
    w = halo.assemble(lambda *t: tiles.get(t), z, 502, 302, size=S, radius_px=100)
    assert not w.meta["complete"]
    assert w.meta["filled"] == [{"tile": [z, 503, 302], "from_zoom": z - 1}]
    east = w.heights[100:100 + S, 100 + S:]
    assert np.isfinite(east).all()
    assert np.mean(np.abs(east - h[2 * S:3 * S, 3 * S:3 * S + 100])) < 5.0
    # no ancestor either: NaN, reported
    only = {k: v for k, v in tiles.items() if k[0] == z and k != (z, 501, 302)}
    w2 = halo.assemble(lambda *t: only.get(t), z, 502, 302, size=S, radius_px=100)
    assert [z, 501, 302] in w2.meta["missing"]
    assert np.isnan(w2.heights[100:100 + S, :100]).all()
    with pytest.raises(TileNotFound):
        halo.assemble(lambda *t: None, z, 502, 302, size=S, radius_px=10)


def test_antimeridian_wrap_and_poles() -> None:
    z = 3
    tiles = {(z, x, y): np.full((S, S), float(10 * x + y), np.float32) for x in range(8) for y in range(8)}
    w = halo.assemble(lambda *t: tiles.get(t), z, 7, 0, size=S, radius_px=50)
    assert np.all(w.heights[50:60, -50:] == 10 * 0 + 0)  # east of x = 7 is x = 0
    assert np.isnan(w.heights[:50]).all() and w.meta["beyond_pole"] and not w.meta["complete"]
    assert w.frame.origin == (-50, 7 * S - 50)


def _shade_tiles(store, layer, z, x0, y0, job, backend):
    out = np.zeros((3 * S, 3 * S), np.float32)
    for j in range(3):
        for i in range(3):
            w = tilejobs.window_far(tilejobs.tile_task(store, layer, z, x0 + i, y0 + j, job), backend)
            out[j * S:(j + 1) * S, i * S:(i + 1) * S] = tilejobs.shade_far(w, job, backend)[0]
    return out


def _shade_mosaic(store, layer, z, x0, y0, job, backend):
    """The 3 x 3 block in one window holding the whole range at full resolution."""
    rch = tilejobs.tile_task(store, layer, z, x0 + 1, y0 + 1, job).reach
    w = halo.assemble(store.fetcher(layer), z, x0, y0, size=rch.size, radius_px=rch.reach_px,
                      near_rings=job.near_rings, nx=3, ny=3)
    return tilejobs.shade_window(w, job, backend, params=rch.params(job.params))[0]


def test_tile_by_tile_equals_the_mosaic_exactly_when_the_halo_holds_everything(tmp_path, rng, cl_backend) -> None:
    """All data lies in a 3 x 3 block; each tile's near rings reach all of it. Per-tile windows and the
    mosaic's window then hold the same terrain, and the shared sweep lines give the same horizons."""
    z, rows, cols = 11, range(700, 703), range(900, 903)
    _, tiles = _world(z, rows, cols, rng, coarse=0)
    store = TileStore(tmp_path / "s.sqlite")
    store.create_layer("block")
    with store.bulk() as w:
        for (zz, x, y), a in tiles.items():
            w.put_dem("block", zz, x, y, a)
    dx, dy = grid.ground_spacing(z, 900, 702)
    job = tilejobs.TileJob("svf", TerrainParams(directions=8), radius_m=2 * S * float(max(dx.max(), dy.max())),
                           near_rings=2)
    tiled = _shade_tiles(store, "block", z, 900, 700, job, cl_backend)
    mosaic = _shade_mosaic(store, "block", z, 900, 700, job, cl_backend)
    assert np.isfinite(tiled).all()
    assert np.max(np.abs(tiled - mosaic)) < TILE_SEAM_EXACT


@pytest.mark.slow  # an accuracy study on real terrain: 10-16 s on 2 cores
def test_tile_by_tile_matches_the_mosaic_on_the_demo_dem(tmp_path, cl_backend) -> None:
    """Real terrain (the bundled Sierra DEM, z12): tiles with the far field of z11 and z10 against the
    mosaic with the whole range at full resolution; seams only from the coarse far field."""
    store = TileStore(tmp_path / "s.sqlite")
    ingest(demo_dem(), store, "sierra", zooms=(10, 12))
    job = tilejobs.TileJob("svf", TerrainParams(directions=16), radius_m=384 * 25.0)
    tiled = _shade_tiles(store, "sierra", 12, 690, 1586, job, cl_backend)
    mosaic = _shade_mosaic(store, "sierra", 12, 690, 1586, job, cl_backend)
    assert np.array_equal(np.isnan(tiled), np.isnan(mosaic)) and np.isfinite(tiled).mean() > 0.99
    d = np.abs(tiled - mosaic)
    assert float(np.nanmax(d)) < TILE_SEAM_SVF_MAX and float(np.nanmean(d)) < TILE_SEAM_SVF_MEAN
    # no seam: the jump across each tile border is the mosaic's jump
    for b in (S - 1, 2 * S - 1):
        for axis in (0, 1):
            jt, jm = (np.abs(np.take(a, b + 1, axis) - np.take(a, b, axis)) for a in (tiled, mosaic))
            assert float(np.nanmax(np.abs(jt - jm))) < TILE_SEAM_SVF_MAX


@pytest.mark.parametrize("z, size", [(12, 256), (16, 256), (14, 512), (3, 256)])
def test_far_plan_covers_the_range_annulus_by_annulus(z: int, size: int) -> None:
    """Issue 16: level ℓ starts where the previous ends (the near field first), each window reaches
    the next start for every receiver, the last the whole range; receivers are the block's pixels."""
    n = 1 << z
    x, y = n // 3, n // 3
    reach = 40_000
    levels = halo.far_plan(z, x, y, size, near_px=128, reach_px=reach)
    s = halo.min_spacing(z, y, size)
    assert [lv.frame.z for lv in levels] == list(range(z - 1, z - 1 - len(levels), -1))
    start = 128 * s
    for lv in levels:
        assert lv.min_dist_m == pytest.approx(start)
        f = lv.frame
        r0, r1, c0, c1 = lv.region
        # the block's pixel centres, in this zoom's pixels, lie inside the receivers' centres
        rr, cc = lv.coords(y * size, size, x * size, size)
        assert rr.min() >= 0 and rr.max() <= r1 - r0 - 1 and cc.min() >= 0 and cc.max() <= c1 - c0 - 1
        # every receiver has the window around it out to the next start (or the range), or the world's edge
        outer = min(2 * start, reach * s)
        room = min(r0, f.rows - r1, c0, f.cols - c1) * lv.factor * s
        clipped = f.row0 == 0 or f.row0 + f.rows == size << f.z or lv is levels[-1] and f.z == 0
        assert room >= outer - 2 * lv.factor * s or clipped
        start *= 2
    assert levels[-1].frame.z == 0 or start >= reach * s
    assert halo.far_plan(z, x, y, size, near_px=128, reach_px=100) == []
