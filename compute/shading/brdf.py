"""BRDF lobes in SH: the diffuse transfer table L∗H(n) and normalized Phong (technique §6).

* Diffuse: ``H_n(ω) = max(n·ω, 0)/π``. The shader reads ``LH(n)_i = ∫ y_i L H_n dω`` from a table over
  the upper hemisphere of normals, so the outgoing radiance is ``albedo · ⟨V, LH(n)⟩``. For order-4
  V and L the product V·L has bands ≤ 6, so H_n's bands above 6 drop out exactly: the table is
  exact (up to its interpolation) without truncating H to order 4.
* Phong: the normalized lobe ``F_α(ω) = (α+1)/(2π) · max(ω·r, 0)^α`` about the reflected view
  direction r (the cosine folded in, as in the talk; α = 1 about the normal is the diffuse cos/π).
  Its ZH projection (:func:`phong_zh`) gives the triple-product reference ⟨L, V ∗ F⟩; the talk's
  log-BRDF (:func:`log_phong_zh`) is added to V_log and exponentiated, with its DC renormalized
  (:func:`log_phong_renormalized`) so that an unoccluded lobe keeps unit energy.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.sh import basis as sh

EPS_BRDF = 1e-3
"""ε of the log-BRDF clamp: the best of the technique's scan for diffuse (§6.2: 7.2 % rel. L2)."""
LH_TABLE_SIZE = 65
"""Nodes per side of the L∗H(n) table (hemi-octahedral, bilinear; odd, so that the zenith normal is a
node): error measured in compute/README.md."""
MAX_PHONG_EXPONENT = 10_000.0
_H_BANDS = 7  # H_n up to l = 6 makes the table exact for order-4 V and L


def check_alpha(alpha: float) -> float:
    """The Phong exponent as a float; :class:`~compute.errors.InvalidParameter` outside [1, MAX_PHONG_EXPONENT]."""
    a = float(alpha)
    if not (math.isfinite(a) and 1.0 <= a <= MAX_PHONG_EXPONENT):
        raise InvalidParameter(f"the Phong exponent must be within [1, {MAX_PHONG_EXPONENT:g}], got {alpha}")
    return a


def _legendre_norm(l: int) -> float:
    return math.sqrt((2 * l + 1) / (4 * math.pi))


def _zh_integral(fn: Callable[[np.ndarray], np.ndarray], a: float, b: float, bands: int,
                 nodes: int = 256) -> np.ndarray:
    """``2π ∫_a^b fn(x) N_l P_l(x) dx`` for l < bands, Gauss–Legendre on [a, b]."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    xs = 0.5 * (b - a) * x + 0.5 * (b + a)
    ws = 0.5 * (b - a) * w
    f = np.asarray(fn(xs), dtype=np.float64)
    return np.array([2 * math.pi * _legendre_norm(l) * np.sum(ws * f * np.polynomial.legendre.Legendre.basis(l)(xs))
                     for l in range(bands)])


@lru_cache(maxsize=8)
def clamped_cosine_bands(bands: int = _H_BANDS) -> np.ndarray:
    """ZH of ``max(cos θ, 0)`` for l < bands (no 1/π): [√π/2, √(π/3), √(5π)/8, 0, …]."""
    z = _zh_integral(lambda x: x, 0.0, 1.0, bands, 64)
    z[np.abs(z) < 1e-14] = 0.0
    z.setflags(write=False)
    return z


def phong_zh(alpha: float) -> np.ndarray:
    """ZH projection (order 4) of the normalized lobe ``(α+1)/(2π) max(cos θ, 0)^α`` about +z."""
    a = check_alpha(alpha)
    return _zh_integral(lambda x: (a + 1) / (2 * math.pi) * x**a, 0.0, 1.0, sh.ORDER, 512)


def log_phong_zh(alpha: float, eps: float = EPS_BRDF) -> np.ndarray:
    """The talk's log-BRDF ZH (technique §6.1): ``log((α+1)/2π · max(cos^α θ, ε))`` on H+, ``log ε`` on H−.

    The integral is split at x_ε = ε^{1/α}, where the clamp takes over.
    """
    a = check_alpha(alpha)
    if not 0.0 < eps < 1.0:
        raise InvalidParameter(f"the log-BRDF eps must be in (0, 1), got {eps}")
    lc, le = math.log((a + 1) / (2 * math.pi)), math.log(eps)
    xe = eps ** (1.0 / a)
    z = _zh_integral(lambda x: np.full_like(x, le), -1.0, 0.0, sh.ORDER, 16)
    z += _zh_integral(lambda x: np.full_like(x, lc + le), 0.0, xe, sh.ORDER, 16)
    z += _zh_integral(lambda x: lc + a * np.log(x), xe, 1.0, sh.ORDER, 128)
    return z


def log_phong_renormalized(alpha: float, eps: float = EPS_BRDF) -> np.ndarray:
    """:func:`log_phong_zh` with f₀ shifted so that the runtime ``sh_exp`` of it has the DC of the true
    lobe, 1/√(4π) (unit energy; technique §6.3, against the exp the shader uses rather than exp*)."""
    from terrashade.compute.sh.exp import sh_exp

    z = log_phong_zh(alpha, eps)
    dc = float(sh_exp(sh.zh_to_sh(z))[0])
    z[0] += math.sqrt(4 * math.pi) * math.log(sh.UNIT[0] / (4 * math.pi) / dc)
    return z


def hemi_oct_encode(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals ``(3, ...)`` with n_z ≥ 0 → table coordinates (u, v) ∈ [−1, 1]²."""
    x, y, z = n[0], n[1], np.maximum(n[2], 0.0)
    s = np.abs(x) + np.abs(y) + z
    px, py = x / s, y / s
    return px + py, px - py


