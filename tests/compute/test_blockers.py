"""Sphere blockers: the fitted table, one sphere against the analytic cap, many spheres against
exact binary visibility from ray tests."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrashade.compute.blockers import spheres as blockers
from terrashade.compute.geometry import Grid
from terrashade.compute.sh import basis as sh, exp
from tests import tolerances as tol
from tests.shtools import random_unit


def ray_visibility_projection(p: np.ndarray, spheres: np.ndarray, n_z: int = 96, n_phi: int = 192) -> np.ndarray:
    """P[v] at p: v(ω) = 0 where the ray p + tω hits a sphere, by quadrature over the sphere."""
    dirs, w = sh.sphere_quadrature(n_z, n_phi)
    v = np.ones(len(dirs))
    for c in spheres:
        oc = c[:3] - p
        b = dirs @ oc
        disc = b * b - (oc @ oc - c[3] ** 2)
        v[(disc >= 0) & (b > 0)] = 0.0
    return (sh.eval_basis(dirs) * (v * w)[:, None]).sum(0)


def rel_l2(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_table_reproduces_cap_visibility() -> None:
    """sh_exp(z(θ)) = P[v_cap] through the runtime exponentiator: exact to 50°, ≤ 8% beyond."""
    deg, zs, res = blockers.table()
    assert deg[0] == 0 and deg[-1] == 90 and np.all(zs[0] == 0)
    for d in (3.0, 17.5, 33.25, 49.0):
        i = int(np.argmin(np.abs(deg - d)))
        th = math.radians(deg[i])
        got = exp.sh_exp(sh.zh_to_sh(zs[i]))
        truth = sh.UNIT - sh.zh_to_sh(sh.cap_zh(th))
        assert np.linalg.norm(got - truth) <= 6e-3 * np.linalg.norm(truth - sh.UNIT)
    assert res[deg <= 50].max() < 6e-3 and res.max() < 0.09


def test_table_matches_a_fresh_fit() -> None:
    """Entries refitted from their predecessor agree with the checked-in table (the regenerator)."""
    deg, zs, _ = blockers.table()
    for i in (8, 60, 120, 200):
        z, _ = blockers.fit_entry(math.radians(deg[i]), zs[i - 1])
        assert np.allclose(z, zs[i], rtol=1e-5, atol=1e-8)


def test_small_caps_match_the_technique_table() -> None:
    """Below 20° the runtime and the exp* fits coincide: technique §5.2's 5° and 15° rows."""
    z5 = blockers.log_zh(math.sin(math.radians(5)))
    z15 = blockers.log_zh(math.sin(math.radians(15)))
    assert np.allclose(z5, [-0.006847, -0.011793, -0.015140, -0.017764], atol=2e-5)
    assert np.allclose(z15, [-0.068493, -0.113582, -0.139767, -0.153609], atol=1e-3)


@pytest.mark.parametrize("theta_deg", [8.0, 20.0, 35.0, 48.0])
def test_one_sphere_above_a_plane_is_the_analytic_cap(theta_deg: float) -> None:
    """Directly under a sphere: visible fraction 1 − (1 − cos θ_b)/2, cosine-weighted AO 1 − sin² θ_b."""
    th = math.radians(theta_deg)
    d = 10.0
    sphere = np.array([[0.0, 0.0, d, d * math.sin(th)]])
    up = np.array([[0.0, 0.0, 1.0]])
    f = blockers.log_visibility_reference(np.zeros((1, 3)), up, sphere)[0]
    v = exp.sh_exp(f)
    assert v[0] / sh.SQRT_4PI == pytest.approx(1 - (1 - math.cos(th)) / 2, abs=1e-4)
    ao = v @ sh.zh_to_sh(sh.clamped_cosine_zh()) / math.pi
    assert ao == pytest.approx(1 - math.sin(th) ** 2, abs=0.015)  # order-4 clamped cosine
    # the talk's log ε = 1e-3 closed form over-darkens small blockers
    talk = exp.sh_exp(blockers.log_visibility_reference(np.zeros((1, 3)), up, sphere, model="talk")[0])
    if theta_deg < 30:
        assert abs(talk[0] / sh.SQRT_4PI - (1 - (1 - math.cos(th)) / 2)) > 10 * abs(v[0] / sh.SQRT_4PI - (
            1 - (1 - math.cos(th)) / 2))


