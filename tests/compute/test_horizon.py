"""Horizons: exact sweep and multires march against brute force; kernels against references."""

from __future__ import annotations

import math

import numpy as np
import pyopencl as cl
import pytest

from terrashade.compute import geometry as geo
from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid
from terrashade.compute.horizon import multires as mr, sweeps as hz
from tests import tolerances as tol
from tests.terrain import fractal
from tests.truth import lines_brute_force, own_point_lines_brute_force, ray_march_oracle


@pytest.fixture(scope="module")
def field() -> tuple[np.ndarray, Grid]:
    """A 64×72 fractal terrain with anisotropic spacing (dx = 30 m, dy = 25 m) and a nodata hole."""
    h = fractal(np.random.default_rng(5), 72)[:64]
    h[20:23, 30:34] = np.nan
    return h, Grid.regular(64, 30.0, 25.0)


def deg(t: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan(t))


def test_azimuth_convention() -> None:
    """Band k looks at compass azimuth 360k/D clockwise from north; φ = 90° − A."""
    assert np.allclose(np.degrees(geo.compass_azimuths(4)), [0, 90, 180, 270])
    assert np.allclose(np.degrees(geo.sh_azimuths(4)), [90, 0, -90, -180])


def test_tilted_plane_is_analytic() -> None:
    """On a plane rising to the east with slope g, the horizon towards azimuth A is atan(g sin A)."""
    g = 0.2
    grid = Grid.regular(40, 10.0)
    x, _ = grid.positions(50)
    h = g * x
    t = hz.exact_reference(h, grid, 8)
    az = geo.compass_azimuths(8)
    for k in range(8):
        inner = t[k, 5:-5, 5:-5]
        rising = g * math.sin(az[k])
        if rising > 1e-9:
            assert np.allclose(inner, rising, atol=1e-9)
        else:  # falling or level: the plane itself, seen just ahead, is the horizon
            assert np.allclose(inner[np.isfinite(inner)], rising, atol=1e-9)


def test_single_peak_shadow() -> None:
    """A 100 m pillar 10 pixels north of a receiver subtends atan(100/(10·dy)) towards north."""
    h = np.zeros((41, 41))
    h[10, 20] = 100.0
    grid = Grid.regular(41, 20.0, 20.0)
    t = hz.exact_reference(h, grid, 4)
    assert t[0, 20, 20] == pytest.approx(100.0 / 200.0)
    assert t[2, 20, 20] == pytest.approx(0.0)  # south: flat


def test_near_field_equals_the_ray_oracle(field) -> None:
    """The near field is the pixel's own ray over the bilinear surface, maximised in closed form per cell:
    equal to the independent oracle cut at the same reach (nodata cells excluded by both)."""
    h, grid = field
    for curvature in (False, True):
        inv2r = geo.curvature_inv2r(curvature)
        for k, az in enumerate(geo.compass_azimuths(12)):
            sl = hz.sweep_lines(float(az), h.shape, grid)
            near = hz.near_reference(geo.check_height(h, grid).astype(np.float64), grid, sl, inv2r, hz.NEAR_STEPS)
            near = np.where(np.isinf(near), 0.0, near)
            near[~np.isfinite(h)] = np.nan
            want = ray_march_oracle(h, grid, azimuths=np.array([math.degrees(az)]), curvature=curvature,
                                    max_px=hz.NEAR_STEPS)[0]
            assert np.array_equal(np.isnan(near), np.isnan(want))
            assert np.nanmax(np.abs(near - want)) < tol.NEAR_EQUALS_RAY_ORACLE, (curvature, k)


