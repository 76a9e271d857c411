"""Shading points on meshes above the terrain: terrain cast visibility plus sphere blockers.

For 3-D points with normals (local metres: x east, y north, z the height in the DEM's datum):

1. **HF cast visibility** by offset marching (technique §4.8): SN08 samples of the 2-D max
   pyramid at τ_k = 2^{k/n} texels out to ``radius_m`` (default: the raster's diagonal), the
   slope ``(f(p_xy + τ d) − p_z − τ²/2R)/τ`` measured from the point's own height, and
   σ = max(0, max_k slope): with an infinite base plane every downward ray meets the ground;
2. the NLP slices of those horizons give the log-SH (ε_HF), as for terrain pixels;
3. every sphere blocker adds its fitted log-ZH, except spheres that contain the point (its own
   mesh's self-visibility);
4. ``sh_exp`` gives the visibility; ``ao = ⟨V, clamped cosine about n⟩/π``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from terrashade.compute.blockers import spheres as blockers
from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import (
    REFRACTION_COEFFICIENT,
    Grid,
    base_spacing,
    check_directions,
    check_height,
    compass_azimuths,
    curvature_inv2r,
    inside_raster,
)
from terrashade.compute.horizon import visibility
from terrashade.compute.horizon.multires import PIXEL_SCHEDULE, MarchSchedule
from terrashade.compute.horizon.pyramid import (
    bilinear,
    build_opencl,
    build_reference,
    layout_table,
    n_levels,
    trilinear,
)
from terrashade.compute.runtime import layouts
from terrashade.compute.sh import basis as sh, exp as _exp

if TYPE_CHECKING:
    from terrashade.compute.runtime.opencl import CLRuntime

MAX_POINTS = 10_000_000


def check_points(points: object, normals: object) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``(N, 3)`` positions and normals; normals are normalised (zero ones refused)."""
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape:
        raise InvalidParameter(f"points and normals must both have shape (N, 3), got {p.shape} and {n.shape}")
    if len(p) > MAX_POINTS:
        raise InvalidParameter(f"{len(p)} points exceed the limit of {MAX_POINTS}")
    bad = np.nonzero(~np.all(np.isfinite(p), axis=1) | ~np.all(np.isfinite(n), axis=1))[0]
    if len(bad):
        raise InvalidParameter(f"point {int(bad[0])}: position and normal must be finite")
    ln = np.linalg.norm(n, axis=1)
    if np.any(ln == 0):
        raise InvalidParameter(f"point {int(np.nonzero(ln == 0)[0][0])}: the normal has zero length")
    return p, n / ln[:, None]


