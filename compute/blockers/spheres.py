"""Sphere blockers: per-receiver log-SH visibility of spheres (RWS*06, the talk, technique §5).

A sphere (centre C, radius r) seen from a receiver p at distance d = |C − p| covers the cap of
half-angle θ_b = asin(r/d) about ω_d = (C − p)/d (cos θ_b = √(1 − r²/d²): no trig). Its log
visibility is a ZH 4-vector z(θ_b), rotated to ω_d (SLS05) and added to the receiver's log-SH.

Two models of z(θ_b):

* ``fitted`` (default): for each θ_b the z with ``sh_exp(z) = P[v_cap]`` for the *runtime*
  exponentiator (technique §5.2, fitted against §3.7 so that table and runtime agree), tabulated
  over θ_b ∈ [0°, 90°] in ``tables/sphere_log_zh.npz`` (``python -m terrashade.compute.blockers.spheres`` rebuilds
  it). Exact to 1e-12 up to about 50°; beyond, no order-4 vector reaches P[v_cap] through
  truncated products and the fit keeps the residual in the table (5–23 %).
* ``talk``: the talk's closed form ``log ε · cap(θ_b)``, kept for comparison; it over-darkens
  small blockers by about |log ε| (technique §0.2).

Culling: spheres wholly below the receiver's tangent plane ((C − p)·n < −r), spheres too small
to matter (r/d < :data:`SIN_MIN`), and, for points on a blocker's own mesh, spheres that contain
the receiver (``inside="skip"``); terrain receivers inside a sphere see it as a full hemisphere
blocker (``inside="clamp"``, θ_b = 90°).
"""

from __future__ import annotations

import argparse
import math
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid
from terrashade.compute.horizon.visibility import normals, tent_matrices
from terrashade.compute.runtime import layouts
from terrashade.compute.runtime.layouts import CastOutput, ExpMethod
from terrashade.compute.sh import basis as sh, exp as _exp

if TYPE_CHECKING:
    import pyopencl as cl

    from terrashade.compute.runtime.opencl import CLRuntime

TABLE = Path(__file__).parents[1] / "tables" / "sphere_log_zh.npz"
TABLE_ENTRIES = 361
"""θ_b from 0° to 90° in steps of 0.25°."""
SIN_MIN = layouts.SIN_MIN
"""Spheres with r/d below this (θ_b < 1.15°, a shadow of < 0.01 % of the sky) are skipped
(:data:`compute.runtime.layouts.SIN_MIN`, shared with the kernels)."""
MODELS = ("fitted", "talk")
_UNIT_ZH = np.array([sh.SQRT_4PI, 0.0, 0.0, 0.0])


def _exp_zh(z: np.ndarray) -> np.ndarray:
    """Runtime sh_exp of ZH vectors ``(..., 4)`` (the result of a ZH is a ZH)."""
    with np.errstate(all="ignore"):
        return _exp.sh_exp(sh.zh_to_sh(z))[..., sh.ZH_INDEX]


def _fit_one(theta: float, z0: np.ndarray) -> tuple[np.ndarray, float]:
    """Damped Gauss–Newton for ``sh_exp(z) = UNIT − cap(θ)``; returns z and the relative residual.

    sh_exp is only piecewise smooth (the number of squarings jumps with ‖z‖), so a step that
    does not lower the residual is still taken at its smallest damping, which carries the
    iteration across the kinks; steps are limited to about the size of z.
    """
    target = _UNIT_ZH - sh.cap_zh(theta)
    scale = float(np.linalg.norm(target - _UNIT_ZH))

    def resid(z: np.ndarray) -> np.ndarray:
        try:
            r = _exp_zh(z) - target
        except ValueError:  # overflow: far outside the useful range
            return np.full(4, 1e30)
        return r if np.all(np.isfinite(r)) else np.full(4, 1e30)

    z = z0.astype(np.float64).copy()
    best, best_err = z.copy(), float(np.linalg.norm(resid(z)))
    for _ in range(60):
        r = resid(z)
        jac = (np.stack([resid(z + 1e-6 * e) for e in np.eye(4)], axis=1) - r[:, None]) / 1e-6
        step = np.linalg.lstsq(jac, -r, rcond=None)[0]
        step *= min(1.0, (0.5 + float(np.linalg.norm(z))) / max(float(np.linalg.norm(step)), 1e-30))
        lam, r0 = 1.0, float(np.linalg.norm(r))
        while lam > 1e-4 and float(np.linalg.norm(resid(z + lam * step))) >= r0:
            lam /= 2
        z = z + lam * step
        err = float(np.linalg.norm(resid(z)))
        if err < best_err:
            best, best_err = z.copy(), err
        if np.linalg.norm(lam * step) < 1e-13:
            break
    return best, best_err / scale if scale > 0 else 0.0


