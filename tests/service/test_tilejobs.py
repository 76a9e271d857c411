"""Tile jobs: store → halo → compute, the result cache and the cached HF log-SH under blockers."""

from __future__ import annotations

import numpy as np
import pytest

from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.service.jobs import shadows, tiles as tilejobs
from terrashade.tiles import demo_dem, grid
from terrashade.tiles.ingest import ingest
from terrashade.tiles.store import TileStore, array_from_bytes

TILE = (12, 691, 1587)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> TileStore:
    s = TileStore(tmp_path_factory.mktemp("jobs") / "s.sqlite")
    ingest(demo_dem(), s, "sierra", zooms=(11, 12))
    return s


def _sphere_over(store, t, d_row=128, d_col=128, above=60.0, r=40.0) -> dict:
    f = grid.TileFrame.for_tile(*t)
    lon, lat = f.lonlat(np.array([float(d_row)]), np.array([float(d_col)]))
    h = store.dem_heights("sierra", *t)[d_row, d_col]
    return {"id": "a", "lon": float(lon[0]), "lat": float(lat[0]), "height_m": float(h + above), "radius_m": r}


class Counting:
    """A backend wrapper counting the horizon (terrain) passes."""

    def __init__(self, inner) -> None:
        self.inner, self.terrain_calls = inner, 0
        self.name = inner.name

    def terrain(self, *a, **k):
        self.terrain_calls += 1
        return self.inner.terrain(*a, **k)

    def cast(self, *a, **k):
        return self.inner.cast(*a, **k)

    def __getattr__(self, name):  # the far field, the sun's horizon, render: the inner backend's
        return getattr(self.inner, name)


def test_blocker_pass_equals_the_window_route(store, cl_backend) -> None:
    """Cached HF log-SH + spheres on the tile = the full pipeline with spheres over the window."""
    job = tilejobs.TileJob("vis", TerrainParams(directions=16, vis_domain="log"), radius_m=3000.0)
    s = [_sphere_over(store, TILE)]
    got = tilejobs.blocker_pass(tilejobs.tile_task(store, "sierra", *TILE, job), cl_backend, s)
    w = tilejobs.window(tilejobs.tile_task(store, "sierra", *TILE, job))
    want = tilejobs.shade_window(w, job, cl_backend, tilejobs.spheres_in_frame(w.frame, s))
    assert got.shape == want.shape == (16, 256, 256)
    assert np.nanmax(np.abs(got - want)) < 1e-3
    clear = tilejobs.shade_window(w, job, cl_backend)
    assert np.nanmax(np.abs(got[0] - clear[0])) > 0.05  # the sphere does shade the tile


def test_a_moved_blocker_reruns_only_blockers_and_exponentiation(store, cl_backend) -> None:
    be = Counting(cl_backend)
    job = tilejobs.TileJob("vis", TerrainParams(directions=8, vis_domain="log"), radius_m=2000.0, fmt="npy")
    s1 = [_sphere_over(store, TILE, 100, 100)]
    store.put_blockers("air", s1, shadows.blocker_footprints(s1))
    r1 = tilejobs.render_tile(tilejobs.tile_task(store, "sierra", *TILE, job, "air"), be)
    assert be.terrain_calls == 1 and not r1.cached and r1.meta["blockers"] == 1
    s2 = [_sphere_over(store, TILE, 150, 160)]
    fp = shadows.blocker_footprints(s1) + shadows.blocker_footprints(s2)
    store.put_blockers("air", s2, fp)
    stale = store.stale_for_blockers("air", fp)
    assert (TILE[1], TILE[2]) in {(r.x, r.y) for r in stale}
    r2 = tilejobs.render_tile(tilejobs.tile_task(store, "sierra", *TILE, job, "air"), be)
    assert be.terrain_calls == 1 and not r2.cached  # HF log-SH from the cache, blockers re-run
    a1, a2 = array_from_bytes(r1.data), array_from_bytes(r2.data)
    assert np.nanmax(np.abs(a1 - a2)) > 0.05
    r3 = tilejobs.render_tile(tilejobs.tile_task(store, "sierra", *TILE, job, "air"), be)
    assert r3.cached and r3.data == r2.data
    # a DEM change inside the window invalidates the HF cache too
    h = store.dem_heights("sierra", 12, 692, 1587)
    store.put_dem("sierra", 12, 692, 1587, h + 50.0, allow_nodata=True)
    assert (TILE[1], TILE[2]) in {(r.x, r.y) for r in store.stale_for_dem("sierra", 12, 692, 1587)}
    tilejobs.render_tile(tilejobs.tile_task(store, "sierra", *TILE, job, "air"), be)
    assert be.terrain_calls == 2
    store.put_dem("sierra", 12, 692, 1587, h, allow_nodata=True)


