"""The directional sun at shading points, decided per point (a frame pixel), not per DEM cell.

A point's visible share of the sun's disc is the disc above its horizon in the sun's azimuth times the
part of the disc that no sphere covers (:func:`compute.shading.sun.disc_overlap_fraction`). The horizon
has two parts:

* the **near field**, up to :data:`NEAR_PX` DEM pixels, is exact on the bilinear height surface: along
  the march the surface is quadratic within each cell, so the highest slope seen from the point is at a
  crossing of a grid line or at the one stationary point inside a cell, and every one of them is
  evaluated (:func:`near_slopes_reference`, ``view.cl:near_slope``). Walls, roof edges and poles
  are where shadow edges live, and they are all near;
* the **far field**, beyond it, is the offset march of :mod:`compute.blockers.points` over the max
  pyramid (its samples past the near field only).

Terrain pixels of a frame take the sky from the DEM-space texture (smooth at the DEM's scale) and the sun
from here (:func:`terrain_sun`), so sun shadows and the spheres' contact shadows are as sharp as the frame.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.blockers import points
from terrashade.compute.blockers.spheres import is_own
from terrashade.compute.geometry import Grid, base_spacing, check_height
from terrashade.compute.runtime import layouts
from terrashade.compute.shading import brdf, shade as shading
from terrashade.compute.shading.lighting import Lighting
from terrashade.compute.shading.sun import disc_fraction_above, disc_overlap_fraction

if TYPE_CHECKING:
    import pyopencl as cl

    from terrashade.compute.runtime.opencl import CLRuntime

NEAR_PX = 64
"""Reach of the exact near field, DEM pixels (the far field's samples start past it)."""
SURFACE_BIAS = 1e-3
"""A terrain point marches from this fraction of a pixel above the surface (float32 round-off)."""
CHUNK = 8192
"""Points per vectorized block of the numpy reference."""


def sun_record(light: Lighting) -> np.ndarray:
    """The ``VIEW_SUN`` record of a resolved light (no sun: zero irradiance)."""
    sun = light.directional
    if sun is None:
        return layouts.pack(layouts.VIEW_SUN, dir=(0, 0, 1), irr=(0, 0, 0), rad=0.0, elev_deg=0.0, rad_deg=1.0,
                            step=(0, 0))
    az = math.radians(sun.azimuth_deg)
    return layouts.pack(layouts.VIEW_SUN, dir=sun.direction, irr=light.sun_irradiance,
                        rad=math.radians(sun.angular_radius_deg), elev_deg=sun.elevation_deg,
                        rad_deg=sun.angular_radius_deg, step=(math.sin(az), math.cos(az)))


def _crossings(x0: np.ndarray, a: np.ndarray, near: float, n: int) -> np.ndarray:
    """Distances ``(P, n)`` at which ``x0 + a t`` crosses whole numbers, in order (inf when ``a = 0``)."""
    k = np.arange(1, n + 1)[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        up = (np.floor(x0)[:, None] + k - x0[:, None]) / a[:, None]
        down = (np.ceil(x0)[:, None] - k - x0[:, None]) / a[:, None]
    t = np.where(a[:, None] > 0, up, np.where(a[:, None] < 0, down, np.inf))
    return np.where(t <= near, t, np.inf)


def near_slopes_reference(height: np.ndarray, col0: np.ndarray, row0: np.ndarray, pz: np.ndarray,
                          ax: np.ndarray, ay: np.ndarray, near: float) -> np.ndarray:
    """The exact highest slope ``(P,)`` (≥ 0) of the bilinear surface ``height`` seen from points at
    (``col0``, ``row0``, height ``pz``) along ``(ax, ay)`` (columns and rows per metre), up to ``near``
    metres: every grid-line crossing and each cell's stationary point of ``(h(t) − pz) / t``."""
    h = np.asarray(height, dtype=np.float64)
    rows, cols = h.shape
    ax, ay = np.broadcast_to(ax, col0.shape).astype(float), np.broadcast_to(ay, col0.shape).astype(float)
    nc = int(math.ceil(float(np.max(np.abs(ax))) * near)) + 2
    nr = int(math.ceil(float(np.max(np.abs(ay))) * near)) + 2
    ts = np.sort(np.concatenate([_crossings(col0, ax, near, nc), _crossings(row0, ay, near, nr),
                                 np.full((len(col0), 1), near)], axis=1), axis=1)
    t0 = np.concatenate([np.zeros((len(col0), 1)), ts[:, :-1]], axis=1)
    ok = np.isfinite(ts) & (ts > t0)
    t0, t1 = np.where(ok, t0, 0.0), np.where(ok, ts, 1.0)
    tm = 0.5 * (t0 + t1)
    cm, rm = col0[:, None] + ax[:, None] * tm, row0[:, None] + ay[:, None] * tm
    ok &= (cm >= 0) & (cm < cols - 1) & (rm >= 0) & (rm < rows - 1)
    j = np.clip(np.floor(cm).astype(np.int64), 0, cols - 2)
    i = np.clip(np.floor(rm).astype(np.int64), 0, rows - 2)
    h00, h01, h10, h11 = h[i, j], h[i, j + 1], h[i + 1, j], h[i + 1, j + 1]
    u0, v0 = col0[:, None] - j, row0[:, None] - i
    b, c, d = h01 - h00, h10 - h00, h00 - h01 - h10 + h11
    qa = d * ax[:, None] * ay[:, None]
    qb = b * ax[:, None] + c * ay[:, None] + d * (u0 * ay[:, None] + v0 * ax[:, None])
    qc = h00 + b * u0 + c * v0 + d * u0 * v0
    z = pz[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        end = ((qa * t1 + qb) * t1 + qc - z) / t1
        q = (qc - z) / qa
        tsx = np.sqrt(np.where((qa != 0) & (q > 0), q, np.nan))
        inner = np.where((tsx > t0) & (tsx < t1), ((qa * tsx + qb) * tsx + qc - z) / tsx, np.nan)
    cand = np.where(ok, np.fmax(end, inner), np.nan)
    return np.fmax(np.nanmax(np.where(np.isfinite(cand), cand, -np.inf), axis=1), 0.0)


def _march_frame(height: np.ndarray, grid: Grid, p: np.ndarray, azimuth_deg: float) -> tuple:
    """``(col0, row0, ax, ay)`` of local points and the march's rates along a compass azimuth."""
    col0, row0 = points._pixel_coords(p, grid, height.shape)
    dxp = np.interp(row0, np.arange(height.shape[0], dtype=np.float64), grid.dx)
    a = math.radians(azimuth_deg)
    return col0, row0, math.sin(a) / dxp, np.full(len(p), -math.cos(a) / abs(grid.mean_dy))


def sun_slopes_reference(height: np.ndarray, grid: Grid, pts: np.ndarray, azimuth_deg: float, *,
                         radius_m: float | None = None, near_px: int = NEAR_PX) -> np.ndarray:
    """Horizon slopes ``(N,)`` (≥ 0) from local points in a compass azimuth: the exact near field over
    ``near_px`` pixels, the far samples of the offset march past it."""
    h = check_height(height, grid).astype(np.float64)
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    near = near_px * base_spacing(grid)
    t = points.slopes_reference(h, grid, p, 1, radius_m=radius_m, azimuths_deg=np.array([azimuth_deg]),
                                min_dist_m=near)[0]
    for k in range(0, len(p), CHUNK):
        col0, row0, ax, ay = _march_frame(h, grid, p[k:k + CHUNK], azimuth_deg)
        t[k:k + CHUNK] = np.maximum(t[k:k + CHUNK], near_slopes_reference(h, col0, row0, p[k:k + CHUNK, 2], ax, ay,
                                                                            near))
    return t


def sun_points_reference(height: np.ndarray, grid: Grid, pts: np.ndarray, light: Lighting, spheres: np.ndarray,
                         *, radius_m: float | None = None, near_px: int = NEAR_PX) -> np.ndarray:
    """Visible fraction of the sun's disc ``(N,)`` at local points that own no sphere (terrain points; numpy
    float64): the exact near field, the far march, then every sphere's disc overlap (a point inside a
    sphere sees none of the sun, the ``shaded`` product's rule)."""
    sun = light.directional
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if sun is None or not len(p):
        return np.zeros(len(p))
    t = sun_slopes_reference(height, grid, p, sun.azimuth_deg, radius_m=radius_m, near_px=near_px)
    sv = disc_fraction_above(sun.elevation_deg - np.degrees(np.arctan(t)), sun.angular_radius_deg)
    s, rs = sun.direction, math.radians(sun.angular_radius_deg)
    for cx, cy, cz, rad in np.asarray(spheres, dtype=np.float64).reshape(-1, 4):
        d = np.array([cx, cy, cz]) - p
        dist = np.linalg.norm(d, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            beta = np.arcsin(np.clip(rad / dist, 0.0, 1.0))
            gamma = np.arccos(np.clip(d @ s / dist, -1.0, 1.0))
        sv = sv * (1.0 - np.where(dist <= rad, 1.0, disc_overlap_fraction(gamma, rs, beta)))
    return sv


def sun_mesh_reference(height: np.ndarray, grid: Grid, p: np.ndarray, nrm: np.ndarray, light: Lighting,
                        spheres: np.ndarray, radius_m: float | None, owners: np.ndarray,
                        sphere_owner: np.ndarray) -> np.ndarray:
    """Visible fraction of the sun's disc at mesh points ``(N,)``: the horizon in the sun's azimuth
    (:func:`sun_slopes_reference`), then every sphere that does not contain the point and is not its own
    (the disc overlap of :mod:`compute.shading.sun`)."""
    sun = light.directional
    if sun is None:
        return np.zeros(len(p))
    t = sun_slopes_reference(height, grid, p, sun.azimuth_deg, radius_m=radius_m)
    sv = shading.sun_visibility_reference(t, sun)
    s, rs = sun.direction, math.radians(sun.angular_radius_deg)
    for k, (cx, cy, cz, rad) in enumerate(spheres):
        d = np.array([cx, cy, cz]) - p
        dist = np.linalg.norm(d, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            beta = np.arcsin(np.clip(rad / dist, 0.0, 1.0))
            gamma = np.arccos(np.clip(d @ s / dist, -1.0, 1.0))
        own = is_own(owners, int(sphere_owner[k]), dist <= rad, np.sum(d * nrm, axis=1))
        cover = np.where((dist <= rad) | own, 0.0, disc_overlap_fraction(gamma, rs, beta))
        sv = sv * (1.0 - cover)
    return sv


def sun_points_opencl(runtime: CLRuntime, height: np.ndarray, grid: Grid, pts: np.ndarray, light: Lighting,
                      spheres: np.ndarray, *, radius_m: float | None = None, near_px: int = NEAR_PX,
                      cache: dict | None = None) -> np.ndarray:
    """:func:`sun_points_reference` of points that own no sphere (terrain pixels) on the device
    (``view.cl:sun_points``), float32; ``cache`` keeps the heights' pyramid and buffer between frames."""
    import pyopencl as cl

    from terrashade.compute.horizon.multires import PIXEL_SCHEDULE
    from terrashade.compute.horizon.pyramid import n_levels
    from terrashade.compute.horizon.visibility import EPS_HF

    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(p), np.float32)
    sun = light.directional
    if sun is None or not len(p):
        return out
    h = check_height(height, grid)
    rt, mf = runtime, cl.mem_flags
    cache = {} if cache is None else cache
    b = points.point_buffers(rt, h, grid, p, np.zeros_like(p), spheres, 4, EPS_HF, radius_m, False,
                             cache.get("points_pyramid"))
    cache["points_pyramid"] = (b.pyr, b.lay)
    if "heights" not in cache:
        cache["heights"] = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR,
                                     hostbuf=np.ascontiguousarray(h, np.float32))
    s0 = base_spacing(grid)
    near = near_px * s0
    taus = PIXEL_SCHEDULE.taus((radius_m or points.default_radius(grid, h.shape)) / s0)
    far = taus * s0 > near
    samples = layouts.pack(layouts.MARCH_SAMPLE, dist=taus[far] * s0,
                           level=PIXEL_SCHEDULE.levels(taus, n_levels(h.shape))[far])
    d_samples = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR,
                          hostbuf=samples if len(samples) else layouts.pack(layouts.MARCH_SAMPLE, dist=[1e30],
                                                                            level=[0]))
    d_out = cl.Buffer(rt.context, mf.WRITE_ONLY, out.nbytes)
    d_sun = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sun_record(light))
    rt.kernel("view", "sun_points")(
        rt.queue, (-(-len(p) // 64) * 64,), (64,), b.pyr, b.lay, cache["heights"], b.pts, b.pix, d_samples,
        b.spheres, cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR,
                             hostbuf=np.arange(max(b.n_spheres, 1), dtype=np.int32)), np.int32(b.n_spheres),
        d_sun, d_out, np.int32(len(p)), np.int32(int(far.sum())),
        np.int32(b.rows), np.int32(b.cols), np.int32(b.n_levels), np.float32(b.dy), np.float32(near),
        np.float32(np.nanmax(h)), cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=block_max(h)),
        np.int32(BLOCK_PX))
    cl.enqueue_copy(rt.queue, out, d_out)
    return out


BLOCK_PX = 16
"""Side of the blocks whose highest heights bound the near march (it stops where none can reach the sun)."""


def block_max(height: np.ndarray, block: int = BLOCK_PX) -> np.ndarray:
    """``(ceil(rows / block), ceil(cols / block))`` highest height of each block of pixels and its next row and
    column (the cells a march through the block meets), float32; −inf where all is no data."""
    h = np.asarray(height, dtype=np.float64)
    rows, cols = h.shape
    br, bc = -(-rows // block), -(-cols // block)
    pad = np.full((br * block + 1, bc * block + 1), -np.inf)
    pad[:rows, :cols] = np.where(np.isfinite(h), h, -np.inf)
    core = pad[:br * block, :bc * block].reshape(br, block, bc, block).max(axis=(1, 3))
    edge_r = pad[block::block, :bc * block].reshape(br, bc, block).max(axis=2)  # (the next block's first row)
    edge_c = pad[:br * block, block::block].reshape(br, block, bc).max(axis=1)
    return np.maximum(core, np.maximum(edge_r, edge_c)).astype(np.float32)


BIN_PX = 16
"""Side of the DEM-pixel bins that list the spheres whose sun shadow may reach them."""


def shadow_bins(spheres: np.ndarray, grid: Grid, height: np.ndarray, light: Lighting,
                bin_px: int = BIN_PX) -> tuple[np.ndarray, np.ndarray, int]:
    """``(start, spheres, bins across)``: per bin of ``bin_px`` DEM pixels (row-major), the spheres whose sun
    shadow may reach it (CSR: bin b lists ``spheres[start[b]:start[b + 1]]``). A point is shaded by a sphere
    only if the ray to the sun passes within r of its centre: its ground position then lies within r of the
    centre's trace down the sun's direction from the terrain's highest to its lowest height, grown by the
    penumbra and a pixel; each sphere goes to the bins of that capsule's box (conservative)."""
    rows, cols = height.shape
    across, down = -(-cols // bin_px), -(-rows // bin_px)
    sun = light.directional
    sph = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    lists: list[list[int]] = [[] for _ in range(across * down)]
    if sun is not None and len(sph) and sun.direction[2] > 0:
        s = sun.direction
        lo, hi = float(np.nanmin(height)), float(np.nanmax(height))
        dy = abs(grid.mean_dy)
        for k, (cx, cy, cz, r) in enumerate(sph):
            t0, t1 = max(0.0, (cz - hi - r) / s[2]), max(0.0, (cz - lo + r) / s[2])
            xs, ys = cx - s[0] * np.array([t0, t1]), cy - s[1] * np.array([t0, t1])
            grow = r + t1 * math.tan(2.0 * math.radians(sun.angular_radius_deg)) + 2.0 * float(np.max(grid.dx))
            rr = (grid.ys[0] - np.array([ys.max() + grow, ys.min() - grow])) / dy
            row = np.clip(rr, 0, rows - 1)
            dxr = float(np.min(np.interp(row, np.arange(rows), grid.dx)))
            cc = np.array([xs.min() - grow, xs.max() + grow]) / dxr + 0.5 * (cols - 1)
            b_r = np.clip(np.floor(np.clip(rr, -1, rows) / bin_px).astype(int), 0, down - 1)
            b_c = np.clip(np.floor(np.clip(cc, -1, cols) / bin_px).astype(int), 0, across - 1)
            if rr[1] < 0 or rr[0] > rows - 1 or cc[1] < 0 or cc[0] > cols - 1:
                continue
            for br in range(b_r[0], b_r[1] + 1):
                for bc in range(b_c[0], b_c[1] + 1):
                    lists[br * across + bc].append(k)
    start = np.concatenate([[0], np.cumsum([len(x) for x in lists])]).astype(np.int32)
    flat = np.array([k for x in lists for k in x] or [0], dtype=np.int32)
    return start, flat, across


def march_args(runtime: CLRuntime, h: np.ndarray, grid: Grid, radius_m: float | None, cache: dict) -> tuple:
    """The trailing arguments of ``view.cl:shade_mesh`` for its march in the sun's azimuth (``sun_slope``):
    heights, far samples and their count, the near field's reach, the highest height, the block maxima
    and their side; the device copies are kept in ``cache`` while the heights stay."""
    d = _device_terrain(runtime, np.asarray(h, dtype=np.float64), grid, None, radius_m, cache)
    samples, n_far = d[("far", radius_m)]
    return (d["heights"], samples, np.int32(n_far), np.float32(NEAR_PX * base_spacing(grid)), np.float32(d["hmax"]),
            d["block_max"], np.int32(BLOCK_PX))


def _device_terrain(runtime: CLRuntime, h: np.ndarray, grid: Grid, nrm: np.ndarray | None, radius_m: float | None,
                    cache: dict) -> dict:
    """The device copies a frame's terrain sun reads, kept in ``cache`` while the heights stay: the
    heights, their max pyramid (shared with the mesh points), normals, row spacing and northings, and the
    far samples of the march."""
    import pyopencl as cl

    from terrashade.compute.horizon.multires import PIXEL_SCHEDULE
    from terrashade.compute.horizon.pyramid import build_opencl, layout_table, n_levels

    ctx, mf = runtime.context, cl.mem_flags

    def buf(a: np.ndarray) -> cl.Buffer:
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, np.float32))

    if "heights" not in cache:
        cache["heights"] = buf(h)
    if "hmax" not in cache:
        cache["hmax"] = float(np.nanmax(h))
    if "block_max" not in cache:
        cache["block_max"] = buf(block_max(h))
    if "points_pyramid" not in cache:
        pyr, lay = build_opencl(runtime, cache["heights"], h.shape, n_levels(h.shape), PIXEL_SCHEDULE.pyramid,
                                PIXEL_SCHEDULE.blend_weight)
        cache["points_pyramid"] = (pyr, cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=layout_table(lay)))
    if "sun_terrain" not in cache and nrm is not None:
        cache["sun_terrain"] = {"nrm": buf(nrm), "dx": buf(grid.dx), "ys": buf(grid.ys)}
    key = ("far", radius_m)
    if key not in cache:
        s0 = base_spacing(grid)
        taus = PIXEL_SCHEDULE.taus((radius_m or points.default_radius(grid, h.shape)) / s0)
        far = taus * s0 > NEAR_PX * s0
        rec = layouts.pack(layouts.MARCH_SAMPLE, dist=taus[far] * s0,
                           level=PIXEL_SCHEDULE.levels(taus, n_levels(h.shape))[far])
        dummy = layouts.pack(layouts.MARCH_SAMPLE, dist=[1e30], level=[0])
        cache[key] = (cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=rec if len(rec) else dummy),
                      int(far.sum()))
    return cache


