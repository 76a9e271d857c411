"""OpenCL runtime: device choice, program builds (once per context) and their errors.

Device choice, first match wins:

1. the ``device`` argument, or the environment variable ``TERRASHADE_OPENCL_DEVICE``:
   ``"P:D"`` (platform and device indices, as ``terrashade devices`` lists them) or a
   case-insensitive substring of ``"platform name / device name"``;
2. otherwise the first GPU of any platform, else the first device of any kind (PoCL's CPU
   device in development and CI).

Kernels are real ``.cl`` files under ``compute/kernels/``; that folder is passed as ``-I`` so
they share ``sh_common.h``. pyopencl caches the binaries on disk (keyed by source, options,
includes and device); this module memoises the built programs per context.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from terrashade.compute.errors import DeviceUnavailable, KernelBuildError

if TYPE_CHECKING:
    import pyopencl as cl

DEVICE_ENV = "TERRASHADE_OPENCL_DEVICE"
INSTALL_HINT = (
    'install a CPU OpenCL driver with `pip install "pyopencl[pocl]"`, install your GPU vendor\'s '
    f"OpenCL ICD, or pick a device with {DEVICE_ENV}=P:D (see `terrashade devices`)"
)
BUILD_OPTIONS = ("-cl-mad-enable", "-cl-no-signed-zeros", "-cl-unsafe-math-optimizations")
"""Every program builds with these; precision is tested against the float64 references.