def test_far_field_equals_every_line_point(field) -> None:
    """The hull with delayed insertion, queried from each pixel's own point, only skips points that cannot
    be the maximum: identical to trying every point of the two lines beyond the near field."""
    h, grid = field
    for curvature in (False, True):
        inv2r = geo.curvature_inv2r(curvature)
        for az in geo.compass_azimuths(12):
            sl = hz.sweep_lines(float(az), h.shape, grid)
            a = hz.near_min_dist(sl, grid, hz.NEAR_STEPS)
            tg = hz.far_reference(geo.check_height(h, grid).astype(np.float64), grid, sl, inv2r, a)
            got = (tg.t_a, tg.t_b)
            want = own_point_lines_brute_force(geo.check_height(h, grid).astype(np.float64), grid, sl, a, inv2r)
            for g, w in zip(got, want, strict=True):
                assert np.array_equal(np.isnan(g), np.isnan(w))
                assert np.nanmax(np.abs(g - w)) < tol.SWEEP_EQUALS_BRUTE_FORCE


@pytest.fixture(scope="module")
def smooth_field() -> tuple[np.ndarray, Grid]:
    """A 96×96 fractal of rms slope 0.25 on a 30 × 25 m grid."""
    return fractal(np.random.default_rng(5), 96, rms_slope=0.25), Grid.regular(96, 30.0, 25.0)


def test_exact_equals_the_ray_oracle_along_the_axes(smooth_field) -> None:
    """Along rows and columns every pixel's ray is a sweep line: exact to round-off at any range."""
    h, grid = smooth_field
    a = deg(hz.exact_reference(h, grid, 4))
    b = deg(ray_march_oracle(h, grid, 4))
    assert np.nanmax(np.abs(a - b)) < 1e-9


def test_exact_against_the_ray_oracle_off_the_axes(smooth_field) -> None:
    """Off the axes the far field samples the pixel's own ray where its two sweep lines' hulls put the
    tangent: mean |Δσ| 0.006° on this rough synthetic (16 directions; the line-blended sweep before
    issue 24: 0.89° against a 0.25-px march), and never above the oracle."""
    h, grid = smooth_field
    got, want = hz.exact_reference(h, grid, 16), ray_march_oracle(h, grid, 16)
    assert np.nanmax(got - want) < tol.NEVER_ABOVE_THE_ORACLE
    d = (deg(got) - deg(want))[:, 2:-2, 2:-2]
    assert np.mean(np.abs(d)) < 0.02


def test_curvature_lowers_distant_horizons() -> None:
    """A 500 m ridge 30 km away drops by d²/(2R_eff) = 61 m (k = 0.13): slope (500−61)/30000."""
    h = np.zeros((3, 1201))
    h[:, -1] = 500.0
    grid = Grid.regular(3, 25.0)
    t = hz.exact_reference(h, grid, 4, curvature=True)
    d = 1200 * 25.0
    expect = (500.0 - d * d / (2 * geo.effective_radius(0.13))) / d
    assert t[1, 1, 0] == pytest.approx(expect, rel=1e-9)
    assert hz.exact_reference(h, grid, 4)[1, 1, 0] == pytest.approx(500.0 / d)


def test_negative_horizons_kept() -> None:
    """On a cone's summit every horizon falls below the horizontal."""
    grid = Grid.regular(41, 10.0)
    x, y = grid.positions(41)
    h = -0.3 * np.hypot(x, y)
    t = hz.exact_reference(h, grid, 8)
    assert np.all(t[:, 20, 20] < -0.25)


def test_nodata_is_nan_and_never_occludes(field) -> None:
    h, grid = field
    t = hz.exact_reference(h, grid, 8)
    assert np.all(np.isnan(t[:, ~np.isfinite(h)]))
    assert np.all(np.isfinite(t[:, np.isfinite(h)]))


@pytest.mark.parametrize("march", [mr.multires_lines_reference, mr.multires_reference])
def test_multires_vs_exact_at_equal_radius(march) -> None:
    """Issue 3 bar on a synthetic fractal (the real DEMs are in test_real_dems.py)."""
    h = fractal(np.random.default_rng(9), 128, rms_slope=0.3)
    grid = Grid.regular(128, 30.0)
    radius = 1500.0
    m = deg(march(h, grid, 8, radius_m=radius))
    e = deg(lines_brute_force(h, grid, 8, radius_m=radius))
    d = (m - e)[:, 8:-8, 8:-8]
    assert np.mean(np.abs(d)) <= tol.MULTIRES_MEAN_DEG
    assert abs(np.mean(d)) <= tol.MULTIRES_BIAS_DEG


