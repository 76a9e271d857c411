"""A served app on a temporary store with the demo DEM ingested (once per module)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings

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
