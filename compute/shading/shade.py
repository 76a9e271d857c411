"""Per-pixel shading: visibility × light × BRDF → linear RGB radiance, and the diffuse transfer.

Reflected radiance of a pixel with normal n, albedo ρ, specular colour k_s, Phong exponent α and
mirror direction r of the view (technique §6; conventions in compute/README.md):

* sky (SH): ``ρ ⟨V, LH(n)⟩`` (the L∗H(n) table of :mod:`compute.shading.brdf`) plus the glossy
  ``k_s ⟨L, G⟩`` where G is ``sh_exp(V_log + F_log(r))`` (the talk's log-BRDF, DC-renormalized:
  ``glossy="log"``) or the triple product ``V ∗ F_α(r)`` (``glossy="triple"``, the reference);
* sun (directional): ``E_sun · s_vis · (ρ/π · max(n·s, 0) + k_s F_α(s) [n·s > 0])`` where the sun's
  visible fraction ``s_vis`` is the disc above the horizon in the sun's azimuth (penumbra from the
  disc's angular radius, :func:`compute.shading.sun.disc_fraction_above`) times the part of the disc that
  no sphere covers (ray tests, :func:`compute.shading.sun.disc_overlap_fraction`).

The transfer product is ``T = V ∗ max(n·ω, 0)`` (16 coefficients): ``⟨L, T⟩`` is the irradiance of the
pixel under any SH radiance L, and ``ρ/π ⟨L, T⟩`` its diffuse radiance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid
from terrashade.compute.runtime import layouts
from terrashade.compute.runtime.layouts import ShadeFlag
from terrashade.compute.sh import basis as sh
from terrashade.compute.sh.exp import sh_exp
from terrashade.compute.shading import brdf
from terrashade.compute.shading.lighting import Lighting, check_rgb
from terrashade.compute.shading.sun import SunPosition, disc_fraction_above, disc_overlap_fraction

if TYPE_CHECKING:
    import pyopencl as cl

    from terrashade.compute.runtime.opencl import CLRuntime

GLOSSY_METHODS = ("log", "triple")


@dataclass(frozen=True)
class Material:
    """Surface reflectance: diffuse albedo (RGB or a ``(3, rows, cols)`` raster), normalized Phong
    specular colour and exponent, the view direction (unit, towards the viewer; nadir by default)."""

    albedo: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))
    specular: np.ndarray = field(default_factory=lambda: np.zeros(3))
    phong_exponent: float = 32.0
    view: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    glossy: str = "log"

    def __post_init__(self) -> None:
        a = np.asarray(self.albedo, dtype=np.float64)
        if a.ndim == 3:
            if a.shape[0] == 1:
                a = np.repeat(a, 3, axis=0)
            if a.shape[0] != 3:
                raise InvalidParameter(f"an albedo raster must have 1 or 3 bands, got {a.shape[0]}")
            ok = np.isfinite(a)
            if np.any(ok & ((a < 0) | (a > 1))):
                raise InvalidParameter(f"albedo values must be within [0, 1], found {float(a[ok].min()):g} to "
                                 f"{float(a[ok].max()):g}")
        else:
            a = check_rgb(a, "albedo")
            if np.any(a > 1):
                raise InvalidParameter(f"albedo must be within [0, 1], got {', '.join(f'{x:g}' for x in a)}")
        object.__setattr__(self, "albedo", a)
        k = check_rgb(self.specular, "specular colour")
        if np.any(k > 1):
            raise InvalidParameter(f"specular colour must be within [0, 1], got {', '.join(f'{x:g}' for x in k)}")
        object.__setattr__(self, "specular", k)
        if k.any():
            brdf.check_alpha(self.phong_exponent)
        v = np.asarray(self.view, dtype=np.float64).reshape(-1)
        if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
            raise InvalidParameter("the view direction must be three finite numbers, not all zero")
        v = v / np.linalg.norm(v)
        if v[2] <= 0:
            raise InvalidParameter("the view direction must point up (towards a viewer above the terrain)")
        object.__setattr__(self, "view", v)
        if self.glossy not in GLOSSY_METHODS:
            raise InvalidParameter(f"glossy method must be one of {', '.join(GLOSSY_METHODS)}, got {self.glossy!r}")

    @property
    def has_specular(self) -> bool:
        """Whether any specular colour channel is non-zero."""
        return bool(np.any(self.specular > 0))

    def albedo_at(self, shape: tuple[int, int]) -> np.ndarray:
        """Albedo ``(3, rows, cols)`` (a raster must match the tile)."""
        if self.albedo.ndim == 3:
            if self.albedo.shape[1:] != tuple(shape):
                raise InvalidParameter(f"the albedo raster is {self.albedo.shape[2]} x {self.albedo.shape[1]}, the DEM "
                                 f"{shape[1]} x {shape[0]}")
            return self.albedo
        return np.broadcast_to(self.albedo[:, None, None], (3, *shape))

    def with_albedo(self, albedo: np.ndarray) -> Material:
        """The same material with another albedo (a window of an albedo raster)."""
        return Material(albedo, self.specular, self.phong_exponent, self.view, self.glossy)


def view_direction(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector towards a viewer at compass azimuth and elevation (degrees)."""
    if not (math.isfinite(azimuth_deg) and math.isfinite(elevation_deg) and 0.0 < elevation_deg <= 90.0):
        raise InvalidParameter(f"the view elevation must be in (0, 90] degrees, got {elevation_deg}")
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.sin(a) * math.cos(e), math.cos(a) * math.cos(e), math.sin(e)])


