"""Ground truth: brute-force horizons along the sweep lines, and shading by binary visibility above
exact horizons, integrated by quadrature (oracles for the tests only; production never ships them)."""

from __future__ import annotations

import math

import numpy as np

from terrashade.compute import geometry as geo
from terrashade.compute.horizon import sweeps as hz
from terrashade.compute.sh import basis as sh


def lines_brute_force(
    height: np.ndarray,
    grid: geo.Grid,
    directions: int = 16,
    *,
    radius_m: float | None = None,
    curvature: bool = False,
    refraction: float = geo.REFRACTION_COEFFICIENT,
) -> np.ndarray:
    """Ground truth for the horizons: max slope to *every* point ahead on the same sweep line within ``radius_m``
    (its steps and the midpoints between them, :func:`compute.horizon.sweeps.line_midpoints`).

    O(N · line length) per direction (vectorised over lines). With ``radius_m=None`` it equals
    :func:`compute.horizon.sweeps.exact_reference` (the hull sweep only skips points that cannot be the maximum); with
    a radius it is the exact horizon at that range, the reference for ``multires``.
    """
    geo.check_directions(directions)
    h = geo.check_height(height, grid).astype(np.float64)
    inv2r = geo.curvature_inv2r(curvature, refraction)
    rmax = np.inf if radius_m is None else float(radius_m) * (1 + 1e-9)
    out = np.empty((directions,) + h.shape)
    for k, az in enumerate(geo.compass_azimuths(directions)):
        sl = hz.sweep_lines(float(az), h.shape, grid)
        hl, sline = hz.line_points(h, grid, sl)
        hm, smid = hz.line_midpoints(h, grid, sl)
        if sl.forward < 0:  # make "ahead" the +j side
            hl, sline, hm, smid = hl[:, ::-1], sline[:, ::-1], hm[:, ::-1], smid[:, ::-1]
        lm = hl.shape[1]
        best = np.full(hl.shape, -np.inf)
        for step in range(1, lm):
            ds = sline[:, step:] - sline[:, :-step]
            dh = hl[:, step:] - hl[:, :-step] - ds * ds * inv2r
            with np.errstate(invalid="ignore"):
                slope = np.where(np.isfinite(dh) & (ds <= rmax), dh / ds, -np.inf)
            best[:, :-step] = np.maximum(best[:, :-step], slope)
            # the midpoint half a step short of this point (between step - 1 and step ahead)
            dsm = smid[:, step - 1:] - sline[:, :lm - step]
            dhm = hm[:, step - 1:] - hl[:, :lm - step] - dsm * dsm * inv2r
            with np.errstate(invalid="ignore"):
                slope = np.where(np.isfinite(dhm) & (dsm <= rmax), dhm / dsm, -np.inf)
            best[:, :lm - step] = np.maximum(best[:, :lm - step], slope)
            if not np.any(ds <= rmax):
                break
        best[np.isinf(best)] = 0.0
        best[~np.isfinite(hl)] = np.nan
        if sl.forward < 0:
            best = best[:, ::-1]
        out[k] = hz.gather_lines(best, sl, h.shape, h)
    return out


def _elevation_nodes(t_ref: np.ndarray, nodes: int = 24) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = t_ref.shape[0]
    phi = geo.sh_azimuths(d)
    x, w = np.polynomial.legendre.leggauss(nodes)
    sig = np.arctan(t_ref)  # (d, n)
    e = sig[..., None] + 0.5 * (math.pi / 2 - sig)[..., None] * (x + 1)  # (d, n, q)
    we = 0.5 * (math.pi / 2 - sig)[..., None] * w
    cp, sp = np.cos(phi)[:, None, None], np.sin(phi)[:, None, None]
    dirs = np.stack([np.cos(e) * cp, np.cos(e) * sp, np.sin(e)], axis=-1)  # (d, n, q, 3)
    return dirs, e, we