def test_multires_schedule() -> None:
    s = mr.PIXEL_SCHEDULE
    taus = s.taus(128)
    assert len(taus) == 15 and taus[0] == 1 and taus[-1] == 128  # 2 per octave out to R
    assert list(s.levels(np.array([1.0, 8.0, 16.0, 22.6274]), 8)[:3]) == [0.0, 0.0, 1.0]
    assert list(mr.LINE_SCHEDULE.levels(np.array([1.0, 4.0, 8.0]), 8)) == [0.0, 0.0, 1.0]
    with pytest.raises(ValueError, match="at least one pixel"):
        s.taus(0.5)


@pytest.mark.parametrize("bad", [0, -3, 5000, 2.5])
def test_bad_direction_counts(bad) -> None:
    with pytest.raises(ValueError, match="directions must be an integer"):
        hz.exact_reference(np.zeros((4, 4)), Grid.regular(4, 1.0), bad)


def test_bad_rasters() -> None:
    with pytest.raises(ValueError, match="2-D"):
        hz.exact_reference(np.zeros(5), Grid.regular(5, 1.0))
    with pytest.raises(ValueError, match="spacings"):
        hz.exact_reference(np.zeros((5, 5)), Grid.regular(4, 1.0))
    with pytest.raises(ValueError, match="positive"):
        Grid.regular(5, -1.0).check((5, 5))


def test_window_uses_the_whole_rasters_lines(smooth_field) -> None:
    """A window (origin, whole-raster line spacing) sweeps the whole raster's lines: wherever the
    horizon lies within the window's halo, window and whole raster agree exactly."""
    h, grid = smooth_field
    whole = hz.exact_reference(h, grid, 8)
    near = lines_brute_force(h, grid, 8, radius_m=20 * 25.0)  # horizons within 20 px
    r0, r1, c0, c1 = 20, 80, 14, 90
    win = Grid.from_spacing(grid.dx[r0:r1], np.full(r1 - r0, 25.0), origin=(r0, c0),
                            line_spacing=grid.nominal_spacing)
    part = hz.exact_reference(h[r0:r1, c0:c1], win, 8)
    core = (slice(None), slice(20, -20), slice(20, -20))
    local = np.abs(whole - near)[:, r0:r1, c0:c1][core] < tol.SWEEP_EQUALS_BRUTE_FORCE
    assert local.mean() > 0.3
    assert np.abs(part[core] - whole[:, r0:r1, c0:c1][core])[local].max() < tol.WINDOW_EQUALS_WHOLE


# --- kernels --------------------------------------------------------------------------------------


def test_exact_kernel_matches_reference(cl_backend, field) -> None:
    h, grid = field
    for curvature in (False, True):
        a = hz.exact_reference(h, grid, 16, curvature=curvature)
        b = hz.exact_opencl(cl_backend.runtime, h, grid, 16, curvature=curvature)
        assert np.array_equal(np.isnan(a), np.isnan(b))
        assert np.nanmax(np.abs(a - b)) < tol.F32_SLOPE


@pytest.mark.parametrize("block", [(0, 1, 0, 1), (10, 40, 23, 41), (30, 1, 0, 72), (0, 64, 71, 1)])
def test_a_block_of_receivers_is_the_whole_raster_cut(cl_backend, field, block) -> None:
    """Receivers (a tile inside its halo): the sweeps cross the whole raster, only the block asks; the kernel's
    block equals the whole raster's horizons there bit for bit, and the reference's is its cut."""
    h, grid = field
    h = h.copy()
    h[40:43, 30:36] = np.nan
    r0, nr, c0, nc = block
    whole = hz.exact_opencl(cl_backend.runtime, h, grid, 12, curvature=True)
    got = hz.exact_opencl(cl_backend.runtime, h, grid, 12, curvature=True, receivers=block)
    assert got.shape == (12, nr, nc)
    assert np.array_equal(got, whole[:, r0:r0 + nr, c0:c0 + nc], equal_nan=True)
    ref = hz.exact_reference(h[:64, :64], Grid.regular(64, 25.0), 4, receivers=(3, 20, 5, 30))
    assert np.array_equal(ref, hz.exact_reference(h[:64, :64], Grid.regular(64, 25.0), 4)[:, 3:23, 5:35],
                          equal_nan=True)


