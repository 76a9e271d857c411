"""Shading points on meshes: terrain cast visibility, spheres, kernel against reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrashade.compute.blockers import points as pt
from terrashade.compute.geometry import Grid
from terrashade.compute.horizon import multires as mr, sweeps as hz
from terrashade.compute.sh import basis as sh
from tests.terrain import fractal


@pytest.fixture(scope="module")
def field():
    h = fractal(np.random.default_rng(1), 96)[:80]
    return h, Grid.regular(80, 30.0, 25.0)


def test_points_on_the_surface_see_the_exact_horizons(field) -> None:
    """A point a centimetre above a pixel centre: offset marching ≈ the exact horizon (σ ≥ 0)."""
    h, grid = field
    rr, cc = np.meshgrid(np.arange(15, 65, 7), np.arange(15, 80, 7), indexing="ij")
    rr, cc = rr.ravel(), cc.ravel()
    x, y = grid.positions(96)
    p = np.stack([x[rr, cc], y[rr, cc], h[rr, cc] + 0.01], axis=1)
    t = pt.slopes_reference(h, grid, p, 16)
    # the same march as the terrain's pixel march, from the point's own height
    m = np.maximum(mr.multires_reference(h, grid, 16, radius_m=pt.default_radius(grid, h.shape))[:, rr, cc], 0)
    assert np.abs(t - m).max() < 1e-3  # 1 cm of height over ≥ 25 m
    e = np.maximum(hz.exact_reference(h, grid, 16)[:, rr, cc], 0.0)
    d = np.degrees(np.arctan(t)) - np.degrees(np.arctan(e))
    # this rough synthetic: 1.00° / −0.88°. The exact horizon holds the surface's own slope at the pixel
    # (the limit of its first cell, issue 24), which a march from 1 cm above sampling τ ≥ 1 px misses
    assert np.mean(np.abs(d)) < 1.2 and abs(np.mean(d)) < 1.0


def test_high_points_see_an_open_sky(field) -> None:
    """1 km above the terrain nothing rises above the horizontal: σ = 0, ao ≈ 1 for an upward normal."""
    h, grid = field
    p = np.array([[0.0, 0.0, float(np.nanmax(h)) + 1000.0]])
    assert np.all(pt.slopes_reference(h, grid, p, 16) == 0)
    _, ao = pt.shade_reference(h, grid, p, np.array([[0.0, 0.0, 1.0]]))
    assert ao[0] == pytest.approx(1.0, abs=0.03)  # order-4 SH of the lower-hemisphere step


def test_sphere_overhead_and_self_exclusion(field) -> None:
    h, grid = field
    p = np.array([[0.0, 0.0, float(np.nanmax(h)) + 1000.0]])
    up = np.array([[0.0, 0.0, 1.0]])
    _, open_ao = pt.shade_reference(h, grid, p, up)
    over = np.array([[0.0, 0.0, p[0, 2] + 50.0, 20.0]])
    _, shaded = pt.shade_reference(h, grid, p, up, over)
    assert shaded[0] == pytest.approx(open_ao[0] * (1 - (20 / 50) ** 2), abs=0.02)
    around = np.array([[0.0, 0.0, p[0, 2], 5.0]])  # the point's own mesh: ignored
    _, own = pt.shade_reference(h, grid, p, up, around)
    assert own[0] == pytest.approx(open_ao[0])


def test_kernel_matches_reference(cl_backend, field) -> None:
    h, grid = field
    h = h.copy()
    h[5:8, 5:9] = np.nan
    rng = np.random.default_rng(0)
    n = 300
    r, c = rng.uniform(0, 79, n), rng.uniform(0, 95, n)
    p = np.stack([(c - 47.5) * 30.0, np.interp(r, np.arange(80), grid.ys), 1000 + rng.uniform(-50, 200, n)], 1)
    nrm = rng.normal(size=(n, 3))
    nrm[:, 2] = np.abs(nrm[:, 2])
    sp = np.array([[0, 0, 1200, 40.0], [300, -200, 1100, 25.0], [p[0, 0], p[0, 1], p[0, 2], 5.0]])
    a, aa = pt.shade_reference(h, grid, p, nrm, sp)
    b, bb = pt.shade_opencl(cl_backend.runtime, h, grid, p, nrm, sp)
    assert np.abs(a - b).max() < 2e-5 and np.abs(aa - bb).max() < 5e-6
    assert sh.N_COEFFS == a.shape[1] and math.isfinite(float(aa.sum()))


@pytest.mark.parametrize(
    ("p", "n", "match"),
    [
        (np.zeros((2, 3)), np.zeros((2, 3)), "zero length"),
        (np.full((1, 3), np.nan), np.ones((1, 3)), "finite"),
        (np.zeros((2, 2)), np.ones((2, 2)), r"shape \(N, 3\)"),
    ],
)
def test_bad_points(field, p, n, match: str) -> None:
    h, grid = field
    with pytest.raises(ValueError, match=match):
        pt.shade_reference(h, grid, p, n)
