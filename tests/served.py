"""``terrashade serve`` in a process of its own, for the tests, benchmarks and the gallery that need a
real server process (its RSS, its address-space limit, several on one store)."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A free loopback port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def server_process(store: Path, env: dict[str, str] | None = None, args: tuple[str, ...] = (),
                   preexec_fn: Callable[[], None] | None = None,
                   ready_s: float = 120.0) -> Iterator[tuple[subprocess.Popen, str]]:
    """``(process, base URL)`` of ``terrashade serve --store STORE ARGS`` on a free loopback port, once
    ``/readyz`` answers 200 (``env`` over this process's; the tree on ``PYTHONPATH``); stopped on exit.
    A server that exits or is not ready within ``ready_s`` raises with the end of its stderr."""
    import httpx

    port = free_port()
    base = f"http://127.0.0.1:{port}"
    log = tempfile.TemporaryFile()  # (a pipe nobody reads would stall a long-running server once full)
    proc = subprocess.Popen([sys.executable, "-m", "terrashade.service.cli", "serve", "--host", "127.0.0.1", "--port",
                             str(port),
                             "--store", str(store), *args], cwd=ROOT,
                            env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})},
                            stdout=subprocess.DEVNULL, stderr=log,
                            preexec_fn=preexec_fn)  # noqa: PLW1509 - a resource limit, no locks taken
    try:
        deadline = time.monotonic() + ready_s
        while True:
            try:
                if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                log.seek(0)
                err = log.read().decode(errors="replace")[-2000:]
                raise RuntimeError(f"terrashade serve did not become ready (exit {proc.poll()}): {err}")
            time.sleep(0.1)
        yield proc, base
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()
