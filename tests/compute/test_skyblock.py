"""Issue 24 D5: sphere blockers in svf and ao against the analytic solid angle and brute-force direction
sampling; independent of ε; pixels out of reach bit-identical."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrashade.compute.blockers import sky as skyblock
from terrashade.compute.geometry import Grid, sh_azimuths
from tests import tolerances as tol

D = 36


def brute(point: np.ndarray, slopes: np.ndarray, spheres: np.ndarray, normal: np.ndarray | None,
          n_e: int = 1500, n_phi: int = 2880) -> float:
    """What the spheres take from svf (``normal`` None) or ao at one point, by midpoint sampling of the
    hemisphere's directions and a ray–sphere test each: shares nothing with the closed form."""
    e = (np.arange(n_e) + 0.5) / n_e * math.pi - 0.5 * math.pi  # the whole circle of elevations
    phi = (np.arange(n_phi) + 0.5) / n_phi * 2 * math.pi
    ee, pp = np.meshgrid(e, phi, indexing="ij")
    w = np.cos(ee) * (math.pi / n_e) * (2 * math.pi / n_phi)
    om = np.stack([np.cos(ee) * np.cos(pp), np.cos(ee) * np.sin(pp), np.sin(ee)], axis=-1)
    compass = np.mod(0.5 * math.pi - pp, 2 * math.pi)
    k = np.mod(np.rint(compass * D / (2 * math.pi)).astype(int), D)
    sigma = np.arctan(slopes[k])
    vis = ee > sigma
    if normal is None:
        vis &= ee > 0
        weight = w / (2 * math.pi)
    else:
        cosn = om @ normal
        vis &= cosn > 0
        weight = w * cosn / math.pi
    hit = np.zeros(ee.shape, dtype=bool)
    for c in spheres:
        v = c[:3] - point
        b = om @ v
        hit |= (b > 0) & (b * b - (v @ v - c[3] ** 2) >= 0)
    return float(np.sum(np.where(vis & hit, weight, 0.0)))


def one(point, slopes, sphere, normal=None) -> float:
    return float(skyblock.occlusion(np.asarray(point, float)[None], np.asarray(slopes, float)[:, None],
                                    np.asarray(sphere, float), None if normal is None else np.asarray(normal)[None])[0])


@pytest.mark.parametrize("r,d", [(1.0, 2.0), (3.0, 6.0), (5.0, 5.5), (2.0, 40.0)])
def test_foot_of_a_sphere_is_the_closed_form(r: float, d: float) -> None:
    """Directly below a sphere on flat ground: svf √(1 − r²/d²), ao 1 − r²/d²."""
    flat = np.zeros(D)
    occ_svf = one([0, 0, 0], flat, [0, 0, d, r])
    occ_ao = one([0, 0, 0], flat, [0, 0, d, r], [0, 0, 1.0])
    assert abs((1 - occ_svf) - math.sqrt(1 - r * r / (d * d))) < tol.SKY_SPHERE_CLOSED_FORM
    assert abs((1 - occ_ao) - (1 - r * r / (d * d))) < tol.SKY_SPHERE_CLOSED_FORM


@pytest.mark.parametrize("case", [
    ("beside, low", [0.3, -0.2, 0.0], [6.0, 2.0, 1.5, 1.2], None),
    ("beside, high", [0.0, 0.0, 0.0], [2.0, 1.0, 4.0, 1.5], None),
    ("over the zenith", [0.0, 0.0, 0.0], [0.5, -0.4, 3.0, 2.0], None),
    ("ao on a slope", [0.0, 0.0, 0.0], [3.0, -1.0, 2.5, 1.0], [0.3, -0.2, 0.933]),
    ("ao, sphere over the zenith", [0.0, 0.0, 0.0], [0.2, 0.3, 2.0, 1.4], [-0.25, 0.1, 0.96]),
])
def test_against_direction_sampling(case) -> None:
    _name, p, s, n = case
    rng = np.random.default_rng(3)
    slopes = np.tan(np.radians(rng.uniform(-5, 35, D)))
    nn = None if n is None else np.asarray(n) / np.linalg.norm(n)
    got = one(p, slopes, s, nn)
    want = brute(np.asarray(p, float), slopes, np.asarray([s], float), nn)
    assert want > 1e-3
    assert abs(got - want) < tol.SKY_SPHERE_BRUTE


