"""Approximate a solid by N spheres (the blockers of a mesh), and move them with it.

:func:`fit_spheres` takes points that fill the solid (interior voxel centres, see
``tiles.meshes``) and clusters them with k-means (k-means++ seeding, fixed seed, so one mesh
always gives the same spheres). Each cluster becomes a sphere at its centroid whose radius
reaches the 0.95 quantile of its points' distances. Measured with 32 spheres (coverage of the
solid / share of the union outside it): box 20×8×5 0.975 / 0.31, ball 0.972 / 0.18, torus
0.985 / 0.39; covering every voxel instead (quantile 1) leaves 41–63 % of the union outside.

:class:`SphereSet` holds the fit in the mesh's own frame (x east, y north, z up, metres) and
applies rigid updates (position, orientation quaternion ``[w, x, y, z]``, uniform scale) and
per-sphere updates (skinned meshes move single spheres).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from terrashade.compute.errors import Cancelled, InvalidParameter

MAX_SPHERES_PER_MESH = 1024


KMEANS_CHUNK = 16384
"""Points whose distances to every centre are taken at once (a chunk's matrix is KMEANS_CHUNK × k)."""


def _kmeans(points: np.ndarray, k: int, rng: np.random.Generator, iters: int = 50,
            stop: Callable[[], bool] | None = None) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding; returns the label of each point. ``stop`` is asked before
    each iteration: True raises :class:`~compute.errors.Cancelled` (the caller has gone)."""
    n = len(points)
    pts = points - points.mean(0)  # centred: the expanded distance below keeps its precision
    centres = [pts[rng.integers(n)]]
    d2 = np.sum((pts - centres[0]) ** 2, axis=1)
    for _ in range(1, k):
        probs = d2 / d2.sum() if d2.sum() > 0 else np.full(n, 1.0 / n)
        centres.append(pts[rng.choice(n, p=probs)])
        d2 = np.minimum(d2, np.sum((pts - centres[-1]) ** 2, axis=1))
    c = np.array(centres)
    labels = np.zeros(n, dtype=np.int64)
    for it in range(iters):
        if stop is not None and stop():
            raise Cancelled("the sphere fit was stopped")
        # nearest centre: argmin |p - c|² = argmin (|c|² - 2 p·c), a matrix product a chunk at a time
        c2 = np.sum(c * c, axis=1)
        labels = np.concatenate([np.argmin(c2 - 2.0 * (pts[s:s + KMEANS_CHUNK] @ c.T), axis=1)
                                 for s in range(0, n, KMEANS_CHUNK)])
        counts = np.bincount(labels, minlength=k)
        sums = np.stack([np.bincount(labels, weights=pts[:, a], minlength=k) for a in range(3)], axis=1)
        new = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], c)
        if it > 0 and np.allclose(new, c, atol=1e-9):
            break
        c = new
    return labels


COVER_QUANTILE = 0.95
"""Sphere radius: this quantile of the cluster's distances (see the module docstring)."""


def fit_spheres(interior: np.ndarray, n: int = 32, pitch: float = 0.0, seed: int = 0,
                quantile: float = COVER_QUANTILE, stop: Callable[[], bool] | None = None,
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(centres (n, 3), radii (n,))`` approximating the solid filled by ``interior (M, 3)``.

    ``pitch`` is the spacing of the points (voxel size): single-voxel clusters get half a voxel
    diagonal as their radius. ``stop``: asked at each k-means iteration; True raises
    :class:`~compute.errors.Cancelled`.
    """
    pts = np.asarray(interior, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InvalidParameter(f"interior points must be a non-empty (M, 3) array, got {pts.shape}")
    if not 1 <= n <= MAX_SPHERES_PER_MESH:
        raise InvalidParameter(f"spheres per mesh must be in 1..{MAX_SPHERES_PER_MESH}, got {n}")
    k = min(n, len(pts))
    labels = _kmeans(pts, k, np.random.default_rng(seed), stop=stop)
    centres, radii = [], []
    order = np.argsort(labels, kind="stable")  # the clusters' points, one run each
    ends = np.cumsum(np.bincount(labels, minlength=k))
    for j in range(k):
        q = pts[order[(ends[j - 1] if j else 0):ends[j]]]
        if len(q) == 0:
            continue
        c = q.mean(0)
        centres.append(c)
        d = np.sqrt(((q - c) ** 2).sum(1))
        radii.append(max(float(np.quantile(d, quantile)), 0.5 * np.sqrt(3.0) * pitch, 1e-9))
    return np.array(centres), np.array(radii)


def quaternion_matrix(q: object) -> np.ndarray:
    """Rotation matrix of a quaternion ``[w, x, y, z]`` (normalised here; zero length raises)."""
    w, x, y, z = (float(v) for v in np.asarray(q, dtype=np.float64).reshape(4))
    n = np.sqrt(w * w + x * x + y * y + z * z)
    if not np.isfinite(n) or n == 0:
        raise InvalidParameter(f"orientation must be a non-zero quaternion [w, x, y, z], got {q}")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@dataclass(frozen=True)
class SphereSet:
    """Spheres of one mesh in its own frame; :meth:`placed` gives them in the world."""

    centres: np.ndarray
    radii: np.ndarray

    def updated(self, index: int, centre: object | None = None, radius: float | None = None) -> SphereSet:
        """A copy with sphere ``index`` moved (skinned meshes); centre in the mesh's frame."""
        if not 0 <= index < len(self.radii):
            raise InvalidParameter(f"sphere index {index} outside 0..{len(self.radii) - 1}")
        c, r = self.centres.copy(), self.radii.copy()
        if centre is not None:
            cc = np.asarray(centre, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(cc)):
                raise InvalidParameter(f"sphere {index}: the centre must be finite")
            c[index] = cc
        if radius is not None:
            if not (np.isfinite(radius) and radius > 0):
                raise InvalidParameter(f"sphere {index}: the radius must be positive, got {radius}")
            r[index] = radius
        return replace(self, centres=c, radii=r)

    def placed(self, position: object = (0.0, 0.0, 0.0), orientation: object = (1.0, 0.0, 0.0, 0.0),
               scale: float = 1.0) -> np.ndarray:
        """World spheres ``(n, 4)`` [x, y, z, r]: scale, then rotate, then translate."""
        if not (np.isfinite(scale) and scale > 0):
            raise InvalidParameter(f"scale must be a positive number, got {scale}")
        pos = np.asarray(position, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(pos)):
            raise InvalidParameter(f"position must be finite, got {position}")
        world = (self.centres * scale) @ quaternion_matrix(orientation).T + pos
        return np.hstack([world, (self.radii * scale)[:, None]])