def reference_shading(t_ref: np.ndarray, nrm: np.ndarray, light: np.ndarray) -> np.ndarray:
    """``∫ L v max(n·ω, 0)/π dω`` per pixel: t_ref (D_ref, n) slopes, nrm (3, n), light (16,) or (c, 16)."""
    d = t_ref.shape[0]
    dirs, e, we = _elevation_nodes(t_ref)
    lv = sh.eval_basis(dirs) @ np.atleast_2d(light).T  # (d, n, q, c)
    cosn = np.maximum(np.einsum("dnqk,kn->dnq", dirs, nrm), 0.0)
    out = np.sum(lv * (cosn * np.cos(e) * we)[..., None], axis=(0, 2)) * (2 * math.pi / d) / math.pi
    return out[:, 0] if np.ndim(light) == 1 else out.T


def oracle_visibility(t_ref: np.ndarray) -> np.ndarray:
    """P[v] per pixel from D_ref-azimuth horizons, exact per azimuth: (n, 16)."""
    d = t_ref.shape[0]
    dirs, e, we = _elevation_nodes(t_ref)
    return np.einsum("dnqi,dnq->ni", sh.eval_basis(dirs), np.cos(e) * we) * (2 * math.pi / d)


def shading_errors(h: np.ndarray, grid: geo.Grid, sky_type: int = 12, sun_elev: float = 30.0,
                   directions: int = 16, border: int = 16, backend: object = None) -> np.ndarray:
    """Relative error of the shaded product (sky + directional sun, albedo 1) per interior pixel.

    Truth: exact horizons at 256 azimuths, binary visibility, quadrature of the same band-limited
    CIE sky, and the sun's disc above the exact horizon in its azimuth (one of the 256).
    """
    from terrashade.compute.horizon import visibility
    from terrashade.compute.pipeline import radiance as render, terrain
    from terrashade.compute.shading import lighting, shade as shading
    from terrashade.compute.shading.sun import SunPosition, disc_fraction_above

    k = 96  # compass 135°
    sun = SunPosition(360.0 * k / 256, sun_elev)
    light = lighting.Lighting(lighting.cie_sky(sky_type, sun, 0.3), sun, 1.0)
    params = terrain.TerrainParams(directions=directions)
    mat = shading.Material(1.0)
    if backend is None:
        ours = render.render_reference(h, grid, "shaded", params, light, mat)[0]
    else:
        ours = np.asarray(backend.render(h, grid, "shaded", params, light, mat), dtype=np.float64)[0]
    t_ref = hz.exact_reference(h, grid, 256)
    nrm = visibility.normals(h, grid)
    sl = (slice(border, -border), slice(border, -border))
    tr = t_ref[:, sl[0], sl[1]].reshape(256, -1)
    nn = nrm[:, sl[0], sl[1]].reshape(3, -1)
    sky = reference_shading(tr, nn, light.sh[0])
    s = sun.direction
    cos_i = np.maximum(np.einsum("kn,k->n", nn, s), 0.0)
    sun_term = cos_i / math.pi * disc_fraction_above(sun_elev - np.degrees(np.arctan(tr[k])), sun.angular_radius_deg)
    ref = sky + sun_term
    got = ours[sl].reshape(-1)
    ok = np.isfinite(ref) & np.isfinite(got)
    return np.abs(got[ok] - ref[ok]) / np.maximum(ref[ok], 1e-3)