def test_a_sphere_behind_the_terrain_takes_nothing() -> None:
    """The terrain's horizon hides the sphere in its wedges: svf and ao unchanged."""
    slopes = np.zeros(D)
    slopes[:] = np.tan(np.radians(40))  # a 40° wall all round
    low = [10.0, 0.0, 3.0, 2.0]  # seen at about 17°, well under the wall
    assert one([0, 0, 0], slopes, low) == 0.0
    assert one([0, 0, 0], slopes, low, [0, 0, 1.0]) == 0.0


def test_with_spheres_bit_identical_out_of_reach_and_unbiased() -> None:
    """Through the raster function: out of reach bit for bit, at the foot the closed form, and several
    spheres combine without brightening."""
    rows = cols = 81
    g = Grid.regular(rows, 1.0)
    x, y = g.positions(cols)
    pts = np.stack([x, y, np.zeros((rows, cols))], axis=-1)
    slopes = np.zeros((D, rows, cols))
    base = np.ones((rows, cols), dtype=np.float32)
    sph = np.array([[0.0, 0.0, 6.0, 0.5]])  # reaches r / SIN_MIN = 25 m
    out = skyblock.with_spheres(base, pts, slopes, sph)
    far = np.hypot(x, y) > 30
    assert np.array_equal(out[far], base[far]) and out.dtype == base.dtype
    assert abs(out[40, 40] - math.sqrt(1 - 0.25 / 36)) < tol.SKY_SPHERE_CLOSED_FORM
    two = skyblock.with_spheres(base, pts, slopes, np.array([[0.0, 0.0, 6.0, 0.5], [3.0, 0.0, 6.0, 0.5]]))
    assert np.all(two <= out + 1e-7) and two[40, 40] < out[40, 40]


def test_sh_azimuth_convention_matches_the_bands() -> None:
    """A sphere due east takes its shadow from the band whose SH azimuth is 0 (compass 90°)."""
    k_east = int(np.argmin(np.abs(np.mod(sh_azimuths(D), 2 * math.pi))))
    slopes = np.zeros(D)
    slopes[k_east] = 10.0  # only the eastern wedge is walled (84°)
    s = [8.0, 0.0, 1.0, 0.6]
    assert one([0, 0, 0], slopes, s) == 0.0
    slopes[:] = 0.0
    slopes[(k_east + D // 2) % D] = 10.0  # the western wall does not hide it
    assert one([0, 0, 0], slopes, s) > 1e-3


@pytest.mark.parametrize("backend_name", ["numpy", "opencl"])
@pytest.mark.parametrize("product", ["svf", "ao"])
def test_product_at_a_spheres_foot_is_unbiased_and_free_of_eps(backend_name: str, product: str) -> None:
    """The issue's case through the terrain products: one sphere on flat ground; at its foot svf
    √(1 − r²/d²) = 0.866 (the SH log ratio gave 0.904, 0.824 at ε = 0.02) and ao 1 − r²/d², the same at
    every ε."""
    from terrashade.compute.pipeline import terrain
    from terrashade.compute.runtime import backend as bm
    from tests.conftest import OPENCL_DEVICES

    if backend_name == "opencl" and not OPENCL_DEVICES:
        pytest.skip("no OpenCL device (install pyopencl[pocl])")
    be = bm.select(backend_name)
    n = 61
    h = np.zeros((n, n))
    grid = Grid.regular(n, 1.0)
    r, d = 5.0, 10.0
    sp = np.array([[0.0, 0.0, d, r]])
    got = [be.terrain(h, grid, product, terrain.TerrainParams(directions=D, eps=eps), spheres=sp)[0, n // 2, n // 2]
           for eps in (0.02, 0.1, 0.4)]
    want = math.sqrt(1 - r * r / (d * d)) if product == "svf" else 1 - r * r / (d * d)
    assert abs(got[0] - want) < tol.SKY_SPHERE_PRODUCT
    assert max(got) - min(got) == 0.0