def _pixel_coords(points: np.ndarray, grid: Grid, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Fractional (col, row) of local points: the inverse of Grid.positions."""
    rows, cols = shape
    ys = grid.ys
    step = (ys[0] - ys[-1]) / (rows - 1) if rows > 1 else float(grid.dx[0])
    row = (ys[0] - points[:, 1]) / step
    dx = np.interp(row, np.arange(rows, dtype=np.float64), grid.dx)
    col = points[:, 0] / dx + 0.5 * (cols - 1)
    return col, row


def terrain_height_at(height: np.ndarray, grid: Grid, points: np.ndarray) -> np.ndarray:
    """The terrain's height (bilinear, metres) under each local point ``(N, 3)``; NaN off the raster."""
    h = np.asarray(height, dtype=np.float64)
    col, row = _pixel_coords(np.asarray(points, dtype=np.float64), grid, h.shape)
    return bilinear(h, col, row)


def below_terrain(height: np.ndarray, grid: Grid, points: np.ndarray) -> np.ndarray:
    """How far each local point ``(N, 3)`` lies under the terrain surface, metres (negative above,
    NaN off the raster): a shading point under the ground sees almost nothing, which is rarely meant."""
    return terrain_height_at(height, grid, points) - np.asarray(points, dtype=np.float64)[:, 2]


def default_radius(grid: Grid, shape: tuple[int, int]) -> float:
    """The raster's diagonal in metres: every point sees the whole raster."""
    return math.hypot(shape[0] * abs(grid.mean_dy), shape[1] * float(np.max(grid.dx)))


def slopes_reference(
    height: np.ndarray,
    grid: Grid,
    points: np.ndarray,
    directions: int = 16,
    *,
    radius_m: float | None = None,
    schedule: MarchSchedule | None = None,
    curvature: bool = False,
    refraction: float = REFRACTION_COEFFICIENT,
    azimuths_deg: np.ndarray | None = None,
    min_dist_m: float = 0.0,
) -> np.ndarray:
    """Horizon slopes ``(D, N)`` seen from the points, σ ≥ 0 (numpy float64); ``azimuths_deg`` (compass
    degrees) replaces the D regular directions; ``min_dist_m`` leaves out the samples that near (the far
    part of a march whose near field is exact: :mod:`compute.render.sunlight`)."""
    check_directions(directions)
    sched = schedule or PIXEL_SCHEDULE
    h = check_height(height, grid).astype(np.float64)
    shape = h.shape
    rows, cols = shape
    p = np.asarray(points, dtype=np.float64)
    col0, row0 = _pixel_coords(p, grid, shape)
    s0 = base_spacing(grid)
    taus = sched.taus((radius_m or default_radius(grid, shape)) / s0)
    pyr = build_reference(h, sched.pyramid, sched.blend_weight)
    levs = sched.levels(taus, len(pyr))
    inv2r = curvature_inv2r(curvature, refraction)
    dx = np.interp(row0, np.arange(rows, dtype=np.float64), grid.dx)
    dy = abs(grid.mean_dy)
    az_all = compass_azimuths(directions) if azimuths_deg is None else np.radians(np.asarray(azimuths_deg, float))
    out = np.zeros((len(az_all), len(p)))
    for j, az in enumerate(az_all):
        de, dn = math.sin(az), math.cos(az)
        best = np.zeros(len(p))  # σ ≥ 0
        for tau, lev in zip(taus, levs, strict=True):
            dist = tau * s0
            if dist <= min_dist_m:
                continue
            col = col0 + de * dist / dx
            row = row0 - dn * dist / dy
            inside = inside_raster(col, row, shape)
            val = trilinear(pyr, col, row, float(lev))
            slope = (val - p[:, 2] - dist * dist * inv2r) / dist
            best = np.where(inside & np.isfinite(slope), np.maximum(best, slope), best)
        out[j] = best
    return out


def shade_reference(
    height: np.ndarray,
    grid: Grid,
    points: np.ndarray,
    normals: np.ndarray,
    spheres: np.ndarray | None = None,
    *,
    directions: int = 16,
    eps: float = visibility.EPS_HF,
    radius_m: float | None = None,
    curvature: bool = False,
    owners: np.ndarray | None = None,
    sphere_owner: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(vis (N, 16), ao (N,))`` of mesh points (see the module docstring); ``owners`` and ``sphere_owner``
    name the mesh of each point and sphere, whose own spheres a point skips
    (:func:`compute.blockers.spheres.is_own`)."""
    p, n = check_points(points, normals)
    t = slopes_reference(height, grid, p, directions, radius_m=radius_m, curvature=curvature)
    logv = visibility.sh_visibility_reference(t[:, :, None], domain="log", eps=eps)[:, :, 0].T
    if spheres is not None and len(spheres):
        logv = logv + blockers.log_visibility_reference(p, n, spheres, inside="skip", point_owner=owners,
                                                        sphere_owner=sphere_owner)
    vis = _exp.sh_exp(logv)
    ao = np.sum(vis * sh.rotate_zh(sh.clamped_cosine_zh() / math.pi, n), axis=-1)
    return vis, ao


@dataclass
class PointBuffers:
    """The device inputs of ``points_vis.h`` for a set of points (:func:`point_buffers`): buffers in the
    kernels' argument order and the scalars after them."""

    pyr: Any
    lay: Any
    pts: Any
    nrm: Any
    pix: Any
    samples: Any
    dirs: Any
    tent: Any
    spheres: Any
    sphere_owner: Any
    owners: Any
    n_spheres: int
    table: Any
    n_table: int
    inv_step_deg: float
    n_samples: int
    rows: int
    cols: int
    n_levels: int
    dy: float
    inv2r: float
    log_eps: float


def point_buffers(runtime: CLRuntime, h: np.ndarray, grid: Grid, p: np.ndarray, n: np.ndarray,
                  spheres: np.ndarray | None, directions: int, eps: float, radius_m: float | None,
                  curvature: bool, pyramid: tuple[Any, Any] | None = None, owners: np.ndarray | None = None,
                  sphere_owner: np.ndarray | None = None) -> PointBuffers:
    """Upload what ``points_vis.h`` reads; ``pyramid`` (device buffer, layout table) reuses a built pyramid;
    ``owners``/``sphere_owner`` the meshes of points and spheres (−1, none, by default)."""
    import pyopencl as cl

    sched = PIXEL_SCHEDULE
    rows, _ = h.shape
    ctx = runtime.context
    mf = cl.mem_flags
    s0 = base_spacing(grid)
    taus = sched.taus((radius_m or default_radius(grid, h.shape)) / s0)
    nl = n_levels(h.shape)
    levs = sched.levels(taus, nl)
    if pyramid is None:
        d_h = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=h)
        d_pyr, lay = build_opencl(runtime, d_h, h.shape, nl, sched.pyramid, sched.blend_weight)
        d_lay = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=layout_table(lay))
    else:
        d_pyr, d_lay = pyramid
    col, row = _pixel_coords(p, grid, h.shape)
    dxp = np.interp(row, np.arange(rows, dtype=np.float64), grid.dx)
    az = compass_azimuths(directions)
    sph = blockers.check_spheres(spheres if spheres is not None else np.zeros((0, 4)))
    deg, zs, _ = blockers.table()
    host = [
        *(np.ascontiguousarray(a, dtype=np.float32) for a in (p, n)),
        layouts.pack(layouts.POINT_PIXEL, col=col, row=row, dx=dxp),
        layouts.pack(layouts.MARCH_SAMPLE, dist=taus * s0, level=levs),
        *(np.ascontiguousarray(a, dtype=np.float32) for a in (
            np.stack([np.sin(az), np.cos(az)], axis=1), visibility.tent_matrices(directions),
            sph if len(sph) else np.zeros((1, 4)), zs)),
        np.ascontiguousarray(np.full(max(len(sph), 1), -1) if sphere_owner is None else sphere_owner, np.int32),
        np.ascontiguousarray(np.full(len(p), -1) if owners is None else owners, np.int32),
    ]
    d = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a) for a in host]
    return PointBuffers(d_pyr, d_lay, d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[8], d[9], len(sph), d[7], len(deg),
                        1.0 / (deg[1] - deg[0]), len(taus), h.shape[0], h.shape[1], nl, abs(grid.mean_dy),
                        curvature_inv2r(curvature, REFRACTION_COEFFICIENT), math.log(eps))