def ray_march_oracle(
    height: np.ndarray,
    grid: geo.Grid,
    directions: int = 16,
    *,
    azimuths: np.ndarray | None = None,
    curvature: bool = False,
    refraction: float = geo.REFRACTION_COEFFICIENT,
    pixels: tuple[np.ndarray, np.ndarray] | None = None,
    max_px: float | None = None,
) -> np.ndarray:
    """Independent ground truth for the exact horizons: each pixel's own ray from its own centre over the
    DEM's bilinear surface, out to the raster's edge (or ``max_px`` pixels along its major axis).

    Shares nothing with the sweep (no sweep lines, hulls or line layouts). The ray is straight in pixel
    space along the compass azimuth at the grid's nominal spacing. It is cut at every row and column line
    it crosses; inside each cell the surface along the ray is the quadratic ``c0 + c1 u + c2 u²`` of the
    cell's bilinear patch and the distance along the azimuth is linear in u, so the maximum of
    ``(h(u) − h0 − d²/2R) / d(u)`` over the piece is found in closed form: its ends and the roots of the
    derivative (and the limit u → 0+ in the first cell, the surface's own slope at the pixel). Exact up
    to round-off and to the metric positions' linearity within a cell (per-row spacing). ``pixels``
    ``(rows, cols)`` limits the receivers (returns ``(D, n)``); else every pixel (``(D, rows, cols)``).
    """
    h = geo.check_height(height, grid).astype(np.float64)
    rows, cols = h.shape
    inv2r = geo.curvature_inv2r(curvature, refraction)
    if azimuths is None:
        azs = geo.compass_azimuths(directions)
    else:
        azs = np.radians(np.atleast_1d(np.asarray(azimuths, dtype=np.float64)) % 360.0)
    if pixels is None:
        rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
        pr, pc = rr.ravel(), cc.ravel()
    else:
        pr, pc = (np.asarray(a, dtype=np.int64).ravel() for a in pixels)
    sx, sy = grid.nominal_spacing
    cx = 0.5 * (cols - 1)
    rowidx = np.arange(rows, dtype=np.float64)
    h0 = h[pr, pc]
    fpr, fpc = pr.astype(np.float64), pc.astype(np.float64)

    def metric_s(r: np.ndarray, c: np.ndarray, de: float, dn: float) -> np.ndarray:
        return (c - cx) * np.interp(r, rowidx, grid.dx) * de + np.interp(r, rowidx, grid.ys) * dn

    out = np.empty((len(azs), len(pr)))
    for k, az in enumerate(azs):
        de, dn = math.sin(az), math.cos(az)
        vc, vr = de / sx, -dn / sy  # pixels per metre along the ray
        big = max(abs(vc), abs(vr))
        uc, ur = vc / big, vr / big  # pixels per unit u (the major axis moves one pixel per unit)
        reach = float(max(rows, cols)) if max_px is None else float(max_px)
        cuts = [np.arange(1.0, math.floor(reach) + 1.0)]
        for v in (uc, ur):
            if 1e-12 < abs(v) < 1.0 - 1e-12:
                cuts.append(np.arange(1, int(math.floor(reach * abs(v))) + 1) / abs(v))
        us = np.unique(np.concatenate([[0.0], *cuts]))
        us = us[us <= reach + 1e-9]
        s0 = metric_s(fpr, fpc, de, dn)
        best = np.full(len(pr), -np.inf)
        for ua, ub in zip(us[:-1], us[1:], strict=True):
            um = 0.5 * (ua + ub)
            rm, cm = fpr + um * ur, fpc + um * uc
            inside = (rm >= -1e-9) & (rm <= rows - 1 + 1e-9) & (cm >= -1e-9) & (cm <= cols - 1 + 1e-9)
            if not inside.any():
                continue
            idx = np.nonzero(inside)[0]
            r0 = np.clip(np.floor(rm[idx]).astype(np.int64), 0, max(rows - 2, 0))
            c0 = np.clip(np.floor(cm[idx]).astype(np.int64), 0, max(cols - 2, 0))
            r1, c1 = np.minimum(r0 + 1, rows - 1), np.minimum(c0 + 1, cols - 1)
            if abs(ur) < 1e-12:  # along a row line: that row's linear interpolation only
                r0 = r1 = np.round(rm[idx]).astype(np.int64)
            if abs(uc) < 1e-12:
                c0 = c1 = np.round(cm[idx]).astype(np.int64)
            z00, z01, z10, z11 = h[r0, c0], h[r0, c1], h[r1, c0], h[r1, c1]
            # the patch z = z00 + a p + b q + t p q in p = c - c0, q = r - r0; along the ray p, q linear in u
            a, b, t = z01 - z00, z10 - z00, z00 - z01 - z10 + z11
            p0, q0 = fpc[idx] - c0, fpr[idx] - r0  # p, q at u = 0
            c2 = t * uc * ur
            c1_ = a * uc + b * ur + t * (p0 * ur + q0 * uc)
            c0_ = z00 + a * p0 + b * q0 + t * p0 * q0 - h0[idx]
            sa = metric_s(fpr[idx] + ua * ur, fpc[idx] + ua * uc, de, dn) - s0[idx]
            sb = metric_s(fpr[idx] + ub * ur, fpc[idx] + ub * uc, de, dn) - s0[idx]
            e1 = (sb - sa) / (ub - ua)  # d(u) = e0 + e1 u on this piece
            e0 = sa - e1 * ua
            # with curvature, the drop inv2r d(u)^2 joins the quadratic
            q2, q1, q0_ = c2 - inv2r * e1 * e1, c1_ - 2 * inv2r * e0 * e1, c0_ - inv2r * e0 * e0
            cand = [np.full(len(idx), ub)]
            if ua > 0:
                cand.append(np.full(len(idx), ua))
            # d/du [(q0 + q1 u + q2 u^2)/(e0 + e1 u)] = 0  <=>  q2 e1 u^2 + 2 q2 e0 u + (q1 e0 - q0 e1) = 0
            qa, qb, qc = q2 * e1, 2 * q2 * e0, q1 * e0 - q0_ * e1
            with np.errstate(invalid="ignore", divide="ignore"):
                disc = qb * qb - 4 * qa * qc
                sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
                for root in ((-qb + sq) / (2 * qa), (-qb - sq) / (2 * qa)):
                    cand.append(np.where((root > ua) & (root < ub), root, ub))
                for u in cand:
                    num = q0_ + q1 * u + q2 * u * u
                    val = num / (e0 + e1 * u)
                    best[idx] = np.where(np.isfinite(val), np.maximum(best[idx], val), best[idx])
                if ua == 0:  # the limit u -> 0+: the slope of the surface itself at the pixel
                    lim = np.where(np.abs(e0) < 1e-12, q1 / e1, -np.inf)
                    best[idx] = np.where(np.isfinite(lim) & np.isfinite(z00 + z01 + z10 + z11),
                                         np.maximum(best[idx], lim), best[idx])
        best[np.isinf(best)] = 0.0
        best[~np.isfinite(h0)] = np.nan
        out[k] = best
    return out if pixels is not None else out.reshape(len(azs), rows, cols)


