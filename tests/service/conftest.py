"""A served app on a temporary store with the demo DEM ingested (once per module)."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import pytest
from fastapi.testclient import TestClient

from terrashade.service.http import create_app
from terrashade.service.settings import Settings

TOKEN = "test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def make_client(tmp_path, **kw) -> TestClient:
    kw.setdefault("allowed_hosts", ["testserver", "127.0.0.1", "localhost"])  # TestClient's Host is "testserver"
    s = Settings(store=tmp_path / "s.sqlite", write_token=TOKEN, directions=8, radius_m=2000.0, **kw)
    return TestClient(create_app(s))


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with make_client(tmp_path_factory.mktemp("app")) as c:
        yield c


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def running_server(tmp_path, uvicorn_options: dict | None = None, **kw):
    """A real uvicorn on 127.0.0.1 with the demo layer: ``(base URL, app)``; ``uvicorn_options`` go to
    its config (e.g. :meth:`Settings.uvicorn_options`, as ``terrashade serve`` passes them)."""
    import uvicorn

    port = free_port()
    settings = Settings(store=tmp_path / "s.sqlite", write_token=TOKEN, directions=8, radius_m=2000.0, port=port,
                        **kw)
    app = create_app(settings)
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning",
                                        **(uvicorn_options or {})))
    t = threading.Thread(target=srv.run, daemon=True)
    t.start()
    for _ in range(600):
        if srv.started:
            break
        time.sleep(0.1)
    assert srv.started, "uvicorn did not start"
    try:
        yield f"http://127.0.0.1:{port}", app
    finally:
        srv.should_exit = True
        t.join(10)