def hemi_oct_decode(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hemi_oct_encode`: ``(3, ...)`` unit normals."""
    px, py = 0.5 * (u + v), 0.5 * (u - v)
    z = 1.0 - np.abs(px) - np.abs(py)
    n = np.stack([px, py, z])
    return n / np.linalg.norm(n, axis=0, keepdims=True)


def lh_exact(light: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``LH(n)`` for SH radiance ``(3, 16)`` and unit normals ``(N, 3)`` → ``(N, 3, 16)``.

    Quadrature exact for the band-≤6 H: the integrand y_i · L · H⁽⁶⁾_n has degree ≤ 12.
    """
    light = np.asarray(light, dtype=np.float64)
    dirs, w = sh.sphere_quadrature(16, 32)
    y = sh.eval_basis(dirs)  # (Q, 16)
    lq = y @ light.T  # (Q, 3) radiance at the nodes
    hz = clamped_cosine_bands() / math.pi
    b = (lq[:, :, None] * y[:, None, :]).reshape(len(w), -1)  # (Q, 3·16)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    out = np.empty((len(nrm), 3 * sh.N_COEFFS))
    for a in range(0, len(nrm), 1024):  # (1024, Q) scratch, not (N, Q): a 128² table's was 130 MiB
        cosang = nrm[a : a + 1024] @ dirs.T
        hq = np.full_like(cosang, hz[0] * _legendre_norm(0))
        p_prev, p_cur = np.ones_like(cosang), cosang.copy()  # Legendre recurrence: P_{l+1} from P_l, P_{l-1}
        for l in range(1, _H_BANDS):
            if hz[l] != 0.0:
                hq += hz[l] * _legendre_norm(l) * p_cur
            p_prev, p_cur = p_cur, ((2 * l + 1) * cosang * p_cur - l * p_prev) / (l + 1)
        out[a : a + 1024] = (hq * w[None, :]) @ b
    return out.reshape(-1, 3, sh.N_COEFFS)


def lh_table(light: np.ndarray, size: int = LH_TABLE_SIZE) -> np.ndarray:
    """The L∗H(n) table ``(size, size, 3, 16)``: node (i, j) at u = −1 + 2i/(size−1), v likewise.

    Cached per light (a tile server shades many tiles under one light); the result is read-only.
    """
    if size < 2:
        raise InvalidParameter(f"the LH table needs at least 2 nodes per side, got {size}")
    c = np.ascontiguousarray(light, dtype=np.float64)
    return _lh_table_cached(c.tobytes(), c.shape, size)


@lru_cache(maxsize=16)
def _lh_table_cached(key: bytes, shape: tuple[int, ...], size: int) -> np.ndarray:
    light = np.frombuffer(key, dtype=np.float64).reshape(shape)
    g = np.linspace(-1.0, 1.0, size)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    n = hemi_oct_decode(uu, vv).reshape(3, -1).T
    t = lh_exact(light, n).reshape(size, size, 3, sh.N_COEFFS)
    t.setflags(write=False)
    return t


def lh_lookup(table: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Bilinear lookup of :func:`lh_table` at normals ``(3, ...)`` → ``(3, 16, ...)`` (NaN at NaN normals)."""
    size = table.shape[0]
    n = np.asarray(normals, dtype=np.float64)
    bad = ~np.all(np.isfinite(n), axis=0)
    if bad.any():
        n = np.where(bad[None], np.array([0.0, 0.0, 1.0]).reshape(3, *([1] * (n.ndim - 1))), n)
    u, v = hemi_oct_encode(n)
    fu = np.clip((u + 1.0) * 0.5 * (size - 1), 0.0, size - 1.0)
    fv = np.clip((v + 1.0) * 0.5 * (size - 1), 0.0, size - 1.0)
    i0 = np.minimum(np.floor(fu).astype(np.int64), size - 2)
    j0 = np.minimum(np.floor(fv).astype(np.int64), size - 2)
    a, b = (fu - i0)[..., None, None], (fv - j0)[..., None, None]
    t = (table[i0, j0] * (1 - a) * (1 - b) + table[i0 + 1, j0] * a * (1 - b)
         + table[i0, j0 + 1] * (1 - a) * b + table[i0 + 1, j0 + 1] * a * b)
    t[bad] = np.nan
    return np.moveaxis(np.moveaxis(t, -1, 0), -1, 0)


def reflect_view(normals: np.ndarray, view: np.ndarray) -> np.ndarray:
    """Mirror direction ``2(n·v)n − v`` of the unit view vector (towards the viewer) about normals ``(3, ...)``."""
    v = np.asarray(view, dtype=np.float64).reshape(3, *([1] * (np.ndim(normals) - 1)))
    ndv = np.sum(normals * v, axis=0, keepdims=True)
    return 2.0 * ndv * normals - v