@pytest.mark.parametrize("block", [(0, 0, 0, 5), (-1, 3, 0, 3), (0, 3, 90, 10), (2.5, 3, 0, 3)])
def test_a_block_outside_the_raster_is_refused(field, block) -> None:
    h, grid = field
    with pytest.raises(InvalidParameter, match="not a block"):
        hz.exact_reference(h, grid, 4, receivers=block)


def test_receivers_on_narrow_columns_insert_as_the_whole_raster(cl_backend) -> None:
    """Columns a third as wide as rows are high: along a line the queries' positions are not monotone, so a
    pixel outside the block must still insert the points due at its own position, as in the whole raster
    (a block whose outside pixels skipped the insertion differed at one pixel-direction here)."""
    h = fractal(np.random.default_rng(5), 96)[:80].astype(np.float32)
    grid = Grid.regular(80, 10.0, 30.0)
    whole = hz.exact_opencl(cl_backend.runtime, h, grid, 16)
    for r0, nr, c0, nc in [(10, 40, 23, 41), (20, 30, 20, 30), (5, 60, 40, 50), (30, 20, 10, 70)]:
        got = hz.exact_opencl(cl_backend.runtime, h, grid, 16, receivers=(r0, nr, c0, nc))
        assert np.array_equal(got, whole[:, r0:r0 + nr, c0:c0 + nc], equal_nan=True)


def test_a_near_field_longer_than_the_sweeps_ring_is_refused(cl_backend, field) -> None:
    """The far sweep keeps its visited points in a 64-step ring: the near field must stay well inside it."""
    h, grid = field
    with pytest.raises(InvalidParameter, match="near_steps must be 1 to 24"):
        hz.exact_opencl(cl_backend.runtime, h, grid, 4, near_steps=25)


@pytest.mark.parametrize("with_hole", [False, True])
def test_multires_lines_kernel_matches_reference(cl_backend, field, with_hole: bool) -> None:
    h, grid = field
    if not with_hole:
        h = np.nan_to_num(h, nan=1000.0)
    for curvature in (False, True):
        a = mr.multires_lines_reference(h, grid, 12, radius_m=1200.0, curvature=curvature)
        d = mr.multires_lines_opencl_buffer(cl_backend.runtime, h, grid, 12, radius_m=1200.0, curvature=curvature)
        b = np.empty(a.shape, np.float32)
        cl.enqueue_copy(cl_backend.runtime.queue, b, d)
        assert np.array_equal(np.isnan(a), np.isnan(b))
        assert np.nanmax(np.abs(a - b)) < tol.F32_SLOPE


@pytest.mark.parametrize("with_hole", [False, True])
def test_multires_kernel_matches_reference(cl_backend, field, with_hole: bool) -> None:
    h, grid = field
    if not with_hole:
        h = np.nan_to_num(h, nan=1000.0)
    a = mr.multires_reference(h, grid, 8, radius_m=1200.0)
    d = mr.multires_opencl_buffer(cl_backend.runtime, h, grid, 8, radius_m=1200.0)
    b = np.empty(a.shape, np.float32)
    cl.enqueue_copy(cl_backend.runtime.queue, b, d)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    diff = np.abs(a - b)[np.isfinite(a)]
    # beside nodata a float32 sample can land on the other side of a hole's edge: allow 0.1% of pixels
    assert np.mean(diff < tol.F32_SLOPE) > (tol.MULTIRES_F32_HOLE_PIXELS if with_hole else 1.0 - 1e-12)


# --- sharp features against the independent per-pixel oracle (issue 24) ----------------------------