def own_point_lines_brute_force(h: np.ndarray, grid: geo.Grid, sl: hz.SweepLines, min_dist_m: float,
                                inv2r: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Oracle of :func:`compute.horizon.sweeps.far_reference`: for every pixel, the largest slope from its own
    point to *every* point of its line a (through or just past it) and of its line b (the one before)
    at least ``min_dist_m`` ahead; no hull. ``(t_a, t_b)``, NaN where a line has no such point."""
    rows, cols = h.shape
    hl, s_all = hz.line_points(h.astype(np.float64), grid, sl)
    lm = hl.shape[1]
    cx = 0.5 * (cols - 1)
    ta, tb = np.full(h.shape, np.nan), np.full(h.shape, np.nan)
    rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    j = cc if sl.major_is_col else rr
    i = rr if sl.major_is_col else cc
    la = i - sl.base - sl.ioff[j]
    s_p = (cc - cx) * grid.dx[rr] * sl.de + grid.ys[rr] * sl.dn
    hh_p = h - s_p * s_p * inv2r
    hh_l = hl - s_all * s_all * inv2r
    for out, line in ((ta, la), (tb, la - 1)):
        best = np.full(h.shape, -np.inf)
        for q in range(lm):
            sq, hq = s_all[line, q], hh_l[line, q]
            d = sq - s_p
            with np.errstate(invalid="ignore"):
                ok = np.isfinite(hq) & (d >= min_dist_m)
                slope = np.where(ok, (hq - hh_p) / np.where(ok, d, 1.0) + 2.0 * inv2r * s_p, -np.inf)
            best = np.maximum(best, slope)
        out[:] = np.where(np.isfinite(best) & np.isfinite(h), best, np.nan)
    return ta, tb
