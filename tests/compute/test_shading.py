"""Lighting, BRDFs and shading: closed forms, quadrature truth, furnace and cosine-law tests, kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrashade.compute.geometry import Grid
from terrashade.compute.pipeline import radiance as render, terrain
from terrashade.compute.sh import basis as sh, exp
from terrashade.compute.shading import brdf, lighting, shade as shading
from terrashade.compute.shading.sun import SunPosition
from tests.terrain import fractal
from tests.tolerances import (
    COS_LAW,
    F32_SHADE,
    F32_SHADE_SUN_SPHERES,
    LH_TABLE_INTERP,
    QUAD_EXACT,
    WHITE_FURNACE_F32,
    WHITE_FURNACE_F64,
)

TALK_LOG_BRDF = {  # technique §6.2
    (1e-3, 1): [-16.04334, 8.078692, 1.319127, -2.352373],
    (1e-3, 10): [-20.09230, 5.715868, 4.110835, 1.925769],
    (1e-3, 100): [-19.15151, 4.962896, 0.863187, -0.675213],
    (1e-2, 1): [-11.94616, 4.544323, 1.301293, -1.002809],
}


@pytest.mark.parametrize(("eps", "alpha"), list(TALK_LOG_BRDF))
def test_log_brdf_matches_technique_table(eps: float, alpha: int) -> None:
    assert np.allclose(brdf.log_phong_zh(alpha, eps), TALK_LOG_BRDF[eps, alpha], atol=2e-5)


def test_log_brdf_energy_and_renormalization() -> None:
    """exp*(f)_0 is 0.2862, 0.3261, 0.0412 for α = 1, 10, 100 (§6.3); after the fix the runtime exp has DC 1/√4π."""
    for alpha, dc in ((1, 0.2862), (10, 0.3261), (100, 0.0412)):
        assert exp.exp_exact(sh.zh_to_sh(brdf.log_phong_zh(alpha)))[0] == pytest.approx(dc, abs=1e-4)
        fixed = exp.sh_exp(sh.zh_to_sh(brdf.log_phong_renormalized(alpha)))
        assert fixed[0] == pytest.approx(1 / math.sqrt(4 * math.pi), abs=1e-12)


@pytest.mark.parametrize("alpha", [1.0, 10.0, 100.0, 1000.0])
def test_phong_lobe_is_normalized(alpha: float) -> None:
    """∫ (α+1)/(2π) max(cos, 0)^α dω = 1, by quadrature in z (independent of the ZH routine)."""
    z, w = np.polynomial.legendre.leggauss(800)
    x, wx = 0.5 * (z + 1), 0.5 * w
    assert 2 * math.pi * np.sum(wx * (alpha + 1) / (2 * math.pi) * x**alpha) == pytest.approx(1.0, abs=1e-10)
    assert brdf.phong_zh(alpha)[0] == pytest.approx(1 / math.sqrt(4 * math.pi), abs=1e-12)


def test_phong_projections_match_technique() -> None:
    assert np.allclose(brdf.phong_zh(1), [0.282095, 0.325735, 0.157696, 0], atol=1e-6)
    assert np.allclose(brdf.phong_zh(10), [0.282095, 0.447886, 0.485218, 0.439815], atol=1e-6)
    assert np.allclose(brdf.phong_zh(100), [0.282095, 0.483812, 0.612411, 0.703505], atol=1e-6)


def test_lh_exact_against_brute_force_quadrature(rng) -> None:
    """LH(n) with H to band 6 equals ∫ y_i L max(n·ω,0)/π by a fine quadrature of the true clamped cosine."""
    light = rng.normal(size=(3, 16))
    n = rng.normal(size=(5, 3))
    n[:, 2] = np.abs(n[:, 2])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dirs, w = sh.sphere_quadrature(400, 800)
    y = sh.eval_basis(dirs)
    lq = y @ light.T
    for k in range(len(n)):
        h = np.maximum(dirs @ n[k], 0.0) / math.pi
        brute = np.einsum("q,qc,qi->ci", w * h, lq, y)
        assert np.allclose(brdf.lh_exact(light, n[k : k + 1])[0], brute, atol=2e-5 * np.abs(brute).max())


def test_lh_table_interpolation_error() -> None:
    light = lighting.cie_sky(12, SunPosition(135, 30), 1.0)
    table = brdf.lh_table(light)
    rng = np.random.default_rng(1)
    n = rng.normal(size=(3, 3000))
    n[2] = np.abs(n[2]) + 0.1
    n /= np.linalg.norm(n, axis=0)
    full = np.zeros(16)
    full[0] = math.sqrt(4 * math.pi)
    exact = brdf.lh_exact(light, n.T) @ full
    looked = np.einsum("cin,i->nc", brdf.lh_lookup(table, n), full)
    assert np.abs(looked - exact).max() <= LH_TABLE_INTERP * exact.max()


def test_hemi_oct_roundtrip(rng) -> None:
    n = rng.normal(size=(3, 500))
    n[2] = np.abs(n[2])
    n /= np.linalg.norm(n, axis=0)
    u, v = brdf.hemi_oct_encode(n)
    assert np.all(np.abs(u) <= 1 + 1e-12) and np.all(np.abs(v) <= 1 + 1e-12)
    assert np.allclose(brdf.hemi_oct_decode(u, v), n, atol=1e-12)


# --- lights --------------------------------------------------------------------------------------


def test_uniform_sky_is_the_constant() -> None:
    c = lighting.uniform_sky(2.0)
    assert np.allclose(sh.reconstruct(c[0], np.array([[0, 0, 1.0], [1, 0, 0], [0, 0.6, -0.8]])), 2 / math.pi)


def test_cie_overcast_gradation() -> None:
    """Type 1 (the traditional overcast sky): the horizon is ≈ 1/3 of the zenith, with no azimuth dependence."""
    sun = SunPosition(180, 40)
    d = np.array([[0, 0, 1.0], [1, 0, 1e-9], [0, -1, 1e-9]])
    lum = lighting.cie_relative_luminance(1, d, sun)
    assert lum[0] == pytest.approx(1.0, abs=QUAD_EXACT)
    assert lum[1] == pytest.approx(1 / (1 + 4 * math.exp(-0.7)), rel=1e-6) and lum[1] == pytest.approx(lum[2])


def test_cie_clear_sky_is_brighter_towards_the_sun() -> None:
    sun = SunPosition(90, 30)  # east
    east = sun.direction
    west = east * np.array([-1, -1, 1])
    lum = lighting.cie_relative_luminance(12, np.stack([east, west]), sun)
    assert lum[0] > 5 * lum[1]


@pytest.mark.parametrize("n", [1, 5, 8, 12, 15])
def test_cie_sky_horizontal_irradiance(n: int) -> None:
    """The projected sky's horizontal irradiance is the requested E within the order-4 truncation."""
    c = lighting.cie_sky(n, SunPosition(200, 35), 0.7)
    assert lighting.horizontal_irradiance(c[0]) == pytest.approx(0.7, rel=0.06)


