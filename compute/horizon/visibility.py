"""From horizon slopes to per-pixel visibility products.

Inputs are the slopes ``t = tan σ`` of :mod:`compute.horizon.sweeps`, ``(D, rows, cols)``, direction k
at compass azimuth 360°·k/D. Products (each with a float64 numpy reference here and a float32
kernel in ``kernels/visibility.cl``):

* ``svf``: sky-view factor ``1 − (1/D) Σ_j sin(max(σ_j, 0))`` (RVT / WhiteboxTools definition);
* ``ao``: cosine-weighted visible fraction about the surface normal (irradiance under a uniform
  sky over π), integrated in closed form per azimuth wedge above ``max(σ_j, tangent plane)``;
* ``horizon``: σ in degrees, one band per direction;
* ``logvis``: ``log ε · Σ_j A_j p(σ_j)`` (NLP slices and tent matrices, technique §4.5–4.6);
* ``vis``: the visibility SH vector, primal ``UNIT − Σ_j A_j p(σ_j)`` (no exponentiation,
  for terrain without blockers) or ``sh_exp(logvis)``.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid, sh_azimuths
from terrashade.compute.runtime.layouts import ExpMethod, VisDomain
from terrashade.compute.sh import basis as sh

if TYPE_CHECKING:
    import pyopencl as cl

    from terrashade.compute.runtime.opencl import CLRuntime

EPS_HF = 0.4
"""Default ε of the height-field log-visibility: calibrated on the real DEMs (compute/README.md), where
0.4 beat the synthetic study's 0.3 on all four DEMs."""

_NLP_CONST = np.array([math.sqrt(2) / 2, math.sqrt(6) / 4, math.sqrt(10) / 4, math.sqrt(14) / 16])


def nlp_slice(t: np.ndarray) -> np.ndarray:
    """NLP coefficients of the occluded set below elevation σ = atan t (per unit log ε): ``(..., 4)``.

    ``[√2/2 (1+s), −√6/4 c², −√10/4 s c², √14/16 c²(5c²−4)]`` with c² = 1/(1+t²), s = t·c (no trig).
    """
    t = np.asarray(t, dtype=np.float64)
    c2 = 1.0 / (1.0 + t * t)
    s = t * np.sqrt(c2)
    k = _NLP_CONST
    return np.stack([k[0] * (1 + s), -k[1] * c2, -k[2] * s * c2, k[3] * c2 * (5 * c2 - 4)], axis=-1)


@lru_cache(maxsize=1)
def nlp_q() -> np.ndarray:
    """``Q[i, l'] = ∫₀^π Θ_i(θ) P̂_l'(cos θ) sin θ dθ`` with ``y_i = Θ_i(θ)·trig_i(φ)``, (16, 4).

    Gauss–Legendre in θ (odd-|m| functions carry sin θ, so z-quadrature would not be exact).
    """
    x, w = np.polynomial.legendre.leggauss(96)
    th = 0.5 * math.pi * (x + 1)
    wt = 0.5 * math.pi * w * np.sin(th)
    q = np.zeros((sh.N_COEFFS, sh.ORDER))
    pl = np.stack([np.polynomial.legendre.Legendre.basis(l)(np.cos(th)) * math.sqrt((2 * l + 1) / 2)
                   for l in range(sh.ORDER)], axis=-1)
    for i in range(sh.N_COEFFS):
        m = int(sh.ORDER_M[i])
        phi0 = 0.0 if m >= 0 else math.pi / (2 * abs(m))  # trig_i(φ0) = 1
        d = np.stack([np.sin(th) * math.cos(phi0), np.sin(th) * math.sin(phi0), np.cos(th)], axis=-1)
        q[i] = (sh.eval_basis(d)[:, i] * wt) @ pl
    q[np.abs(q) < 1e-13] = 0.0
    q.setflags(write=False)
    return q