Not ``-cl-fast-relaxed-math``: it implies finite-math-only, which lets a compiler drop the
``isnan`` tests that carry nodata through the kernels."""


def kernel_dir() -> Path:
    """Folder holding the ``.cl`` sources and shared headers."""
    return Path(str(resources.files("terrashade.compute") / "kernels"))


def _cl() -> Any:
    try:
        import pyopencl as cl
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise DeviceUnavailable(f"pyopencl is not installed ({exc}); {INSTALL_HINT}") from exc
    return cl


def list_devices() -> list[tuple[str, str, cl.Device]]:
    """``[(key "P:D", "platform / device", device), ...]`` for every OpenCL device found."""
    cl = _cl()
    try:
        platforms = cl.get_platforms()
    except cl.Error as exc:
        raise DeviceUnavailable(f"no OpenCL platform found ({exc}); {INSTALL_HINT}") from exc
    out = []
    for p_i, plat in enumerate(platforms):
        try:
            devices = plat.get_devices()
        except cl.Error:
            continue
        for d_i, dev in enumerate(devices):
            out.append((f"{p_i}:{d_i}", f"{plat.name.strip()} / {dev.name.strip()}", dev))
    return out


def choose_device(spec: str | None = None) -> cl.Device:
    """Return the ``pyopencl.Device`` named by ``spec`` (or the environment), else the default."""
    spec = spec if spec is not None else os.environ.get(DEVICE_ENV) or None
    devices = list_devices()
    if not devices:
        raise DeviceUnavailable(f"no OpenCL device found; {INSTALL_HINT}")
    if spec:
        for key, label, dev in devices:
            if spec == key or spec.lower() in label.lower():
                return dev
        names = "; ".join(f"{k} = {lbl}" for k, lbl, _ in devices)
        raise DeviceUnavailable(f"OpenCL device {spec!r} not found (have: {names})")
    cl = _cl()
    gpus = [d for _, _, d in devices if d.type & cl.device_type.GPU]
    return gpus[0] if gpus else devices[0][2]


@dataclass
class CLRuntime:
    """A context and an in-order queue on one device, plus the programs built for it."""

    device: cl.Device
    context: cl.Context = field(init=False)
    queue: cl.CommandQueue = field(init=False)
    _programs: dict[tuple[str, tuple[str, ...]], cl.Program] = field(default_factory=dict, init=False, repr=False)
    _kernels: dict[tuple[str, tuple[str, ...], str], cl.Kernel] = field(default_factory=dict, init=False,
                                                                       repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def __post_init__(self) -> None:
        cl = _cl()
        self.context = cl.Context([self.device])
        self.queue = cl.CommandQueue(self.context, properties=cl.command_queue_properties.PROFILING_ENABLE)

    @property
    def is_cpu(self) -> bool:
        """Whether the device is a CPU (PoCL and the like), where one work-item per group is fastest
        for the serial per-line loops (measured: 0.31 s against 0.70 s for the driver's choice)."""
        return bool(self.device.type & _cl().device_type.CPU)

    def serial_local_size(self) -> tuple[int] | None:
        """Local size for kernels whose work-items run long data-dependent loops."""
        return (1,) if self.is_cpu else None

    @property
    def label(self) -> str:
        """Human-readable ``platform / device (driver)``."""
        d = self.device
        return f"{d.platform.name.strip()} / {d.name.strip()} (driver {d.driver_version.strip()})"

    def program(self, name: str, defines: dict[str, object] | None = None) -> cl.Program:
        """Build (once per context and defines) ``kernels/<name>.cl``."""
        opts = tuple(BUILD_OPTIONS) + tuple(f"-D{k}={v}" for k, v in sorted((defines or {}).items()))
        key = (name, opts)
        with self._lock:
            prg = self._programs.get(key)
            if prg is None:
                prg = self._build(name, list(opts))
                self._programs[key] = prg
        return prg

    def kernel(self, program: str, name: str, defines: dict[str, object] | None = None) -> cl.Kernel:
        """The kernel ``name`` of :meth:`program`, fetched once per runtime (pyopencl warns on refetch)."""
        prg = self.program(program, defines)
        key = (program, tuple(f"{k}={v}" for k, v in sorted((defines or {}).items())), name)
        with self._lock:
            k = self._kernels.get(key)
            if k is None:
                k = self._kernels[key] = getattr(prg, name)
        return k

    def probe(self) -> None:
        """Build and run a one-line kernel: raises :class:`KernelBuildError` (or the device's error) when
        the device cannot compile or run, at a small part of a real program's build time."""
        cl = _cl()
        import numpy as np

        src = "__kernel void probe(__global float *a) { a[get_global_id(0)] = 1.0f; }"
        try:
            prg = cl.Program(self.context, src).build(options=list(BUILD_OPTIONS))
        except cl.RuntimeError as exc:
            raise KernelBuildError("probe", list(BUILD_OPTIONS), str(exc), self.device.name.strip()) from exc
        buf = cl.Buffer(self.context, cl.mem_flags.WRITE_ONLY, 4)
        prg.probe(self.queue, (1,), None, buf)
        out = np.zeros(1, np.float32)
        cl.enqueue_copy(self.queue, out, buf)
        if out[0] != 1.0:
            raise KernelBuildError("probe", list(BUILD_OPTIONS), "the probe kernel returned a wrong value",
                                   self.device.name.strip())

    def _build(self, name: str, opts: list[str]) -> cl.Program:
        cl = _cl()
        path = kernel_dir() / f"{name}.cl"
        if not path.is_file():
            raise KernelBuildError(name, opts, f"no kernel source {path}")
        options = [*opts, "-I", str(kernel_dir())]
        try:
            return cl.Program(self.context, path.read_text()).build(options=options)
        except cl.RuntimeError as exc:
            raise KernelBuildError(f"{name}.cl", options, str(exc), self.device.name.strip()) from exc


_runtimes: dict[str, CLRuntime] = {}
_runtimes_lock = threading.Lock()


def get_runtime(device: str | None = None) -> CLRuntime:
    """The shared :class:`CLRuntime` for a device spec (see module docstring), created once."""
    dev = choose_device(device)
    key = f"{dev.platform.name}/{dev.name}/{dev.int_ptr}"
    with _runtimes_lock:
        rt = _runtimes.get(key)
        if rt is None:
            rt = _runtimes[key] = CLRuntime(dev)
    return rt