def test_cie_sky_is_dark_at_night() -> None:
    assert not lighting.cie_sky(12, SunPosition(0, -10), 1.0).any()


def test_sun_sh_is_the_disc() -> None:
    s = SunPosition(30, 50)
    c = lighting.sun_sh(s, 1.0)[0]
    # a narrow cap of normal irradiance 1: its projection tends to y(s) · (radiance × solid angle)
    omega = 2 * math.pi * (1 - math.cos(math.radians(s.angular_radius_deg)))
    radiance = 1 / (math.pi * math.sin(math.radians(s.angular_radius_deg)) ** 2)
    assert np.allclose(c, sh.eval_basis(s.direction) * radiance * omega, rtol=1e-4)


def test_envmap_projection_and_orientation() -> None:
    rows, cols = 64, 128
    img = np.ones((rows, cols, 3))
    assert np.allclose(lighting.envmap_sh(img), lighting.uniform_sky(math.pi), atol=1e-3)
    bright = np.zeros((rows, cols, 3))
    bright[20:24, 62:66] = 100.0  # centre column, above the horizon: north, elevation ~ 30°
    c = lighting.envmap_sh(bright)[0]
    lin = np.array([c[3], c[1], c[2]])  # the l = 1 band points at the light (x, y, z)
    assert lin[1] > 0 and abs(lin[0]) < 1e-3 * abs(lin[1]) and lin[2] > 0
    turned = lighting.envmap_sh(bright, rotation_deg=90.0)[0]
    assert turned[3] > 0 and abs(turned[1]) < 1e-3 * turned[3]  # now east


