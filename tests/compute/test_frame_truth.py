"""Issue 29 D3: frames against a Monte Carlo ray tracer (tests/frame_truth.py): a sphere over a plane and a
block on a plane, one sun and a uniform sky, 8-bit sRGB error on the lit terrain; the sky shadow under the
sphere printed (order 4's floor: docs in README.md, "Accuracy")."""

from __future__ import annotations

import numpy as np
import pytest

from terrashade.compute.geometry import Grid
from terrashade.compute.pipeline.params import TerrainParams
from terrashade.compute.render import frame, view
from terrashade.compute.render.camera import Camera
from terrashade.compute.shading.lighting import Lighting, uniform_sky
from terrashade.compute.shading.shade import Material
from terrashade.compute.shading.sun import SunPosition
from terrashade.tiles.images import to_8bit
from tests.frame_truth import Truth

FRAME_TRUTH_MEAN = 1.0
"""The issue's bar: mean |Δ| over the lit terrain, 8-bit sRGB levels."""
N = 96
SKY_E, SUN_E, ALBEDO = 0.8, 1.2, 0.5
SUN = SunPosition(135.0, 35.0)
BALLS = {"sphere": np.array([0.0, 0.0, 6.0, 4.0]), "high sphere": np.array([0.0, 0.0, 24.0, 12.0])}


def _scene(kind: str) -> tuple[np.ndarray, frame.Scene, np.ndarray]:
    h = np.zeros((N, N), np.float32)
    if kind == "block":
        h[40:50, 50:60] = 6.0
        return h, frame.Scene(), np.zeros((0, 4))
    import trimesh

    ball = BALLS[kind]
    m = trimesh.creation.icosphere(subdivisions=3, radius=float(ball[3]))
    m.apply_translation(ball[:3])
    meshes = view.Meshes.concat([(np.asarray(m.vertices), np.asarray(m.faces), np.asarray(m.vertex_normals))])
    return h, frame.Scene(meshes, (frame.MeshMaterial(),), ball[None], np.array([0])), ball[None]


@pytest.mark.parametrize("kind", ["sphere", "high sphere", "block"])
def test_frames_against_a_monte_carlo_ray_tracer(kind, cl_backend) -> None:
    h, scene, spheres = _scene(kind)
    g = Grid.regular(N, 1.0)
    light = Lighting(uniform_sky(SKY_E), SUN, np.full(3, SUN_E))
    cam = Camera.look_at((-25.0, -35.0, 30.0), (0.0, 0.0, 0.0), fov_deg=50.0, width=96, height=64)
    f = frame.FrameRenderer(h, g, light, Material(albedo=(ALBEDO,) * 3), TerrainParams(directions=16),
                            cl_backend.runtime).render(cam, scene)
    truth = Truth(h.astype(np.float64), 1.0, spheres, SKY_E / np.pi, SUN.direction, SUN.angular_radius_deg, SUN_E,
                  ALBEDO)
    rng = np.random.default_rng(29)
    terrain = np.nonzero(f.gbuffer.kind == view.TERRAIN)[0]
    o_all, d_all = cam.rays(terrain)
    at = o_all + d_all * f.gbuffer.t[terrain, None]
    centre = np.array([7.0, 2.5]) if kind == "block" else BALLS[kind][:2]  # the block's centre, the sphere's foot
    near = terrain[np.hypot(at[:, 0] - centre[0], at[:, 1] - centre[1]) < 10.0]
    sets = {"lit terrain": rng.choice(terrain, 300, replace=False), "near the occluder": rng.choice(near, 150,
                                                                                                     replace=False)}
    out = {}
    for name, pick in sets.items():
        o, d = cam.rays(pick)
        t = truth.hit(o, d, 150.0, 0.05)
        keep = np.isfinite(t) & (np.abs(t - f.gbuffer.t[pick]) < 0.05)  # (silhouettes and mesh edges left out)
        p = o[keep] + d[keep] * t[keep, None]
        want, sky_vis = truth.radiance(p, truth.normal(p[:, 0], p[:, 1]), rng)
        got = f.rgb.reshape(3, -1)[0, pick[keep]]
        err = np.abs(to_8bit(got[None, None])[0, 0].astype(int) - to_8bit(want[None, None])[0, 0].astype(int))
        shade = sky_vis < 0.97
        rel = (got - want)[shade] / (ALBEDO * SKY_E)  # (in units of the open sky's radiance)
        out[name] = (keep.sum(), err.mean())
        print(f"{kind}, {name}: {keep.sum()} px, mean |Δ| {err.mean():.2f}/255, p95 {np.percentile(err, 95):.0f}, "
              f"max {err.max()}; sky-shadowed ({shade.sum()} px, sky seen {sky_vis[shade].min():.2f}-"
              f"{sky_vis[shade].max():.2f}): (frame − truth) / open sky mean {rel.mean():+.4f}, "
              f"mean |.| {np.abs(rel).mean():.4f}, max |.| {np.abs(rel).max():.4f}")
    assert out["lit terrain"][0] > 250 and out["near the occluder"][0] > 100
    assert out["lit terrain"][1] <= FRAME_TRUTH_MEAN
