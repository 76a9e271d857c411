"""A Monte Carlo ray tracer of terrain pixels, the ground truth of the frame renderer (issue 29 D3).

It shares nothing with the renderer: the primary hit is a dense march of the camera ray over the DEM's
bilinear surface refined by bisection; the normal is the bilinear surface's own (its partial
derivatives); the sky is a uniform radiance integrated over the hemisphere by stratified
cosine-weighted samples (seeded), each traced against the spheres (analytically) and the height field
(a dense march inside the box of the occluding heights); the sun is a disc of stratified samples traced
the same way. Radiance is ``albedo / π · (E_sky + E_sun)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Truth:
    """A scene for the oracle: heights on a regular grid of ``dx`` metres (x east, y north, the renderer's
    pixel centres), spheres ``(M, 4)``, a uniform sky of radiance ``sky`` and a sun."""

    height: np.ndarray
    dx: float
    spheres: np.ndarray
    sky: float
    sun_dir: np.ndarray
    sun_radius_deg: float
    sun_irradiance: float
    albedo: float

    def cell(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows, cols = self.height.shape
        return x / self.dx + 0.5 * (cols - 1), ((rows - 1) / 2.0) - y / self.dx

    def surface(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Heights of the bilinear surface (NaN off the grid)."""
        c, r = self.cell(x, y)
        rows, cols = self.height.shape
        ok = (c >= 0) & (c <= cols - 1) & (r >= 0) & (r <= rows - 1)
        j = np.clip(np.floor(c).astype(int), 0, cols - 2)
        i = np.clip(np.floor(r).astype(int), 0, rows - 2)
        u, v = c - j, r - i
        h = self.height
        z = (h[i, j] * (1 - u) + h[i, j + 1] * u) * (1 - v) + (h[i + 1, j] * (1 - u) + h[i + 1, j + 1] * u) * v
        return np.where(ok, z, np.nan)

    def normal(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The bilinear surface's unit normal ``(N, 3)`` by central differences of 1 mm."""
        e = 1e-3
        gx = (self.surface(x + e, y) - self.surface(x - e, y)) / (2 * e)
        gy = (self.surface(x, y + e) - self.surface(x, y - e)) / (2 * e)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def hit(self, o: np.ndarray, d: np.ndarray, far: float, step: float) -> np.ndarray:
        """Distance to the first crossing of the bilinear surface along each ray (NaN: none within ``far``)."""
        out = np.full(len(o), np.nan)
        ts = np.arange(0.0, far, step)
        for k in range(len(o)):
            p = o[k] + d[k] * ts[:, None]
            below = p[:, 2] <= self.surface(p[:, 0], p[:, 1])
            if not below.any():
                continue
            i = int(np.argmax(below))
            lo, hi = ts[max(i - 1, 0)], ts[i]
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                q = o[k] + d[k] * mid
                lo, hi = (lo, mid) if q[2] <= self.surface(q[:1], q[1:2])[0] else (mid, hi)
            out[k] = hi
        return out

    def blocked(self, p: np.ndarray, d: np.ndarray, step: float) -> np.ndarray:
        """Whether rays ``p + t d`` (``(N, 3)`` each, t > 0) meet a sphere or the height field."""
        out = np.zeros(len(p), bool)
        for cx, cy, cz, r in self.spheres:
            oc = np.array([cx, cy, cz]) - p
            tca = np.sum(oc * d, axis=1)
            out |= (tca > 0) & (np.sum(oc * oc, axis=1) - tca**2 <= r * r)
        # the height field: only inside the box of the heights above the lowest point, marched densely
        lo, hi = float(np.nanmin(self.height)), float(np.nanmax(self.height))
        if hi - lo < 1e-9:
            return out
        rows, cols = self.height.shape
        tall = self.height > lo + 1e-9
        rr, cc = np.nonzero(tall)
        x0, x1 = (cc.min() - 1 - 0.5 * (cols - 1)) * self.dx, (cc.max() + 1 - 0.5 * (cols - 1)) * self.dx
        y0, y1 = ((rows - 1) / 2.0 - rr.max() - 1) * self.dx, ((rows - 1) / 2.0 - rr.min() + 1) * self.dx
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = np.stack([(x0 - p[:, 0]) / d[:, 0], (y0 - p[:, 1]) / d[:, 1], (lo - p[:, 2]) / d[:, 2]], axis=1)
            tb = np.stack([(x1 - p[:, 0]) / d[:, 0], (y1 - p[:, 1]) / d[:, 1], (hi - p[:, 2]) / d[:, 2]], axis=1)
        t_in = np.nanmax(np.where(np.isfinite(ta), np.minimum(ta, tb), -np.inf), axis=1).clip(1e-4)
        t_out = np.nanmin(np.where(np.isfinite(tb), np.maximum(ta, tb), np.inf), axis=1)
        todo = np.nonzero(~out & (t_out > t_in))[0]
        for k in np.array_split(todo, max(1, len(todo) // 4096)):
            if not len(k):
                continue
            n = int(math.ceil(float(np.max(t_out[k] - t_in[k])) / step)) + 1
            t = t_in[k, None] + np.arange(n)[None, :] * step
            t = np.minimum(t, t_out[k, None])
            q = p[k, None, :] + d[k, None, :] * t[..., None]
            out[k] |= np.any(q[..., 2] < self.surface(q[..., 0], q[..., 1]) - 1e-6, axis=1)
        return out

    def radiance(self, p: np.ndarray, n: np.ndarray, rng: np.random.Generator, strata: int = 24,
                 sun_samples: int = 8, step: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
        """``(radiance, sky visibility)`` ``(N,)`` of surface points with normals ``n``."""
        m = strata * strata
        a, b = np.meshgrid(np.arange(strata), np.arange(strata), indexing="ij")
        u1 = (a.ravel()[None, :] + rng.random((len(p), m))) / strata
        u2 = (b.ravel()[None, :] + rng.random((len(p), m))) / strata
        rad, phi = np.sqrt(u1), 2 * math.pi * u2  # cosine-weighted about n
        local = np.stack([rad * np.cos(phi), rad * np.sin(phi), np.sqrt(1 - u1)], axis=-1)
        t1 = np.cross(n, np.where(np.abs(n[:, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]]))
        t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
        t2 = np.cross(n, t1)
        dirs = local[..., :1] * t1[:, None] + local[..., 1:2] * t2[:, None] + local[..., 2:3] * n[:, None]
        origin = np.repeat(p + 1e-4 * n, m, axis=0)
        vis = 1.0 - self.blocked(origin, dirs.reshape(-1, 3), step).reshape(len(p), m).mean(axis=1)
        e_sky = math.pi * self.sky * vis
        s = self.sun_dir / np.linalg.norm(self.sun_dir)
        ts1 = np.cross(s, [0, 0, 1.0]) if abs(s[2]) < 0.9 else np.cross(s, [1.0, 0, 0])
        ts1 /= np.linalg.norm(ts1)
        ts2 = np.cross(s, ts1)
        k = sun_samples
        ga, gb = np.meshgrid((np.arange(k) + 0.5) / k, (np.arange(k) + 0.5) / k, indexing="ij")
        rr, th = np.sqrt(ga.ravel()) * math.radians(self.sun_radius_deg), 2 * math.pi * gb.ravel()
        sd = s[None] + np.tan(rr)[:, None] * (np.cos(th)[:, None] * ts1 + np.sin(th)[:, None] * ts2)
        sd /= np.linalg.norm(sd, axis=1, keepdims=True)
        so = np.repeat(p + 1e-4 * n, len(sd), axis=0)
        sun_vis = 1.0 - self.blocked(so, np.tile(sd, (len(p), 1)), step).reshape(len(p), -1).mean(axis=1)
        e_sun = self.sun_irradiance * sun_vis * np.maximum(n @ s, 0.0)
        return self.albedo / math.pi * (e_sky + e_sun), vis