def pixel_positions(height: np.ndarray, grid: Grid) -> np.ndarray:
    """Local metres ``(3, rows, cols)`` of the pixel centres on the surface."""
    rows, cols = height.shape
    x = (np.arange(cols)[None, :] - 0.5 * (cols - 1)) * np.asarray(grid.dx)[:, None]
    y = np.broadcast_to(np.asarray(grid.ys)[:, None], (rows, cols))
    return np.stack([x, y, np.asarray(height, dtype=np.float64)])


def sun_visibility_reference(
    sun_slopes: np.ndarray,
    sun: SunPosition,
    positions: np.ndarray | None = None,
    spheres: np.ndarray | None = None,
) -> np.ndarray:
    """Visible fraction of the solar disc ``(rows, cols)``.

    ``sun_slopes`` is the horizon slope ``tan σ`` in the sun's azimuth; ``positions`` ``(3, rows, cols)``
    and ``spheres`` ``(M, 4)`` (local metres) add the spheres' ray tests. NaN slopes give NaN.
    """
    r = sun.angular_radius_deg
    vis = disc_fraction_above(sun.elevation_deg - np.degrees(np.arctan(sun_slopes)), r)
    vis = np.where(np.isfinite(sun_slopes), vis, np.nan)
    if spheres is not None and len(spheres) and positions is not None:
        s = sun.direction
        rs = math.radians(r)
        for cx, cy, cz, rad in np.asarray(spheres, dtype=np.float64):
            d = np.stack([cx - positions[0], cy - positions[1], cz - positions[2]])
            dist = np.linalg.norm(d, axis=0)
            inside = dist <= rad
            with np.errstate(invalid="ignore", divide="ignore"):
                beta = np.arcsin(np.clip(rad / dist, 0.0, 1.0))
                gamma = np.arccos(np.clip(np.einsum("k...,k->...", d, s) / dist, -1.0, 1.0))
            cover = np.where(inside, 1.0, disc_overlap_fraction(gamma, rs, beta))
            vis = vis * (1.0 - cover)
    return vis


