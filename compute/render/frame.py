"""Frames of a height field and meshes: the renderer of the talk (Giraud & Nowrouzezahrai 2015, §6).

A frame is a hybrid of object and image space:

1. **primary visibility** (:mod:`compute.render.view`): every pixel's ray meets the DEM's bilinear surface
   (multi-resolution march over the cells' max pyramid) or the nearest triangle of the meshes;
2. **terrain pixels** read the terrain's sky radiance in **object space**, at the DEM's pixels: horizons →
   V → the sky (:func:`compute.pipeline.routes.lit_terrain`), kept while heights and light stay, with the
   spheres' sky shadow by the one rule for blockers (:func:`compute.pipeline.routes.with_blockers`), as the
   bilinear blend at the hit; the sun is decided at the hit itself (:mod:`compute.render.sunlight`: exact
   near horizon on the bilinear surface, spheres' ray tests), so a top-down orthographic camera on the
   pixel centres still reproduces the ``shaded`` product and shadows are as sharp as the frame;
3. **mesh pixels** are shading points (:func:`shade_mesh_reference`, ``view.cl:shade_mesh``): the HF's
   cast visibility by offset marching plus every sphere that does not contain the point, exactly the
   ``shade_points`` log-SH (``points_vis.h``), exponentiated, then diffuse ⟨L, V ∗ H(n)⟩, Phong by the
   triple product ⟨L, V ∗ F(r)⟩ about the mirrored view, and the directional sun (its horizon by the terrain
   pixels' march, :mod:`compute.render.sunlight`; its disc against the spheres). A point's own spheres
   (:func:`compute.blockers.spheres.is_own`) are those of its mesh that contain it or are centred below its
   tangent plane (the local surface it lies on: a convex mesh never shadows itself); a hit outside
   every sphere of its mesh is first moved radially into the nearest one (:func:`own_sphere_points`).
   A mesh shadows itself through its other spheres (an arm on the body);
4. **sky pixels** show the sky's SH radiance in the view direction.

Radiance is linear RGB in the light's units (:mod:`compute.shading.lighting`).
"""

from __future__ import annotations

import contextlib
import functools
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

from terrashade.compute.blockers import points, spheres as blockers
from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid, check_height
from terrashade.compute.horizon.pyramid import bilinear
from terrashade.compute.pipeline import routes as pipeline
from terrashade.compute.pipeline.params import TerrainParams
from terrashade.compute.render import sunlight, view
from terrashade.compute.render.camera import Camera
from terrashade.compute.render.view import MESH, SKY, TERRAIN, GBuffer, Meshes
from terrashade.compute.runtime import layouts
from terrashade.compute.runtime.stages import NumpyStages, OpenCLStages, Stages
from terrashade.compute.sh import basis as sh, exp as _exp
from terrashade.compute.shading import brdf, shade as shading
from terrashade.compute.shading.lighting import Lighting, check_rgb

if TYPE_CHECKING:
    from terrashade.compute.runtime.opencl import CLRuntime

OWN_SPHERE_INSET = 1e-2
"""A mesh hit moved into its nearest own sphere lands this fraction of the radius inside it (clear of
float32 round-off of positions kilometres from the DEM's centre)."""
MESH_GROUP = 64
"""Work-group of ``shade_mesh`` (PoCL, Wrecking Ball's 40 k mesh pixels: 64 0.86 s, 16 1.18 s, 1 1.00 s)."""


@lru_cache(maxsize=64)
def _phong_zh(alpha: float) -> np.ndarray:
    """The Phong lobe's ZH (a quadrature: kept per exponent)."""
    z = brdf.phong_zh(alpha)
    z.setflags(write=False)
    return z