def test_overlapping_spheres_against_ray_tests() -> None:
    """Technique §5.2 errors: fitted logs with 2 and 8 overlapping spheres against exact P[v]."""
    rng = np.random.default_rng(12)
    errs = {2: [], 8: []}
    for b in errs:
        for _ in range(12):
            centres = random_unit(rng, b) * rng.uniform(3, 8, (b, 1))
            centres[:, 2] = np.abs(centres[:, 2]) + 0.5
            spheres = np.hstack([centres, rng.uniform(0.3, 1.5, (b, 1))])
            f = blockers.log_visibility_reference(np.zeros((1, 3)), None, spheres)[0]
            errs[b].append(rel_l2(exp.sh_exp(f), ray_visibility_projection(np.zeros(3), spheres)))
    assert np.mean(errs[2]) <= tol.SPHERE_TWO
    assert np.mean(errs[8]) <= tol.SPHERE_EIGHT


def test_ratio_attenuation_helps_the_talk_model_only() -> None:
    """The talk's solid-angle weighting against overlap: measured, kept as an option (off)."""
    rng = np.random.default_rng(12)
    err = {}
    for _ in range(10):
        c = random_unit(rng, 24) * rng.uniform(2, 5, (24, 1))
        c[:, 2] = np.abs(c[:, 2]) + 0.5
        s = np.hstack([c, rng.uniform(0.5, 1.5, (24, 1))])
        truth = ray_visibility_projection(np.zeros(3), s)
        for model in ("fitted", "talk"):
            for att in (False, True):
                f = blockers.log_visibility_reference(np.zeros((1, 3)), None, s, model=model, ratio_attenuation=att)
                err.setdefault((model, att), []).append(rel_l2(exp.sh_exp(f[0]), truth))
    m = {k: np.mean(v) for k, v in err.items()}
    assert m["talk", True] < m["talk", False]
    assert m["fitted", False] < m["talk", True]  # the fitted logs beat the attenuated closed form
    assert m["fitted", False] <= m["fitted", True] * 1.02


def test_culling() -> None:
    up = np.array([[0.0, 0.0, 1.0]])
    origin = np.zeros((1, 3))
    below = np.array([[0.0, 0.0, -5.0, 1.0]])
    assert np.all(blockers.log_visibility_reference(origin, up, below) == 0)  # wholly below the plane
    tiny = np.array([[0.0, 0.0, 100.0, 1.0]])  # r/d = 0.01 < SIN_MIN
    assert np.all(blockers.log_visibility_reference(origin, up, tiny) == 0)
    around = np.array([[0.0, 0.0, 0.5, 2.0]])  # the receiver is inside
    assert np.all(blockers.log_visibility_reference(origin, up, around, inside="skip") == 0)
    clamp = blockers.log_visibility_reference(origin, up, around, inside="clamp")[0]
    assert np.allclose(clamp, sh.rotate_zh(blockers.log_zh(1.0), [0, 0, 1]))


@pytest.mark.parametrize(
    ("spheres", "match"),
    [
        (np.array([[0, 0, 1, -1.0]]), "sphere 0"),
        (np.array([[0, 0, 1, 1.0], [0, np.nan, 1, 1.0]]), "sphere 1"),
        (np.array([[0, 0, 1, 0.0]]), "radius positive"),
        (np.zeros((2, 3)), r"shape \(M, 4\)"),
    ],
)
def test_bad_spheres(spheres: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        blockers.log_visibility_reference(np.zeros((1, 3)), None, spheres)


# --- cast onto the terrain ------------------------------------------------------------------------

from terrashade.compute.horizon import sweeps as hz, visibility as vis  # noqa: E402
from tests.terrain import fractal  # noqa: E402


@pytest.fixture(scope="module")
def scene():
    h = fractal(np.random.default_rng(1), 96)[:80]
    h[10:12, 10:13] = np.nan
    grid = Grid.regular(80, 30.0, 25.0)
    hf = vis.sh_visibility_reference(hz.exact_reference(h, grid, 16), domain="log", eps=0.4)
    pts = blockers.terrain_points(h, grid)
    rng = np.random.default_rng(0)
    sp = []
    for _ in range(25):
        r, c = rng.integers(0, 80), rng.integers(0, 96)
        sp.append([pts[r, c, 0], pts[r, c, 1], np.nan_to_num(h[r, c], nan=1000.0) + rng.uniform(20, 200),
                   rng.uniform(5, 40)])
    return h, grid, hf, np.array(sp)


@pytest.mark.parametrize("output", blockers.CAST_OUTPUTS)
def test_cast_kernel_matches_reference(cl_backend, scene, output: str) -> None:
    """Binned OpenCL cast equals the unbinned float64 reference (binning never drops a sphere)."""
    h, grid, hf, sp = scene
    a = blockers.cast_reference(h, grid, hf, sp, output)
    b = blockers.cast_opencl(cl_backend.runtime, h, grid, hf, sp, output)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b)) < {"logvis": 5e-5, "vis": 2e-5, "ao": 5e-6}[output]


