"""Schemathesis against the service's OpenAPI spec: generated requests for every operation, and
none may produce a server error (5xx other than the documented 503 of a full queue)."""

from __future__ import annotations

import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings

from terrashade.service.http import create_app
from terrashade.service.settings import Settings
from tests.service.conftest import AUTH, TOKEN

EXAMPLES = 8


def test_no_server_errors(tmp_path) -> None:
    app = create_app(Settings(store=tmp_path / "s.sqlite", write_token=TOKEN, directions=4, radius_m=500.0,
                              max_upload_mb=1.0))
    with TestClient(app):  # the lifespan: store, backend, demo layer
        schema = schemathesis.openapi.from_asgi("/openapi.json", app)
        ops = [r.ok() for r in schema.get_all_operations()]
        assert len(ops) >= 20
        failures: list[str] = []
        for op in ops:
            @settings(max_examples=EXAMPLES, deadline=None, database=None, suppress_health_check=list(HealthCheck))
            @given(case=op.as_strategy())
            def run(case) -> None:
                case.headers = {**(case.headers or {}), **AUTH}
                r = case.call()
                if r.status_code >= 500 and r.status_code != 503:
                    failures.append(f"{case.method} {case.formatted_path} {case.query}: {r.status_code} {r.text[:200]}")

            run()
        assert not failures, "\n".join(failures[:10])
