"""SH basis, tripling tensor, products and rotations against independent ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from terrashade.compute.sh import basis as sh
from tests import tolerances as tol
from tests.shtools import frame, gaunt_real_tensor, project_cap, random_unit

finite = st.floats(-3, 3, allow_nan=False, allow_infinity=False)
sh_vectors = arrays(np.float64, (sh.N_COEFFS,), elements=finite)
unit_vectors = arrays(np.float64, (3,), elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.1)


def test_index_layout() -> None:
    assert [sh.index(l, m) for l in range(4) for m in range(-l, l + 1)] == list(range(16))
    assert all(sh.band_of(sh.index(l, m)) == (l, m) for l in range(4) for m in range(-l, l + 1))
    with pytest.raises(ValueError, match="outside order 4"):
        sh.index(4, 0)
    with pytest.raises(ValueError, match="outside order 4"):
        sh.index(2, 3)


def test_basis_matches_recurrence(rng: np.random.Generator) -> None:
    d = random_unit(rng, 500)
    assert np.abs(sh.eval_basis(d) - sh.eval_basis_recurrence(d)).max() < tol.CLOSED_FORM


def test_basis_conventions() -> None:
    """No Condon–Shortley phase: y_{1,-1} ∝ +y, y_{1,1} ∝ +x, y_{1,0} ∝ +z (z up)."""
    y = sh.eval_basis(np.eye(3))
    c1 = math.sqrt(3 / (4 * math.pi))
    assert y[0, sh.index(1, 1)] == pytest.approx(c1)  # +x (east)
    assert y[1, sh.index(1, -1)] == pytest.approx(c1)  # +y (north)
    assert y[2, sh.index(1, 0)] == pytest.approx(c1)  # +z (up)
    assert y[0, 0] == pytest.approx(1 / (2 * math.sqrt(math.pi)))


def test_orthonormal() -> None:
    dirs, w = sh.sphere_quadrature(16, 32)
    y = sh.eval_basis(dirs)
    assert np.abs((y * w[:, None]).T @ y - np.eye(16)).max() < tol.QUAD_EXACT


def test_unit_is_constant_one() -> None:
    d = random_unit(np.random.default_rng(1), 10)
    assert np.allclose(sh.reconstruct(sh.UNIT, d), 1.0, atol=tol.QUAD_EXACT)


def test_tripling_tensor_against_gaunt() -> None:
    """Quadrature Γ against the Wigner-3j (Racah) route: an independent construction."""
    g = sh.tripling_tensor()
    assert np.count_nonzero(g) == 353
    assert g[0, 0, 0] == pytest.approx(1 / math.sqrt(4 * math.pi), abs=tol.QUAD_EXACT)
    assert np.abs(g - gaunt_real_tensor()).max() < 1e-12
    ii, jj, _, _ = sh.pair_tables()
    assert len(ii) == 125
    assert [int(np.count_nonzero(sh.pair_tables()[3][:, k])) for k in range(16)] == [
        16, 13, 9, 13, 13, 14, 17, 14, 16, 8, 9, 13, 9, 13, 9, 8
    ]


def test_product_is_projection_of_pointwise_product(rng: np.random.Generator) -> None:
    f, g = rng.normal(size=(2, 5, 16))
    dirs, w = sh.sphere_quadrature(12, 24)  # degree-9 integrands: exact
    y = sh.eval_basis(dirs)
    truth = ((f @ y.T) * (g @ y.T) * w) @ y
    assert np.abs(sh.product(f, g) - truth).max() < 1e-11
    assert np.abs(sh.square(f) - sh.product(f, f)).max() < 1e-12


def test_product_matrix(rng: np.random.Generator) -> None:
    f, g = rng.normal(size=(2, 16))
    assert np.abs(sh.product_matrix(f) @ g - sh.product(f, g)).max() < 1e-12


def test_product_broadcasts_and_batches(rng: np.random.Generator) -> None:
    f = rng.normal(size=(3, 4, 16))
    g = rng.normal(size=(16,))
    out = sh.product(f, g)
    assert out.shape == (3, 4, 16)
    assert np.allclose(out[2, 1], sh.product(f[2, 1], g))
    assert sh.square(np.zeros((0, 16))).shape == (0, 16)


def test_unit_is_product_identity(rng: np.random.Generator) -> None:
    f = rng.normal(size=(4, 16))
    assert np.abs(sh.product(sh.UNIT, f) - f).max() < 1e-12


def test_cap_zh_closed_form_against_quadrature() -> None:
    for theta in (0.05, 0.4, 1.0, math.pi / 2, 2.5):
        truth = project_cap(np.array([0.0, 0.0, 1.0]), theta)
        assert np.abs(sh.zh_to_sh(sh.cap_zh(theta)) - truth).max() < 1e-12
    # the talk's (√(7π)/16)(3 + 5 cos 2θ) form of z_3 is the same
    t = 0.7
    assert sh.cap_zh(t)[3] == pytest.approx(math.sqrt(7 * math.pi) / 16 * (3 + 5 * math.cos(2 * t)) * math.sin(t) ** 2)


def test_clamped_cosine_zh() -> None:
    # integrate z·y_i over the upper hemisphere only (Gauss–Legendre on z ∈ [0, 1]): exact
    t, wt = np.polynomial.legendre.leggauss(8)
    z, wz = 0.5 * (t + 1), 0.5 * wt
    ph = (np.arange(16) + 0.5) * 2 * math.pi / 16
    zz, pp = np.meshgrid(z, ph, indexing="ij")
    s = np.sqrt(1 - zz**2)
    d = np.stack([s * np.cos(pp), s * np.sin(pp), zz], -1).reshape(-1, 3)
    w = np.repeat(wz, 16) * 2 * math.pi / 16
    truth = (sh.eval_basis_recurrence(d) * (w * d[:, 2])[:, None]).sum(0)
    assert np.abs(sh.zh_to_sh(sh.clamped_cosine_zh()) - truth).max() < tol.QUAD_EXACT
    assert sh.clamped_cosine_zh() / math.pi == pytest.approx([0.282095, 0.325735, 0.157696, 0.0], abs=1e-6)


def test_rotate_zh_against_rotated_caps(rng: np.random.Generator) -> None:
    """SLS05 rotation of the cap ZH equals the projection of the cap about the new axis."""
    for axis in random_unit(rng, 20):
        theta = rng.uniform(0.05, 2.5)
        truth = project_cap(axis, theta)
        assert np.abs(sh.rotate_zh(sh.cap_zh(theta), axis) - truth).max() < 1e-12


def test_rotate_zh_of_plus_z_is_embedding(rng: np.random.Generator) -> None:
    z = rng.normal(size=4)
    assert np.allclose(sh.rotate_zh(z, [0, 0, 2.0]), sh.zh_to_sh(z), atol=1e-14)


def test_rotate_z_matches_function_rotation(rng: np.random.Generator) -> None:
    f = rng.normal(size=16)
    alpha = 0.83
    d = random_unit(rng, 50)
    r = np.array([[math.cos(alpha), -math.sin(alpha), 0], [math.sin(alpha), math.cos(alpha), 0], [0, 0, 1]])
    # f'(ω) = f(R^-1 ω): rotating the function counter-clockwise by alpha
    assert np.allclose(sh.reconstruct(sh.rotate_z(f, alpha), d), sh.reconstruct(f, d @ r), atol=1e-12)


def test_rotate_zh_matches_rotate_z_about_tilted_axis() -> None:
    z = np.array([0.3, -0.2, 0.5, 0.1])
    axis0 = np.array([math.sin(0.6), 0.0, math.cos(0.6)])
    alpha = 1.1
    axis1 = np.array([math.sin(0.6) * math.cos(alpha), math.sin(0.6) * math.sin(alpha), math.cos(0.6)])
    assert np.allclose(sh.rotate_z(sh.rotate_zh(z, axis0), alpha), sh.rotate_zh(z, axis1), atol=1e-13)


def test_frame_helper_is_rotation() -> None:
    m = frame(np.array([0.2, -0.5, 0.7]))
    assert np.allclose(m.T @ m, np.eye(3))


@settings(max_examples=60, deadline=None)
@given(f=sh_vectors, alpha=st.floats(-10, 10))
def test_band_energy_invariant_under_z_rotation(f: np.ndarray, alpha: float) -> None:
    assert np.allclose(sh.band_energy(sh.rotate_z(f, alpha)), sh.band_energy(f), rtol=1e-10, atol=1e-10)


@settings(max_examples=60, deadline=None)
@given(z=arrays(np.float64, (4,), elements=finite), a=unit_vectors, b=unit_vectors)
def test_band_energy_of_rotated_zh_independent_of_axis(z: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
    ea, eb = sh.band_energy(sh.rotate_zh(z, a)), sh.band_energy(sh.rotate_zh(z, b))
    assert np.allclose(ea, eb, rtol=1e-10, atol=1e-10)
    expected = (z * sh.ZH_ROTATION_FACTOR) ** 2 * (2 * np.arange(4) + 1) / (4 * math.pi)
    assert np.allclose(ea, expected, rtol=1e-9, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(f=sh_vectors, g=sh_vectors)
def test_product_commutes(f: np.ndarray, g: np.ndarray) -> None:
    assert np.allclose(sh.product(f, g), sh.product(g, f), atol=1e-12)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: sh.product(np.zeros(15), np.zeros(16)), r"shape \(\.\.\., 16\)"),
        (lambda: sh.square(np.zeros((3, 9))), r"shape \(\.\.\., 16\)"),
        (lambda: sh.square(np.array(["a"] * 16)), "real numbers"),
        (lambda: sh.eval_basis(np.zeros((4, 2))), r"shape \(\.\.\., 3\)"),
        (lambda: sh.rotate_zh(np.zeros(3), [0, 0, 1]), r"shape \(\.\.\., 4\)"),
        (lambda: sh.rotate_zh(np.zeros(4), [0, 0, 0]), "non-zero"),
        (lambda: sh.cap_zh(4.0), r"\[0, π\]"),
        (lambda: sh.cap_zh(float("nan")), r"\[0, π\]"),
    ],
)
def test_bad_input_raises_value_error(call, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()
