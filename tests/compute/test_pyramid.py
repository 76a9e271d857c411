"""Height pyramid: kernel against the reference, NaN handling, level layout."""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from terrashade.compute.horizon import pyramid


def test_reference_levels() -> None:
    h = np.arange(20, dtype=float).reshape(4, 5)
    mx = pyramid.build_reference(h, "max")
    assert [lv.shape for lv in mx] == [(4, 5), (2, 3), (1, 2), (1, 1)]
    assert mx[1][0, 0] == 6 and mx[1][1, 2] == 19 and mx[-1][0, 0] == 19
    mean = pyramid.build_reference(h, "mean")
    assert mean[1][0, 0] == pytest.approx(3.0) and mean[1][0, 2] == pytest.approx(6.5)  # odd edge: 2 children
    blend = pyramid.build_reference(h, "blend", weight=0.25)
    assert blend[1][0, 0] == pytest.approx(0.25 * 6 + 0.75 * 3.0)


def test_nan_aware() -> None:
    h = np.ones((4, 4))
    h[:2, :2] = np.nan
    h[0, 2] = np.nan
    lv = pyramid.build_reference(h, "mean")[1]
    assert np.isnan(lv[0, 0]) and lv[0, 1] == 1.0


@pytest.mark.parametrize("kind", pyramid.KINDS)
def test_kernel_matches_reference(cl_backend, kind: str, rng: np.random.Generator) -> None:
    h = rng.normal(size=(37, 50)).astype(np.float32)
    h[3:7, 3:9] = np.nan
    ref = pyramid.build_reference(h, kind, 0.7)
    rt = cl_backend.runtime
    d = cl.Buffer(rt.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=h)
    buf, lay = pyramid.build_opencl(rt, d, h.shape, len(ref), kind, 0.7)
    flat = np.empty(lay[-1][0] + lay[-1][1] * lay[-1][2], np.float32)
    cl.enqueue_copy(rt.queue, flat, buf)
    for (off, r, c), lv in zip(lay, ref, strict=True):
        got = flat[off : off + r * c].reshape(r, c)
        assert np.array_equal(np.isnan(got), np.isnan(lv))
        assert np.nanmax(np.abs(got - lv)) < 1e-6


def test_bad_kind() -> None:
    with pytest.raises(ValueError, match="pyramid kind"):
        pyramid.build_reference(np.zeros((2, 2)), "median")
