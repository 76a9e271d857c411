"""Issue 29 D2: sun and contact shadows decided per shading point (a frame pixel), not per DEM cell.

Ground truth: a dense march of the bilinear surface (the near field's exact horizon is never below it and
at most the march's step above it), the analytic shadow edge of a wall and the analytic ellipse of a
sub-pixel sphere's shadow on flat ground; the kernel against its numpy reference.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrashade.compute.geometry import Grid
from terrashade.compute.pipeline.params import TerrainParams
from terrashade.compute.render import frame, sunlight, view
from terrashade.compute.render.camera import Camera
from terrashade.compute.shading.lighting import Lighting, uniform_sky
from terrashade.compute.shading.shade import Material
from terrashade.compute.shading.sun import SunPosition
from tests import tolerances as tol

SHADOW_EDGE_PX = 0.2
"""The issue's bar: a shadow edge within a fifth of a DEM pixel of the analytic edge."""


@pytest.fixture(scope="module")
def hills() -> tuple[np.ndarray, Grid]:
    rows, cols = 48, 64
    yy, xx = np.mgrid[0:rows, 0:cols]
    h = 30 * np.sin(xx / 9.0) * np.cos(yy / 13.0) + 0.3 * xx + np.random.default_rng(0).normal(0, 1, (rows, cols))
    h[20:24, 30:34] += 25.0  # a block: walls and roof edges
    return h.astype(np.float32), Grid.regular(rows, 10.0)


