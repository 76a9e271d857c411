"""Visibility products from horizons: NLP slices, tent matrices, svf, ao; kernels vs references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrashade.compute import geometry as geo
from terrashade.compute.geometry import Grid
from terrashade.compute.horizon import sweeps as hz, visibility
from terrashade.compute.pipeline import terrain
from terrashade.compute.sh import basis as sh, exp
from tests import tolerances as tol
from tests.shtools import project_below_horizon
from tests.terrain import fractal


def nlp_by_quadrature(sigma: float, n: int = 400) -> np.ndarray:
    """∫_{π/2−σ}^{π} P̂_l(cos θ) sin θ dθ by Gauss–Legendre in θ."""
    x, w = np.polynomial.legendre.leggauss(n)
    lo = math.pi / 2 - sigma
    th = lo + 0.5 * (math.pi - lo) * (x + 1)
    wt = 0.5 * (math.pi - lo) * w * np.sin(th)
    return np.array([np.sum(wt * math.sqrt((2 * l + 1) / 2) * np.polynomial.legendre.Legendre.basis(l)(np.cos(th)))
                     for l in range(4)])


@pytest.mark.parametrize("sigma_deg", [-60, -10, 0, 12.5, 45, 80])
def test_nlp_slice_closed_form(sigma_deg: float) -> None:
    """Technique §7 (a): the talk's closed form, from the slope without trig."""
    s = math.radians(sigma_deg)
    assert np.allclose(visibility.nlp_slice(math.tan(s)), nlp_by_quadrature(s), atol=1e-12)


def test_tent_sum_is_unit() -> None:
    """Σ_j A_j [√2, 0, 0, 0] = UNIT: a horizon at −90° everywhere occludes nothing."""
    for d in (4, 16, 36):
        a = visibility.tent_matrices(d)
        assert np.allclose((a[:, :, 0] * math.sqrt(2)).sum(0), sh.UNIT, atol=1e-12)
        nnz = [np.count_nonzero(a[j]) for j in range(d)]
        assert max(nnz) <= 28 and (d == 4 or max(nnz) == 28)  # fewer on the axes, where sin or cos vanish


def test_constant_horizon_is_exact() -> None:
    """For an azimuth-independent horizon the tent form equals the exact projection."""
    sig = 0.3
    t = np.full((16, 1, 1), math.tan(sig))
    v = visibility.sh_visibility_reference(t, domain="primal")[:, 0, 0]
    truth = sh.UNIT - project_below_horizon(lambda ph: np.full_like(ph, sig))
    assert np.abs(v - truth).max() < 1e-12


def test_primal_close_to_true_visibility() -> None:
    """Technique §4.7: the primal NLP-tent form is within 0.9–2.1% of P[v] for smooth horizons."""
    def sigma(ph):
        return 0.2 + 0.15 * np.cos(ph - 0.3) + 0.1 * np.sin(2 * ph)

    for d in (16, 64):
        t = np.tan(sigma(geo.sh_azimuths(d)))[:, None, None]
        v = visibility.sh_visibility_reference(t, domain="primal")[:, 0, 0]
        truth = sh.UNIT - project_below_horizon(sigma, n_phi=2048)
        assert np.linalg.norm(v - truth) / np.linalg.norm(truth) < 0.021


def test_log_domain_scales_primal_occluder() -> None:
    """logvis = log ε × (UNIT − primal vis): one set of slices, two domains."""
    t = np.random.default_rng(1).normal(0.1, 0.2, size=(16, 3, 3))
    logv = visibility.sh_visibility_reference(t, domain="log", eps=0.3)
    prim = visibility.sh_visibility_reference(t, domain="primal")
    assert np.allclose(logv, math.log(0.3) * (sh.UNIT[:, None, None] - prim), atol=1e-12)


def test_svf_definition() -> None:
    t = np.array([0.0, 1.0, -0.5, math.tan(math.radians(30))])[:, None, None]
    expect = 1 - (0 + math.sin(math.pi / 4) + 0 + 0.5) / 4
    assert visibility.svf_reference(t)[0, 0] == pytest.approx(expect)


def test_ao_flat_and_planes() -> None:
    """AO = 1 wherever nothing rises above the tangent plane, for any tilt."""
    grid = Grid.regular(30, 10.0)
    x, y = grid.positions(30)
    for g in ((0.0, 0.0), (0.3, 0.0), (0.2, -0.4)):
        h = g[0] * x + g[1] * y
        t = hz.exact_reference(h, grid, 16)
        ao = visibility.ao_reference(t, visibility.normals(h, grid))
        assert np.allclose(ao[3:-3, 3:-3], 1.0, atol=1e-9)


