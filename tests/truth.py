"""Ground truth: brute-force horizons along the sweep lines, and shading by binary visibility above
exact horizons, integrated by quadrature (oracles for the tests only; production never ships them)."""

from __future__ import annotations

import math

import numpy as np

from compute import geometry as geo
from compute import horizon as hz
from compute import sh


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
    (its steps and the midpoints between them, :func:`compute.horizon.line_midpoints`).

    O(N · line length) per direction (vectorised over lines). With ``radius_m=None`` it equals
    :func:`compute.horizon.exact_reference` (the hull sweep only skips points that cannot be the maximum); with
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
    from compute import lighting, render, shading, terrain, visibility
    from compute.sun import SunPosition, disc_fraction_above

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