def sharp_scenes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """1 m synthetic DSMs with sharp edges: ``{name: (height, mask of the flat top)}``."""
    n = 64
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    c = (n - 1) / 2
    out = {}
    for ang in (0.0, 17.0, 30.0, 45.0):  # an 18 m flat-roofed block, walls turned off the axes
        a = math.radians(ang)
        u = (xx - c) * math.cos(a) + (yy - c) * math.sin(a)
        v = -(xx - c) * math.sin(a) + (yy - c) * math.cos(a)
        roof = (np.abs(u) <= 11.0) & (np.abs(v) <= 7.0)
        out[f"building {ang:g}°"] = (np.where(roof, 18.0, 0.0), roof)
    mesa = np.hypot(xx - c, yy - c) <= 12.0
    out["mesa"] = (np.where(mesa, 25.0, 0.0), mesa)
    cliff = xx * 0.9 + yy * 0.4 > 40.0  # a 30 m cliff, its edge turned off the axes
    out["cliff"] = (np.where(cliff, 30.0, 0.0) + 0.05 * xx, np.zeros_like(cliff))
    out["V valley"] = (0.6 * np.abs((xx - c) * 0.8 + (yy - c) * 0.6), np.zeros((n, n), dtype=bool))
    tower = np.maximum(np.abs(xx - 20.0), np.abs(yy - 41.0)) <= 1.0  # 3 × 3 px, 40 m
    out["tower"] = (np.where(tower, 40.0, 0.0), np.zeros((n, n), dtype=bool))
    return out


@pytest.mark.parametrize("name", list(sharp_scenes()))
def test_sharp_features_against_the_ray_oracle(name: str) -> None:
    """Every pixel and direction of each scene against the oracle: flat tops never see above their
    plane, and the whole grid stays within the stated tolerances (tests/tolerances.py)."""
    h, top = sharp_scenes()[name]
    grid = Grid.regular(h.shape[0], 1.0)
    got = deg(hz.exact_reference(h, grid, 16))
    want = deg(ray_march_oracle(h, grid, 16))
    if top.any():
        assert got[:, top].max() <= tol.SHARP_ROOF_DEG
        assert want[:, top].max() <= 1e-9
    assert np.max(got - want) < tol.NEVER_ABOVE_THE_ORACLE_DEG
    err = np.abs(got - want)
    assert err.mean() <= tol.SHARP_MEAN_DEG, err.mean()
    assert np.percentile(err, 99) <= tol.SHARP_P99_DEG, np.percentile(err, 99)


def test_the_old_line_blend_fails_the_roof_check() -> None:
    """The check can fail: blending the two lines' horizons (each from its own line point, the sweep
    before issue 24) puts roof-edge pixels of a turned block under a horizon of tens of degrees."""
    h, top = sharp_scenes()["building 17°"]
    grid = Grid.regular(h.shape[0], 1.0)
    blended = np.stack([hz.gather_lines(np.where(np.isfinite(b), b, np.nan), sl, h.shape, h) for sl, b in
                        ((sl, lines_brute_force_line_t(h, grid, sl)) for sl in
                         (hz.sweep_lines(float(az), h.shape, grid) for az in geo.compass_azimuths(16)))])
    assert deg(blended)[:, top].max() > 30.0


def lines_brute_force_line_t(h: np.ndarray, grid: Grid, sl: hz.SweepLines) -> np.ndarray:
    """Every line point's horizon along its own line (brute force), ``(n_lines, Lm)``."""
    hl, s = hz.line_points(h.astype(np.float64), grid, sl)
    lm = hl.shape[1]
    best = np.full(hl.shape, -np.inf)
    for q in range(lm):
        d = s[:, q:q + 1] - s
        with np.errstate(invalid="ignore", divide="ignore"):
            rise = hl[:, q:q + 1] - hl
            slope = np.where((d > 0) & np.isfinite(hl[:, q:q + 1]), rise / np.where(d > 0, d, 1), -np.inf)
        best = np.maximum(best, slope)
    best[np.isinf(best)] = 0.0
    best[~np.isfinite(hl)] = np.nan
    return best