@dataclass(frozen=True)
class MeshMaterial:
    """A mesh's reflectance: diffuse albedo, normalized Phong colour and exponent."""

    albedo: np.ndarray = field(default_factory=lambda: np.full(3, 0.6))
    specular: np.ndarray = field(default_factory=lambda: np.zeros(3))
    phong_exponent: float = 32.0

    def __post_init__(self) -> None:
        a = check_rgb(self.albedo, "albedo")
        k = check_rgb(self.specular, "specular colour")
        if np.any(a > 1) or np.any(k > 1) or np.any(a + k > 1):
            raise InvalidParameter("albedo and specular colour must be within [0, 1] and sum to at most 1")
        if k.any():
            brdf.check_alpha(self.phong_exponent)
        object.__setattr__(self, "albedo", a)
        object.__setattr__(self, "specular", k)

    def record(self) -> np.ndarray:
        """The kernel's :data:`compute.runtime.layouts.VIEW_MATERIAL` record."""
        lobe = _phong_zh(float(self.phong_exponent)) if self.specular.any() else np.zeros(4)
        return layouts.pack(layouts.VIEW_MATERIAL, albedo=self.albedo, spec=self.specular,
                            alpha=self.phong_exponent, lobe=lobe[:4])


@dataclass(frozen=True)
class Scene:
    """One frame's blockers: triangle meshes (:class:`compute.render.view.Meshes`), a material per mesh,
    spheres ``(M, 4)`` in local metres and the mesh each sphere belongs to (−1: a sphere alone)."""

    meshes: Meshes = field(default_factory=Meshes.empty)
    materials: tuple[MeshMaterial, ...] = ()
    spheres: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    sphere_mesh: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __post_init__(self) -> None:
        s = blockers.check_spheres(self.spheres)
        owner = np.asarray(self.sphere_mesh, dtype=np.int64).reshape(-1)
        if owner.shape != (len(s),):
            raise InvalidParameter(f"sphere_mesh must give one mesh per sphere, got {owner.shape} for {len(s)}")
        n_mesh = int(self.meshes.mesh_of_face.max()) + 1 if len(self.meshes.faces) else 0
        if len(self.materials) < n_mesh:
            raise InvalidParameter(f"{n_mesh} meshes need {n_mesh} materials, got {len(self.materials)}")
        object.__setattr__(self, "spheres", s)
        object.__setattr__(self, "sphere_mesh", owner)


@dataclass
class Frame:
    """A rendered frame: ``rgb`` ``(3, H, W)`` linear radiance, the :class:`~compute.render.view.GBuffer`, the
    mesh pixels' shading points and normals ``(N, 3)`` with their visibility ``(N, 16)``, and the stages'
    wall times (seconds)."""

    rgb: np.ndarray
    gbuffer: GBuffer
    mesh_points: np.ndarray
    mesh_normals: np.ndarray
    mesh_vis: np.ndarray
    timings: dict[str, float]


# --- mesh pixels -----------------------------------------------------------------------------------------------


def own_sphere_points(pts: np.ndarray, mesh: np.ndarray, spheres: np.ndarray, sphere_mesh: np.ndarray) -> np.ndarray:
    """Shading points of mesh hits: a hit outside every sphere of its own mesh moves radially into the
    nearest of them (:data:`OWN_SPHERE_INSET` inside), so that sphere contains it and is skipped."""
    out = np.array(pts, dtype=np.float64, copy=True)
    for m in np.unique(mesh):
        own = np.nonzero(sphere_mesh == m)[0]
        at = np.nonzero(mesh == m)[0]
        if len(own) == 0 or len(at) == 0:
            continue
        c, r = spheres[own, :3], spheres[own, 3]
        v = out[at, None, :] - c[None]
        d = np.linalg.norm(v, axis=2)
        gap = d - r[None]
        k = np.argmin(gap, axis=1)
        rows = np.arange(len(at))
        outside = gap[rows, k] > 0
        if outside.any():
            sel = rows[outside]
            kk = k[outside]
            scale = (r[kk] * (1.0 - OWN_SPHERE_INSET) / d[sel, kk])[:, None]
            out[at[sel]] = c[kk] + v[sel, kk] * scale
    return out