def terrain_sun_opencl(runtime: CLRuntime, d_rgb: cl.Buffer, size: tuple[int, int], hits: cl.Buffer, height: np.ndarray,
                       grid: Grid, nrm: np.ndarray, material: shading.Material, light: Lighting, spheres: np.ndarray,
                       *, radius_m: float | None = None, cache: dict | None = None) -> None:
    """Add the sun's radiance to the terrain pixels of a frame's device picture ``d_rgb`` (3 × W·H) from the
    primary hits (``view.cl:terrain_sun``; the reference is :meth:`FrameRenderer.terrain_sun`)."""
    import pyopencl as cl

    from terrashade.compute.horizon.pyramid import n_levels

    h = np.asarray(height, dtype=np.float64)
    d = _device_terrain(runtime, h, grid, nrm, radius_m, {} if cache is None else cache)
    ctx, mf = runtime.context, cl.mem_flags

    def buf(a: np.ndarray) -> cl.Buffer:
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, np.float32))

    def ints(a: np.ndarray) -> cl.Buffer:
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, np.int32))

    raster = material.albedo.ndim == 3
    mat = np.concatenate([material.albedo if not raster else np.zeros(3), material.specular,
                          [material.phong_exponent], np.asarray(material.view, float).reshape(3), [float(raster)]])
    sph = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    start, listed, across = shadow_bins(sph, grid, h, light)
    samples, n_far = d[("far", radius_m)]
    sun_buf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sun_record(light))
    w, hgt = size
    pyr, lay = d["points_pyramid"]
    t = d["sun_terrain"]
    runtime.kernel("view", "terrain_sun")(
        runtime.queue, (-(-w // 8) * 8, -(-hgt // 8) * 8), (8, 8), hits, pyr, lay, d["heights"], t["nrm"],
        buf(material.albedo if raster else np.zeros(1)), t["dx"], t["ys"], samples,
        buf(sph if len(sph) else np.zeros((1, 4))), ints(start), ints(listed), np.int32(BIN_PX), np.int32(across),
        sun_buf, buf(mat), d_rgb,
        np.int32(w), np.int32(hgt), np.int32(n_far), np.int32(h.shape[0]), np.int32(h.shape[1]),
        np.int32(n_levels(h.shape)), np.float32(abs(grid.mean_dy)), np.float32(NEAR_PX * base_spacing(grid)),
        np.float32(d["hmax"]), d["block_max"], np.int32(BLOCK_PX), np.float32(SURFACE_BIAS * float(np.min(grid.dx))))


def terrain_sun(sv: np.ndarray, nrm: np.ndarray, albedo: np.ndarray, material: shading.Material,
                light: Lighting) -> np.ndarray:
    """The sun's radiance ``(N, 3)`` at terrain points of visible fraction ``sv`` ``(N,)``, unit normals
    ``(N, 3)`` and albedo ``(N, 3)``: the ``shaded`` product's sun term
    (:func:`compute.shading.shade.shade_reference`)."""
    sun = light.directional
    if sun is None:
        return np.zeros((len(sv), 3))
    s = sun.direction
    nds = nrm @ s
    term = albedo / math.pi * np.maximum(nds, 0.0)[:, None]
    if material.has_specular:
        refl = np.moveaxis(brdf.reflect_view(np.moveaxis(nrm, -1, 0), material.view), 0, -1)
        a = material.phong_exponent
        rds = np.maximum(refl @ s, 0.0)
        term = term + material.specular[None, :] * ((a + 1) / (2 * math.pi) * rds**a * (nds > 0))[:, None]
    return light.sun_irradiance[None, :] * np.asarray(sv, dtype=np.float64)[:, None] * term