def test_bins_cover_every_reach(scene) -> None:
    h, grid, _, sp = scene
    start, items, bx = blockers.bin_spheres(sp, grid, h.shape)
    pts = blockers.terrain_points(h, grid)
    for i, s in enumerate(sp):
        reach = np.linalg.norm(pts[..., :2] - s[:2], axis=-1) <= s[3] / blockers.SIN_MIN
        rr, cc = np.nonzero(reach)
        for b in set(zip(rr // blockers.BIN_SIZE, cc // blockers.BIN_SIZE, strict=True)):
            k = b[0] * bx + b[1]
            assert i in items[start[k] : start[k + 1]]


@pytest.mark.parametrize("backend_name", ["numpy", "opencl"])
def test_ao_with_blockers_never_brightens(scene, backend_name: str) -> None:
    """ao with blockers = the terrain's exact ao × the SH shadow ratio: out of reach it is the
    terrain's ao to the bit, nowhere brighter (regression: the SH-route ao was up to 0.23
    brighter than the exact ao in steep terrain, 2026-12)."""
    from terrashade.compute.pipeline import terrain
    from terrashade.compute.runtime import backend as bm
    from tests.conftest import OPENCL_DEVICES

    if backend_name == "opencl" and not OPENCL_DEVICES:
        pytest.skip("no OpenCL device (install pyopencl[pocl])")
    h, grid, _, sp = scene
    be = bm.select(backend_name)
    p = terrain.TerrainParams(directions=16)
    base = be.terrain(h, grid, "ao", p)
    with_b = be.terrain(h, grid, "ao", p, spheres=sp)
    d = base - with_b
    assert np.nanmin(d) >= -1e-6 and np.nanmax(d) > 0.01
    far = np.array([[1e6, 1e6, 0.0, 1.0]])
    assert np.allclose(be.terrain(h, grid, "ao", p, spheres=far), base, equal_nan=True, atol=1e-7)


def test_sphere_over_flat_ground_darkens_ao_analytically() -> None:
    """Flat ground, one sphere overhead: ao = 1 − sin² θ_b under it, 1 far away; never brighter."""
    h = np.zeros((41, 41))
    grid = Grid.regular(41, 10.0)
    hf = vis.sh_visibility_reference(hz.exact_reference(h, grid, 16), domain="log", eps=0.4)
    sphere = np.array([[0.0, 0.0, 50.0, 20.0]])
    ao = blockers.cast_reference(h, grid, hf, sphere, "ao")[0]
    base = blockers.cast_reference(h, grid, hf, np.zeros((0, 4)), "ao")[0]
    th = math.asin(20.0 / 50.0)
    assert ao[20, 20] == pytest.approx(base[20, 20] * (1 - math.sin(th) ** 2), abs=0.02)
    assert np.all(ao <= base + 1e-9)
    from terrashade.compute.pipeline import terrain

    exact = terrain.shade_terrain_reference(h, grid, "ao", terrain.TerrainParams(), spheres=sphere)[0]
    assert exact[20, 20] == pytest.approx(1 - math.sin(th) ** 2, abs=0.02)  # flat: terrain ao is 1


@pytest.mark.parametrize("backend_name", ["numpy", "opencl"])
@pytest.mark.parametrize("vis_domain", ["primal", "log"])
@pytest.mark.parametrize("product", ["vis", "logvis", "svf", "ao"])
def test_vis_out_of_every_reach_is_bit_identical(scene, backend_name: str, vis_domain: str, product: str) -> None:
    """Issue 24: one small sphere in a corner; every pixel it cannot reach keeps its value without
    blockers to the bit, whatever the vis route (vis took the log route everywhere once a blocker was
    given: a blocker 2 km away moved the DC of every pixel, 1.772 -> 2.447)."""
    from terrashade.compute.pipeline import terrain
    from terrashade.compute.runtime import backend as bm
    from tests.conftest import OPENCL_DEVICES

    if backend_name == "opencl" and not OPENCL_DEVICES:
        pytest.skip("no OpenCL device (install pyopencl[pocl])")
    h, grid, _, _ = scene
    be = bm.select(backend_name)
    p = terrain.TerrainParams(directions=16, vis_domain=vis_domain)
    pts = blockers.terrain_points(h, grid)
    sp = np.array([[pts[70, 85, 0], pts[70, 85, 1], float(np.nanmax(h)) + 30.0, 3.0]])
    base = be.terrain(h, grid, product, p)
    with_b = be.terrain(h, grid, product, p, spheres=sp)
    reach = np.linalg.norm(pts[..., :2] - sp[0, :2], axis=-1) <= 1.5 * sp[0, 3] / blockers.SIN_MIN
    out = ~reach & np.isfinite(h)
    assert out.mean() > 0.8
    assert np.array_equal(base[:, out], with_b[:, out])