def _surface(h: np.ndarray, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The bilinear surface at (col, row), NaN off the grid (nothing beyond the raster occludes)."""
    rows, cols = h.shape
    ok = (c >= 0) & (c <= cols - 1) & (r >= 0) & (r <= rows - 1)
    j = np.clip(np.floor(c).astype(np.int64), 0, cols - 2)
    i = np.clip(np.floor(r).astype(np.int64), 0, rows - 2)
    u, v = c - j, r - i
    val = (h[i, j] * (1 - u) + h[i, j + 1] * u) * (1 - v) + (h[i + 1, j] * (1 - u) + h[i + 1, j + 1] * u) * v
    return np.where(ok, val, np.nan)


def _on_surface(h: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    c, r = rng.uniform(2, h.shape[1] - 3, n), rng.uniform(2, h.shape[0] - 3, n)
    return c, r, _surface(h.astype(np.float64), c, r) + 0.01


def test_near_horizon_is_exact_against_a_dense_march(hills) -> None:
    h, _ = hills
    c, r, z = _on_surface(h, 400, 1)
    a = math.radians(135.0)
    ax, ay = np.full(400, math.sin(a) / 10.0), np.full(400, -math.cos(a) / 10.0)
    got = sunlight.near_slopes_reference(h, c, r, z, ax, ay, 640.0)
    step = 1.0 / 32.0  # metres (1/320 of a pixel)
    best = np.zeros(400)
    for t in np.array_split(np.arange(step, 640.0, step), 40):
        v = _surface(h.astype(np.float64), c[:, None] + ax[:, None] * t, r[:, None] + ay[:, None] * t)
        s = (v - z[:, None]) / t
        best = np.fmax(best, np.nanmax(np.where(np.isfinite(s), s, -np.inf), axis=1))
    assert np.all(got >= best - 1e-9)  # the exact maximum is never below a sample of the same line
    close = got - best < 1e-3  # (a dense march misses maxima a few centimetres from the point)
    assert close.mean() > 0.97, close.mean()


def test_sun_points_kernel_matches_reference(hills, cl_backend) -> None:
    h, g = hills
    c, r, z = _on_surface(h, 2000, 2)
    pts = np.stack([(c - 0.5 * (h.shape[1] - 1)) * 10.0, g.ys[0] - r * 10.0, z], axis=1)
    sun = SunPosition(135.0, 20.0)
    light = Lighting(uniform_sky(1.0), sun, np.ones(3))
    sph = np.array([[pts[0, 0] + 30, pts[0, 1] - 30, z[0] + 40, 12.0], [0.0, 0.0, 60.0, 20.0]])
    ref = sunlight.sun_points_reference(h, g, pts, light, sph)
    got = sunlight.sun_points_opencl(cl_backend.runtime, h, g, pts, light, sph)
    assert 0.02 < (ref < 0.5).mean() < 0.98  # (shadows and light both)
    assert np.abs(got - ref).max() < tol.F32_SUN_POINTS


def _sun_frame(backend, h: np.ndarray, sun: SunPosition, xs: np.ndarray, ys: np.ndarray,
               scene: frame.Scene | None = None) -> np.ndarray:
    """The share of the sun that lights flat, white ground, frame pixels over (ys, xs)."""
    g = Grid.regular(h.shape[0], 1.0)
    light = Lighting(np.zeros((3, 16)), sun, np.ones(3))
    ren = frame.FrameRenderer(h, g, light, Material(albedo=(1.0, 1.0, 1.0)), TerrainParams(directions=8),
                              getattr(backend, "runtime", None))
    f = ren.render(Camera.over_grid(xs, ys, 50.0), scene)
    lit = math.sin(math.radians(sun.elevation_deg)) / math.pi
    return np.where(f.gbuffer.kind.reshape(len(ys), len(xs)) == view.TERRAIN, f.rgb[0] / lit, np.nan)


def test_a_walls_shadow_edge_is_within_a_fifth_of_a_pixel(backend) -> None:
    """A 6 m wall one pixel thick (a ridge of the bilinear surface), the sun 30° up from the north: the
    ground is lit from 6 / tan 30° = 10.39 m south of the ridge on; per DEM cell the edge stair-steps."""
    n = 48
    h = np.zeros((n, n), np.float32)
    h[16, :] = 6.0
    y_wall = (n - 1) / 2 - 16
    edge = y_wall - 6.0 / math.tan(math.radians(30.0))
    xs = np.arange(-3.0, 3.0, 0.25) + 0.125
    ys = np.arange(edge + 2.0, edge - 2.0, -0.05)
    frac = _sun_frame(backend, h, SunPosition(0.0, 30.0), xs, ys)
    for col in frac.T:  # lit (1) south of the edge, shadow (0) north of it: where it crosses one half
        k = int(np.argmax(col > 0.5))
        y = ys[k - 1] + (0.5 - col[k - 1]) / (col[k] - col[k - 1]) * (ys[k] - ys[k - 1])
        assert abs(y - edge) <= SHADOW_EDGE_PX, (y, edge)
    assert np.nanmax(frac[:5]) < 0.05 and np.nanmin(frac[-5:]) > 0.95


def test_a_sub_pixel_spheres_contact_shadow_keeps_its_shape(backend) -> None:
    """A sphere of 0.3 m radius 1.2 m over flat ground of 1 m pixels, the sun 45° up from the south: its
    shadow is the ellipse of semi-axes r and r / sin 45° around (0, 1.2) (per DEM cell it all but vanished)."""
    import trimesh

    n = 32
    h = np.zeros((n, n), np.float32)
    r, c = 0.3, np.array([0.0, 0.0, 1.2])
    m = trimesh.creation.icosphere(subdivisions=2, radius=r)
    m.apply_translation(c)
    meshes = view.Meshes.concat([(np.asarray(m.vertices), np.asarray(m.faces), np.asarray(m.vertex_normals))])
    scene = frame.Scene(meshes, (frame.MeshMaterial(),), np.array([[*c, r]]), np.array([0]))
    xs = np.arange(-1.0, 1.0, 0.05) + 0.025
    ys = np.arange(2.4, 0.0, -0.05) - 0.025
    frac = _sun_frame(backend, h, SunPosition(180.0, 45.0), xs, ys, scene)
    dark = frac < 0.5
    a, b = r, r / math.sin(math.radians(45.0))
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    inside = (xx / a) ** 2 + ((yy - 1.2) / b) ** 2 < 1.0
    assert abs(dark.sum() - inside.sum()) <= 0.1 * inside.sum(), (dark.sum(), inside.sum())
    run = ys[dark[:, len(xs) // 2]]
    assert abs(run.max() - (1.2 + b)) <= SHADOW_EDGE_PX and abs(run.min() - (1.2 - b)) <= SHADOW_EDGE_PX


def test_shadow_bins_list_every_sphere_that_shades_a_point(hills) -> None:
    """The kernel reads only the spheres its bin lists: every sphere that hides any of the sun from a
    terrain point (the reference's disc overlap, or the point inside it) is listed in that point's bin."""
    from terrashade.compute.shading.sun import disc_overlap_fraction

    h, g = hills
    rng = np.random.default_rng(7)
    c, r, z = _on_surface(h, 3000, 3)
    pts = np.stack([(c - 0.5 * (h.shape[1] - 1)) * 10.0, g.ys[0] - r * 10.0, z], axis=1)
    sph = np.stack([rng.uniform(-300, 300, 60), rng.uniform(-220, 220, 60), rng.uniform(20, 120, 60),
                    rng.uniform(3, 25, 60)], axis=1)
    for az, el in ((135.0, 20.0), (300.0, 8.0), (10.0, 60.0)):
        sun = SunPosition(az, el)
        light = Lighting(uniform_sky(1.0), sun, np.ones(3))
        start, listed, across = sunlight.shadow_bins(sph, g, h, light)
        bins = (np.floor(r).astype(int) // sunlight.BIN_PX) * across + np.floor(c).astype(int) // sunlight.BIN_PX
        s, rs = sun.direction, math.radians(sun.angular_radius_deg)
        shaded = 0
        for k, (cx, cy, cz, rad) in enumerate(sph):
            d = np.array([cx, cy, cz]) - pts
            dist = np.linalg.norm(d, axis=1)
            cover = np.where(dist <= rad, 1.0, disc_overlap_fraction(np.arccos(np.clip(d @ s / dist, -1, 1)), rs,
                                                                     np.arcsin(np.clip(rad / dist, 0, 1))))
            for b in np.unique(bins[cover > 0]):
                assert k in listed[start[b]:start[b + 1]], (az, el, k, b)
            shaded += int((cover > 0).sum())
        assert shaded > 20  # (the case has shadows to miss)


def test_mesh_points_take_the_same_exact_near_horizon() -> None:
    """Points of a vertical face 5 m south of a 6 m wall, the sun 30° up from the north: lit above
    6 − 5 tan 30° = 3.11 m, in shadow below (the mesh points' sun march is the terrain pixels')."""
    n = 48
    h = np.zeros((n, n), np.float32)
    h[16, :] = 6.0
    g = Grid.regular(n, 1.0)
    y = (n - 1) / 2 - 16 - 5.0
    z = np.arange(0.05, 6.0, 0.05)
    pts = np.stack([np.zeros_like(z), np.full_like(z, y), z], axis=1)
    nrm = np.tile([0.0, 1.0, 0.0], (len(z), 1))
    light = Lighting(np.zeros((3, 16)), SunPosition(0.0, 30.0), np.ones(3))
    sv = sunlight.sun_mesh_reference(h, g, pts, nrm, light, np.zeros((0, 4)), None, np.full(len(z), -1),
                                     np.zeros(0, int))
    k = int(np.argmax(sv > 0.5))
    edge = z[k - 1] + (0.5 - sv[k - 1]) / (sv[k] - sv[k - 1]) * (z[k] - z[k - 1])
    assert abs(edge - (6.0 - 5.0 * math.tan(math.radians(30.0)))) <= SHADOW_EDGE_PX, edge
