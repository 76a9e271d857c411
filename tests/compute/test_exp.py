"""SH exponentiation against the projected exponential exp* (quadrature), on terrain-like vectors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from terrashade.compute.sh import basis as sh, exp
from tests import tolerances as tol
from tests.shtools import random_unit, terrain_log_vectors


def rel_l2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Relative L2 error of SH vectors ``a`` against ``b``, per vector."""
    return np.linalg.norm(a - b, axis=-1) / np.linalg.norm(b, axis=-1)


@pytest.fixture(scope="module")
def terrain() -> np.ndarray:
    """80 log-visibility vectors like a DEM's at ε_HF = 0.3 (mean ‖f̂‖ ≈ 1.9, as the study's 1.8)."""
    return terrain_log_vectors(np.random.default_rng(7), 80, eps=0.3)


def test_exact_converged() -> None:
    """exp* by 64×128 nodes agrees with 96×192 on a hard vector (24 caps, ε = 1e-4)."""
    rng = np.random.default_rng(3)
    ax = random_unit(rng, 24)
    f = math.log(1e-4) * sh.rotate_zh(sh.cap_zh(rng.uniform(0.05, 0.4, 24)), ax).sum(0)
    assert rel_l2(exp.exp_exact(f), exp.exp_exact(f, nodes=(96, 192))) < 1e-9


def test_dc_isolation_is_exact(rng: np.random.Generator) -> None:
    f = rng.normal(size=16) * 0.4
    g = f.copy()
    g[0] += 1.3
    assert np.allclose(exp.exp_exact(g), math.exp(1.3 / sh.SQRT_4PI) * exp.exp_exact(f), rtol=1e-12)
    assert np.allclose(exp.sh_exp(g), math.exp(1.3 / sh.SQRT_4PI) * exp.sh_exp(f), rtol=1e-12)


def test_zero_log_is_full_visibility() -> None:
    for m in ("ps2", "ol", "exact"):
        assert np.allclose(exp.sh_exp(np.zeros((2, 16)), m), sh.UNIT, atol=1e-12)


def test_ps2_on_terrain_meets_issue_bar(terrain: np.ndarray) -> None:
    """Technique §3.6: rel. L2 ≤ 1% for terrain-like vectors at ε = 0.3 (study: 0.75%)."""
    err = rel_l2(exp.sh_exp(terrain, "ps2"), exp.exp_exact(terrain))
    assert err.mean() <= tol.EXP_PS2_TERRAIN_MEAN
    assert err.max() <= tol.EXP_PS2_TERRAIN_MAX


def test_ps2_close_to_product_series_limit(terrain: np.ndarray) -> None:
    """Every product method tends to exp(M_f)·UNIT; ps2 stays within 1.5× of that floor (§0.4)."""
    truth = exp.exp_exact(terrain)
    floor = rel_l2(exp.exp_series_limit(terrain), truth).mean()
    assert rel_l2(exp.sh_exp(terrain, "ps2"), truth).mean() <= 1.5 * floor


def test_ol_analytic_on_terrain(terrain: np.ndarray) -> None:
    """OL analytic with threshold 0.25: the study's 2.2–2.4% on HF ε = 0.3; ps2 is better."""
    truth = exp.exp_exact(terrain)
    ol = rel_l2(exp.sh_exp(terrain, "ol"), truth).mean()
    assert ol <= 0.025
    assert rel_l2(exp.sh_exp(terrain, "ps2"), truth).mean() < ol


def test_ps2_on_sphere_blockers() -> None:
    """8 small spheres at ε = 1/e (log depth −1): a regime of ‖f̂‖ ≈ 1, error of a few per mille."""
    rng = np.random.default_rng(11)
    vecs = []
    for _ in range(20):
        ax = random_unit(rng, 8)
        ax[:, 2] = np.abs(ax[:, 2])
        vecs.append(-sh.rotate_zh(sh.cap_zh(rng.uniform(0.05, 0.5, 8)), ax).sum(0))
    f = np.array(vecs)
    assert rel_l2(exp.sh_exp(f), exp.exp_exact(f)).mean() < 0.01


def test_squarings_schedule() -> None:
    assert list(exp.squarings(np.array([0.0, 0.5, 0.51, 1.0, 1.9, 4.0, 1e9]), 0.5)) == [0, 0, 1, 1, 2, 3, 10]


def test_large_norm_is_clamped_not_garbage() -> None:
    """A fitted 90° sphere has ‖f̂‖ ≈ 40: k = 7, still a usable visibility (finite, DC ≥ 0)."""
    z = np.array([-24.92701, -30.72974, -18.93281, -5.745984])  # technique §5.2 fitted table, 90°
    out = exp.sh_exp(sh.rotate_zh(z, [0.3, 0.1, 0.9]))
    assert np.all(np.isfinite(out)) and out[0] >= 0.0


@settings(max_examples=40, deadline=None)
@given(
    a=arrays(np.float64, (16,), elements=st.floats(-1, 1)),
    b=arrays(np.float64, (16,), elements=st.floats(-1, 1)),
    sa=st.floats(0, 0.5),
    sb=st.floats(0, 0.5),
)
def test_exp_of_sum_is_product_of_exps(a: np.ndarray, b: np.ndarray, sa: float, sb: float) -> None:
    """exp(a+b) = exp(a)*exp(b) pointwise; in SH both sides agree within the order-4 truncation floor."""
    a = a * sa / max(np.linalg.norm(a), 1e-9)
    b = b * sb / max(np.linalg.norm(b), 1e-9)
    lhs = exp.sh_exp(a + b)
    rhs = sh.product(exp.sh_exp(a), exp.sh_exp(b))
    assert rel_l2(rhs, lhs) <= tol.EXP_SUM_SMALL


def test_batches_keep_shape(rng: np.random.Generator) -> None:
    f = rng.normal(size=(2, 3, 16)) * 0.3
    out = exp.sh_exp(f)
    assert out.shape == (2, 3, 16)
    assert np.allclose(out[1, 2], exp.sh_exp(f[1, 2]))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises(bad: float) -> None:
    f = np.zeros((3, 16))
    f[1, 4] = bad
    with pytest.raises(ValueError, match="non-finite values in 1 vector"):
        exp.sh_exp(f)


def test_overflow_raises() -> None:
    f = np.zeros(16)
    f[0] = 5000.0
    with pytest.raises(ValueError, match="overflowed"):
        exp.sh_exp(f)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"f": np.zeros(12)}, r"shape \(\.\.\., 16\)"),
        ({"f": np.zeros(16), "method": "taylor"}, "unknown method"),
        ({"f": np.zeros(16), "threshold": -1.0}, "threshold"),
        ({"f": np.zeros(16), "max_squarings": 99}, "max_squarings"),
    ],
)
def test_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        exp.sh_exp(**kwargs)
