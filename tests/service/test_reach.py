"""Issue 16: a tile's horizons reach the horizon of a low sun, from the near window and the far field
of coarser zooms; against the whole mosaic's exact horizons, and the cache keys that depend on it."""

from __future__ import annotations

import numpy as np
import pytest

from terrashade.compute.geometry import horizon_reach_m
from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.service import facts
from terrashade.service.jobs import reach as rmod, tiles as tj
from terrashade.tiles import demo_dem, grid, halo
from terrashade.tiles.extent import layer_extent
from terrashade.tiles.ingest import ingest
from terrashade.tiles.store import TileStore
from tests import tolerances as tol


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> TileStore:
    s = TileStore(tmp_path_factory.mktemp("reach") / "s.sqlite")
    ingest(demo_dem(), s, "sierra", zooms=(8, 12))
    return s


def test_default_range_is_the_horizon_of_a_low_sun_over_the_relief(store) -> None:
    ext = layer_extent(store, "sierra")
    assert ext is not None and ext.relief > 1000.0
    want = horizon_reach_m(ext.relief, facts.REACH_SUN_ELEVATION_DEG)
    assert rmod.default_radius_m(ext.relief, 0.13) == pytest.approx(want)
    z, x, y = store.dem_tiles("sierra", 12)[10]
    r = rmod.reach(store, "sierra", z, x, y, None, TerrainParams())
    assert r.near_px == halo.NEAR_PX and r.curvature
    assert [lv.frame.z for lv in r.levels] == [11, 10, 9, 8]  # down to the layer's coarsest zoom
    assert r.reach_m == pytest.approx(want, rel=1e-3)
    # the demo layer is 33 km across: the far windows stop where its data does
    top = r.levels[-1].frame
    assert top.rows * top.cols <= (2 * r.reach_px / r.levels[-1].factor + 20) ** 2
    # at the coarsest zoom there is no far field: the near field takes the range, to the data's edge
    coarse = rmod.reach(store, "sierra", *store.dem_tiles("sierra", 8)[0], None, TerrainParams())
    assert coarse.levels == () and coarse.near_px == coarse.reach_px < 200
    short = rmod.reach(store, "sierra", z, x, y, 3000.0, TerrainParams())
    assert short.levels == () and short.near_px == short.reach_px < halo.NEAR_PX and not short.curvature


def test_tiles_match_the_whole_mosaic(store, cl_backend) -> None:
    """2 x 2 tiles' horizons, each from its own near window and far field, against exact horizons of the
    whole z12 mosaic with unlimited range (the issue's bars)."""
    ts = store.dem_tiles("sierra", 12)
    xs, ys = sorted({t[1] for t in ts}), sorted({t[2] for t in ts})
    wf = grid.TileFrame(12, ys[0] * 256, xs[0] * 256, len(ys) * 256, len(xs) * 256, 256)
    whole = halo.assemble_frame(store.fetcher("sierra"), wf, max_fallback=0)
    ref = cl_backend.terrain(whole, tj.frame_grid(wf), "horizon",
                             TerrainParams(directions=8, horizon="exact", curvature=True))
    errs, lit = [], []
    for dy in (1, 2):
        for dx in (2, 3):
            t = (12, xs[dx], ys[dy])
            job = tj.TileJob("horizon", TerrainParams(directions=8, horizon="exact"), fmt="npy")
            w = tj.window_far(tj.tile_task(store, "sierra", *t, job), cl_backend, sun=False)
            assert w.far is not None and w.params.curvature
            out = tj.shade_far(w, job, cl_backend)
            r = ref[:, dy * 256:(dy + 1) * 256, dx * 256:(dx + 1) * 256]
            ok = np.isfinite(r) & np.isfinite(out)
            errs.append(np.abs(out - r)[ok])
            lit.append(((out < 2.0) == (r < 2.0))[ok])
    assert np.concatenate(errs).mean() < tol.FAR_FIELD_MEAN_DEG
    assert np.concatenate(lit).mean() > tol.FAR_FIELD_LIT
    # without the far field the same tiles miss the distant ridges
    t = (12, xs[2], ys[1])
    job = tj.TileJob("horizon", TerrainParams(directions=8, horizon="exact"), fmt="npy")
    h = halo.assemble(store.fetcher("sierra"), *t, size=256, radius_px=halo.NEAR_PX)
    near_only = tj.shade_window(h, job, cl_backend)
    r = ref[:, 256:512, 512:768]
    assert np.nanmean(np.abs(near_only - r)) > 3 * np.concatenate(errs[:1]).mean()


def test_the_reach_is_in_the_cache_key(store, cl_backend) -> None:
    """Tiles with different ranges have different keys, and the key holds the resolved range."""
    z, x, y = store.dem_tiles("sierra", 12)[10]
    a = tj.tile_task(store, "sierra", z, x, y, tj.TileJob("svf", radius_m=None, fmt="npy"))
    b = tj.tile_task(store, "sierra", z, x, y, tj.TileJob("svf", radius_m=8000.0, fmt="npy"))
    assert a.key != b.key and a.inputs["reach"] != b.inputs["reach"]
    res = tj.render_tile(tj.tile_task(store, "sierra", z, x, y, tj.TileJob("svf", radius_m=None, fmt="npy")),
                         cl_backend, use_cache=False)
    assert res.meta["reach"]["far_zooms"] == [11, 10, 9, 8] and res.meta["reach"]["curvature"]
