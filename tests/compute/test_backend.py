"""Backend selection, device choice and error reporting."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from terrashade.compute.errors import DeviceUnavailable, KernelBuildError
from terrashade.compute.runtime import backend, opencl as cl_runtime
from tests.conftest import OPENCL_DEVICES


def test_numpy_backend_always_available() -> None:
    b = backend.select("numpy")
    assert b.name == "numpy"
    assert np.allclose(b.sh_exp(np.zeros((1, 16))), [[np.sqrt(4 * np.pi)] + [0] * 15])


def test_unknown_backend_name() -> None:
    with pytest.raises(ValueError, match="expected one of auto, opencl, numpy"):
        backend.select("cuda")


def test_env_picks_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(backend.BACKEND_ENV, "numpy")
    assert backend.select().name == "numpy"


@pytest.fixture
def no_device(monkeypatch: pytest.MonkeyPatch) -> None:
    """Pretend that no OpenCL platform exists."""
    monkeypatch.setattr(cl_runtime, "list_devices", lambda: [])


def test_no_device_message_says_how_to_fix(no_device: None) -> None:
    with pytest.raises(DeviceUnavailable) as err:
        cl_runtime.choose_device()
    msg = str(err.value)
    assert "no OpenCL device found" in msg and 'pip install "pyopencl[pocl]"' in msg
    assert cl_runtime.DEVICE_ENV in msg and "\n" not in msg


def test_auto_falls_back_when_allowed(no_device: None, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        assert backend.select("auto").name == "numpy"
    assert "OpenCL unavailable" in caplog.text


def test_auto_refuses_fallback_when_forbidden(no_device: None, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(DeviceUnavailable):
        backend.select("auto", allow_fallback=False)
    monkeypatch.setenv(backend.FALLBACK_ENV, "0")
    with pytest.raises(DeviceUnavailable):
        backend.select("auto")


def test_opencl_never_falls_back(no_device: None) -> None:
    with pytest.raises(DeviceUnavailable):
        backend.select("opencl")


@pytest.mark.skipif(not OPENCL_DEVICES, reason="no OpenCL device (install pyopencl[pocl])")
def test_device_spec_by_key_and_name(monkeypatch: pytest.MonkeyPatch) -> None:
    key, label, dev = cl_runtime.list_devices()[0]
    assert cl_runtime.choose_device(key) == dev
    assert cl_runtime.choose_device(label.split(" / ")[1][:6].lower()) == dev  # the first match is the first device
    monkeypatch.setenv(cl_runtime.DEVICE_ENV, key)
    assert cl_runtime.choose_device() == dev
    with pytest.raises(DeviceUnavailable, match="not found"):
        cl_runtime.choose_device("no-such-device-anywhere")


@pytest.mark.skipif(not OPENCL_DEVICES, reason="no OpenCL device (install pyopencl[pocl])")
def test_build_error_names_program_and_options(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "broken.cl").write_text("__kernel void k(__global float *x) { x[0] = undefined_name; }\n")
    monkeypatch.setattr(cl_runtime, "kernel_dir", lambda: tmp_path)
    rt = cl_runtime.CLRuntime(cl_runtime.choose_device())
    with pytest.raises(KernelBuildError) as err:
        rt.program("broken", {"FOO": 1})
    msg = str(err.value)
    assert "broken.cl" in msg and "-DFOO=1" in msg and "undefined_name" in msg
    with pytest.raises(KernelBuildError, match="no kernel source"):
        rt.program("missing")


@pytest.mark.skipif(not OPENCL_DEVICES, reason="no OpenCL device (install pyopencl[pocl])")
def test_programs_built_once_per_context() -> None:
    rt = cl_runtime.get_runtime()
    assert rt is cl_runtime.get_runtime()
    assert rt.program("sh") is rt.program("sh")
    assert rt.kernel("sh", "sh_exp_batch") is rt.kernel("sh", "sh_exp_batch")
