"""SH exponentiation: from a log-visibility SH vector to a visibility SH vector (RWS*06).

``sh_exp(f)`` approximates the projected exponential ``exp*(f) = P[exp(Σ f_i y_i)]``:

* ``"ps2"`` (default, technique §3.7): isolate the DC term (exact), scale the rest by 2^-k so that
  its norm is ≤ 0.5, apply the inner series ``UNIT + f̂ + ½ f̂*f̂`` and square k times;
* ``"ol"``: RWS*06's optimal-linear inner ``(1 + m²/(8π))·UNIT + f̂`` (analytic a, b = 1), threshold 0.25;
* ``"exact"``: the projected exponential by quadrature (64 × 128 nodes); the reference for tests.

Guard rails: the input must be finite; k is clamped to ``max_squarings``; the DC of the result
is clamped at 0 (a visibility cannot have negative mean).
"""

from __future__ import annotations

import math

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.sh import basis as sh

METHODS = ("ps2", "ol", "exact")
THRESHOLDS = {"ps2": 0.5, "ol": 0.25}
"""Norm below which the inner approximation is applied without squaring, per method."""
MAX_SQUARINGS = 10
"""Upper clamp on k: 2^10 × 0.5 = norm 512, far above any log vector of the pipeline (§3.7, §5.2)."""

_EXACT_NODES = (64, 128)


def squarings(norm: np.ndarray, threshold: float, max_squarings: int = MAX_SQUARINGS) -> np.ndarray:
    """Number of squarings k for log vectors of (non-DC) norm ``norm``: smallest k with norm·2^-k ≤ threshold."""
    m = np.asarray(norm, dtype=np.float64)
    with np.errstate(divide="ignore"):
        k = np.ceil(np.log2(np.maximum(m, 1e-300) / threshold))
    return np.clip(k, 0, max_squarings).astype(np.int64)


def _check(f: object, name: str = "f") -> np.ndarray:
    a = sh.as_sh(f, name)
    if not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(a), axis=-1)))
        raise InvalidParameter(f"sh_exp: {name} holds non-finite values in {bad} vector(s); log vectors must be finite")
    return a


def sh_exp(
    f: object,
    method: str = "ps2",
    *,
    threshold: float | None = None,
    max_squarings: int = MAX_SQUARINGS,
) -> np.ndarray:
    """Exponentiate a batch of log SH vectors ``(..., 16)``; returns float64 ``(..., 16)``."""
    if method not in METHODS:
        raise InvalidParameter(f"sh_exp: unknown method {method!r}; expected one of {', '.join(METHODS)}")
    if not 0 <= int(max_squarings) <= 30:
        raise InvalidParameter(f"sh_exp: max_squarings must be in 0..30, got {max_squarings}")
    a = _check(f)
    if method == "exact":
        return exp_exact(a)
    thr = THRESHOLDS[method] if threshold is None else float(threshold)
    if not thr > 0.0 or not math.isfinite(thr):
        raise InvalidParameter(f"sh_exp: threshold must be a positive number, got {threshold}")
    shape = a.shape
    a = a.reshape(-1, sh.N_COEFFS)
    with np.errstate(over="ignore"):
        scale = np.exp(a[:, 0] / sh.SQRT_4PI)
    g = a.copy()
    g[:, 0] = 0.0
    k = squarings(np.linalg.norm(g, axis=-1), thr, int(max_squarings))
    g *= np.exp2(-k.astype(np.float64))[:, None]
    if method == "ps2":
        e = g + 0.5 * sh.square(g)
        e[:, 0] += sh.SQRT_4PI
    else:  # "ol"
        e = g.copy()
        e[:, 0] = (1.0 + np.sum(g * g, axis=-1) / (8.0 * math.pi)) * sh.SQRT_4PI
    for it in range(int(k.max(initial=0))):
        rows = np.nonzero(k > it)[0]
        e[rows] = sh.square(e[rows])
    with np.errstate(over="ignore", invalid="ignore"):
        e *= scale[:, None]
    np.maximum(e[:, 0], 0.0, out=e[:, 0])
    if not np.all(np.isfinite(e)):
        raise InvalidParameter("sh_exp: the result overflowed; the log vectors are too large (DC or norm)")
    return e.reshape(shape)


def exp_exact(f: object, nodes: tuple[int, int] = _EXACT_NODES) -> np.ndarray:
    """Projected exponential ``P[exp(Σ f_i y_i)]`` by Gauss–Legendre × uniform-φ quadrature."""
    a = _check(f)
    dirs, w = sh.sphere_quadrature(*nodes)
    y = sh.eval_basis(dirs)
    yw = y * w[:, None]
    flat = a.reshape(-1, sh.N_COEFFS)
    out = np.empty_like(flat)
    step = 256
    for s in range(0, len(flat), step):
        out[s : s + step] = np.exp(flat[s : s + step] @ y.T) @ yw
    return out.reshape(a.shape)


def exp_series_limit(f: object, terms: int = 40) -> np.ndarray:
    """``exp(M_f)·UNIT = Σ_k f^{*k}/k!`` with every product truncated: the limit of product-based methods."""
    a = _check(f)
    dc = np.exp(a[..., 0] / sh.SQRT_4PI)
    g = a.copy()
    g[..., 0] = 0.0
    term = np.broadcast_to(sh.UNIT, g.shape).copy()
    total = term.copy()
    for n in range(1, terms):
        term = sh.product(term, g) / n
        total += term
    return total * dc[..., None]


def exp_bands(logvis: np.ndarray) -> np.ndarray:
    """``sh_exp`` of band-major log vectors ``(16, rows, cols)``; NaN pixels stay NaN."""
    out = np.full_like(logvis, np.nan)
    ok = np.all(np.isfinite(logvis), axis=0)
    out[:, ok] = np.moveaxis(sh_exp(np.moveaxis(logvis[:, ok], 0, -1)), -1, 0)
    return out