def test_result_cache_hits_and_misses(store, cl_backend) -> None:
    be = Counting(cl_backend)
    job = tilejobs.TileJob("svf", TerrainParams(directions=8), radius_m=1500.0)
    a = tilejobs.render_tile(tilejobs.tile_task(store, "sierra", 12, 690, 1587, job), be)
    b = tilejobs.render_tile(tilejobs.tile_task(store, "sierra", 12, 690, 1587, job), be)
    assert not a.cached and b.cached and a.data == b.data and be.terrain_calls == 1
    other = tilejobs.TileJob("svf", TerrainParams(directions=16), radius_m=1500.0)
    assert not tilejobs.render_tile(tilejobs.tile_task(store, "sierra", 12, 690, 1587, other), be).cached


def test_bad_jobs() -> None:
    with pytest.raises(ValueError, match="product"):
        tilejobs.TileJob("hillshade")
    with pytest.raises(ValueError, match="needs lighting"):
        tilejobs.TileJob("shaded")
    with pytest.raises(ValueError, match="encoded as"):
        tilejobs.TileJob("vis", fmt="png")
    with pytest.raises(ValueError, match="radius"):
        tilejobs.TileJob("svf", radius_m=-1.0)


@pytest.mark.parametrize("product", ["shaded", "transfer"])
def test_render_blocker_pass_equals_the_window_route(store, cl_backend, product) -> None:
    """Shaded and transfer tiles with blockers from the cached HF log-SH, the cached sun sweep and
    the cached tile without blockers equal the whole pipeline over the window with the spheres in
    it, which follows the same rule (the primal picture carrying the log route's shadow)."""
    from terrashade.compute.shading.lighting import Lighting, cie_sky
    from terrashade.compute.shading.shade import Material
    from terrashade.compute.shading.sun import SunPosition
    from tests.tolerances import F32_SHADE_SUN_SPHERES

    sun = SunPosition(150.0, 25.0)
    job = tilejobs.TileJob(product, TerrainParams(directions=16), Lighting(cie_sky(12, sun, 0.25), sun, 1.0),
                           Material(0.5), radius_m=3000.0, fmt="npy")
    s = [_sphere_over(store, TILE, 120, 140, above=40.0, r=30.0)]
    got = tilejobs.blocker_pass(tilejobs.tile_task(store, "sierra", *TILE, job), cl_backend, s)
    w = tilejobs.window(tilejobs.tile_task(store, "sierra", *TILE, job))
    want = tilejobs.shade_window(w, job, cl_backend, tilejobs.spheres_in_frame(w.frame, s))  # the rule, whole
    clear = tilejobs.shade_window(w, job, cl_backend)
    scale = float(np.nanmax(np.abs(want)))
    assert got.shape == want.shape
    assert np.nanmax(np.abs(got - want)) / scale < F32_SHADE_SUN_SPHERES
    assert np.nanmax(np.abs(want - clear)) / scale > 0.02  # the blocker shows


@pytest.mark.parametrize("product", ["svf", "ao"])
def test_sky_blocker_pass_is_the_closed_form_over_the_tiles_own_horizons(store, cl_backend, product) -> None:
    """Issue 24 D5: a tile's svf/ao with a blocker is its window's terrain pass with the sphere's solid
    angle above the horizons in closed form: equal to the compute core's on the same horizons, out of
    reach the tile without blockers to the bit, and never brighter."""
    from terrashade.compute.blockers import sky as skyblock
    from terrashade.compute.blockers.spheres import terrain_points
    from terrashade.compute.horizon.visibility import normals

    job = tilejobs.TileJob(product, TerrainParams(directions=16), radius_m=3000.0, fmt="npy")
    s = [_sphere_over(store, TILE, 128, 128, above=300.0)]  # in a valley: above most of its reach
    got = tilejobs.blocker_pass(tilejobs.tile_task(store, "sierra", *TILE, job), cl_backend, s)
    w = tilejobs.window_far(tilejobs.tile_task(store, "sierra", *TILE, job), cl_backend, sun=False)
    g = tilejobs.frame_grid(w.halo.frame)
    params = w.params
    slopes = np.tan(np.radians(cl_backend.terrain(w.halo.heights, g, "horizon", params, far=w.far)))
    base = cl_backend.terrain(w.halo.heights, g, product, params, far=w.far)[0]
    sph = tilejobs.spheres_in_frame(w.halo.frame, s)
    nrm = normals(w.halo.heights, g) if product == "ao" else None
    want = w.halo.crop(skyblock.with_spheres(base, terrain_points(w.halo.heights, g), slopes, sph, nrm)[None])
    clear = tilejobs.terrain_bands(tilejobs.tile_task(store, "sierra", *TILE, job), cl_backend)
    assert got.shape == clear.shape == (1, 256, 256)
    assert np.nanmax(np.abs(got - want)) < 2e-4  # horizons read back as degrees (float32) here
    moved = got != clear
    assert 0.01 < moved.mean() < 0.9 and np.all(got <= clear + 1e-7)
    assert float(np.nanmax(clear - got)) > 0.01