@pytest.mark.parametrize(("img", "match"), [
    (np.ones((10, 10, 3)), "lat-long"), (np.full((8, 16, 3), np.nan), "non-finite"),
    (-np.ones((8, 16, 3)), "negative"),
])
def test_envmap_bad_input(img: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        lighting.envmap_sh(img)


@pytest.mark.parametrize("name", ["cie:0", "cie:16", "cie:x", "sunny", ""])
def test_unknown_sky(name: str) -> None:
    with pytest.raises(ValueError, match="sky"):
        lighting.parse_sky(name)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_intensities(bad: float) -> None:
    with pytest.raises(ValueError, match="irradiance"):
        lighting.uniform_sky(bad)
    with pytest.raises(ValueError, match="irradiance"):
        lighting.Lighting(sun=SunPosition(0, 10), sun_irradiance=bad)


# --- the pipeline on flat ground -----------------------------------------------------------------


def flat(n: int = 24) -> tuple[np.ndarray, Grid]:
    return np.full((n, n), 500.0), Grid.regular(n, 30.0)


def _render(backend, h, grid, light, material, product="shaded", spheres=None, params=None):
    return np.asarray(backend.render(h, grid, product, params or terrain.TerrainParams(), light, material, spheres),
                      dtype=np.float64)


def test_white_furnace(backend) -> None:
    """An unoccluded flat plane under a uniform sky (E = 1) returns the albedo, per channel."""
    h, grid = flat()
    light = lighting.Lighting(lighting.uniform_sky(1.0))
    mat = shading.Material([0.2, 0.5, 0.9])
    out = _render(backend, h, grid, light, mat)
    atol = WHITE_FURNACE_F64 if backend.name == "numpy" else WHITE_FURNACE_F32
    assert np.allclose(out * math.pi, np.array([0.2, 0.5, 0.9])[:, None, None], atol=atol)


@pytest.mark.parametrize("glossy", ["log", "triple"])
def test_glossy_furnace_unoccluded(glossy: str) -> None:
    """With nothing occluding (V = 1 everywhere) the normalized lobe returns k_s times the radiance."""
    light = lighting.Lighting(lighting.uniform_sky(math.pi))  # radiance 1
    mat = shading.Material(0.0, 0.4, 50, glossy=glossy)
    vis = np.zeros((16, 2, 2))
    vis[0] = math.sqrt(4 * math.pi)
    nrm = np.zeros((3, 2, 2))
    nrm[2] = 1
    out = shading.shade_reference(vis, nrm, light, mat, logvis=np.zeros((16, 2, 2)))
    assert np.allclose(out, 0.4, atol=1e-12)


def test_cos_law_with_the_directional_sun(backend) -> None:
    h, grid = flat()
    mat = shading.Material(0.6)
    for elev in (5.0, 15.0, 30.0, 60.0, 90.0):
        light = lighting.Lighting(sun=SunPosition(40.0, elev), sun_irradiance=1.0)
        out = _render(backend, h, grid, light, mat)[:, 5:-5, 5:-5]
        assert np.allclose(out * math.pi / 0.6, math.sin(math.radians(elev)), rtol=COS_LAW)


def test_sun_in_sh_breaks_the_cos_law() -> None:
    """Why the sun is directional: folded into order-4 SH its cosine law on flat ground is off by percents."""
    h, grid = flat(8)
    errs = []
    for elev in (15.0, 30.0, 60.0):
        light = lighting.Lighting(sun=SunPosition(40.0, elev), sun_irradiance=1.0, sun_mode="sh")
        out = render.render_reference(h, grid, "shaded", terrain.TerrainParams(), light, shading.Material(1.0))
        errs.append(abs(out[0, 4, 4] * math.pi / math.sin(math.radians(elev)) - 1))
    assert max(errs) > 0.03


def test_glossy_sun_peaks_at_the_mirror_direction() -> None:
    h, grid = flat(8)
    mat = shading.Material(0.0, 1.0, 200.0, view=shading.view_direction(180.0, 40.0))
    vals = {}
    for az in (0.0, 20.0, 180.0):
        light = lighting.Lighting(sun=SunPosition(az, 40.0), sun_irradiance=1.0)
        vals[az] = render.render_reference(h, grid, "shaded", terrain.TerrainParams(), light, mat)[0, 4, 4]
    assert vals[0.0] == pytest.approx(201 / (2 * math.pi), rel=1e-9)  # the lobe's peak, mirror of the view
    assert vals[20.0] < 0.01 * vals[0.0] and vals[180.0] == 0.0


def test_night_is_dark_not_an_error() -> None:
    h, grid = flat(8)
    sun = SunPosition(0.0, -12.0)
    light = lighting.Lighting(lighting.cie_sky(12, sun, 1.0), sun, 1.0)
    out = render.render_reference(h, grid, "shaded", terrain.TerrainParams(), light, shading.Material())
    assert np.all(out == 0.0)


def test_penumbra_across_a_wall_edge() -> None:
    """West of a north-south wall, the sun's visible fraction is the disc's segment above the wall's top."""
    n = 160
    h = np.zeros((n, n))
    h[:, 100:102] = 100.0  # a 100 m wall, the sun in the east at 60° with a 2° disc (a wide penumbra)
    grid = Grid.regular(n, 1.0)
    sun = SunPosition(90.0, 60.0, 2.0)
    light = lighting.Lighting(sun=sun, sun_irradiance=1.0)
    out = render.render_reference(h, grid, "shaded", terrain.TerrainParams(directions=8), light,
                                  shading.Material(1.0))[0, 80, :99]
    sigma = np.degrees(np.arctan2(100.0, 100.0 - np.arange(99)))  # the wall's top edge seen from each pixel
    frac = 1 - (np.arccos(np.clip((60 - sigma) / 2, -1, 1)) - np.clip((60 - sigma) / 2, -1, 1)
                * np.sqrt(1 - np.clip((60 - sigma) / 2, -1, 1) ** 2)) / math.pi
    expect = math.sin(math.radians(60)) / math.pi * frac
    assert np.allclose(out, expect, atol=1e-9)
    assert ((frac > 0.05) & (frac < 0.95)).sum() >= 6  # the penumbra spans several pixels
    assert out[:30].min() > 0.99 * expect.max() and out[50:].max() == 0.0


def test_sphere_shadow_of_the_sun_against_ray_sampling(rng) -> None:
    """The sun's visible fraction behind a sphere against rays sampled over the disc."""
    pos = np.stack([rng.uniform(-3, 3, 200), rng.uniform(-3, 3, 200), np.zeros(200)])[:, :, None]
    sun = SunPosition(0.0, 60.0, 5.0)  # a large disc makes the penumbra wide enough to sample
    s = sun.direction
    sph = np.array([[0.0, 0.0, 0.0, 1.0]])
    sph[0, :3] = 10.0 * s
    sph[0, 3] = 1.0
    got = shading.sun_visibility_reference(np.full((200, 1), -1.0), sun, pos, sph)[:, 0]
    # ray sampling over the disc
    r = math.radians(sun.angular_radius_deg)
    u = np.cross(s, [0, 0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(s, u)
    a, b = rng.uniform(-r, r, (2, 4000))
    keep = a * a + b * b <= r * r
    rays = s[None] + a[keep, None] * u + b[keep, None] * v
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    for i in range(0, 200, 7):
        p = pos[:, i, 0]
        oc = sph[0, :3] - p
        tca = rays @ oc
        hit = (tca > 0) & (oc @ oc - tca**2 <= 1.0)
        assert got[i] == pytest.approx(1 - hit.mean(), abs=0.03)


# --- kernels against references ------------------------------------------------------------------


@pytest.fixture
def hill():
    rng = np.random.default_rng(5)
    h = fractal(rng, 64)
    return h, Grid.regular(64, 30.0)


@pytest.mark.parametrize(("spec", "glossy", "albedo_raster"), [(0.0, "log", False), (0.3, "log", True),
                                                                (0.3, "triple", False)])
def test_kernel_matches_reference(cl_backend, hill, spec: float, glossy: str, albedo_raster: bool) -> None:
    h, grid = hill
    sun = SunPosition(120.0, 25.0)
    light = lighting.Lighting(lighting.cie_sky(8, sun, 0.3), sun, [1.0, 0.9, 0.8])
    alb = np.random.default_rng(2).uniform(0, 1, (3, *h.shape)) if albedo_raster else [0.5, 0.4, 0.3]
    mat = shading.Material(alb, spec, 25.0, glossy=glossy)
    p = terrain.TerrainParams(directions=16)
    ref = render.render_reference(h, grid, "shaded", p, light, mat)
    got = cl_backend.render(h, grid, "shaded", p, light, mat)
    assert np.abs(got - ref).max() <= F32_SHADE * np.abs(ref).max()


def test_sky_light_is_never_negative(cl_backend) -> None:
    """Issue 29 D1: order 4 rings below zero where visibility is sharp (the Wrecking Ball's glossy ball
    had 26 pixels at -0.0042). Each SH sky term, diffuse and glossy, is clamped at zero, in the reference
    and in the kernel: the truth is never negative, so the clamp never moves a value away from it."""
    import pyopencl as cl

    rng = np.random.default_rng(29)
    shape = (12, 12)
    vis = rng.normal(0.0, 0.6, (16, *shape))
    vis[0] += 0.4
    nrm = rng.normal(size=(3, *shape))
    nrm[2] = np.abs(nrm[2]) + 0.3
    nrm /= np.linalg.norm(nrm, axis=0)
    light = lighting.Lighting(lighting.cie_sky(12, SunPosition(200.0, 15.0), 1.0))
    mat = shading.Material([0.5, 0.4, 0.3], 0.4, 20.0, glossy="triple")
    got = shading.shade_reference(vis, nrm, light, mat)
    assert np.isfinite(got).all() and got.min() >= 0.0
    lh = brdf.lh_lookup(brdf.lh_table(light.resolved().sh), nrm)
    diffuse = np.einsum("i...,ci...->c...", vis, lh)
    refl = brdf.reflect_view(nrm, mat.view)
    glossy = np.einsum("ci,i...->c...", light.resolved().sh, shading.glossy_vectors(vis, None, refl, mat))
    assert (diffuse < 0).mean() > 0.05 and (glossy < 0).mean() > 0.05  # (the case rings: the test can fail)
    want = mat.albedo_at(shape) * np.maximum(diffuse, 0) + 0.4 * np.maximum(glossy, 0)
    assert np.allclose(got, want, atol=1e-12)
    rt = cl_backend.runtime
    d_vis = cl.Buffer(rt.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                      hostbuf=np.ascontiguousarray(vis, dtype=np.float32))
    dev = shading.shade_opencl(rt, d_vis, shape, nrm, light, mat)
    assert dev.min() >= 0.0 and np.abs(dev - got).max() <= F32_SHADE * np.abs(got).max()


def test_kernel_matches_reference_with_spheres(cl_backend, hill) -> None:
    h, grid = hill
    top = float(h.max())
    sph = np.array([[0.0, 0.0, top + 150, 120.0], [300.0, -200.0, top + 60, 60.0], [-400, 300, top + 300, 200]])
    sun = SunPosition(200.0, 35.0)
    light = lighting.Lighting(lighting.uniform_sky(0.3), sun, 1.0)
    mat = shading.Material(0.6, 0.2, 16.0)
    p = terrain.TerrainParams()
    ref = render.render_reference(h, grid, "shaded", p, light, mat, sph)
    got = cl_backend.render(h, grid, "shaded", p, light, mat, sph)
    assert np.abs(got - ref).max() <= F32_SHADE_SUN_SPHERES * np.abs(ref).max()
    clear = render.render_reference(h, grid, "shaded", p, light, mat)  # the picture without blockers
    assert (ref <= clear + 1e-9).all() and (ref < 0.9 * clear).any()  # blockers only darken, and do darken


@pytest.mark.parametrize("product", ["shaded", "transfer"])
def test_pixels_no_sphere_reaches_are_the_picture_without_blockers(backend, hill, product) -> None:
    """The one rule for blockers: out of every sphere's reach (r / SIN_MIN) the picture with blockers
    is the picture without them, exactly; inside, shaded only darkens."""
    from terrashade.compute.blockers.spheres import SIN_MIN

    h, grid = hill
    top = float(h.max())
    sph = np.array([[-600.0, 600.0, top + 10.0, 4.0]])  # a small sphere near one corner
    sun = SunPosition(200.0, 35.0)
    light = lighting.Lighting(lighting.cie_sky(12, sun, 0.3), sun, 1.0)
    mat = shading.Material(0.6)
    p = terrain.TerrainParams()
    with_ = np.asarray(backend.render(h, grid, product, p, light, mat, sph))
    clear = np.asarray(backend.render(h, grid, product, p, light, mat))
    x, y, _ = shading.pixel_positions(h, grid)
    far = np.hypot(x - sph[0, 0], y - sph[0, 1]) > sph[0, 3] / SIN_MIN + 1.0
    assert far.any() and (~far).any()
    assert np.array_equal(with_[:, far], clear[:, far])
    assert not np.allclose(with_, clear)
    if product == "shaded":
        assert (with_ <= clear + 1e-6).all()


def test_transfer_kernel_and_irradiance(cl_backend, hill) -> None:
    h, grid = hill
    p = terrain.TerrainParams()
    mat = shading.Material()
    ref = render.render_reference(h, grid, "transfer", p, lighting.Lighting(), mat)
    got = cl_backend.render(h, grid, "transfer", p, lighting.Lighting(), mat)
    assert np.abs(got - ref).max() <= F32_SHADE * np.abs(ref).max()
    # ⟨L, T⟩ is the irradiance: against the shaded product (LH table with H to band 6) under a sky
    light = lighting.Lighting(lighting.cie_sky(12, SunPosition(100, 40), 1.0))
    rad = render.render_reference(h, grid, "shaded", p, light, shading.Material(1.0))[0]
    irr = np.einsum("i,irc->rc", light.sh[0], ref)
    assert np.mean(np.abs(irr / math.pi - rad) / rad) < 0.01


def test_transfer_of_a_flat_plane_is_exact() -> None:
    h, grid = flat(8)
    t = render.render_reference(h, grid, "transfer", terrain.TerrainParams(), lighting.Lighting(), shading.Material())
    assert np.allclose(t[0] * math.sqrt(4 * math.pi), math.pi, atol=1e-12)  # ⟨1, T⟩ = ∫_{H+} cos = π


@pytest.mark.parametrize(("kw", "match"), [({"albedo": 1.5}, "albedo"), ({"albedo": -0.1}, "albedo"),
                                          ({"specular": 2.0}, "specular"), ({"specular": 0.2, "phong_exponent": 0.5},
                                                                            "Phong"),
                                          ({"view": [0, 0, -1.0]}, "view"), ({"glossy": "fast"}, "glossy")])
def test_bad_material(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        shading.Material(**kw)


@pytest.mark.parametrize("product", ["shaded", "transfer"])
def test_render_from_a_given_logvis_equals_the_whole_route(rng, backend, product) -> None:
    """``render(..., logvis=, sun_slopes=, nrm=)`` (the tile service's blocker pass on a cached HF
    log-SH) gives what the whole log route gives with the spheres; kernel vs reference as elsewhere."""
    from terrashade.compute.blockers import spheres as blockers
    from terrashade.compute.horizon import sweeps as hz, visibility

    h = fractal(rng, 48)
    g = Grid.regular(48, 30.0)
    params = terrain.TerrainParams(directions=16)
    sun = SunPosition(140.0, 20.0)
    light = lighting.Lighting(lighting.cie_sky(12, sun, 0.25), sun, 1.0)
    mat = shading.Material(0.5, 0.1, 16.0)
    spheres = np.array([[60.0, -30.0, float(h.max()) + 40.0, 25.0]])
    t = hz.exact_reference(h, g, 16)
    lv = blockers.cast_reference(h, g, visibility.sh_visibility_reference(t, domain="log", eps=params.eps), spheres,
                                 "logvis")
    st = hz.exact_reference(h, g, azimuths=np.array([sun.azimuth_deg]))[0]
    # the given log-SH is the log route itself: the whole route on the log domain, where the one
    # rule for blockers reduces to it (the terrain's own picture is the log route's clear one)
    logp = terrain.TerrainParams(directions=16, vis_domain="log")
    want = render.render_reference(h, g, product, logp, light, mat, spheres)
    got = backend.render(h, g, product, params, light, mat, spheres, logvis=lv, sun_slopes=st,
                         nrm=visibility.normals(h, g))
    scale = float(np.nanmax(np.abs(want)))
    tol = 1e-5 if backend.name == "numpy" else F32_SHADE_SUN_SPHERES  # heights pass float32 on the way in
    assert np.nanmax(np.abs(got - want)) / scale < tol
    with pytest.raises(ValueError, match="logvis must be"):
        backend.render(h, g, product, params, light, mat, logvis=lv[:, :10])
