"""Environment light in SH: RGB × 16 coefficients of radiance in the local east-north-up frame.

Units are relative radiometric: a sky is given by its *horizontal irradiance* E (what an
unoccluded horizontal plane receives from it), the sun by its irradiance at normal incidence.
Every sky is defined on the whole sphere: below the horizon it continues its horizon radiance
(the terrain's visibility removes the lower hemisphere; a continuation without a step keeps the
order-4 projection from ringing), so a uniform sky of horizontal irradiance E is the constant
radiance E/π.

Sources: :func:`uniform_sky`, :func:`cie_sky` (CIE S 011/E:2003 standard general sky, 15 types),
:func:`sun_sh` (the solar disc as a cap, for ``sun_mode="sh"``), :func:`envmap_sh` (lat-long
radiance images) and :func:`raw_sh` (coefficients from the user).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.sh import basis as sh
from terrashade.compute.shading.sun import SunPosition

CIE_GRADATION = {1: (4.0, -0.70), 2: (1.1, -0.8), 3: (0.0, -1.0), 4: (-1.0, -0.55), 5: (-1.0, -0.32), 6: (-1.0, -0.15)}
"""Gradation groups (a, b) of the CIE standard general sky: φ(Z) = 1 + a·exp(b / cos Z)."""
CIE_INDICATRIX = {1: (0.0, -1.0, 0.0), 2: (2.0, -1.5, 0.15), 3: (5.0, -2.5, 0.30), 4: (10.0, -3.0, 0.45),
                  5: (16.0, -3.0, 0.30), 6: (24.0, -2.8, 0.15)}
"""Indicatrix groups (c, d, e): f(χ) = 1 + c·(exp(dχ) − exp(dπ/2)) + e·cos²χ."""
CIE_TYPES = {1: (1, 1), 2: (1, 2), 3: (2, 1), 4: (2, 2), 5: (3, 1), 6: (3, 2), 7: (3, 3), 8: (3, 4), 9: (4, 2),
             10: (4, 3), 11: (4, 4), 12: (5, 4), 13: (5, 5), 14: (6, 5), 15: (6, 6)}
"""The 15 sky types as (gradation, indicatrix) groups: 1–5 overcast, 6–10 partly cloudy, 11–15 clear
(12: the CIE standard clear sky, 1: the traditional overcast sky)."""
SKY_NAMES = ("none", "uniform", "cie:N")

_QUAD = (48, 96)
"""Projection quadrature of the analytic skies (z-Gauss–Legendre × φ): exact to order 4 for
smooth functions and below 1e-4 relative for the sharpest CIE type."""


def check_rgb(value: object, name: str) -> np.ndarray:
    """A non-negative finite RGB triple from a scalar or three numbers."""
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.size != 3:
        raise InvalidParameter(f"{name} must be one number or three (R, G, B), got {a.size}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise InvalidParameter(f"{name} must be finite and non-negative, got {', '.join(f'{x:g}' for x in a)}")
    return a


@dataclass(frozen=True)
class Lighting:
    """What lights a tile: SH radiance ``sh`` (3, 16) and an optional directional sun.

    ``sun_irradiance`` is the sun's RGB irradiance at normal incidence; with ``sun_mode="sh"`` it is
    folded into ``sh`` by :meth:`resolved` and no directional term remains.
    """

    sh: np.ndarray = field(default_factory=lambda: np.zeros((3, sh.N_COEFFS)))
    sun: SunPosition | None = None
    sun_irradiance: np.ndarray = field(default_factory=lambda: np.ones(3))
    sun_mode: str = "directional"

    def __post_init__(self) -> None:
        c = np.asarray(self.sh, dtype=np.float64)
        if c.shape != (3, sh.N_COEFFS):
            raise InvalidParameter(f"SH light must have shape (3, 16), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise InvalidParameter("SH light coefficients must be finite")
        object.__setattr__(self, "sh", c)
        object.__setattr__(self, "sun_irradiance", check_rgb(self.sun_irradiance, "sun irradiance"))
        if self.sun_mode not in ("directional", "sh"):
            raise InvalidParameter(f"sun mode must be 'directional' or 'sh', got {self.sun_mode!r}")

    @property
    def directional_sun(self) -> bool:
        """True when a directional sun term is to be shaded (a sun above the horizon, not in SH)."""
        return (self.sun is not None and self.sun_mode == "directional" and not self.sun.below_horizon
                and bool(np.any(self.sun_irradiance > 0)))

    @property
    def directional(self) -> SunPosition | None:
        """The sun shaded as a directional term (when :attr:`directional_sun`), else None."""
        return self.sun if self.directional_sun else None

    def resolved(self) -> Lighting:
        """The lighting the shader uses: with ``sun_mode="sh"`` the sun is added to the SH light."""
        if self.sun_mode != "sh" or self.sun is None:
            return self
        extra = sun_sh(self.sun, self.sun_irradiance) if not self.sun.below_horizon else 0.0
        return Lighting(self.sh + extra, None, self.sun_irradiance, "directional")


def uniform_sky(irradiance: object = 1.0) -> np.ndarray:
    """Constant radiance E/π (horizontal irradiance E): ``(3, 16)``."""
    e = check_rgb(irradiance, "sky irradiance")
    out = np.zeros((3, sh.N_COEFFS))
    out[:, 0] = e / math.pi * math.sqrt(4 * math.pi)
    return out


def parse_sky(name: str) -> tuple[str, int | None]:
    """``none``, ``uniform`` or ``cie:N`` (N = 1..15) → (kind, type)."""
    s = name.strip().lower()
    if s in ("none", "uniform"):
        return s, None
    if s.startswith("cie:"):
        try:
            n = int(s[4:])
        except ValueError:
            n = -1
        if n in CIE_TYPES:
            return "cie", n
        raise InvalidParameter(f"unknown CIE sky type {name[4:]!r}: expected 1..15 (1-5 overcast, 6-10 partly "
                         "cloudy, 11-15 clear; 12 is the standard clear sky)")
    raise InvalidParameter(f"unknown sky {name!r}: expected one of none, uniform, cie:N (N = 1..15)")


def cie_relative_luminance(sky_type: int, dirs: np.ndarray, sun: SunPosition) -> np.ndarray:
    """L(ω)/L_zenith of CIE sky ``sky_type`` for unit directions ``(..., 3)`` (upper hemisphere)."""
    if sky_type not in CIE_TYPES:
        raise InvalidParameter(f"CIE sky type must be 1..15, got {sky_type}")
    ga, ia = CIE_TYPES[sky_type]
    a, b = CIE_GRADATION[ga]
    c, d, e = CIE_INDICATRIX[ia]
    s = sun.direction
    zs = math.acos(min(1.0, max(0.0, s[2])))  # the model's sun is at or above the horizon

    def grad(cosz: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", over="ignore"):
            return 1.0 + a * np.exp(b / np.maximum(cosz, 1e-9))

    def indic(chi: np.ndarray) -> np.ndarray:
        return 1.0 + c * (np.exp(d * chi) - math.exp(d * math.pi / 2)) + e * np.cos(chi) ** 2

    cosz = np.clip(dirs[..., 2], 0.0, 1.0)
    s_h = np.array([s[0], s[1], max(s[2], 0.0)])
    s_h /= np.linalg.norm(s_h)
    chi = np.arccos(np.clip(dirs @ s_h, -1.0, 1.0))
    return indic(chi) * grad(cosz) / (indic(np.array(zs)) * grad(np.array(1.0)))


def _hemisphere_continued(radiance: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Project a sky radiance function (defined for z ≥ 0) continued below the horizon by its
    horizon value in the same azimuth, with the z-Gauss–Legendre × φ quadrature."""
    dirs, w = sh.sphere_quadrature(*_QUAD)
    up = dirs.copy()
    below = up[:, 2] < 0
    horiz = up[below, :2]
    up[below, :2] = horiz / np.maximum(np.linalg.norm(horiz, axis=1, keepdims=True), 1e-12)
    up[below, 2] = 0.0
    vals = np.asarray(radiance(up), dtype=np.float64)
    return (sh.eval_basis(dirs) * (w * vals)[:, None]).sum(axis=0)


