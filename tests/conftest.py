"""Shared fixtures: a backend per device (numpy always, OpenCL per device found), shared data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from terrashade.compute.errors import DeviceUnavailable
from terrashade.compute.runtime import backend as backend_mod

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data"


def _opencl_specs() -> list[str]:
    try:
        from terrashade.compute.runtime.opencl import list_devices

        return [key for key, _, _ in list_devices()]
    except DeviceUnavailable:
        return []


OPENCL_DEVICES = _opencl_specs()


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """``backend``: numpy plus one OpenCL backend per device; ``cl_backend``: OpenCL devices only."""
    if "backend" in metafunc.fixturenames:
        metafunc.parametrize("backend", ["numpy", *(f"opencl:{d}" for d in OPENCL_DEVICES)], indirect=True)
    if "cl_backend" in metafunc.fixturenames:
        params = [f"opencl:{d}" for d in OPENCL_DEVICES] or [
            pytest.param("none", marks=pytest.mark.skip(reason="no OpenCL device (install pyopencl[pocl])"))
        ]
        metafunc.parametrize("cl_backend", params, indirect=True)


def _make_backend(spec: str) -> backend_mod.Backend:
    if spec == "numpy":
        return backend_mod.NumpyBackend()
    return backend_mod.OpenCLBackend(spec.split(":", 1)[1])


@pytest.fixture
def backend(request: pytest.FixtureRequest) -> backend_mod.Backend:
    """A backend: ``numpy`` or ``opencl:P:D``."""
    return _make_backend(request.param)


@pytest.fixture
def cl_backend(request: pytest.FixtureRequest) -> backend_mod.OpenCLBackend:
    """An OpenCL backend on each device found."""
    return _make_backend(request.param)  # type: ignore[return-value]


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator, so failures reproduce."""
    return np.random.default_rng(20151001)


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data``, or skip when a user's fresh clone has none."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real DEMs not available: {SHARED_DATA} is absent")
    return SHARED_DATA


def window_budget_mb(mb: float, render: bool = False) -> str:
    """``$TERRASHADE_MEMORY_MB`` that leaves ``mb`` MiB to a shade's windows: the budget is the whole
    process's, less what it holds besides its windows (more for the render products) and GDAL's block cache."""
    from terrashade.service import facts
    from terrashade.service.jobs.windows import gdal_cache_mb

    own = facts.RENDER_BASELINE_MB if render else facts.PROCESS_BASELINE_MB
    return str(own + gdal_cache_mb() + mb)
