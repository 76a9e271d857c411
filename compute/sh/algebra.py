"""Batched SH algebra, the stage of ``kernels/sh.cl``: product, square and exponentiation of ``(..., 16)``.

Each operation has its float64 numpy reference (:func:`compute.sh.basis.product`, :func:`compute.sh.basis.square`,
:func:`compute.sh.exp.sh_exp`) and a launcher of the float32 kernel (``sh_product_batch``,
``sh_square_batch``, ``sh_exp_batch``; one work-item per vector). The launchers return float32 arrays
of the input's batch shape; ``timings``, when given, receives the kernel's device time in seconds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.runtime.layouts import ExpMethod
from terrashade.compute.sh import basis as sh, exp as _exp

if TYPE_CHECKING:
    from terrashade.compute.runtime.opencl import CLRuntime

_LOCAL = 256
KERNELS = ("sh_product_batch", "sh_square_batch", "sh_exp_batch")
"""The kernels of ``sh.cl`` this stage launches."""


def product_reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """See :func:`compute.sh.basis.product` (float64)."""
    return sh.product(a, b)


def square_reference(a: np.ndarray) -> np.ndarray:
    """See :func:`compute.sh.basis.square` (float64)."""
    return sh.square(a)


def exp_reference(f: np.ndarray, method: str = "ps2") -> np.ndarray:
    """See :func:`compute.sh.exp.sh_exp` (float64)."""
    return _exp.sh_exp(f, method)


def _as_f32_rows(a: object, name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    arr = np.asarray(a)
    if arr.dtype != np.float32:
        arr = sh.as_sh(arr, name)  # validates and widens; narrowed below
    elif arr.ndim < 1 or arr.shape[-1] != sh.N_COEFFS:
        raise InvalidParameter(f"{name} must have shape (..., {sh.N_COEFFS}) (order-{sh.ORDER} SH), got {arr.shape}")
    return np.ascontiguousarray(arr.reshape(-1, sh.N_COEFFS), dtype=np.float32), arr.shape


def _launch(runtime: CLRuntime, kernel: str, inputs: list[np.ndarray], shape: tuple[int, ...],
            *scalars: np.generic, timings: list[float] | None = None) -> np.ndarray:
    """Run one ``sh.cl`` batch kernel over ``(n, 16)`` float32 rows; the result has ``shape``."""
    import pyopencl as cl

    n = inputs[0].shape[0]
    out = np.empty((n, sh.N_COEFFS), dtype=np.float32)
    if n == 0:
        return out.reshape(shape)
    ctx, q = runtime.context, runtime.queue
    k = runtime.kernel("sh", kernel)
    mf = cl.mem_flags
    # On CPU devices the host arrays serve as device memory (no copies); elsewhere copy in.
    host = mf.USE_HOST_PTR if runtime.is_cpu else mf.COPY_HOST_PTR
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | host, hostbuf=a) for a in inputs]
    gsize = ((n + _LOCAL - 1) // _LOCAL) * _LOCAL
    if runtime.is_cpu:
        d_out = cl.Buffer(ctx, mf.WRITE_ONLY | mf.USE_HOST_PTR, hostbuf=out)
        evt = k(q, (gsize,), (_LOCAL,), *bufs, d_out, np.uint32(n), *scalars)
        mapped, _ = cl.enqueue_map_buffer(q, d_out, cl.map_flags.READ, 0, out.shape, out.dtype, wait_for=[evt])
        del mapped  # mapping synchronises the host copy (a no-op on unified memory)
    else:
        d_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
        evt = k(q, (gsize,), (_LOCAL,), *bufs, d_out, np.uint32(n), *scalars)
        cl.enqueue_copy(q, out, d_out)
    evt.wait()
    if timings is not None:
        timings.append((evt.profile.end - evt.profile.start) * 1e-9)
    return out.reshape(shape)


def product_opencl(runtime: CLRuntime, a: np.ndarray, b: np.ndarray, *,
                   timings: list[float] | None = None) -> np.ndarray:
    """Batched SH product on the device (``sh_product_batch``); float32, broadcast like numpy."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        try:
            a, b = np.broadcast_arrays(a, b)
        except ValueError as exc:
            raise InvalidParameter(f"a {a.shape} and b {b.shape} do not broadcast") from exc
    fa, shape = _as_f32_rows(a, "a")
    fb, _ = _as_f32_rows(b, "b")
    return _launch(runtime, "sh_product_batch", [fa, fb], shape, timings=timings)


def square_opencl(runtime: CLRuntime, a: np.ndarray, *, timings: list[float] | None = None) -> np.ndarray:
    """Batched SH square on the device (``sh_square_batch``); float32."""
    fa, shape = _as_f32_rows(a, "a")
    return _launch(runtime, "sh_square_batch", [fa], shape, timings=timings)


def exp_opencl(runtime: CLRuntime, f: np.ndarray, method: str = "ps2", *,
               timings: list[float] | None = None) -> np.ndarray:
    """Batched ``sh_exp`` on the device (``sh_exp_batch``; ``"exact"`` is a quadrature reference and runs
    in numpy); float32."""
    if method == "exact":
        return _exp.sh_exp(f, "exact").astype(np.float32)
    if method not in ExpMethod.labels():
        raise InvalidParameter(f"sh_exp: unknown method {method!r}; expected one of {', '.join(_exp.METHODS)}")
    code = ExpMethod.parse(method, "sh_exp: method")
    ff, shape = _as_f32_rows(f, "f")
    if not np.all(np.isfinite(ff)):
        raise InvalidParameter("sh_exp: f holds non-finite values (in float32); log vectors must be finite")
    out = _launch(runtime, "sh_exp_batch", [ff], shape, np.float32(_exp.THRESHOLDS[method]),
                  np.int32(_exp.MAX_SQUARINGS), np.int32(code), timings=timings)
    if not np.all(np.isfinite(out)):
        raise InvalidParameter("sh_exp: the result overflowed float32; the log vectors are too large")
    return out
