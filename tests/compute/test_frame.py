"""The frame renderer (issue 17): primary visibility, mesh shading, the ortho check, sphere shadows.

Ground truth: a dense march of the bilinear surface, analytic planes, the ``shaded`` product of the
same DEM, ``shade_points`` for the same points, the cosine-weighted cap of a sphere over a plane and
a ray-traced quadrature of it over a mesh point.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrashade.compute.blockers import points
from terrashade.compute.geometry import Grid
from terrashade.compute.horizon.pyramid import bilinear
from terrashade.compute.pipeline import routes as pipeline
from terrashade.compute.pipeline.params import TerrainParams
from terrashade.compute.render import frame, view
from terrashade.compute.render.camera import Camera
from terrashade.compute.runtime.stages import NumpyStages, OpenCLStages
from terrashade.compute.sh import basis as sh
from terrashade.compute.shading.lighting import Lighting, cie_sky, uniform_sky
from terrashade.compute.shading.shade import Material
from terrashade.compute.shading.sun import SunPosition
from tests import tolerances as tol
from tests.terrain import fractal


@pytest.fixture(scope="module")
def hills() -> tuple[np.ndarray, Grid]:
    rows, cols = 48, 64
    yy, xx = np.mgrid[0:rows, 0:cols]
    h = 30 * np.sin(xx / 9.0) * np.cos(yy / 13.0) + 0.3 * xx + np.random.default_rng(0).normal(0, 1, (rows, cols))
    return h.astype(np.float32), Grid.regular(rows, 10.0)


def _ball(centre: tuple[float, float, float], r: float, mesh: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2, radius=r)
    m.apply_translation(centre)
    return np.asarray(m.vertices), np.asarray(m.faces), np.asarray(m.vertex_normals)


def _dense_march(height: np.ndarray, grid: Grid, o: np.ndarray, d: np.ndarray, step: float, far: float) -> np.ndarray:
    """The first sample under the bilinear surface along each ray (independent of the DDA)."""
    fr = view.CellFrame.of(grid, height.shape)
    oc, dc = fr.to_cells(o), fr.rates(d)
    ts = np.arange(0.0, far, step)
    out = np.full(len(o), np.nan)
    rows, cols = height.shape
    for k in range(len(o)):
        p = oc[k] + dc[k] * ts[:, None]
        inside = (p[:, 0] >= 0) & (p[:, 0] <= cols - 1) & (p[:, 1] >= 0) & (p[:, 1] <= rows - 1)
        below = inside & (p[:, 2] <= bilinear(height.astype(float), p[:, 0], p[:, 1]))
        if below.any():
            out[k] = ts[np.argmax(below)]
    return out


def test_camera_rays_and_projection_are_inverse() -> None:
    cam = Camera.look_at((10.0, -50.0, 30.0), (0.0, 0.0, 0.0), width=40, height=30, fov_deg=55.0)
    o, d = cam.rays()
    col, row, z = cam.project(o + 7.0 * d)
    j, i = np.meshgrid(np.arange(40) + 0.5, np.arange(30) + 0.5)
    assert np.allclose(col, j.ravel()) and np.allclose(row, i.ravel()) and np.all(z > 0)
    f, _, _ = cam.basis()
    assert np.allclose(f, -np.array([10.0, -50.0, 30.0]) / np.linalg.norm([10.0, -50.0, 30.0]))
    # heading is a compass azimuth: a camera looking east has heading 90
    assert Camera.look_at((0, 0, 0), (5, 0, 0)).heading_deg == pytest.approx(90.0)


def test_hf_reference_equals_a_dense_march(hills) -> None:
    h, g = hills
    cam = Camera.look_at((-350.0, -300.0, 120.0), (0.0, 0.0, 0.0), width=24, height=16, fov_deg=60.0)
    o, d = cam.rays()
    t, _, _ = view.hf_hits_reference(h, g, o, d)
    dense = _dense_march(h, g, o, d, 0.05, 1500.0)
    assert np.array_equal(np.isnan(t), np.isnan(dense))
    assert np.nanmax(np.abs(t - dense)) <= 0.05 + 1e-9  # the dense march's step


def test_triangles_hit_an_analytic_plane() -> None:
    quad = view.Meshes.concat([(np.array([[-5, -5, 3.0], [5, -5, 3.0], [5, 5, 3.0], [-5, 5, 3.0]]),
                                np.array([[0, 1, 2], [0, 2, 3]]), np.tile([0, 0, 1.0], (4, 1)))])
    cam = Camera((0.0, 0.0, 20.0), 0.0, -90.0, width=8, height=8, projection="orthographic", width_m=8.0)
    o, d = cam.rays()
    t, face, nrm = view.mesh_hits_reference(quad, o, d)
    assert np.allclose(t, 17.0) and np.all(face >= 0) and np.allclose(nrm, [0, 0, 1])


def test_primary_kernel_matches_reference(hills, cl_backend) -> None:
    h, g = hills
    meshes = view.Meshes.concat([_ball((0.0, 0.0, 40.0), 30.0), _ball((-120.0, 60.0, 20.0), 15.0)])
    cam = Camera.look_at((-350.0, -300.0, 120.0), (0.0, 0.0, 0.0), width=64, height=40, fov_deg=60.0)
    ref = view.primary_reference(h, g, cam, meshes)
    got = view.primary_opencl(cl_backend.runtime, h, g, cam, meshes)
    same = ref.kind == got.kind
    assert same.mean() >= tol.VIEW_KIND_AGREE and {0, 1, 2} <= set(ref.kind.tolist())
    assert np.nanmax(np.abs(got.t - ref.t)[same] / ref.t[same]) < tol.VIEW_F32_T
    m = same & (ref.kind == view.MESH)
    assert np.abs(got.normal[m] - ref.normal[m]).max() < 1e-4


@pytest.fixture(scope="module")
def scene_light() -> Lighting:
    sun = SunPosition(135.0, 35.0)
    return Lighting(cie_sky(12, sun, 0.3), sun, np.ones(3))


def _scene() -> frame.Scene:
    parts = [_ball((0.0, 0.0, 45.0), 12.0), _ball((40.0, -10.0, 60.0), 8.0)]
    sph = np.array([[0.0, 0.0, 45.0, 12.0], [40.0, -10.0, 60.0, 8.0]])
    mats = (frame.MeshMaterial((0.7, 0.3, 0.2), (0.2, 0.2, 0.2), 16.0), frame.MeshMaterial((0.3, 0.5, 0.7)))
    return frame.Scene(view.Meshes.concat(parts), mats, sph, np.array([0, 1]))


def test_frames_of_the_kernels_match_the_reference(hills, scene_light, cl_backend) -> None:
    h, g = hills
    cam = Camera.look_at((-60.0, -70.0, 75.0), (10.0, 0.0, 40.0), width=48, height=32, fov_deg=60.0)
    sc = _scene()
    ref = frame.FrameRenderer(h, g, scene_light, Material()).render(cam, sc)
    got = frame.FrameRenderer(h, g, scene_light, Material(), runtime=cl_backend.runtime).render(cam, sc)
    same = (ref.gbuffer.kind == got.gbuffer.kind).reshape(cam.height, cam.width)
    assert np.bincount(ref.gbuffer.kind, minlength=3).min() > 20
    d = np.abs(got.rgb - ref.rgb)[:, same]
    assert d.max() < tol.VIEW_F32_RGB * ref.rgb.max()


def test_shade_mesh_kernel_matches_reference(hills, scene_light, cl_backend, rng) -> None:
    h, g = hills
    n = 200
    x, y = g.positions(h.shape[1])
    r, c = rng.integers(5, 43, n), rng.integers(5, 59, n)
    p = np.stack([x[r, c], y[r, c], h[r, c] + rng.uniform(0.5, 40, n)], axis=1)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    eye = rng.normal(size=(n, 3))
    eye /= np.linalg.norm(eye, axis=1, keepdims=True)
    sc = _scene()
    mat_of = rng.integers(0, 2, n)
    ref, vref = frame.shade_mesh_reference(h, g, p, nrm, eye, list(sc.materials), mat_of, sc.spheres, scene_light)
    got, vgot = frame.shade_mesh_opencl(cl_backend.runtime, h, g, p, nrm, eye, list(sc.materials), mat_of,
                                        sc.spheres, scene_light)
    assert np.abs(vgot - vref).max() < tol.F32_SHADE_SUN_SPHERES
    assert np.abs(got - ref).max() < tol.F32_SHADE_SUN_SPHERES * max(1.0, ref.max())


def test_top_down_orthographic_frame_reproduces_the_shaded_product(scene_light, backend) -> None:
    """Issue 17's check: an orthographic camera on the pixel centres equals ``shaded`` of the same window,
    mean |Δ| ≤ 1/255 in 8-bit sRGB (measured: 0.003 on both backends, at most 9/255 at the two shadow-edge
    pixels where the frame's exact near horizon of each pixel and the product's sweep disagree)."""
    from terrashade.tiles.images import to_8bit

    h = (fractal(np.random.default_rng(3), 64) * 0.6).astype(np.float32)
    g = Grid.regular(64, 20.0)
    xs = (np.arange(64) - 31.5) * 20.0
    cam = Camera.over_grid(xs, g.ys, float(h.max()) + 500.0)
    rt = getattr(backend, "runtime", None)
    stages = NumpyStages() if rt is None else OpenCLStages(rt)
    params = TerrainParams(directions=16)
    shaded = pipeline.render(stages, h, g, "shaded", params, scene_light, Material())
    f = frame.FrameRenderer(h, g, scene_light, Material(), params, rt).render(cam)
    assert np.all(f.gbuffer.kind == view.TERRAIN)
    diff = np.abs(to_8bit(f.rgb)[:3].astype(int) - to_8bit(np.asarray(shaded))[:3].astype(int))
    assert diff.mean() <= tol.ORTHO_EQUALS_SHADED


def test_mesh_pixels_equal_shade_points(hills, scene_light, cl_backend) -> None:
    """Issue 17's check: a mesh pixel's visibility is ``shade_points`` at its shading point."""
    h, g = hills
    cam = Camera.look_at((-40.0, -45.0, 70.0), (5.0, 0.0, 45.0), width=40, height=30, fov_deg=50.0)
    sc = _scene()
    f = frame.FrameRenderer(h, g, scene_light, Material(), runtime=cl_backend.runtime).render(cam, sc)
    assert len(f.mesh_points) > 100
    owners = f.gbuffer.mesh[f.gbuffer.kind == view.MESH]
    vis, _ = points.shade_opencl(cl_backend.runtime, h, g, f.mesh_points, f.mesh_normals, sc.spheres, owners=owners,
                                 sphere_owner=sc.sphere_mesh)
    assert np.abs(vis - f.mesh_vis).max() <= tol.F32_SH_VIS


def _cap_blocked(p: np.ndarray, n: np.ndarray, c: np.ndarray, r: float, above: bool = False) -> float:
    """Cosine-weighted share of the hemisphere about n (``above``: and above the horizontal) a sphere
    hides, by ray-traced quadrature."""
    dirs, w = sh.sphere_quadrature(256, 512)
    up = (dirs @ n > 0) & ((dirs[:, 2] > 0) if above else True)
    v = c - p
    b = dirs @ v
    hit = (b > 0) & (b * b - (v @ v - r * r) >= 0)
    cosw = np.maximum(dirs @ n, 0) * w
    return float(np.sum(cosw * hit * up) / np.sum(cosw * up))


def test_a_spheres_shadow_on_flat_ground_and_on_a_mesh_against_ray_tracing() -> None:
    """Under a uniform sky, flat ground at a sphere's foot and a mesh point beside it lose the
    cosine-weighted share of the sky the sphere hides (ray-traced): the frame's terrain pixels by the
    one rule for blockers, the mesh pixels through shade_points."""
    rows = 81
    h = np.zeros((rows, rows), np.float32)
    g = Grid.regular(rows, 1.0)
    light = Lighting(uniform_sky(1.0))
    c, r = np.array([0.0, 0.0, 6.0]), 3.0
    quad = view.Meshes.concat([_ball(tuple(c), r),
                               (np.array([[10, -2, 4.0], [14, -2, 4.0], [14, 2, 4.0], [10, 2, 4.0]]),
                                np.array([[0, 1, 2], [0, 2, 3]]), np.tile([-1.0, 0, 0], (4, 1)))])
    sc = frame.Scene(quad, (frame.MeshMaterial((1.0, 1.0, 1.0)),) * 2, np.array([[*c, r]]), np.array([0]))
    xs = np.arange(rows) - 40.0
    cam = Camera.over_grid(xs, g.ys, 50.0)
    f = frame.FrameRenderer(h, g, light, Material(albedo=(1.0, 1.0, 1.0))).render(cam, sc)
    open_sky = 1.0 / math.pi  # radiance of white ground under a sky of irradiance 1
    errs = []
    for x, y in ((4.0, 0.0), (6.0, 3.0), (9.0, -5.0), (0.0, 12.0)):
        i, j = int(round(-y + 40)), int(round(x + 40))
        if f.gbuffer.kind[i * rows + j] != view.TERRAIN:
            continue
        truth = 1.0 - _cap_blocked(np.array([x, y, 0.0]), np.array([0, 0, 1.0]), c, r)
        errs.append(abs(f.rgb[0, i, j] / open_sky - truth))
    assert len(errs) >= 3 and max(errs) < tol.SPHERE_SHADOW_GROUND
    foot = [abs(f.rgb[0, 40, 40 + d] / open_sky - (1.0 - _cap_blocked(np.array([float(d), 0.0, 0.0]),
                                                                      np.array([0, 0, 1.0]), c, r)))
            for d in range(4) if f.gbuffer.kind[40 * rows + 40 + d] == view.TERRAIN]
    assert foot and max(foot) < tol.SPHERE_SHADOW_FOOT  # README: 0.006-0.021 within a radius of the foot
    # a mesh point facing a sphere above its horizon: the log route's ratio with and without the sphere
    # (the HF below it is the same in both; under the log route its ground keeps ε of the sky)
    p, n = np.array([[10.0, 0.0, 4.0]]), np.array([[-1.0, 0.0, 0.0]])
    top = np.array([0.0, 0.0, 10.0])
    mats = [frame.MeshMaterial((1.0, 1.0, 1.0))]
    lit, _ = frame.shade_mesh_reference(h, g, p, n, -n, mats, np.array([0]), np.array([[*top, r]]), light)
    clear, _ = frame.shade_mesh_reference(h, g, p, n, -n, mats, np.array([0]), np.zeros((0, 4)), light)
    truth = 1.0 - _cap_blocked(p[0], n[0], top, r, above=True)
    assert abs(lit[0, 0] / clear[0, 0] - truth) < tol.SPHERE_SHADOW_MESH

def test_own_spheres_contain_their_shading_points() -> None:
    sp = np.array([[0.0, 0.0, 0.0, 1.0], [3.0, 0.0, 0.0, 1.0]])
    pts = np.array([[1.2, 0.0, 0.0], [0.0, 0.5, 0.0], [4.5, 0.0, 0.0]])
    out = frame.own_sphere_points(pts, np.array([0, 0, 1]), sp, np.array([0, 0]))
    assert np.linalg.norm(out[0] - sp[0, :3]) < 1.0 and np.allclose(out[1], pts[1])
    assert np.allclose(out[2], pts[2])  # mesh 1 owns no sphere: unchanged