def _dot_light(light: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``⟨L_c, G⟩`` for SH light ``(3, 16)`` and per-pixel vectors ``(16, ...)`` → ``(3, ...)``."""
    return np.einsum("ci,i...->c...", light, g)


def glossy_vectors(vis: np.ndarray, logvis: np.ndarray | None, refl: np.ndarray, material: Material) -> np.ndarray:
    """Per-pixel ``G`` ``(16, rows, cols)`` with ``⟨L, G⟩ = ∫ L V F_α(r)``: log-BRDF route or triple product."""
    axis = np.moveaxis(refl, 0, -1)
    ok = np.all(np.isfinite(axis), axis=-1)
    axis = np.where(ok[..., None], axis, np.array([0.0, 0.0, 1.0]))
    if material.glossy == "log":
        if logvis is None:
            raise ValueError("the log-BRDF route needs the log-visibility")
        f = sh.rotate_zh(brdf.log_phong_renormalized(material.phong_exponent), axis)
        lv = np.moveaxis(logvis, 0, -1)
        lv = np.where(np.isfinite(lv), lv, 0.0)
        g = sh_exp(lv + f)
    else:
        f = sh.rotate_zh(brdf.phong_zh(material.phong_exponent), axis)
        v = np.moveaxis(vis, 0, -1)
        g = sh.product(np.where(np.isfinite(v), v, 0.0), f)
    g = np.where(ok[..., None], g, np.nan)
    return np.moveaxis(g, -1, 0)


def shade_reference(
    vis: np.ndarray,
    nrm: np.ndarray,
    lighting: Lighting,
    material: Material,
    *,
    logvis: np.ndarray | None = None,
    sun_vis: np.ndarray | None = None,
    lh_size: int = brdf.LH_TABLE_SIZE,
) -> np.ndarray:
    """Linear RGB radiance ``(3, rows, cols)`` (float64) of pixels with visibility ``vis`` (16, rows, cols)
    and normals ``nrm`` (3, rows, cols); ``sun_vis`` (rows, cols) is the sun's visible fraction
    (needed when the lighting has a directional sun). NaN where the inputs are NaN."""
    light = lighting.resolved()
    shape = vis.shape[1:]
    alb = material.albedo_at(shape)
    lh = brdf.lh_lookup(brdf.lh_table(light.sh, lh_size), nrm)  # (3, 16, rows, cols)
    # each SH sky term clamped at zero: order 4 rings below zero where visibility is sharp, and the
    # truth is never negative, so the clamp never moves a value away from it (compute/README.md)
    out = alb * np.maximum(np.einsum("i...,ci...->c...", vis, lh), 0.0)
    refl = brdf.reflect_view(nrm, material.view)
    if material.has_specular:
        g = glossy_vectors(vis, logvis, refl, material)
        out = out + material.specular[:, None, None] * np.maximum(_dot_light(light.sh, g), 0.0)
    sun = light.directional
    if sun is not None:
        if sun_vis is None:
            raise ValueError("a directional sun needs the sun's visible fraction")
        s = sun.direction
        nds = np.einsum("k...,k->...", nrm, s)
        e = light.sun_irradiance[:, None, None] * sun_vis
        term = alb / math.pi * np.maximum(nds, 0.0)
        if material.has_specular:
            a = material.phong_exponent
            rds = np.maximum(np.einsum("k...,k->...", refl, s), 0.0)
            term = term + material.specular[:, None, None] * ((a + 1) / (2 * math.pi) * rds**a * (nds > 0))
        out = out + e * term
    return out


def transfer_reference(vis: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    """Diffuse transfer ``T = V ∗ max(n·ω, 0)`` ``(16, rows, cols)``: irradiance = ⟨L, T⟩."""
    axis = np.moveaxis(nrm, 0, -1)
    ok = np.all(np.isfinite(axis), axis=-1)
    h = sh.rotate_zh(brdf.clamped_cosine_bands()[: sh.ORDER], np.where(ok[..., None], axis, [0.0, 0.0, 1.0]))
    v = np.moveaxis(vis, 0, -1)
    t = sh.product(np.where(np.isfinite(v), v, 0.0), h)
    return np.moveaxis(np.where(ok[..., None] & np.isfinite(v[..., :1]), t, np.nan), -1, 0)


# --- OpenCL ---------------------------------------------------------------------------------------


def _shade_params(light: Lighting, material: Material) -> tuple[np.ndarray, ShadeFlag]:
    """The kernel's parameter block (:data:`compute.runtime.layouts.SHADE_PARAMS`) and flags (``kernels/shade.cl``)."""
    p = np.zeros((), layouts.SHADE_PARAMS)
    flags = ShadeFlag(0)
    p["view"] = material.view
    p["spec"] = material.specular
    if material.has_specular:
        flags |= ShadeFlag.SPECULAR
        if material.glossy == "log":
            flags |= ShadeFlag.GLOSSY_LOG
            p["lobe"] = brdf.log_phong_renormalized(material.phong_exponent)
        else:
            p["lobe"] = brdf.phong_zh(material.phong_exponent)
        p["alpha"] = material.phong_exponent
    sun = light.directional
    if sun is not None:
        flags |= ShadeFlag.SUN
        p["sun_dir"] = sun.direction
        p["sun_irr"] = light.sun_irradiance
        p["sun_rad"] = math.radians(sun.angular_radius_deg)
        p["sun_elev_deg"] = sun.elevation_deg
        p["sun_rad_deg"] = sun.angular_radius_deg
    if material.albedo.ndim == 3:
        flags |= ShadeFlag.ALBEDO_RASTER
    return p.reshape(1).view(np.float32), flags


def shade_opencl(
    runtime: CLRuntime,
    d_vis: cl.Buffer | None,
    shape: tuple[int, int],
    nrm: np.ndarray,
    lighting: Lighting,
    material: Material,
    *,
    d_logvis: cl.Buffer | None = None,
    d_sun_slopes: cl.Buffer | None = None,
    height: np.ndarray | None = None,
    grid: Grid | None = None,
    spheres: np.ndarray | None = None,
    lh_size: int = brdf.LH_TABLE_SIZE,
) -> np.ndarray:
    """:func:`shade_reference` on the device from device buffers of V (and V_log, and the sun's horizon
    slopes); the sun's visibility is formed in the kernel. ``d_vis=None`` takes V = sh_exp(V_log)
    in the kernel (the log route). Returns float32 ``(3, rows, cols)``."""
    import pyopencl as cl

    from terrashade.compute.sh import exp as _exp

    rows, cols = shape
    npix = rows * cols
    light = lighting.resolved()
    ctx, q = runtime.context, runtime.queue
    mf = cl.mem_flags

    def buf(a: np.ndarray) -> cl.Buffer:
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, dtype=np.float32))

    prm, flags = _shade_params(light, material)
    if d_vis is None:
        flags |= ShadeFlag.VIS_FROM_LOG
    if (flags & (ShadeFlag.GLOSSY_LOG | ShadeFlag.VIS_FROM_LOG)) and d_logvis is None:
        raise ValueError("the log-BRDF route needs the log-visibility")
    dummy = buf(np.zeros(4))
    if flags & ShadeFlag.SUN:
        if d_sun_slopes is None or height is None or grid is None:
            raise ValueError("a directional sun needs the sun's horizon slopes, the heights and the grid")
        sph = np.zeros((0, 4)) if spheres is None else np.asarray(spheres, dtype=np.float64)
        d_sun, d_h, d_dx, d_ys = d_sun_slopes, buf(height), buf(grid.dx), buf(grid.ys)
        d_sph = buf(sph.reshape(-1, 4)) if len(sph) else dummy
        n_sph = len(sph)
    else:
        d_sun = d_h = d_dx = d_ys = d_sph = dummy
        n_sph = 0
    d_lv = d_logvis if d_logvis is not None else dummy
    alb = material.albedo
    table = brdf.lh_table(light.sh, lh_size)
    out = np.empty((3, rows, cols), np.float32)
    d_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    gsize = ((npix + 63) // 64) * 64
    runtime.kernel("shade", "shade")(
        q, (gsize,), (64,), d_vis if d_vis is not None else d_lv, d_lv, buf(nrm), buf(alb),
        buf(table), np.int32(lh_size), buf(light.sh), buf(prm), d_sun, d_h, d_dx, d_ys, d_sph,
        np.int32(n_sph), d_out, np.int32(rows), np.int32(cols), np.int32(flags),
        np.float32(_exp.THRESHOLDS["ps2"]), np.int32(_exp.MAX_SQUARINGS),
    )
    cl.enqueue_copy(q, out, d_out)
    return out


def transfer_opencl(runtime: CLRuntime, d_vis: cl.Buffer, shape: tuple[int, int], nrm: np.ndarray) -> np.ndarray:
    """:func:`transfer_reference` on the device; float32 ``(16, rows, cols)``."""
    import pyopencl as cl

    rows, cols = shape
    npix = rows * cols
    ctx, q = runtime.context, runtime.queue
    mf = cl.mem_flags
    d_n = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(nrm, dtype=np.float32))
    out = np.empty((sh.N_COEFFS, rows, cols), np.float32)
    d_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    gsize = ((npix + 63) // 64) * 64
    runtime.kernel("shade", "transfer")(q, (gsize,), (64,), d_vis, d_n, d_out, np.uint32(npix))
    cl.enqueue_copy(q, out, d_out)
    return out
