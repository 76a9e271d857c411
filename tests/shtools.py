"""Independent ground-truth helpers for the SH tests (no code shared with compute.sh.basis's fast paths)."""

from __future__ import annotations

import math

import numpy as np

from terrashade.compute.sh import basis as sh


def random_unit(rng: np.random.Generator, n: int) -> np.ndarray:
    """n random unit vectors, uniform on the sphere."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def frame(axis: np.ndarray) -> np.ndarray:
    """A rotation matrix whose third column is ``axis``."""
    a = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, a)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    return np.stack([u, v, a], axis=1)


def project_cap(axis: np.ndarray, theta_b: float, n_theta: int = 48, n_phi: int = 96) -> np.ndarray:
    """P[1_cap] of the cap about ``axis``, integrated in the cap's own frame (exact quadrature)."""
    t, wt = np.polynomial.legendre.leggauss(n_theta)
    th = 0.5 * theta_b * (t + 1.0)
    wth = 0.5 * theta_b * wt * np.sin(th)
    ph = (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    local = np.stack([np.sin(tt) * np.cos(pp), np.sin(tt) * np.sin(pp), np.cos(tt)], -1).reshape(-1, 3)
    w = np.repeat(wth, n_phi) * (2 * math.pi / n_phi)
    world = local @ frame(axis).T
    return (sh.eval_basis_recurrence(world) * w[:, None]).sum(0)


def project_below_horizon(sigma_of_phi, n_phi: int = 512, n_theta: int = 24) -> np.ndarray:
    """P[1(elevation < σ(φ))] by θ-Gauss–Legendre on [π/2 − σ(φ), π] per φ (exact per azimuth).

    ``sigma_of_phi(phi (n,)) -> (..., n)`` radians; returns ``(..., 16)``.
    """
    ph = (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    sig = np.asarray(sigma_of_phi(ph))
    t, wt = np.polynomial.legendre.leggauss(n_theta)
    lo = math.pi / 2 - sig  # (..., n_phi)
    half = 0.5 * (math.pi - lo)
    th = lo[..., None] + half[..., None] * (t + 1.0)  # (..., n_phi, n_theta)
    w = half[..., None] * wt * np.sin(th) * (2 * math.pi / n_phi)
    pp = np.broadcast_to(ph[:, None], th.shape)
    dirs = np.stack([np.sin(th) * np.cos(pp), np.sin(th) * np.sin(pp), np.cos(th)], -1)
    return np.einsum("...pti,...pt->...i", sh.eval_basis_recurrence(dirs), w)


def terrain_log_vectors(rng: np.random.Generator, n: int, eps: float = 0.3) -> np.ndarray:
    """Log-visibility vectors like a DEM's: ``log ε · P[below a random smooth horizon]``.

    Horizons: mean elevation 2–15°, random harmonics up to order 6 with amplitudes up to 12°,
    clipped to [−10°, 60°], like the horizons of real mountain DEMs.
    """
    base = np.radians(rng.uniform(2, 15, size=(n, 1)))
    orders = np.arange(1, 7)
    amp = np.radians(rng.uniform(0, 12, size=(n, 6))) / orders
    phase = rng.uniform(0, 2 * math.pi, size=(n, 6))

    def sigma(ph: np.ndarray) -> np.ndarray:
        s = base + np.sum(amp[:, :, None] * np.cos(orders[None, :, None] * ph + phase[:, :, None]), axis=1)
        return np.clip(s, np.radians(-10), np.radians(60))

    return math.log(eps) * project_below_horizon(sigma)


# --- Gaunt coefficients via Wigner 3j (Racah formula), for the tripling-tensor oracle -----------


def wigner3j(j1: int, j2: int, j3: int, m1: int, m2: int, m3: int) -> float:
    """Wigner 3j symbol by the Racah formula (integer arguments)."""
    if m1 + m2 + m3 != 0 or not abs(j1 - j2) <= j3 <= j1 + j2:
        return 0.0
    if abs(m1) > j1 or abs(m2) > j2 or abs(m3) > j3:
        return 0.0
    f = math.factorial
    tri = f(j1 + j2 - j3) * f(j1 - j2 + j3) * f(-j1 + j2 + j3) / f(j1 + j2 + j3 + 1)
    pre = math.sqrt(tri * f(j1 + m1) * f(j1 - m1) * f(j2 + m2) * f(j2 - m2) * f(j3 + m3) * f(j3 - m3))
    total = 0.0
    for k in range(0, j1 + j2 + j3 + 1):
        dens = [k, j3 - j2 + k + m1, j3 - j1 + k - m2, j1 + j2 - j3 - k, j1 - k - m1, j2 - k + m2]
        if min(dens) < 0:
            continue
        d = 1
        for x in dens:
            d *= f(x)
        total += (-1) ** k / d
    return (-1) ** (j1 - j2 - m3) * pre * total


def gaunt_real_tensor() -> np.ndarray:
    """Γ_ijk from complex Gaunt coefficients and the unitary complex→real map (technique §2.3)."""
    n = sh.N_COEFFS
    cidx = [(l, m) for l in range(sh.ORDER) for m in range(-l, l + 1)]  # complex Y_l^m, same layout
    g = np.zeros((n, n, n))
    for a, (l1, m1) in enumerate(cidx):
        for b, (l2, m2) in enumerate(cidx):
            for c, (l3, m3) in enumerate(cidx):
                w0 = wigner3j(l1, l2, l3, 0, 0, 0)
                if w0 == 0.0:
                    continue
                # ∫ Y1 Y2 Y3 dω (no conjugates)
                g[a, b, c] = math.sqrt((2 * l1 + 1) * (2 * l2 + 1) * (2 * l3 + 1) / (4 * math.pi)) * w0 * (
                    wigner3j(l1, l2, l3, m1, m2, m3)
                )
    u = np.zeros((n, n), dtype=complex)  # y_i = Σ_a U_ia Y_a
    for l in range(sh.ORDER):
        for m in range(-l, l + 1):
            i = sh.index(l, m)
            if m == 0:
                u[i, sh.index(l, 0)] = 1.0
            elif m > 0:
                u[i, sh.index(l, m)] = (-1) ** m / math.sqrt(2)
                u[i, sh.index(l, -m)] = 1 / math.sqrt(2)
            else:
                mu = -m
                u[i, sh.index(l, mu)] = (-1) ** mu / (1j * math.sqrt(2))
                u[i, sh.index(l, -mu)] = -1 / (1j * math.sqrt(2))
    # The Y here carry the Condon–Shortley phase (standard Y_l^m); U maps them to our real basis.
    return np.einsum("ia,jb,kc,abc->ijk", u, u, u, g).real