def fit_entry(theta: float, previous: np.ndarray | None) -> tuple[np.ndarray, float]:
    """The best of several starts: the previous entry (continuation), scaled copies of it, and
    multiples of −cap(θ) (small caps: exp(−cap) ≈ UNIT − cap); sh_exp's kinks trap single starts."""
    cap = sh.cap_zh(theta)
    starts = [-cap, -1.5 * cap, -2.5 * cap]
    if previous is not None:
        starts += [previous, 1.1 * previous, 0.9 * previous]
    fits = [_fit_one(theta, s) for s in starts]
    return min(fits, key=lambda f: (f[1], float(np.linalg.norm(f[0]))))


def fit_table(entries: int = TABLE_ENTRIES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(theta_deg, z (n, 4), relative residual)`` by continuation from θ_b = 0 (z = 0) upwards."""
    deg = np.linspace(0.0, 90.0, entries)
    zs = np.zeros((entries, 4))
    res = np.zeros(entries)
    z = np.zeros(4)
    for i, d in enumerate(deg[1:], start=1):
        zs[i], res[i] = fit_entry(math.radians(d), z if i > 1 else None)
        z = zs[i]
    return deg, zs, res


@lru_cache(maxsize=1)
def table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The checked-in fitted table (theta_deg, z, residual)."""
    with np.load(TABLE) as f:
        return f["theta_deg"], f["z"], f["residual"]


def log_zh(sin_theta: np.ndarray, model: str = "fitted", eps: float = 1e-3) -> np.ndarray:
    """Log-visibility ZH ``(..., 4)`` of spheres subtending θ_b = asin(sin_theta)."""
    s = np.clip(np.asarray(sin_theta, dtype=np.float64), 0.0, 1.0)
    theta = np.arcsin(s)
    if model == "talk":
        if not 0.0 < eps < 1.0:
            raise InvalidParameter(f"eps must be in (0, 1), got {eps}")
        return math.log(eps) * sh.cap_zh(theta)
    if model != "fitted":
        raise InvalidParameter(f"unknown blocker model {model!r}; expected one of {', '.join(MODELS)}")
    deg, zs, _ = table()
    d = np.degrees(theta)
    return np.stack([np.interp(d, deg, zs[:, k]) for k in range(4)], axis=-1)


def check_spheres(spheres: object) -> np.ndarray:
    """Validate ``(M, 4)`` rows ``[cx, cy, cz, r]`` (finite, r > 0); returns float64."""
    s = np.asarray(spheres, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 4:
        raise InvalidParameter(f"spheres must have shape (M, 4) rows [x, y, z, radius], got {s.shape}")
    bad = np.nonzero(~np.all(np.isfinite(s), axis=1) | ~(s[:, 3] > 0))[0]
    if len(bad):
        i = int(bad[0])
        raise InvalidParameter(f"sphere {i} {s[i].tolist()}: centre and radius must be finite and the radius positive")
    return s


def is_own(point_owner: np.ndarray, sphere_owner: int, inside: np.ndarray, v_dot_n: np.ndarray) -> np.ndarray:
    """Whether a sphere is one of a receiver's own (skipped): of the receiver's mesh, and containing it or
    centred below its tangent plane (the local surface it lies on: a convex mesh never shadows itself,
    a concave one does through the spheres in front of its tangent planes). Owner −1 owns nothing."""
    return (np.asarray(point_owner) == sphere_owner) & (sphere_owner >= 0) & (inside | (v_dot_n < 0))


def log_visibility_reference(
    points: np.ndarray,
    normals: np.ndarray | None,
    spheres: np.ndarray,
    *,
    model: str = "fitted",
    eps: float = 1e-3,
    inside: str = "clamp",
    ratio_attenuation: bool = False,
    point_owner: np.ndarray | None = None,
    sphere_owner: np.ndarray | None = None,
) -> np.ndarray:
    """Sum of the spheres' log-SH at receivers ``points (N, 3)`` with ``normals (N, 3)``: ``(N, 16)``.

    ``point_owner`` ``(N,)`` and ``sphere_owner`` ``(M,)`` name the mesh of each receiver and sphere
    (−1: none): a receiver skips the spheres of its own mesh that contain it or whose centre lies
    below its tangent plane (:func:`is_own`).

    ``ratio_attenuation`` scales each receiver's sum by Ω_union / Σ Ω_b (the talk's solid-angle
    weighting against overlapping spheres; the union estimated as independent caps). Measured
    against exact multi-sphere visibility (compute/README.md) it helps the ``talk`` model and not
    the ``fitted`` one, whose logs already compose exactly; it is off by default and the kernels
    leave it out.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    s = check_spheres(spheres)
    if inside not in ("clamp", "skip"):
        raise InvalidParameter(f"inside must be 'clamp' or 'skip', got {inside!r}")
    n = None if normals is None else np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((len(p), sh.N_COEFFS))
    omega = np.zeros(len(p))
    keep = np.ones(len(p))
    for k, c in enumerate(s):
        v = c[None, :3] - p
        d = np.linalg.norm(v, axis=1)
        r = c[3]
        inner = d <= r
        ok = ~inner | (inside == "clamp")
        if point_owner is not None and sphere_owner is not None and n is not None:
            ok &= ~is_own(point_owner, int(sphere_owner[k]), inner, np.einsum("ij,ij->i", v, n))
        sin_t = np.where(inner, 1.0, r / np.maximum(d, 1e-300))
        ok &= sin_t >= SIN_MIN
        if n is not None:
            ok &= np.einsum("ij,ij->i", v, n) >= -r  # not wholly below the tangent plane
        axis = np.where(inner[:, None], n if n is not None else np.array([0.0, 0.0, 1.0]), v)
        idx = np.nonzero(ok)[0]
        if len(idx):
            out[idx] += sh.rotate_zh(log_zh(sin_t[idx], model, eps), axis[idx])
            om = 2 * math.pi * (1 - np.sqrt(1 - sin_t[idx] ** 2))
            omega[idx] += om
            keep[idx] *= 1 - om / (4 * math.pi)
    if ratio_attenuation:
        union = 4 * math.pi * (1 - keep)
        out *= np.where(omega > 0, union / np.maximum(omega, 1e-300), 1.0)[:, None]
    return out


def main(argv: list[str] | None = None) -> int:
    """Regenerate (or ``--check``) the fitted sphere table."""
    ap = argparse.ArgumentParser(prog="python -m terrashade.compute.blockers.spheres",
                                 description="fit the sphere log-ZH table")
    ap.add_argument("--check", action="store_true", help="exit 1 if the checked-in table differs from a new fit")
    args = ap.parse_args(argv)
    deg, zs, res = fit_table()
    if args.check:
        d0, z0, _ = table()
        ok = np.array_equal(d0, deg) and np.allclose(z0, zs, rtol=1e-6, atol=1e-9)
        print(f"{TABLE} is {'up to date' if ok else 'stale: run python -m terrashade.compute.blockers.spheres'}")
        return 0 if ok else 1
    TABLE.parent.mkdir(exist_ok=True)
    np.savez(TABLE, theta_deg=deg, z=zs, residual=res)
    worst = float(res[deg <= 50].max())
    print(f"wrote {TABLE}: {len(deg)} entries, residual ≤ {worst:.1e} up to 50°, {res.max():.3f} at worst")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


# --- cast onto the terrain ------------------------------------------------------------------------

CAST_OUTPUTS = CastOutput.labels()
"""``("logvis", "vis", "ao")``, the names of :class:`compute.runtime.layouts.CastOutput`."""
BIN_SIZE = 16
"""Pixels per side of a blocker bin."""
MAX_SPHERES = 100_000
"""More spheres than this in one scene is refused (memory and time grow with them)."""


def terrain_points(height: np.ndarray, grid: Grid) -> np.ndarray:
    """Local 3-D positions ``(rows, cols, 3)`` of the pixel centres: x east, y north, z the height."""
    x, y = grid.positions(height.shape[1])
    return np.stack([x, y, np.asarray(height, dtype=np.float64)], axis=-1)


def cast_reference(
    height: np.ndarray, grid: Grid, hf_log: np.ndarray, spheres: np.ndarray, output: str = "vis",
    nrm: np.ndarray | None = None,
) -> np.ndarray:
    """Add the spheres' log-SH to the terrain's ``hf_log (16, rows, cols)``; return ``output``:
    ``logvis`` and ``vis`` (16 bands) or ``ao`` (1 band, ⟨V, clamped cosine about n⟩/π)."""
    mode = CastOutput.parse(output, "output")
    s = check_spheres(spheres)
    h = np.asarray(height, dtype=np.float64)
    ok = np.isfinite(h)
    nrm = normals(h, grid) if nrm is None else nrm
    pts = terrain_points(h, grid)[ok]
    logv = np.moveaxis(np.asarray(hf_log, dtype=np.float64), 0, -1)[ok]
    logv = logv + log_visibility_reference(pts, np.moveaxis(nrm, 0, -1)[ok], s, inside="clamp")
    bands = 1 if mode == CastOutput.AO else sh.N_COEFFS
    out = np.full((bands,) + h.shape, np.nan)
    if mode == CastOutput.LOGVIS:
        out[:, ok] = logv.T
        return out
    vis = _exp.sh_exp(logv)
    if mode == CastOutput.VIS:
        out[:, ok] = vis.T
        return out
    hn = sh.rotate_zh(sh.clamped_cosine_zh() / math.pi, np.moveaxis(nrm, 0, -1)[ok])
    out[0, ok] = np.sum(vis * hn, axis=-1)
    return out


def bin_spheres(spheres: np.ndarray, grid: Grid, shape: tuple[int, int], bin_size: int = BIN_SIZE) -> tuple[
    np.ndarray, np.ndarray, int
]:
    """CSR lists of the spheres that can reach each bin of ``bin_size``² pixels.

    A sphere reaches pixels within r / SIN_MIN of its centre; every bin that a disc of that
    radius (plus a bin of margin for the per-row spacing) overlaps lists it. Returns
    ``(bin_start, bin_items, bins_x)``.
    """
    rows, cols = shape
    bx, by = (cols + bin_size - 1) // bin_size, (rows + bin_size - 1) // bin_size
    dxs = np.asarray(grid.dx)
    ys = np.asarray(grid.ys)
    dy = abs(float(ys[0] - ys[-1]) / max(rows - 1, 1)) if rows > 1 else float(dxs[0])
    dxm = float(np.min(dxs))
    lists: list[list[int]] = [[] for _ in range(bx * by)]
    for i, (x, y, _z, r) in enumerate(np.asarray(spheres, dtype=np.float64)):
        reach = r / SIN_MIN
        c = x / dxm + 0.5 * (cols - 1)
        rr = (ys[0] - y) / dy
        c0 = int(max(0, math.floor((c - reach / dxm) / bin_size) - 1))
        c1 = int(min(bx - 1, math.floor((c + reach / dxm) / bin_size) + 1))
        r0 = int(max(0, math.floor((rr - reach / dy) / bin_size) - 1))
        r1 = int(min(by - 1, math.floor((rr + reach / dy) / bin_size) + 1))
        for b_r in range(r0, r1 + 1):
            for b_c in range(c0, c1 + 1):
                lists[b_r * bx + b_c].append(i)
    start = np.zeros(bx * by + 1, dtype=np.int32)
    start[1:] = np.cumsum([len(v) for v in lists])
    items = np.array([i for v in lists for i in v] or [0], dtype=np.int32)
    return start, items, bx


def cast_opencl(
    runtime: CLRuntime, height: np.ndarray, grid: Grid, hf_log: np.ndarray | None, spheres: np.ndarray,
    output: str = "vis", *, slopes: cl.Buffer | None = None, directions: int = 0, eps: float = 0.4,
    nrm: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`cast_reference` on the device (``kernels/blockers.cl:cast_blockers``), spheres binned.

    The terrain's log-SH is ``hf_log`` (a host array), or it is built in the same pass from the
    device buffer ``slopes`` of ``directions`` horizons with ε = ``eps`` (the pipeline's route).
    """
    import pyopencl as cl

    mode = CastOutput.parse(output, "output")
    s = check_spheres(spheres)
    h = np.ascontiguousarray(height, dtype=np.float32)
    rows, cols = h.shape
    rt = runtime
    ctx, q = rt.context, rt.queue
    mf = cl.mem_flags
    start, items, bins_x = bin_spheres(s, grid, h.shape)
    deg, zs, _ = table()
    nrm = normals(h, grid) if nrm is None else nrm
    arrays = [h, np.ascontiguousarray(nrm, dtype=np.float32),
              np.asarray(grid.dx, np.float32), np.asarray(grid.ys, np.float32),
              np.ascontiguousarray(s if len(s) else np.zeros((1, 4)), dtype=np.float32), start, items]
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a) for a in arrays]
    hf_args: list[cl.Buffer | np.generic]
    if slopes is not None:
        tent = tent_matrices(directions)
        hf_args = [slopes, cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tent.astype(np.float32)),
                   np.int32(directions), np.float32(math.log(eps))]
    else:
        dummy = cl.Buffer(ctx, mf.READ_ONLY, 4)
        hf_args = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(hf_log, np.float32)),
                   dummy, np.int32(0), np.float32(0.0)]
    d_table = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=zs.astype(np.float32))
    bands = 1 if mode == CastOutput.AO else sh.N_COEFFS
    out = np.empty((bands, rows, cols), np.float32)
    d_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    gsize = (((cols + 7) // 8) * 8, ((rows + 7) // 8) * 8)
    rt.kernel("blockers", "cast_blockers")(
        q, gsize, (8, 8), *hf_args, *bufs, np.int32(bins_x), np.int32(BIN_SIZE), d_table,
        np.int32(len(deg)), np.float32(1.0 / (deg[1] - deg[0])), d_out, np.int32(rows), np.int32(cols),
        np.int32(mode), np.float32(_exp.THRESHOLDS[ExpMethod.PS2.label]), np.int32(_exp.MAX_SQUARINGS),
    )
    cl.enqueue_copy(q, out, d_out)
    return out
