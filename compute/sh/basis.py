"""Real spherical harmonics of order 4 (bands l = 0..3, 16 coefficients).

Conventions (written once here and in ``compute/README.md``, tested in ``tests/compute/test_sh.py``):

* real, orthonormal basis, ``∫ y_i y_j dω = δ_ij``, **without** the Condon–Shortley phase
  (``y_{1,-1} ∝ +y``, ``y_{1,1} ∝ +x``);
* index ``i = l(l+1) + m``;
* θ is the polar angle from +z (up), φ the azimuth from +x (east) towards +y (north):
  ``ω = (sin θ cos φ, sin θ sin φ, cos θ)``;
* a zonal harmonic (ZH) is a 4-vector ``z_l`` about +z, sitting at ``i = l(l+1)`` once embedded;
* ``UNIT = (√(4π), 0, …, 0)`` is the constant function 1, the identity of the SH product.

Everything here is float64 numpy: the reference that the OpenCL kernels are compared with.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import numpy as np

from terrashade.compute.errors import InvalidParameter

ORDER = 4
"""Number of bands (l = 0..ORDER-1)."""
N_COEFFS = ORDER * ORDER
"""Coefficients per SH vector (16)."""
SQRT_4PI = math.sqrt(4.0 * math.pi)
UNIT = np.zeros(N_COEFFS)
UNIT[0] = SQRT_4PI
UNIT.setflags(write=False)

_CHUNK = 1 << 15


def index(l: int, m: int) -> int:
    """Flat index of coefficient (l, m): ``l(l+1) + m``."""
    if not 0 <= l < ORDER or not -l <= m <= l:
        raise InvalidParameter(f"(l, m) = ({l}, {m}) is outside order {ORDER} (0 <= l < {ORDER}, |m| <= l)")
    return l * (l + 1) + m


def band_of(i: int) -> tuple[int, int]:
    """Inverse of :func:`index`: ``(l, m)`` of flat index ``i``."""
    if not 0 <= i < N_COEFFS:
        raise InvalidParameter(f"SH index {i} outside 0..{N_COEFFS - 1}")
    l = math.isqrt(i)
    return l, i - l * (l + 1)


BAND = np.array([band_of(i)[0] for i in range(N_COEFFS)])
"""Band l of each flat index."""
ORDER_M = np.array([band_of(i)[1] for i in range(N_COEFFS)])
"""Order m of each flat index."""


def as_sh(f: object, name: str = "f", *, copy: bool = False) -> np.ndarray:
    """Validate an SH batch ``(..., 16)`` of real numbers and return it as float64."""
    a = np.asarray(f)
    if a.ndim < 1 or a.shape[-1] != N_COEFFS:
        raise InvalidParameter(f"{name} must have shape (..., {N_COEFFS}) (order-{ORDER} SH), got {a.shape}")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise InvalidParameter(f"{name} must hold real numbers, got dtype {a.dtype}")
    return np.array(a, dtype=np.float64, copy=True) if copy else a.astype(np.float64, copy=False)


def _as_dirs(dirs: object, name: str = "dirs") -> np.ndarray:
    d = np.asarray(dirs)
    if d.ndim < 1 or d.shape[-1] != 3:
        raise InvalidParameter(f"{name} must have shape (..., 3) (unit vectors), got {d.shape}")
    if not np.issubdtype(d.dtype, np.number) or np.iscomplexobj(d):
        raise InvalidParameter(f"{name} must hold real numbers, got dtype {d.dtype}")
    return d.astype(np.float64, copy=False)


def eval_basis(dirs: object) -> np.ndarray:
    """Evaluate the 16 basis functions at unit vectors ``(..., 3)``; returns ``(..., 16)``.

    Closed forms of technique §2.1 (the fast path; :func:`eval_basis_recurrence` is the oracle).
    """
    d = _as_dirs(dirs)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    out = np.empty(d.shape[:-1] + (N_COEFFS,))
    out[..., 0] = 0.28209479177387814
    out[..., 1] = 0.4886025119029199 * y
    out[..., 2] = 0.4886025119029199 * z
    out[..., 3] = 0.4886025119029199 * x
    out[..., 4] = 1.0925484305920792 * x * y
    out[..., 5] = 1.0925484305920792 * y * z
    out[..., 6] = 0.31539156525252005 * (3.0 * z * z - 1.0)
    out[..., 7] = 1.0925484305920792 * x * z
    out[..., 8] = 0.5462742152960396 * (x * x - y * y)
    out[..., 9] = 0.5900435899266435 * y * (3.0 * x * x - y * y)
    out[..., 10] = 2.890611442640554 * x * y * z
    out[..., 11] = 0.4570457994644658 * y * (5.0 * z * z - 1.0)
    out[..., 12] = 0.3731763325901154 * z * (5.0 * z * z - 3.0)
    out[..., 13] = 0.4570457994644658 * x * (5.0 * z * z - 1.0)
    out[..., 14] = 1.445305721320277 * z * (x * x - y * y)
    out[..., 15] = 0.5900435899266435 * x * (x * x - 3.0 * y * y)
    return out


def eval_basis_recurrence(dirs: object) -> np.ndarray:
    """The same basis from the associated-Legendre recurrence (slow; a test oracle).

    ``y_lm = √2 K_lm P_l^m(cos θ) cos(mφ)`` for m > 0, ``√2 K_l|m| P_l^|m| sin(|m|φ)`` for m < 0,
    ``K_l0 P_l(cos θ)`` for m = 0, with ``P_l^m`` taken without the (−1)^m phase.
    """
    d = _as_dirs(dirs)
    z = np.clip(d[..., 2], -1.0, 1.0)
    phi = np.arctan2(d[..., 1], d[..., 0])
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    p: dict[tuple[int, int], np.ndarray] = {(0, 0): np.ones_like(z)}
    for m in range(1, ORDER):
        p[m, m] = (2 * m - 1) * s * p[m - 1, m - 1]
    for m in range(ORDER - 1):
        p[m + 1, m] = (2 * m + 1) * z * p[m, m]
    for m in range(ORDER):
        for l in range(m + 2, ORDER):
            p[l, m] = ((2 * l - 1) * z * p[l - 1, m] - (l + m - 1) * p[l - 2, m]) / (l - m)
    out = np.empty(d.shape[:-1] + (N_COEFFS,))
    for l in range(ORDER):
        for m in range(-l, l + 1):
            am = abs(m)
            k = math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - am) / math.factorial(l + am))
            if m == 0:
                out[..., index(l, m)] = k * p[l, 0]
            elif m > 0:
                out[..., index(l, m)] = math.sqrt(2) * k * p[l, am] * np.cos(am * phi)
            else:
                out[..., index(l, m)] = math.sqrt(2) * k * p[l, am] * np.sin(am * phi)
    return out


def sphere_quadrature(n_z: int = 32, n_phi: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre in z = cos θ times uniform φ: ``(dirs (n,3), weights (n,))``.

    Exact for integrands of z-degree < 2·n_z and φ-frequency < n_phi over the whole sphere.
    """
    if n_z < 1 or n_phi < 1:
        raise InvalidParameter(f"quadrature sizes must be positive, got n_z={n_z}, n_phi={n_phi}")
    zs, wz = np.polynomial.legendre.leggauss(n_z)
    phis = (np.arange(n_phi) + 0.5) * (2.0 * math.pi / n_phi)
    zz, pp = np.meshgrid(zs, phis, indexing="ij")
    ss = np.sqrt(1.0 - zz * zz)
    dirs = np.stack([ss * np.cos(pp), ss * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    w = np.repeat(wz, n_phi) * (2.0 * math.pi / n_phi)
    return dirs, w


def project(func: Callable[[np.ndarray], np.ndarray], n_z: int = 64, n_phi: int = 128) -> np.ndarray:
    """Project ``func(dirs (n,3)) -> (n,) or (n, ...)`` onto the basis by quadrature.

    Returns ``(16,)`` or ``(..., 16)`` with the function's trailing axes first.
    """
    dirs, w = sphere_quadrature(n_z, n_phi)
    vals = np.asarray(func(dirs), dtype=np.float64)
    if vals.shape[0] != len(w):
        raise InvalidParameter(f"func must return one value per direction ({len(w)}), got shape {vals.shape}")
    y = eval_basis(dirs) * w[:, None]
    return np.moveaxis(np.tensordot(vals, y, axes=([0], [0])), 0, -1) if vals.ndim > 1 else vals @ y


def reconstruct(f: object, dirs: object) -> np.ndarray:
    """Evaluate the SH expansion ``Σ f_i y_i(ω)``: f ``(16,)`` at dirs ``(..., 3)``, or f and dirs batched alike."""
    return np.sum(as_sh(f) * eval_basis(dirs), axis=-1)


# --- the tripling tensor Γ_ijk = ∫ y_i y_j y_k dω  ------------------------------------------------


@lru_cache(maxsize=1)
def tripling_tensor() -> np.ndarray:
    """Dense Γ (16, 16, 16), exact by quadrature (the product has degree ≤ 9: 8 × 16 nodes suffice).

    Entries below 1e-12 in magnitude are round-off and set to exactly 0 (353 nonzeros remain).
    """
    dirs, w = sphere_quadrature(8, 16)
    y = eval_basis(dirs)
    g = np.einsum("p,pi,pj,pk->ijk", w, y, y, y)
    g[np.abs(g) < 1e-12] = 0.0
    g.setflags(write=False)
    return g


@lru_cache(maxsize=1)
def pair_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(I, J, G_prod, G_sq) for the distinct pairs i ≤ j that meet in some nonzero Γ_ijk.

    ``product(f, g) = (f_I g_J + f_J g_I [i<j]) @ G_prod`` and ``square(f) = (f_I f_J) @ G_sq``.
    """
    g = tripling_tensor()
    pairs = [(i, j) for i in range(N_COEFFS) for j in range(i, N_COEFFS) if np.any(g[i, j] != 0.0)]
    ii = np.array([p[0] for p in pairs])
    jj = np.array([p[1] for p in pairs])
    g_prod = g[ii, jj, :].copy()
    g_sq = g_prod * np.where(ii < jj, 2.0, 1.0)[:, None]
    for a in (ii, jj, g_prod, g_sq):
        a.setflags(write=False)
    return ii, jj, g_prod, g_sq


def product(f: object, g: object) -> np.ndarray:
    """SH product ``(f*g)_k = Σ_ij Γ_ijk f_i g_j`` truncated to order 4, batched over leading axes."""
    a, b = np.broadcast_arrays(as_sh(f, "f"), as_sh(g, "g"))
    ii, jj, g_prod, _ = pair_tables()
    shape = a.shape
    a2, b2 = a.reshape(-1, N_COEFFS), b.reshape(-1, N_COEFFS)
    out = np.empty_like(a2)
    for s in range(0, len(a2), _CHUNK):
        fa, fb = a2[s : s + _CHUNK], b2[s : s + _CHUNK]
        terms = fa[:, ii] * fb[:, jj]
        off = ii < jj
        terms[:, off] += fa[:, jj[off]] * fb[:, ii[off]]
        out[s : s + _CHUNK] = terms @ g_prod
    return out.reshape(shape)


def square(f: object) -> np.ndarray:
    """SH square ``f*f`` (125 pair products and the 194 nonzero tensor terms), batched."""
    a = as_sh(f)
    ii, jj, _, g_sq = pair_tables()
    a2 = a.reshape(-1, N_COEFFS)
    out = np.empty_like(a2)
    for s in range(0, len(a2), _CHUNK):
        fa = a2[s : s + _CHUNK]
        out[s : s + _CHUNK] = (fa[:, ii] * fa[:, jj]) @ g_sq
    return out.reshape(a.shape)


def product_matrix(f: object) -> np.ndarray:
    """``(M_f)_kj = Σ_i Γ_ijk f_i`` so that ``f*g = M_f g``; batched ``(..., 16, 16)``."""
    return np.einsum("...i,ijk->...kj", as_sh(f), tripling_tensor())


# --- zonal harmonics and rotations ----------------------------------------------------------------

ZH_INDEX = np.array([index(l, 0) for l in range(ORDER)])
"""Flat indices of the zonal coefficients (0, 2, 6, 12)."""
ZH_ROTATION_FACTOR = np.array([math.sqrt(4.0 * math.pi / (2 * l + 1)) for l in range(ORDER)])
"""``√(4π/(2l+1))``, SLS05's factor in ``f_lm = √(4π/(2l+1)) z_l y_lm(d)``."""


def _as_zh(zh: object) -> np.ndarray:
    z = np.asarray(zh)
    if z.ndim < 1 or z.shape[-1] != ORDER:
        raise InvalidParameter(f"zh must have shape (..., {ORDER}) (one coefficient per band), got {z.shape}")
    return z.astype(np.float64, copy=False)


def zh_to_sh(zh: object) -> np.ndarray:
    """Embed a ZH 4-vector about +z into the 16-vector (coefficients at i = l(l+1))."""
    z = _as_zh(zh)
    out = np.zeros(z.shape[:-1] + (N_COEFFS,))
    out[..., ZH_INDEX] = z
    return out


def rotate_zh(zh: object, axis: object) -> np.ndarray:
    """Rotate a ZH 4-vector from +z to ``axis`` (SLS05): ``f_lm = √(4π/(2l+1)) z_l y_lm(axis)``.

    ``zh (..., 4)`` and ``axis (..., 3)`` broadcast; the axis is normalised here (zero length raises).
    """
    z = _as_zh(zh)
    d = _as_dirs(axis, "axis")
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    if np.any(~np.isfinite(n)) or np.any(n == 0.0):
        raise InvalidParameter("rotate_zh: axis must be finite and non-zero")
    y = eval_basis(d / n)
    return y * (z * ZH_ROTATION_FACTOR)[..., BAND]


def rotate_z(f: object, angle: float | np.ndarray) -> np.ndarray:
    """Rotate about +z by ``angle`` radians: ``f'(φ) = f(φ − angle)`` (counter-clockwise seen from above)."""
    a = as_sh(f, copy=True)
    ang = np.asarray(angle, dtype=np.float64)
    out = a.copy()
    for l in range(1, ORDER):
        for m in range(1, l + 1):
            c, s = np.cos(m * ang), np.sin(m * ang)
            cp, cm = a[..., index(l, m)], a[..., index(l, -m)]
            out[..., index(l, m)] = cp * c - cm * s
            out[..., index(l, -m)] = cp * s + cm * c
    return out


def cap_zh(theta: float | np.ndarray) -> np.ndarray:
    """ZH coefficients of the indicator of the cap of half-angle ``theta`` (radians) about +z.

    ``[√π(1−c), (√(3π)/2) s², (√(5π)/2) c s², (√(7π)/8)(5c²−1) s²]`` with c = cos θ, s² = sin² θ.
    """
    t = np.asarray(theta, dtype=np.float64)
    if np.any(~np.isfinite(t)) or np.any((t < 0.0) | (t > math.pi)):
        raise InvalidParameter("cap_zh: theta must be in [0, π] radians")
    c = np.cos(t)
    s2 = np.sin(t) ** 2
    sp = math.sqrt(math.pi)
    return np.stack(
        [
            sp * (1.0 - c),
            sp * math.sqrt(3.0) / 2.0 * s2,
            sp * math.sqrt(5.0) / 2.0 * c * s2,
            sp * math.sqrt(7.0) / 8.0 * (5.0 * c * c - 1.0) * s2,
        ],
        axis=-1,
    )


def clamped_cosine_zh() -> np.ndarray:
    """ZH of ``max(cos θ, 0)``: ``[√π/2, √(π/3), √(5π)/8, 0]`` (divide by π for the diffuse transfer)."""
    sp = math.sqrt(math.pi)
    return np.array([sp / 2.0, math.sqrt(math.pi / 3.0), math.sqrt(5.0) * sp / 8.0, 0.0])


def band_energy(f: object) -> np.ndarray:
    """Per-band squared norm ``Σ_m f_lm²``, ``(..., 4)``: invariant under rotation."""
    a = as_sh(f)
    return np.stack([np.sum(a[..., BAND == l] ** 2, axis=-1) for l in range(ORDER)], axis=-1)