def shade_mesh_reference(height: np.ndarray, grid: Grid, pts: np.ndarray, nrm: np.ndarray, eye: np.ndarray,
                         materials: list[MeshMaterial], mat_of: np.ndarray, spheres: np.ndarray, lighting: Lighting,
                         *, directions: int = 16, eps: float | None = None, radius_m: float | None = None,
                         owners: np.ndarray | None = None,
                         sphere_owner: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb (N, 3), vis (N, 16))`` of mesh shading points (see the module docstring), numpy float64;
    ``owners`` and ``sphere_owner`` the meshes of points and spheres (:func:`compute.blockers.spheres.is_own`)."""
    light = lighting.resolved()
    owners = np.full(len(pts), -1) if owners is None else np.asarray(owners)
    sphere_owner = np.full(len(spheres), -1) if sphere_owner is None else np.asarray(sphere_owner)
    kw: dict[str, Any] = {"directions": directions, "radius_m": radius_m}
    if eps is not None:
        kw["eps"] = eps
    vis, _ = points.shade_reference(height, grid, pts, nrm, spheres, owners=owners, sphere_owner=sphere_owner, **kw)
    h4 = sh.rotate_zh(brdf.clamped_cosine_bands()[: sh.ORDER], nrm)
    e = np.maximum(sh.product(vis, h4) @ light.sh.T, 0.0)  # (N, 3) irradiance (no negative light: SH ringing)
    alb = np.stack([materials[k].albedo for k in mat_of]) if len(mat_of) else np.zeros((0, 3))
    spec = np.stack([materials[k].specular for k in mat_of]) if len(mat_of) else np.zeros((0, 3))
    alpha = np.array([materials[k].phong_exponent for k in mat_of])
    rgb = alb / math.pi * e
    ndv = np.sum(nrm * eye, axis=1, keepdims=True)
    refl = 2.0 * ndv * nrm - eye
    refl /= np.linalg.norm(refl, axis=1, keepdims=True)
    glossy = np.any(spec > 0, axis=1)
    for a in np.unique(alpha[glossy]):
        sel = glossy & (alpha == a)
        g = sh.product(vis[sel], sh.rotate_zh(_phong_zh(float(a)), refl[sel]))
        rgb[sel] += spec[sel] * np.maximum(g @ light.sh.T, 0.0)
    sun = light.directional
    if sun is not None:
        s = sun.direction
        nds = nrm @ s
        lit = nds > 0
        sv = np.zeros(len(pts))
        if lit.any():
            sv[lit] = sunlight.sun_mesh_reference(height, grid, pts[lit], nrm[lit], light, spheres, radius_m,
                                                  owners[lit], sphere_owner)
        rds = np.maximum(refl @ s, 0.0)
        phong = (alpha + 1) / (2 * math.pi) * rds**alpha
        term = alb / math.pi * np.maximum(nds, 0.0)[:, None] + spec * phong[:, None]
        rgb += light.sun_irradiance[None] * (sv * lit)[:, None] * term
    return rgb, vis


def shade_mesh_opencl(runtime: CLRuntime, height: np.ndarray, grid: Grid, pts: np.ndarray, nrm: np.ndarray,
                      eye: np.ndarray, materials: list[MeshMaterial], mat_of: np.ndarray, spheres: np.ndarray,
                      lighting: Lighting, *, directions: int = 16, eps: float | None = None,
                      radius_m: float | None = None, pyramid: tuple[Any, Any] | None = None,
                      owners: np.ndarray | None = None, sphere_owner: np.ndarray | None = None,
                      cache: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`shade_mesh_reference` on the device (``kernels/view.cl:shade_mesh``), float32; ``cache`` (kept
    by the caller while the heights stay) holds the heights' max pyramid between frames."""
    import pyopencl as cl

    from terrashade.compute.horizon.visibility import EPS_HF

    n = len(pts)
    rgb = np.empty((n, 3), np.float32)
    vis = np.empty((n, sh.N_COEFFS), np.float32)
    if n == 0:
        return rgb, vis
    light = lighting.resolved()
    h = check_height(height, grid)
    rt = runtime
    ctx, mf = rt.context, cl.mem_flags
    if pyramid is None and cache is not None:
        pyramid = cache.get("points_pyramid")
    b = points.point_buffers(rt, h, grid, pts, nrm, spheres, directions, EPS_HF if eps is None else eps, radius_m,
                             False, pyramid, owners=owners, sphere_owner=sphere_owner)
    if cache is not None:
        cache["points_pyramid"] = (b.pyr, b.lay)

    def buf(a: np.ndarray) -> cl.Buffer:
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))

    mats = np.concatenate([m.record() for m in materials]) if materials else MeshMaterial().record()
    d_rgb = cl.Buffer(ctx, mf.WRITE_ONLY, rgb.nbytes)
    d_vis = cl.Buffer(ctx, mf.WRITE_ONLY, vis.nbytes)
    rt.kernel("view", "shade_mesh")(
        rt.queue, (-(-n // MESH_GROUP) * MESH_GROUP,), (MESH_GROUP,), b.pyr, b.lay, b.pts, b.nrm,
        buf(eye.astype(np.float32)),
        buf(np.asarray(mat_of, np.int32)), buf(mats), b.pix, b.samples, b.dirs, b.tent, b.spheres,
        b.sphere_owner, b.owners, np.int32(b.n_spheres), b.table, np.int32(b.n_table), np.float32(b.inv_step_deg),
        buf(light.sh.astype(np.float32)), buf(sunlight.sun_record(light)), d_rgb, d_vis, np.int32(n),
        np.int32(directions),
        np.int32(b.n_samples), np.int32(b.rows), np.int32(b.cols), np.int32(b.n_levels), np.float32(b.dy),
        np.float32(b.inv2r), np.float32(b.log_eps), np.float32(_exp.THRESHOLDS["ps2"]), np.int32(_exp.MAX_SQUARINGS),
        *sunlight.march_args(rt, h, grid, radius_m, cache if cache is not None else {"points_pyramid": (b.pyr, b.lay)}))
    cl.enqueue_copy(rt.queue, rgb, d_rgb)
    cl.enqueue_copy(rt.queue, vis, d_vis)
    return rgb, vis


# --- sky and terrain pixels -------------------------------------------------------------------------------------


def sky_radiance(lighting: Lighting, dirs: np.ndarray) -> np.ndarray:
    """The sky's SH radiance ``(N, 3)`` along view rays ``(N, 3)`` (clamped at zero)."""
    light = lighting.resolved()
    return np.maximum(sh.eval_basis(dirs) @ light.sh.T, 0.0)


def terrain_lookup(texture: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear blend ``(N, 3)`` of a DEM-space picture ``(3, rows, cols)`` at cell-space (u, v)."""
    return np.stack([bilinear(np.asarray(texture[c], np.float64), u, v) for c in range(texture.shape[0])], axis=1)


def resolve_reference(camera: Camera, g: GBuffer, texture: np.ndarray | None, lighting: Lighting) -> np.ndarray:
    """``(3, H·W)`` radiance of the terrain and sky pixels (mesh pixels zero): numpy twin of ``view.cl:resolve``."""
    rgb = np.zeros((len(g.kind), 3))
    sky = np.nonzero(g.kind == SKY)[0]
    rgb[sky] = sky_radiance(lighting, camera.rays(sky)[1])
    ter = np.nonzero(g.kind == TERRAIN)[0]
    if len(ter) and texture is not None:
        rgb[ter] = terrain_lookup(texture, g.u[ter], g.v[ter])
    return rgb.T


def resolve_opencl(runtime: CLRuntime, camera: Camera, texture: np.ndarray | None, lighting: Lighting,
                   device: dict, then: Any = None) -> np.ndarray:
    """:func:`resolve_reference` on the device, from the hits :func:`compute.render.view.primary_opencl` left in
    ``device``; float32. ``then(d_rgb)`` runs on the device picture before it is read back."""
    import pyopencl as cl

    ctx, mf = runtime.context, cl.mem_flags
    tex = np.ascontiguousarray(texture if texture is not None else np.zeros((3, 1, 1)), dtype=np.float32)
    w, h = camera.width, camera.height
    out = np.empty((3, w * h), np.float32)
    d_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    runtime.kernel("view", "resolve")(
        runtime.queue, (-(-w // 8) * 8, -(-h // 8) * 8), (8, 8), device["hits"],
        cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tex), np.int32(tex.shape[1]), np.int32(tex.shape[2]),
        cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lighting.resolved().sh.astype(np.float32)),
        device["camera"], d_out, np.int32(w), np.int32(h))
    if then is not None:
        then(d_out)
    cl.enqueue_copy(runtime.queue, out, d_out)
    return out


def reach_box(spheres: np.ndarray, grid: Grid, height: np.ndarray, lighting: Lighting) -> tuple[int, int, int, int]:
    """``(r0, r1, c0, c1)`` of the DEM pixels the spheres can shadow: within r/SIN_MIN of a centre (the
    culling of the fitted logs) or under a sphere's sun shadow down to the lowest terrain."""
    fr = view.CellFrame.of(grid, height.shape)
    c, r = spheres[:, :3], spheres[:, 3]
    reach = r / layouts.SIN_MIN
    pts, rad = [c], [reach]
    sun = lighting.resolved().directional
    if sun is not None:
        s = sun.direction
        drop = np.maximum(c[:, 2] - float(np.nanmin(height)), 0.0) / max(s[2], 1e-3)
        pts.append(c - s * drop[:, None])
        rad.append(r + drop * math.sin(math.radians(sun.angular_radius_deg)))  # the penumbra widens with the drop
    p, rr = np.concatenate(pts), np.concatenate(rad)
    uvz = fr.to_cells(p)
    dx_min = float(np.min(grid.dx))  # columns map with each row's spacing: the narrowest is the widest reach
    uvz[:, 0] = (uvz[:, 0] - 0.5 * (fr.cols - 1)) * fr.dx / dx_min + 0.5 * (fr.cols - 1)
    ru, rv = rr / dx_min + 1.0, rr / fr.dy + 1.0
    rows, cols = height.shape
    c0 = int(np.clip(np.floor(np.min(uvz[:, 0] - ru)) - 1, 0, cols))
    c1 = int(np.clip(np.ceil(np.max(uvz[:, 0] + ru)) + 2, 0, cols))
    r0 = int(np.clip(np.floor(np.min(uvz[:, 1] - rv)) - 1, 0, rows))
    r1 = int(np.clip(np.ceil(np.max(uvz[:, 1] + rv)) + 2, 0, rows))
    return r0, r1, c0, c1


# --- the renderer ---------------------------------------------------------------------------------------------


def _locked(fn: Any) -> Any:
    """A renderer method that holds the renderer's lock (the backend's) while it runs."""

    @functools.wraps(fn)
    def call(self: FrameRenderer, *args: Any, **kw: Any) -> Any:
        with self._lock:
            return fn(self, *args, **kw)

    return call


class FrameRenderer:
    """Frames of one DEM under one light (see the module docstring); the terrain's lit state is kept
    between frames until :meth:`set_height` or :meth:`set_lighting` changes it.

    ``runtime`` None renders with the numpy references (float64, slow: tests and small frames). ``lock``
    (a reentrant lock) is held by every public call: :meth:`compute.runtime.backend.StagedBackend.renderer` gives
    its own, so that frames and the backend's other work never use the device at once.
    """

    def __init__(self, height: np.ndarray, grid: Grid, lighting: Lighting, terrain_material: shading.Material,
                 params: TerrainParams | None = None, runtime: CLRuntime | None = None, *,
                 point_radius_m: float | None = None,
                 lock: contextlib.AbstractContextManager[Any] | None = None) -> None:
        self._lock = lock if lock is not None else contextlib.nullcontext()
        self.grid = grid
        self.params = params or TerrainParams(directions=16)
        self.runtime = runtime
        self.stages: Stages[Any] = NumpyStages() if runtime is None else OpenCLStages(runtime)
        self.terrain_material = terrain_material
        self.point_radius_m = point_radius_m
        self.lighting = lighting
        self.set_height(height)

    @property
    def backend(self) -> str:
        """``numpy`` or ``opencl``."""
        return self.stages.name

    @_locked
    def set_height(self, height: np.ndarray) -> None:
        """A new height field (or the first): the terrain is lit again at the next frame."""
        self.height = self.stages.heights(height, self.grid)
        self._host_height = np.asarray(height, dtype=np.float64)
        self._lit: pipeline.LitTerrain | None = None
        self._device: dict = {}
        self._texture: tuple[bytes, np.ndarray] | None = None

    @_locked
    def set_lighting(self, lighting: Lighting) -> None:
        """A new light: the terrain is lit again at the next frame."""
        self.lighting = lighting
        self._lit = None
        self._texture = None

    @_locked
    def terrain_texture(self, spheres: np.ndarray) -> np.ndarray:
        """The terrain's sky radiance ``(3, rows, cols)`` at its pixels with ``spheres``' sky shadows (the sun
        is added per frame pixel: :meth:`terrain_sun`): the blockers' pass runs on the window they can
        reach (:func:`reach_box`), the rest is the terrain's own picture."""
        light = self.lighting.resolved()
        sky = Lighting(light.sh, None, light.sun_irradiance)
        if self._lit is None:
            from terrashade.compute.horizon.visibility import normals

            self._nrm = normals(self._host_height, self.grid)
            self._lit = pipeline.lit_terrain(self.stages, self.height, self.grid, "shaded", self.params, sky,
                                             self.terrain_material, nrm=self._nrm)
            pipeline.clear_route(self.stages, self._lit, self.grid, sky, self.terrain_material)
        key = np.ascontiguousarray(spheres, np.float64).tobytes()
        if self._texture is not None and self._texture[0] == key:
            return self._texture[1]
        tex = np.array(self._lit.out, dtype=np.float64)
        if len(spheres):
            r0, r1, c0, c1 = reach_box(spheres, self.grid, self.height, light)
            cols = self.height.shape[1]
            c0 = min(c0, cols - c1)  # columns symmetric about the centre: the window's x frame is the DEM's in
            c1 = cols - c0           # every row, whatever its spacing (the blockers' pass is per pixel)
            if r1 - r0 >= 2 and c1 - c0 >= 2:
                sub, g = self._lit.window(r0, r1, c0, c1), self._window_grid(r0, r1, c0, c1)
                tex[:, r0:r1, c0:c1] = pipeline.with_blockers(self.stages, sub, g, sky, self.terrain_material,
                                                             np.asarray(spheres, dtype=np.float64))
        self._texture = (key, tex)
        return tex

    def _window_grid(self, r0: int, r1: int, c0: int, c1: int) -> Grid:
        return Grid(self.grid.dx[r0:r1], self.grid.ys[r0:r1])

    @_locked
    def terrain_sun(self, u: np.ndarray, v: np.ndarray, spheres: np.ndarray) -> np.ndarray:
        """The sun's radiance ``(N, 3)`` at terrain hits (cell-space ``u, v``), decided at each hit on the
        bilinear surface against the heights and the spheres (:mod:`compute.render.sunlight`)."""
        h, light = self._host_height, self.lighting.resolved()
        rows, cols = h.shape
        dx = np.interp(v, np.arange(rows, dtype=np.float64), self.grid.dx)
        z = bilinear(h, u, v) + sunlight.SURFACE_BIAS * float(np.min(self.grid.dx))
        p = np.stack([(u - 0.5 * (cols - 1)) * dx, np.interp(v, np.arange(rows), self.grid.ys), z], axis=1)
        sph = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
        if self.runtime is None:
            sv = sunlight.sun_points_reference(h, self.grid, p, light, sph, radius_m=self.point_radius_m)
        else:
            sv = sunlight.sun_points_opencl(self.runtime, h, self.grid, p, light, sph, radius_m=self.point_radius_m,
                                            cache=self._device)
        nrm = terrain_lookup(self._nrm, u, v)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        alb = terrain_lookup(self.terrain_material.albedo_at(h.shape), u, v)
        return sunlight.terrain_sun(np.nan_to_num(sv), nrm, alb, self.terrain_material, light)

    @_locked
    def primary(self, camera: Camera, meshes: Meshes) -> GBuffer:
        """Primary visibility of every pixel."""
        if self.runtime is None:
            return view.primary_reference(self.height, self.grid, camera, meshes)
        return view.primary_opencl(self.runtime, self.height, self.grid, camera, meshes, cache=self._device)

    @_locked
    def shade_meshes(self, pts: np.ndarray, nrm: np.ndarray, eye: np.ndarray, scene: Scene,
                     mat_of: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(rgb, vis)`` of mesh shading points."""
        d, eps, rad = self.params.directions, self.params.eps, self.point_radius_m
        mats = list(scene.materials)
        if self.runtime is None:
            return shade_mesh_reference(self.height, self.grid, pts, nrm, eye, mats, mat_of, scene.spheres,
                                        self.lighting, directions=d, eps=eps, radius_m=rad, owners=mat_of,
                                        sphere_owner=scene.sphere_mesh)
        return shade_mesh_opencl(self.runtime, self.height, self.grid, pts, nrm, eye, mats, mat_of, scene.spheres,
                                 self.lighting, directions=d, eps=eps, radius_m=rad, owners=mat_of,
                                 sphere_owner=scene.sphere_mesh, cache=self._device)

    @_locked
    def render(self, camera: Camera, scene: Scene | None = None) -> Frame:
        """One frame of the scene seen by the camera."""
        scene = scene or Scene()
        times: dict[str, float] = {}
        t0 = time.perf_counter()
        g = self.primary(camera, scene.meshes)
        t1 = time.perf_counter()
        times["primary"] = t1 - t0
        tex = self.terrain_texture(scene.spheres) if np.any(g.kind == TERRAIN) else None
        t2 = time.perf_counter()
        times["terrain"] = t2 - t1
        sun = self.lighting.resolved().directional is not None and tex is not None
        if self.runtime is None:
            rgb = resolve_reference(camera, g, tex, self.lighting)
            terr = np.nonzero(g.kind == TERRAIN)[0]
            if sun and len(terr):
                rgb[:, terr] += self.terrain_sun(g.u[terr], g.v[terr], scene.spheres).T
        else:  # (the sun's pass adds to the device picture from the hits, before it is read back)
            rt = self.runtime
            sun_pass = functools.partial(
                sunlight.terrain_sun_opencl, rt, size=(camera.width, camera.height), hits=self._device["hits"],
                height=self._host_height, grid=self.grid, nrm=self._nrm, material=self.terrain_material,
                light=self.lighting.resolved(), spheres=scene.spheres, radius_m=self.point_radius_m, cache=self._device)
            rgb = resolve_opencl(rt, camera, tex, self.lighting, self._device, sun_pass if sun else None)
        t3 = time.perf_counter()
        times["resolve"] = t3 - t2
        mesh = np.nonzero(g.kind == MESH)[0]
        nrm = g.normal[mesh]
        o, d = camera.rays(mesh)
        pts = o + d * g.t[mesh, None]
        vis = np.zeros((len(mesh), sh.N_COEFFS))
        if len(mesh):
            pts = own_sphere_points(pts, g.mesh[mesh], scene.spheres, scene.sphere_mesh)
            mrgb, vis = self.shade_meshes(pts, nrm, -d, scene, g.mesh[mesh])
            rgb[:, mesh] = mrgb.T
        times["meshes"] = time.perf_counter() - t3
        return Frame(rgb.reshape(3, camera.height, camera.width), g, pts, nrm, np.asarray(vis), times)