@lru_cache(maxsize=64)
def tent_matrices(directions: int) -> np.ndarray:
    """``A_j (D, 16, 4)``: ``Δ·sinc²(|m|Δ/2)·T_m(φ_j)·Q`` so that ``V = Σ_j A_j c_j`` (technique §4.6).

    Equal to NS09's M_lin rotate-and-sum; 28 nonzeros per direction.
    """
    delta = 2 * math.pi / directions
    phi = sh_azimuths(directions)
    m = sh.ORDER_M
    am = np.abs(m)
    sinc2 = np.sinc(am * delta / (2 * math.pi)) ** 2  # numpy's sinc is sin(πx)/(πx)
    trig = np.where(m > 0, np.cos(am[None, :] * phi[:, None]), np.where(m < 0, np.sin(am[None, :] * phi[:, None]), 1.0))
    a = delta * (sinc2 * trig)[:, :, None] * nlp_q()[None, :, :]
    a[np.abs(a) < 1e-15] = 0.0
    a.setflags(write=False)
    return a


def _check_slopes(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t)
    if t.ndim != 3 or t.shape[0] < 1:
        raise InvalidParameter(f"slopes must have shape (directions, rows, cols), got {t.shape}")
    return t.astype(np.float64, copy=False)


def check_eps(eps: float) -> None:
    """Raise :class:`~compute.errors.InvalidParameter` unless the log-visibility's ε is in (0, 1)."""
    if not 0.0 < eps < 1.0:
        raise InvalidParameter(f"eps must be in (0, 1), got {eps}")


def svf_reference(t: np.ndarray) -> np.ndarray:
    """Sky-view factor ``1 − mean_j sin(max(σ_j, 0))``, (rows, cols)."""
    t = _check_slopes(t)
    tp = np.maximum(t, 0.0)
    return 1.0 - np.mean(tp / np.sqrt(1.0 + tp * tp), axis=0)


def horizon_degrees(t: np.ndarray) -> np.ndarray:
    """Horizon elevation σ in degrees, one band per direction."""
    return np.degrees(np.arctan(_check_slopes(t)))


def normals(height: np.ndarray, grid: Grid) -> np.ndarray:
    """Unit surface normals ``(3, rows, cols)`` (east, north, up) by central differences.

    One-sided differences at the raster edge and next to nodata; NaN where the pixel is nodata.
    """
    h = np.asarray(height, dtype=np.float64)
    rows, cols = h.shape

    def deriv(a: np.ndarray, axis: int) -> np.ndarray:
        a = np.moveaxis(a, axis, 0)
        fwd = np.full_like(a, np.nan)
        bwd = np.full_like(a, np.nan)
        fwd[:-1] = a[1:] - a[:-1]
        bwd[1:] = a[1:] - a[:-1]
        both = np.isfinite(fwd) & np.isfinite(bwd)
        d = np.where(both, 0.5 * (fwd + bwd), np.where(np.isfinite(fwd), fwd, bwd))
        return np.moveaxis(np.where(np.isfinite(d), d, 0.0), 0, axis)

    dhdx = deriv(h, 1) / grid.dx[:, None]  # per column step, east
    dys = np.abs(np.gradient(grid.ys)) if rows > 1 else np.ones(1)
    dhdy = -deriv(h, 0) / dys[:, None]  # rows grow southwards
    n = np.stack([-dhdx, -dhdy, np.ones_like(h)])
    n /= np.linalg.norm(n, axis=0, keepdims=True)
    n[:, ~np.isfinite(h)] = np.nan
    return n