def horizontal_irradiance(coeffs: np.ndarray) -> np.ndarray:
    """∫_{z>0} L(ω) cos θ dω of SH radiance ``(..., 16)`` (the hemisphere integral of the band-limited L)."""
    dirs, w = sh.sphere_quadrature(*_QUAD)
    up = dirs[:, 2] > 0
    k = (sh.eval_basis(dirs[up]) * (w[up] * dirs[up, 2])[:, None]).sum(axis=0)
    return np.asarray(coeffs) @ k


def cie_sky(sky_type: int, sun: SunPosition, irradiance: object = 1.0) -> np.ndarray:
    """CIE standard general sky ``sky_type`` scaled to horizontal irradiance E, ``(3, 16)``.

    The CIE model is defined for a sun at or above the horizon; for a sun below it (night) the
    sky is dark (zero), a twilight sky being outside the model.
    """
    e = check_rgb(irradiance, "sky irradiance")
    if sun.below_horizon:
        return np.zeros((3, sh.N_COEFFS))
    rel = _hemisphere_continued(lambda d: cie_relative_luminance(sky_type, d, sun))
    # Normalize by the true hemispherical integral of the relative luminance (not the band-limited one).
    x, wx = np.polynomial.legendre.leggauss(_QUAD[0])
    z = 0.5 * (x + 1.0)
    wz = 0.5 * wx
    phi = (np.arange(_QUAD[1]) + 0.5) * (2 * math.pi / _QUAD[1])
    rz = np.sqrt(1 - z * z)
    d = np.stack([np.outer(rz, np.cos(phi)), np.outer(rz, np.sin(phi)), np.repeat(z[:, None], len(phi), 1)], -1)
    lum = cie_relative_luminance(sky_type, d, sun)
    e_rel = float(((lum * z[:, None]) * wz[:, None]).sum() * (2 * math.pi / _QUAD[1]))
    return e[:, None] * rel[None, :] / e_rel


