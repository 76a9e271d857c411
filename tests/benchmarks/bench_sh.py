"""Benchmark: sh_exp and square throughput for 1 M vectors, OpenCL against the numpy reference.

Run: ``make bench`` or ``python tests/benchmarks/bench_sh.py [--n 1000000] [--repeat 3]``.
Prints one table: each operation on each backend in seconds and M vectors/s (best of
``--repeat``), the OpenCL kernel time alone, and the ratio to numpy. Target (issue 2, 2-core
CI machine): OpenCL ``sh_exp`` ≥ 5 M vectors/s and ≥ 10× the numpy reference.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from terrashade.compute.errors import DeviceUnavailable
from terrashade.compute.runtime import backend as backend_mod


def terrain_like(n: int, rng: np.random.Generator) -> np.ndarray:
    """Log vectors with the norm of terrain at ε = 0.3 (‖f̂‖ ≈ 1.9: k = 2, three squarings)."""
    f = rng.normal(size=(n, 16)).astype(np.float32)
    f[:, 1:] *= 1.9 / np.linalg.norm(f[:, 1:], axis=1, keepdims=True)
    f[:, 0] = -1.5
    return f


def best_of(fn, repeat: int) -> float:
    """Best wall time of ``repeat`` calls, seconds."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    """Run and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    f = terrain_like(args.n, np.random.default_rng(0))
    npb = backend_mod.NumpyBackend()
    try:
        clb = backend_mod.OpenCLBackend()
    except DeviceUnavailable as exc:
        clb = None
        print(f"OpenCL unavailable: {exc}")
    print(f"{args.n} vectors, best of {args.repeat}; OpenCL device: {clb.device if clb else '-'}")
    print(f"{'operation':<10} {'numpy s':>9} {'numpy Mv/s':>11} {'opencl s':>9} {'opencl Mv/s':>12} "
          f"{'kernel s':>9} {'kernel Mv/s':>12} {'ratio':>7}")
    for op in ("sh_exp", "square"):
        t_np = best_of(lambda op=op: getattr(npb, op)(f), 1 if args.n > 200_000 else args.repeat)
        if clb is not None:
            getattr(clb, op)(f[:1024])  # build and warm
            kern = []

            def run(op: str = op, kern: list[float] = kern) -> None:
                getattr(clb, op)(f)
                kern.append(clb.last_kernel_s)

            t_cl = best_of(run, args.repeat)
            k = min(kern)
            print(f"{op:<10} {t_np:9.3f} {args.n / t_np / 1e6:11.2f} {t_cl:9.3f} {args.n / t_cl / 1e6:12.2f} "
                  f"{k:9.3f} {args.n / k / 1e6:12.2f} {t_np / t_cl:6.1f}x")
        else:
            print(f"{op:<10} {t_np:9.3f} {args.n / t_np / 1e6:11.2f}")


if __name__ == "__main__":
    main()