def shade_opencl(
    runtime: CLRuntime,
    height: np.ndarray,
    grid: Grid,
    points: np.ndarray,
    normals: np.ndarray,
    spheres: np.ndarray | None = None,
    *,
    directions: int = 16,
    eps: float = visibility.EPS_HF,
    radius_m: float | None = None,
    curvature: bool = False,
    owners: np.ndarray | None = None,
    sphere_owner: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`shade_reference` on the device (``kernels/points.cl:shade_points``), float32."""
    import pyopencl as cl

    p, n = check_points(points, normals)
    check_directions(directions)
    h = check_height(height, grid)
    vis = np.empty((len(p), sh.N_COEFFS), np.float32)
    ao = np.empty(len(p), np.float32)
    if len(p) == 0:
        return vis, ao
    rt = runtime
    b = point_buffers(rt, h, grid, p, n, spheres, directions, eps, radius_m, curvature, owners=owners,
                      sphere_owner=sphere_owner)
    d_vis = cl.Buffer(rt.context, cl.mem_flags.WRITE_ONLY, vis.nbytes)
    d_ao = cl.Buffer(rt.context, cl.mem_flags.WRITE_ONLY, ao.nbytes)
    gsize = ((len(p) + 63) // 64) * 64
    rt.kernel("points", "shade_points")(
        rt.queue, (gsize,), (64,), b.pyr, b.lay, b.pts, b.nrm, b.pix, b.samples, b.dirs, b.tent, b.spheres,
        b.sphere_owner, b.owners, np.int32(b.n_spheres), b.table, np.int32(b.n_table), np.float32(b.inv_step_deg),
        d_vis, d_ao,
        np.int32(len(p)), np.int32(directions), np.int32(b.n_samples), np.int32(b.rows), np.int32(b.cols),
        np.int32(b.n_levels), np.float32(b.dy), np.float32(b.inv2r), np.float32(b.log_eps),
        np.float32(_exp.THRESHOLDS["ps2"]), np.int32(_exp.MAX_SQUARINGS),
    )
    cl.enqueue_copy(rt.queue, vis, d_vis)
    cl.enqueue_copy(rt.queue, ao, d_ao)
    return vis, ao