def sun_sh(sun: SunPosition, irradiance: object = 1.0) -> np.ndarray:
    """The solar disc as a uniform cap of its angular radius, normal irradiance E, ``(3, 16)``."""
    e = check_rgb(irradiance, "sun irradiance")
    r = math.radians(sun.angular_radius_deg)
    radiance = 1.0 / (math.pi * math.sin(r) ** 2)  # ∫_cap cos θ dω = π sin² r about the cap's axis
    cap = sh.rotate_zh(sh.cap_zh(r) * radiance, sun.direction)
    return e[:, None] * cap[None, :]


def raw_sh(coeffs: object) -> np.ndarray:
    """User coefficients: 16 (grey) or 3 × 16 (RGB) finite numbers → ``(3, 16)``."""
    c = np.asarray(coeffs, dtype=np.float64)
    if c.shape == (sh.N_COEFFS,):
        c = np.repeat(c[None, :], 3, axis=0)
    if c.shape == (sh.N_COEFFS, 3):
        c = c.T
    if c.shape != (3, sh.N_COEFFS):
        raise InvalidParameter(f"SH light coefficients must be 16 or 3 x 16 numbers, got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise InvalidParameter("SH light coefficients must be finite")
    return c.copy()


def envmap_directions(rows: int, cols: int, rotation_deg: float = 0.0,
                      row_range: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre directions ``(rows, cols, 3)`` and solid angles ``(rows,)`` of a lat-long map.

    Row 0 is the zenith, the last row the nadir; the centre column looks at compass azimuth
    ``rotation_deg`` (north by default) and azimuth grows to the right (east at three quarters
    of the width), as seen from inside the sphere. ``row_range`` limits the rows returned.
    """
    r0, r1 = row_range if row_range is not None else (0, rows)
    theta = (np.arange(r0, r1) + 0.5) * (math.pi / rows)
    u = (np.arange(cols) + 0.5) / cols
    az = np.radians(360.0 * (u - 0.5) + rotation_deg)
    st = np.sin(theta)
    d = np.stack([np.outer(st, np.sin(az)), np.outer(st, np.cos(az)), np.repeat(np.cos(theta)[:, None], cols, 1)], -1)
    dw = (np.cos(theta - 0.5 * math.pi / rows) - np.cos(theta + 0.5 * math.pi / rows)) * (2 * math.pi / cols)
    return d, dw


def envmap_sh(image: np.ndarray, scale: float = 1.0, rotation_deg: float = 0.0) -> np.ndarray:
    """Project a lat-long radiance image ``(rows, cols, channels)`` (2:1, 1 or 3+ channels) → ``(3, 16)``."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3:
        raise InvalidParameter(f"an environment map must be a 2-D image, got shape {img.shape}")
    rows, cols, ch = img.shape
    if cols != 2 * rows:
        raise InvalidParameter(f"an environment map must be lat-long (width = 2 x height), got {cols} x {rows}")
    if rows < 4:
        raise InvalidParameter(f"an environment map needs at least 4 rows, got {rows}")
    if not (math.isfinite(scale) and scale >= 0):
        raise InvalidParameter(f"environment map scale must be finite and non-negative, got {scale}")
    if not math.isfinite(rotation_deg):
        raise InvalidParameter(f"environment map rotation must be finite, got {rotation_deg}")
    rgb = img[:, :, :3] if ch >= 3 else np.repeat(img[:, :, :1], 3, axis=2)
    rgb = rgb.astype(np.float64)
    bad = ~np.isfinite(rgb)
    if bad.any():
        r, c, _ = np.argwhere(bad)[0]
        raise InvalidParameter(f"the environment map has {int(bad.sum())} non-finite values "
                               f"(first at row {r}, column {c})")
    if (rgb < 0).any():
        r, c, _ = np.argwhere(rgb < 0)[0]
        raise InvalidParameter(f"the environment map has negative radiance (first {rgb[r, c].min():g} at row {r}, "
                         f"column {c})")
    out = np.zeros((3, sh.N_COEFFS))
    for r0 in range(0, rows, 256):  # bounded memory for large maps
        d, dw = envmap_directions(rows, cols, rotation_deg, (r0, min(rows, r0 + 256)))
        y = sh.eval_basis(d.reshape(-1, 3)).reshape(d.shape[0], cols, sh.N_COEFFS)
        out += np.einsum("rci,rck,r->ki", y, rgb[r0 : r0 + 256], dw)
    return out * scale
