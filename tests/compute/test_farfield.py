"""Far-field horizons (issue 16): the delayed-insertion hull sweep against brute force, the kernel
against the reference, and near field + far field against the whole raster's exact horizons."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrashade.compute import geometry as geo
from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid
from terrashade.compute.horizon import farfield as ff, sweeps as hz
from tests import tolerances as tol
from tests.terrain import fractal


@pytest.fixture(scope="module")
def field() -> tuple[np.ndarray, Grid]:
    """A 80 x 88 fractal with anisotropic spacing and a nodata hole."""
    h = fractal(np.random.default_rng(16), 88)[:80]
    h[30:33, 40:45] = np.nan
    return h, Grid.regular(80, 30.0, 25.0)


def _brute(hl: np.ndarray, s: np.ndarray, a: float, inv2r: float) -> np.ndarray:
    """Max slope from every line point to every valid point at least ``a`` ahead (NaN: none)."""
    out = np.full(hl.shape, np.nan)
    for li in range(hl.shape[0]):
        for j in range(hl.shape[1]):
            if not np.isfinite(hl[li, j]):
                continue
            d = s[li] - s[li, j]
            ok = np.isfinite(hl[li]) & (d >= a)
            if ok.any():
                out[li, j] = np.max((hl[li, ok] - hl[li, j] - d[ok] ** 2 * inv2r) / d[ok])
    return out


@pytest.mark.parametrize("az_deg", [0.0, 17.0, 90.0, 133.0, 225.0, 301.0])
@pytest.mark.parametrize("curvature", [False, True])
def test_delayed_insertion_equals_brute_force(field: tuple[np.ndarray, Grid], az_deg: float,
                                              curvature: bool) -> None:
    """At every line point, u − h·w is the maximum slope to the points at least a ahead, exactly."""
    h, g = field
    sl = hz.sweep_lines(math.radians(az_deg), h.shape, g)
    hl, s = hz.line_points(h, g, sl)
    inv2r = geo.curvature_inv2r(curvature) * 2000.0  # exaggerated so that curvature changes the maxima
    u, w = ff.far_lines_reference(hl, s, sl.forward, 400.0, inv2r)
    want = _brute(hl, s, 400.0, inv2r)
    assert np.array_equal(np.isfinite(u), np.isfinite(want))
    ok = np.isfinite(want)
    assert np.max(np.abs((u - hl * w)[ok] - want[ok])) < tol.SWEEP_EQUALS_BRUTE_FORCE
    assert np.all(w[ok] > 0) and np.all(1.0 / w[ok] >= 400.0 - 1e-9)


def test_near_and_far_make_the_whole(field: tuple[np.ndarray, Grid]) -> None:
    """The split the tiles use: exact horizons of a window N pixels around a block, raised by the far
    field beyond N pixels of the whole raster (at the same resolution), are the whole raster's. On
    the grid axes, where each pixel lies on a sweep line; between lines the max of two interpolations
    is not the interpolation of the maxima (the tiles' benchmark measures that with the rest)."""
    h, g = field
    h = np.nan_to_num(h, nan=float(np.nanmean(h)))
    d, n = 4, 12
    whole = hz.exact_reference(h, g, d)
    r0, r1, c0, c1 = 30, 50, 34, 60
    sub = h[r0 - n:r1 + n, c0 - n:c1 + n]
    gs = Grid.from_spacing(g.dx[r0 - n:r1 + n], np.full(sub.shape[0], abs(g.mean_dy)), origin=(r0 - n, c0 - n),
                           line_spacing=g.nominal_spacing)
    near = hz.exact_reference(sub, gs, d)
    a = n * min(float(g.dx.min()), abs(g.mean_dy))
    u, w = ff.far_reference(h, g, geo.compass_azimuths(d), min_dist_m=a, region=(r0, r1, c0, c1), curvature=False)
    far = ff.FarField((ff.FarLevelField(u, w, (1.0, 0.0), (1.0, 0.0)),), (n, r1 - r0, n, c1 - c0))
    lifted = ff.lift_reference(near, far, sub)[:, n:-n, n:-n]
    assert np.max(np.abs(lifted - whole[:, r0:r1, c0:c1])) < tol.SPLIT_EQUALS_WHOLE


def test_kernel_matches_reference(cl_backend, field: tuple[np.ndarray, Grid]) -> None:
    """horizon.cl:horizon_far against far_reference on a region, curvature on."""
    h, g = field
    azs = np.radians(np.arange(0.0, 360.0, 22.5) + 3.0)
    reg = (10, 70, 8, 80)
    u, w = ff.far_reference(h, g, azs, min_dist_m=500.0, region=reg)
    uk, wk = cl_backend.far_field(h, g, azs, 500.0, reg)
    hh = h[reg[0]:reg[1], reg[2]:reg[3]]
    t, tk = u - hh * w, uk - hh * wk
    assert np.array_equal(np.isfinite(t), np.isfinite(tk))
    err = np.abs(t - tk)[np.isfinite(t)]
    assert np.quantile(err, 0.999) < tol.F32_FAR_SLOPE
    assert err.max() < tol.F32_FAR_TIES


def _far_field(rng: np.random.Generator, d: int, shape: tuple[int, int]) -> ff.FarField:
    """Two levels of random (u, w) over a block, with NaN holes (nothing beyond)."""
    levels = []
    for f in (2, 4):
        n, m = shape[0] // f + 2, shape[1] // f + 2
        u = rng.normal(10.0, 2.0, (d, n, m))
        w = rng.uniform(1e-3, 1e-2, (d, n, m))
        u[:, :2] = np.nan
        levels.append(ff.FarLevelField(u, w, (1.0 / f, 0.3), (1.0 / f, 0.6)))
    return ff.FarField(tuple(levels), (5, shape[0] - 12, 7, shape[1] - 10))


def test_lift_kernel_matches_reference(cl_backend, field: tuple[np.ndarray, Grid]) -> None:
    """horizon.cl:horizon_far_lift against lift_reference, through the pipeline: NaN levels add nothing,
    nodata stays NaN, pixels off the block keep the near field."""
    from terrashade.compute.pipeline.terrain import TerrainParams
    from terrashade.compute.runtime.backend import NumpyBackend

    h, g = field
    params = TerrainParams(directions=4, horizon="exact")
    far = _far_field(np.random.default_rng(3), 4, h.shape)
    got = cl_backend.terrain(h, g, "horizon", params, far=far)
    want = NumpyBackend().terrain(h, g, "horizon", params, far=far)
    ok = np.isfinite(want)
    assert np.array_equal(ok, np.isfinite(got))
    assert np.max(np.abs(got[ok] - want[ok])) < 1e-3  # degrees, float32
    plain = NumpyBackend().terrain(h, g, "horizon", params)
    r0, nr, c0, nc = far.block
    off = np.ones(h.shape, bool)
    off[r0:r0 + nr, c0:c0 + nc] = False
    assert np.array_equal(want[:, off], plain[:, off], equal_nan=True)
    assert np.all(want[ok] >= plain[ok] - 1e-9) and np.any(want[ok] > plain[ok] + 0.1)


@pytest.mark.parametrize("mode", ["exact", "multires"])
def test_receivers_give_the_whole_raster_products_cut(cl_backend, field: tuple[np.ndarray, Grid], mode: str) -> None:
    """A block of receivers with a far field: every terrain and render product of the block equals the whole
    raster's cut to it (the tile job shades its tile only, not its halo), on both backends."""
    from terrashade.compute.pipeline.terrain import TerrainParams
    from terrashade.compute.runtime.backend import NumpyBackend
    from terrashade.compute.shading.lighting import Lighting, cie_sky
    from terrashade.compute.shading.shade import Material
    from terrashade.compute.shading.sun import SunPosition

    h, g = field
    params = TerrainParams(directions=4, horizon=mode)
    far = _far_field(np.random.default_rng(3), 4, h.shape)
    blk = (far.block[0] - 2, far.block[1] + 4, far.block[2] - 3, far.block[3] + 3)  # holds the far field's
    sun = SunPosition(200.0, 12.0)
    sun_far = _far_field(np.random.default_rng(4), 1, h.shape)
    light, mat = Lighting(cie_sky(4, sun, 0.3), sun, np.ones(3)), Material(specular=0.2)

    def cut(a: np.ndarray) -> np.ndarray:
        return a[..., blk[0]:blk[0] + blk[1], blk[2]:blk[2] + blk[3]]

    for be in (cl_backend, NumpyBackend()):
        for product in ("horizon", "svf", "ao", "vis"):
            got = be.terrain(h, g, product, params, far=far, receivers=blk)
            assert np.array_equal(got, cut(be.terrain(h, g, product, params, far=far)), equal_nan=True), product
        for product in ("shaded", "transfer"):
            got = be.render(h, g, product, params, light, mat, far=far, sun_far=sun_far, receivers=blk)
            want = be.render(h, g, product, params, light, mat, far=far, sun_far=sun_far)
            assert np.array_equal(got, cut(want), equal_nan=True), product
        edge = (0, 9, h.shape[1] - 20, 20)  # a corner block: its normals' one-sided differences too
        got = be.render(h, g, "shaded", params, light, mat, receivers=edge)
        want = be.render(h, g, "shaded", params, light, mat)[:, :9, -20:]
        assert np.array_equal(got, want, equal_nan=True)
    if mode == "exact":  # (a march runs over the whole raster and is cut: any block will do)
        with pytest.raises(InvalidParameter, match="starts before"):
                cl_backend.terrain(h, g, "svf", params, far=far, receivers=(far.block[0] + 1, 5, far.block[2], 5))


def test_a_far_field_with_the_wrong_directions_is_refused(field: tuple[np.ndarray, Grid]) -> None:
    h, _ = field
    far = _far_field(np.random.default_rng(4), 3, h.shape)
    with pytest.raises(InvalidParameter):
        ff.lift_reference(np.zeros((4, *h.shape)), far, h)


def test_to_fine_moves_the_receiver_height() -> None:
    """A receiver h' above the coarse one sees t = u − h'·w; taps without a value are left out."""
    u = np.array([[[1.0, 2.0], [np.nan, 4.0]]])
    w = np.array([[[0.01, 0.01], [np.nan, 0.02]]])
    t = ff.to_fine(u, w, np.array([0.0, 0.5]), np.array([0.0, 1.0]), np.array([[10.0, 20.0], [0.0, 0.0]]))
    assert t[0, 0, 0] == pytest.approx(1.0 - 10.0 * 0.01)
    assert t[0, 0, 1] == pytest.approx(2.0 - 20.0 * 0.01)
    assert t[0, 1, 0] == pytest.approx(1.0)  # the NaN tap is dropped, the other renormalised
    assert t[0, 1, 1] == pytest.approx(3.0)


def test_bad_regions_and_distances_are_refused(field: tuple[np.ndarray, Grid]) -> None:
    h, g = field
    with pytest.raises(InvalidParameter):
        ff.far_reference(h, g, np.zeros(1), min_dist_m=100.0, region=(0, 100, 0, 10))
    with pytest.raises(InvalidParameter):
        ff.far_reference(h, g, np.zeros(1), min_dist_m=-1.0, region=(0, 10, 0, 10))
    with pytest.raises(InvalidParameter):
        ff.lift(np.zeros((2, 3, 3)), np.zeros((1, 3, 3)))


@pytest.mark.parametrize("relief", [0.0, 200.0, 3000.0, 8800.0])
@pytest.mark.parametrize("elevation", [0.5, 1.0, 4.0])
def test_horizon_reach_is_where_the_relief_drops_below_the_sun(relief: float, elevation: float) -> None:
    """At the reach d, terrain ``relief`` above a receiver stands exactly at the sun's elevation once
    Earth curvature has lowered it: relief − d²/2R = d·tan e."""
    d = geo.horizon_reach_m(relief, elevation)
    r = geo.effective_radius()
    assert relief - d * d / (2 * r) == pytest.approx(d * math.tan(math.radians(elevation)), abs=1e-6)
    with pytest.raises(InvalidParameter):
        geo.horizon_reach_m(-1.0)
