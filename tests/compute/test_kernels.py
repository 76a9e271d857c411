"""OpenCL kernels against the float64 numpy references, on every device found."""

from __future__ import annotations

import re

import numpy as np
import pyopencl as cl
import pytest

from terrashade.compute.runtime.opencl import BUILD_OPTIONS, kernel_dir
from terrashade.compute.sh import basis as sh, exp
from tests import tolerances as tol
from tests.shtools import random_unit, terrain_log_vectors


def _rel_max(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))


@pytest.mark.parametrize("name", sorted(p.stem for p in kernel_dir().glob("*.cl")))
def test_every_program_builds(cl_backend, name: str) -> None:
    """Every .cl file compiles on every device (syntax errors fail CI even without a GPU), and the
    program holds exactly the kernels its source declares."""
    declared = set(re.findall(r"__kernel\s+void\s+(\w+)", (kernel_dir() / f"{name}.cl").read_text()))
    built = {k.function_name for k in cl_backend.runtime.program(name).all_kernels()}
    assert declared and built == declared


def test_product_and_square_match_numpy(cl_backend, rng: np.random.Generator) -> None:
    a, b = rng.normal(size=(2, 1000, 16))
    assert _rel_max(cl_backend.product(a, b), sh.product(a, b)) < tol.F32_SH_ALGEBRA
    assert _rel_max(cl_backend.square(a), sh.square(a)) < tol.F32_SH_ALGEBRA


def test_product_broadcasts(cl_backend, rng: np.random.Generator) -> None:
    a = rng.normal(size=(3, 5, 16))
    b = rng.normal(size=16)
    out = cl_backend.product(a, b)
    assert out.shape == (3, 5, 16) and out.dtype == np.float32
    assert _rel_max(out, sh.product(a, b)) < tol.F32_SH_ALGEBRA


@pytest.mark.parametrize("method", ["ps2", "ol"])
def test_sh_exp_matches_numpy(cl_backend, method: str, rng: np.random.Generator) -> None:
    f = np.concatenate([terrain_log_vectors(rng, 64), rng.normal(size=(2000, 16)) * rng.uniform(0, 1, (2000, 1))])
    f[:, 0] -= 1.0
    ref = exp.sh_exp(f, method)
    out = cl_backend.sh_exp(f, method)
    err = np.linalg.norm(out - ref, axis=-1) / np.linalg.norm(ref, axis=-1)
    assert err.max() < tol.F32_SH_EXP


def test_sh_exp_exact_delegates(cl_backend, rng: np.random.Generator) -> None:
    f = rng.normal(size=(3, 16)) * 0.3
    assert np.allclose(cl_backend.sh_exp(f, "exact"), exp.exp_exact(f), atol=1e-6)


def test_sh_exp_empty_batch(cl_backend) -> None:
    assert cl_backend.sh_exp(np.zeros((0, 16), np.float32)).shape == (0, 16)


def test_sh_exp_rejects_non_finite(cl_backend) -> None:
    f = np.zeros((4, 16), np.float32)
    f[2, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        cl_backend.sh_exp(f)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 16\)"):
        cl_backend.sh_exp(np.zeros((4, 15), np.float32))
    with pytest.raises(ValueError, match="do not broadcast"):
        cl_backend.product(np.zeros((4, 16)), np.zeros((3, 16)))


_PROBE = """
#include "sh_common.h"
__kernel void probe(__global const float *dirs, __global float *basis, __global int *idx,
                    __global const float *zh, __global float *rot)
{
    const size_t g = get_global_id(0);
    float y[SH_N];
    sh_eval_basis(dirs[3 * g], dirs[3 * g + 1], dirs[3 * g + 2], y);
    for (int i = 0; i < SH_N; ++i) basis[g * SH_N + i] = y[i];
    float r[SH_N], z[SH_ORDER];
    for (int i = 0; i < SH_N; ++i) r[i] = 0.0f;
    for (int i = 0; i < SH_ORDER; ++i) z[i] = zh[i];
    sh_add_rotated_zh(z, dirs[3 * g], dirs[3 * g + 1], dirs[3 * g + 2], r);
    for (int i = 0; i < SH_N; ++i) rot[g * SH_N + i] = r[i];
    if (g == 0) {
        int k = 0;
        for (int l = 0; l < SH_ORDER; ++l)
            for (int m = -l; m <= l; ++m) idx[k++] = sh_index(l, m);
    }
}
"""


def test_header_conventions_match_python(cl_backend, rng: np.random.Generator) -> None:
    """sh_common.h's sh_index, basis and ZH rotation agree with compute.sh.basis (one convention)."""
    rt = cl_backend.runtime
    prg = cl.Program(rt.context, _PROBE).build(options=[*BUILD_OPTIONS, "-I", str(kernel_dir())])
    n = 256
    dirs = random_unit(rng, n).astype(np.float32)
    zh = np.array([0.3, -0.7, 0.2, 0.45], np.float32)
    mf = cl.mem_flags
    d_dirs = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=dirs)
    d_zh = cl.Buffer(rt.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=zh)
    basis = np.empty((n, 16), np.float32)
    rot = np.empty((n, 16), np.float32)
    idx = np.empty(16, np.int32)
    d_b, d_r, d_i = (cl.Buffer(rt.context, mf.WRITE_ONLY, a.nbytes) for a in (basis, rot, idx))
    prg.probe(rt.queue, (n,), None, d_dirs, d_b, d_i, d_zh, d_r)
    for host, dev in ((basis, d_b), (rot, d_r), (idx, d_i)):
        cl.enqueue_copy(rt.queue, host, dev)
    assert list(idx) == [sh.index(l, m) for l in range(4) for m in range(-l, l + 1)]
    assert np.abs(basis - sh.eval_basis(dirs.astype(np.float64))).max() < tol.F32_BASIS
    assert np.abs(rot - sh.rotate_zh(zh.astype(np.float64), dirs.astype(np.float64))).max() < 4 * tol.F32_BASIS
