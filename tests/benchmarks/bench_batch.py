"""Benchmark (issue 8): the tile pyramid of ``sierra_30m.tif`` over zooms 10-13, one process against
the local Dask cluster, side by side, with peak memory.

Run: ``python tests/benchmarks/bench_batch.py [--zoom 10-13] [--product shaded] [--workers N]``. Each
engine runs ``terrashade tiles --demo`` in a child process; the peak resident memory is the sum over
the child and all its descendants (Dask nanny and worker processes), sampled every 0.1 s.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[2]


def measure(argv: list[str]) -> tuple[float, float, str]:
    """``(seconds, peak RSS of the process tree in MB, last output line)`` of a CLI run."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "terrashade.service.cli", *argv], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    peak = 0
    p = psutil.Process(proc.pid)
    while proc.poll() is None:
        try:
            rss = p.memory_info().rss + sum(c.memory_info().rss for c in p.children(recursive=True))
            peak = max(peak, rss)
        except psutil.Error:
            pass
        time.sleep(0.1)
    out, err = proc.communicate()
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"terrashade {' '.join(argv)} failed:\n{err[-2000:]}")
    return dt, peak / 2**20, out.strip().splitlines()[-1]


def main() -> None:
    """Run both engines and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zoom", default="10-13")
    ap.add_argument("--product", default="shaded")
    ap.add_argument("--workers", type=int, default=None, help="local cluster workers (default: cores)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        base = ["tiles", "--demo", "--zoom", args.zoom, "--product", args.product, "-q"]
        if args.product == "shaded":
            base += ["--datetime", "2026-12-13T10:00-08:00"]
        outs = {}
        for name, extra in (("one process (sync)", ["--scheduler", "sync"]),
                            ("Dask LocalCluster", ["--scheduler", "local"]
                             + (["--workers", str(args.workers)] if args.workers else []))):
            out = Path(d) / f"{name.split()[0]}.pmtiles"
            dt, mb, line = measure([*base, "-o", str(out), *extra])
            n = int(line.split("(")[1].split()[0])
            rows.append((name, dt, n / dt, mb))
            outs[name] = out.read_bytes()
        same = len(set(outs.values())) == 1
    print(f"sierra_30m.tif pyramid, zooms {args.zoom}, {args.product}, {n} tiles, {os.cpu_count()} cores")
    print(f"{'engine':<22} {'wall s':>8} {'tiles/s':>9} {'peak RSS MB':>12}")
    for name, dt, tps, mb in rows:
        print(f"{name:<22} {dt:8.1f} {tps:9.2f} {mb:12.0f}")
    print(f"ratio (cluster / one process) tiles/s: {rows[1][2] / rows[0][2]:.2f}; outputs byte-identical: {same}")


if __name__ == "__main__":
    main()