def ao_reference(t: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    """Cosine-weighted visible fraction about the normal, closed form per azimuth wedge, (rows, cols).

    For the wedge of SH azimuth φ_j (width Δ = 2π/D), with a = n_x cos φ_j + n_y sin φ_j and the
    visible elevations e ∈ [σ', π/2], σ' = max(σ_j, atan(−a/n_z)):
    ``∫ (a cos e + n_z sin e) cos e de = a(π/4 − σ'/2 − sin σ' cos σ'/2) + n_z cos² σ'/2``.
    """
    t = _check_slopes(t)
    d = t.shape[0]
    phi = sh_azimuths(d)
    nx, ny, nz = (np.asarray(nrm[i], dtype=np.float64) for i in range(3))
    total = np.zeros(t.shape[1:])
    for j in range(d):
        a = nx * math.cos(phi[j]) + ny * math.sin(phi[j])
        sig = np.maximum(np.arctan(t[j]), np.arctan2(-a, nz))
        total += a * (math.pi / 4 - sig / 2 - np.sin(sig) * np.cos(sig) / 2) + nz * np.cos(sig) ** 2 / 2
    return total * (2 * math.pi / d) / math.pi


def sh_visibility_reference(t: np.ndarray, *, domain: str = "log", eps: float = EPS_HF) -> np.ndarray:
    """``(16, rows, cols)``: ``log ε Σ_j A_j p(σ_j)`` (``"log"``) or ``UNIT − Σ_j A_j p(σ_j)`` (``"primal"``)."""
    if domain not in ("log", "primal"):
        raise InvalidParameter(f"domain must be 'log' or 'primal', got {domain!r}")
    check_eps(eps)
    t = _check_slopes(t)
    a = tent_matrices(t.shape[0])
    acc = np.zeros((sh.N_COEFFS,) + t.shape[1:])
    for j in range(t.shape[0]):
        p = nlp_slice(t[j])  # (rows, cols, 4)
        acc += np.einsum("il,...l->i...", a[j], p)
    if domain == "log":
        return math.log(eps) * acc
    return sh.UNIT[:, None, None] - acc


# --- OpenCL ---------------------------------------------------------------------------------------
# One work-item per pixel; ``d_slopes`` is the device buffer of horizons (D, rows, cols), float32.

_LOCAL = 64


def _global_size(npix: int) -> tuple[int]:
    return (((npix + _LOCAL - 1) // _LOCAL) * _LOCAL,)


def svf_opencl(runtime: CLRuntime, d_slopes: cl.Buffer, shape: tuple[int, int, int]) -> np.ndarray:
    """:func:`svf_reference` on the device (``kernels/visibility.cl:svf``): float32 ``(1, rows, cols)``."""
    import pyopencl as cl

    d, rows, cols = shape
    npix = rows * cols
    out = np.empty((1, rows, cols), np.float32)
    d_out = cl.Buffer(runtime.context, cl.mem_flags.WRITE_ONLY, out.nbytes)
    runtime.kernel("visibility", "svf")(runtime.queue, _global_size(npix), (_LOCAL,), d_slopes, d_out,
                                        np.uint32(npix), np.int32(d))
    cl.enqueue_copy(runtime.queue, out, d_out)
    return out


def ao_opencl(runtime: CLRuntime, d_slopes: cl.Buffer, shape: tuple[int, int, int], nrm: np.ndarray) -> np.ndarray:
    """:func:`ao_reference` on the device (``kernels/visibility.cl:ao``): float32 ``(1, rows, cols)``."""
    import pyopencl as cl

    d, rows, cols = shape
    npix = rows * cols
    ctx, mf = runtime.context, cl.mem_flags
    phi = sh_azimuths(d)
    bufs = [
        cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, dtype=np.float32))
        for a in (nrm, np.cos(phi), np.sin(phi))
    ]
    out = np.empty((1, rows, cols), np.float32)
    d_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    runtime.kernel("visibility", "ao")(runtime.queue, _global_size(npix), (_LOCAL,), d_slopes, *bufs, d_out,
                                       np.uint32(npix), np.int32(d))
    cl.enqueue_copy(runtime.queue, out, d_out)
    return out


def sh_visibility_opencl_buffer(runtime: CLRuntime, d_slopes: cl.Buffer, shape: tuple[int, int, int],
                                domain: VisDomain, eps: float = EPS_HF) -> cl.Buffer:
    """:func:`sh_visibility_reference` on the device (``kernels/visibility.cl:sh_visibility``), plus the
    :data:`~compute.runtime.layouts.VisDomain.EXP` domain (``sh_exp`` of the log-visibility, ps2): the device
    buffer of float32 ``(16, rows, cols)``."""
    import pyopencl as cl

    from terrashade.compute.sh import exp as _exp

    check_eps(eps)
    d, rows, cols = shape
    npix = rows * cols
    ctx, mf = runtime.context, cl.mem_flags
    tent = np.ascontiguousarray(tent_matrices(d), dtype=np.float32)
    d_tent = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tent)
    d_out = cl.Buffer(ctx, mf.WRITE_ONLY, sh.N_COEFFS * npix * 4)
    runtime.kernel("visibility", "sh_visibility")(
        runtime.queue, _global_size(npix), (_LOCAL,), d_slopes, d_tent, d_out, np.uint32(npix), np.int32(d),
        np.int32(VisDomain(domain)), np.float32(math.log(eps)),
        np.float32(_exp.THRESHOLDS["ps2"]), np.int32(_exp.MAX_SQUARINGS), np.int32(ExpMethod.PS2),
    )
    return d_out