def test_ao_closed_form_against_quadrature() -> None:
    """Per-wedge closed form (exact in elevation, midpoint in azimuth) converges to the integral
    of max(n·ω, 0) over the visible set as D grows (tilted normal, varying horizon)."""
    n = np.array([0.3, -0.2, 1.0])
    n /= np.linalg.norm(n)

    def sigma(ph):
        return 0.15 + 0.1 * np.cos(ph - 0.4)

    # reference: fine φ grid × Gauss–Legendre in elevation above max(σ, tangent plane)
    ph = (np.arange(4096) + 0.5) * 2 * math.pi / 4096
    x, w = np.polynomial.legendre.leggauss(64)
    a = n[0] * np.cos(ph) + n[1] * np.sin(ph)
    lo = np.maximum(sigma(ph), np.arctan2(-a, n[2]))
    e = lo[:, None] + 0.5 * (math.pi / 2 - lo)[:, None] * (x + 1)
    we = 0.5 * (math.pi / 2 - lo)[:, None] * w
    integrand = (a[:, None] * np.cos(e) + n[2] * np.sin(e)) * np.cos(e)
    truth = np.sum(integrand * we) * (2 * math.pi / 4096) / math.pi
    errs = []
    for d in (16, 64, 256):
        t = np.tan(sigma(geo.sh_azimuths(d)))[:, None, None]
        errs.append(abs(visibility.ao_reference(t, n[:, None, None])[0, 0] - truth))
    assert errs[2] < 1e-5 and errs[1] < errs[0] / 10  # second order in 1/D


def test_normals_convention() -> None:
    """A plane rising to the east tilts the normal west; rising north tilts it south."""
    grid = Grid.regular(5, 10.0)
    x, y = grid.positions(5)
    n = visibility.normals(0.5 * x, grid)[:, 2, 2]
    assert n[0] < 0 and abs(n[1]) < 1e-12
    n = visibility.normals(0.5 * y, grid)[:, 2, 2]
    assert n[1] < 0 and abs(n[0]) < 1e-12
    assert n[2] == pytest.approx(1 / math.sqrt(1.25))


@pytest.fixture(scope="module")
def field() -> tuple[np.ndarray, Grid]:
    h = fractal(np.random.default_rng(2), 64)[:48]
    h[5:8, 40:44] = np.nan
    return h, Grid.regular(48, 20.0, 30.0)


@pytest.mark.parametrize("product", terrain.PRODUCTS)
@pytest.mark.parametrize("mode", ["exact", "multires-lines", "multires-pixels"])
def test_backends_agree_on_products(cl_backend, field, product: str, mode: str) -> None:
    """The OpenCL route (slopes kept on the device) matches the float64 numpy route."""
    h, grid = field
    if mode == "multires-pixels":  # beside nodata a float32 tap may fall on the other side of a hole
        h = np.nan_to_num(h, nan=1000.0)
    horizon, _, march = mode.partition("-")
    params = terrain.TerrainParams(directions=12, horizon=horizon, radius_m=600.0, vis_domain="log",
                                   march=march or "lines")
    a = terrain.shade_terrain_reference(h, grid, product, params)
    b = cl_backend.terrain(h, grid, product, params)
    assert a.shape == b.shape == (terrain.product_bands(product, params),) + h.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    atol = {"svf": tol.F32_PRODUCT, "ao": tol.F32_PRODUCT, "horizon": 1e-3}.get(product, tol.F32_SH_VIS)
    assert np.nanmax(np.abs(a - b)) < atol


def test_vis_log_route_is_exp_of_logvis(field) -> None:
    h, grid = field
    p = terrain.TerrainParams(directions=8, vis_domain="log")
    logv = terrain.shade_terrain_reference(h, grid, "logvis", p)
    vis = terrain.shade_terrain_reference(h, grid, "vis", p)
    ok = np.isfinite(logv[0])
    assert np.allclose(np.moveaxis(vis[:, ok], 0, -1), exp.sh_exp(np.moveaxis(logv[:, ok], 0, -1)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"directions": 0}, "directions"),
        ({"horizon": "fast"}, "horizon mode"),
        ({"radius_m": -5.0}, "radius"),
        ({"radius_m": float("nan")}, "radius"),
        ({"eps": 1.5}, "eps"),
        ({"refraction": 1.0}, "refraction"),
        ({"vis_domain": "both"}, "vis domain"),
    ],
)
def test_params_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        terrain.TerrainParams(**kwargs)
