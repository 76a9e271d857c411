"""Ground truth for shading: binary visibility above exact horizons, integrated by quadrature."""

from __future__ import annotations

import math

import numpy as np

from compute import horizon as hz
from compute import sh


def _elevation_nodes(t_ref: np.ndarray, nodes: int = 24) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = t_ref.shape[0]
    phi = hz.sh_azimuths(d)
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
