"""Sphere blockers in the sky products (svf, ao): the solid angle each sphere takes from the sky that
the terrain leaves, in closed form along each azimuth (issue 24).

The sky products are integrals of the visible directions above the terrain's horizon σ_k in each
azimuth wedge k (``compute.horizon.visibility.svf_reference``: the solid angle; ``ao_reference``: the
cosine-weighted one about the normal, below the tangent plane cut off). A sphere seen from a pixel
covers the cap of half-angle α = asin(r/d) about its centre's direction (elevation e_c, SH azimuth
φ_c). In the vertical half-plane of azimuth φ the cap is one elevation interval, in closed form:
with Δ = φ − φ_c, ``ω·ĉ = R cos(e − β)``, ``R = √((cos e_c cos Δ)² + sin² e_c)``,
``β = atan2(sin e_c, cos e_c cos Δ)``, so the cap holds ``e ∈ [β − γ, β + γ]``, γ = acos(cos α / R),
when R ≥ cos α. The part above the visible floor L of the wedge that φ falls in (svf: max(σ_k, 0);
ao: max(σ_k, the tangent plane)) is integrated over e in closed form (svf: cos e; ao:
(a cos e + n_z sin e) cos e), and over φ by quadrature:

* caps that hold neither pole: Gauss–Legendre over the cap's own azimuth span φ_c ± δ,
  sin δ = sin α / cos e_c, through φ = φ_c + δ sin θ (which takes the square-root ends of the
  elevation span out of the integrand), cut where a wedge boundary falls (the horizon jumps
  there), :data:`NODES` nodes a piece;
* caps around the zenith (or the nadir): the midpoint rule over the whole circle, :data:`RING_PER_WEDGE`
  nodes in each wedge (periodic and smooth between the wedges' kinks).

One sphere is then exact up to the quadrature (to round-off against the closed forms √(1 − r²/d²)
and 1 − r²/d² at a sphere's foot, within 4·10⁻⁶ of brute-force direction sampling elsewhere:
tests/compute/test_skyblock.py) and independent of ε (no SH). Several spheres combine as independent occluders of
the sky the terrain leaves, ``base · Π (1 − Ω_i / base)``: exact for one, between the disjoint and
the nested truths for overlapping caps (as the log-SH route's sum of logs). Pixels that no sphere
reaches (r/d < :data:`compute.runtime.layouts.SIN_MIN`, as the SH route culls) keep ``base`` bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.runtime.layouts import SIN_MIN

__all__ = ["NODES", "RING_PER_WEDGE", "occlusion", "with_spheres"]

NODES = 6
"""Gauss–Legendre nodes on each piece of a cap's azimuth span between wedge boundaries."""
RING_PER_WEDGE = 8
"""Midpoint nodes per azimuth wedge for caps around a pole."""
_GL_X, _GL_W = np.polynomial.legendre.leggauss(NODES)
CHUNK = 2048
"""Pixels a sphere's quadrature runs on at once (its scratch is about 20 arrays of CHUNK × nodes)."""


def _wedge(phi: np.ndarray, directions: int) -> np.ndarray:
    """Band k (compass azimuth 2πk/D) of the wedge that SH azimuth ``phi`` falls in."""
    compass = 0.5 * math.pi - phi
    return np.mod(np.rint(compass * directions / (2 * math.pi)).astype(np.int64), directions)


def _g(e: np.ndarray) -> np.ndarray:
    """∫ cos² e de = e/2 + sin 2e / 4."""
    return 0.5 * e + 0.25 * np.sin(2.0 * e)


def _span_nodes(phi_c: np.ndarray, delta: np.ndarray, pieces: int, directions: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights ``(n, pieces · NODES)`` over the spans φ_c ± δ, in θ (φ = φ_c + δ sin θ), cut
    where a wedge boundary falls (the horizon, and with it the integrand, jumps there): Gauss–Legendre
    on each of ``pieces`` pieces (empty ones weigh nothing)."""
    step = 2 * math.pi / directions
    # wedge boundaries in SH azimuth: compass (k + ½)·step, i.e. φ = π/2 − (k + ½)·step; the first above φ_c − δ
    lo = phi_c - delta
    b0 = 0.5 * math.pi - 0.5 * step
    first = b0 + np.ceil((lo - b0) / step) * step
    bounds = first[:, None] + step * np.arange(pieces - 1)[None, :]
    u = np.clip((bounds - phi_c[:, None]) / np.maximum(delta[:, None], 1e-300), -1.0, 1.0)
    edges = np.concatenate([np.full((len(phi_c), 1), -0.5 * math.pi), np.arcsin(u),
                            np.full((len(phi_c), 1), 0.5 * math.pi)], axis=1)
    a, b = edges[:, :-1, None], edges[:, 1:, None]
    th = 0.5 * (a + b) + 0.5 * (b - a) * _GL_X[None, None, :]
    wt = 0.5 * (b - a) * _GL_W[None, None, :] * np.cos(th) * delta[:, None, None]
    ph = phi_c[:, None, None] + delta[:, None, None] * np.sin(th)
    return ph.reshape(len(phi_c), -1), wt.reshape(len(phi_c), -1)


def occlusion(points: np.ndarray, slopes: np.ndarray, sphere: np.ndarray, normals: np.ndarray | None) -> np.ndarray:
    """What one sphere takes from the sky products at ``points (n, 3)`` with horizons ``slopes (D, n)``
    (tan σ per band): the share of the hemisphere's solid angle (``normals`` None: svf) or of the
    cosine-weighted one about ``normals (n, 3)`` (ao), ``(n,)``; 1 for points inside the sphere."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(slopes, dtype=np.float64)
    d_count = t.shape[0]
    cx, cy, cz, r = (float(v) for v in sphere)
    v = np.array([cx, cy, cz])[None, :] - p
    dist = np.linalg.norm(v, axis=1)
    inside = dist <= r
    sin_a = np.where(inside, 1.0, r / np.maximum(dist, 1e-300))
    cos_a = np.sqrt(np.maximum(0.0, 1.0 - sin_a * sin_a))
    sin_ec = np.clip(v[:, 2] / np.maximum(dist, 1e-300), -1.0, 1.0)
    e_c = np.arcsin(sin_ec)
    cos_ec = np.cos(e_c)
    phi_c = np.arctan2(v[:, 1], v[:, 0])
    ring = np.arcsin(np.minimum(sin_a, 1.0)) >= 0.5 * math.pi - np.abs(e_c) - 1e-12
    n = len(p)
    step = 2 * math.pi / d_count
    # azimuth nodes (n, m) and weights: a cap's own span cut at the wedges' boundaries, or the whole ring
    m_ring = RING_PER_WEDGE * d_count
    span = ~ring
    delta = np.arcsin(np.clip(sin_a / np.maximum(cos_ec, 1e-300), 0.0, 1.0))
    pieces = np.where(span, np.ceil(2 * delta / step).astype(np.int64) + 2, 0)
    m = max(m_ring if ring.any() else 1, int(pieces.max(initial=0)) * NODES)
    phi = np.zeros((n, m))
    w = np.zeros((n, m))
    for count in np.unique(pieces[span]):
        rows = np.nonzero(span & (pieces == count))[0]
        ph, wt = _span_nodes(phi_c[rows], delta[rows], int(count), d_count)
        phi[rows, : ph.shape[1]] = ph
        w[rows, : ph.shape[1]] = wt
    if ring.any():
        # wedge k spans compass 2πk/D ± π/D: RING_PER_WEDGE nodes inside each, none on a boundary
        compass = (np.arange(m_ring) + 0.5) * (2 * math.pi / m_ring) - math.pi / d_count
        phi[ring, :m_ring] = (0.5 * math.pi - compass)[None, :]
        w[ring, :m_ring] = 2 * math.pi / m_ring
    delta_phi = phi - phi_c[:, None]
    cd = cos_ec[:, None] * np.cos(delta_phi)
    big_r = np.sqrt(cd * cd + sin_ec[:, None] ** 2)
    beta = np.arctan2(np.broadcast_to(sin_ec[:, None], cd.shape), cd)
    hit = (big_r >= cos_a[:, None]) & (w > 0)
    gamma = np.arccos(np.clip(cos_a[:, None] / np.maximum(big_r, 1e-300), -1.0, 1.0))
    k = _wedge(phi, d_count)
    sigma = np.arctan(t[k, np.arange(n)[:, None]])
    if normals is None:
        floor = np.maximum(sigma, 0.0)
    else:
        nr = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        a = nr[:, 0, None] * np.cos(phi) + nr[:, 1, None] * np.sin(phi)
        floor = np.maximum(sigma, np.arctan2(-a, np.broadcast_to(nr[:, 2, None], a.shape)))
    top = 0.5 * math.pi
    lo = np.clip(beta - gamma, floor, top)
    hi = np.clip(beta + gamma, floor, top)
    if normals is None:
        part = (np.sin(hi) - np.sin(lo)) / (2 * math.pi)
    else:
        part = (a * (_g(hi) - _g(lo)) + nr[:, 2, None] * 0.5 * (np.sin(hi) ** 2 - np.sin(lo) ** 2)) / math.pi
    out = np.sum(np.where(hit, part * w, 0.0), axis=1)
    return np.where(inside, 1.0, out)


def with_spheres(base: np.ndarray, points: np.ndarray, slopes: np.ndarray, spheres: np.ndarray,
                 normals: np.ndarray | None = None) -> np.ndarray:
    """svf (``normals`` None) or ao (``normals (3, rows, cols)``) with sphere blockers: ``base (rows, cols)``
    the terrain's value, ``points (rows, cols, 3)`` the pixel centres, ``slopes (D, rows, cols)``. Pixels
    that no sphere reaches (and nodata) keep ``base`` bit for bit."""
    base = np.asarray(base)
    if base.ndim != 2 or np.shape(points)[:2] != base.shape or np.shape(slopes)[1:] != base.shape:
        raise InvalidParameter(f"base {base.shape}, points {np.shape(points)} and slopes {np.shape(slopes)} "
                               "must cover one raster")
    out = base.astype(np.float64)
    pts = np.asarray(points, dtype=np.float64)
    t = np.asarray(slopes)
    keep = np.ones(base.shape)
    touched = np.zeros(base.shape, dtype=bool)
    for sph in np.asarray(spheres, dtype=np.float64).reshape(-1, 4):
        dist = np.linalg.norm(pts - sph[None, None, :3], axis=-1)
        reach = (sph[3] / np.maximum(dist, 1e-300) >= SIN_MIN) & np.isfinite(base)
        if not reach.any():
            continue
        rr, cc = np.nonzero(reach)
        nrm = None if normals is None else np.moveaxis(np.asarray(normals), 0, -1)[rr, cc]
        occ = np.empty(len(rr))
        for a in range(0, len(rr), CHUNK):  # bounded scratch: (CHUNK, nodes) arrays
            part = slice(a, a + CHUNK)
            occ[part] = occlusion(pts[rr[part], cc[part]], t[:, rr[part], cc[part]], sph,
                                  None if nrm is None else nrm[part])
        b = out[rr, cc]
        with np.errstate(invalid="ignore", divide="ignore"):
            keep[rr, cc] *= np.where(b > 1e-12, np.clip(1.0 - occ / b, 0.0, 1.0), 1.0)
        touched[rr, cc] = True
    return np.where(touched, out * keep, base).astype(base.dtype, copy=False)
