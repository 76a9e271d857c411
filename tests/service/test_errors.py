"""The one error table, walked through both edges: every class gets its HTTP status (and
Retry-After when retryable) and its exit code; anything else is a 500 / exit 1, never "bad input"."""

from __future__ import annotations

import pytest

from terrashade.compute.errors import KernelBuildError
from terrashade.service import cli
from terrashade.service.cli import shade
from terrashade.service.errors import EXIT_FAILURE, OUTCOMES, UNEXPECTED, Outcome, outcome
from terrashade.tiles.errors import DiskFull
from tests.service.conftest import make_client


def _instance(cls: type[BaseException]) -> BaseException:
    if cls is KernelBuildError:
        return KernelBuildError("sh.cl", ["-Werror"], "boom", "a device")
    if issubclass(cls, DiskFull):
        return cls("/tmp/out.pmtiles", "boom")
    return cls("boom")


CASES = [(cls, o) for cls, o in OUTCOMES] + [(RuntimeError, UNEXPECTED), (ValueError, UNEXPECTED),
                                              (ZeroDivisionError, UNEXPECTED)]


@pytest.fixture(scope="module")
def raising(tmp_path_factory):
    """An app with a route that raises what it is told to."""
    from fastapi.testclient import TestClient

    app = make_client(tmp_path_factory.mktemp("errors"), demo=False).app
    with TestClient(app, raise_server_exceptions=False) as c:
        by_name = {cls.__name__: cls for cls, _ in CASES}

        @c.app.get("/raise/{name}")
        def _raise(name: str) -> None:
            raise _instance(by_name[name])
        yield c


@pytest.mark.parametrize(("cls", "expected"), CASES, ids=[c.__name__ for c, _ in CASES])
def test_the_table_over_http(raising, cls: type[BaseException], expected: Outcome) -> None:
    r = raising.get(f"/raise/{cls.__name__}")
    assert r.status_code == expected.status
    assert r.headers["content-type"] == "application/json"
    assert ("retry-after" in r.headers) == expected.retry
    assert r.headers["cache-control"] == "no-store"
    if expected is UNEXPECTED:
        assert r.json()["detail"] == f"internal error ({cls.__name__})"  # never the message of a bug


@pytest.mark.parametrize(("cls", "expected"), CASES, ids=[c.__name__ for c, _ in CASES])
def test_the_table_on_the_command_line(monkeypatch, capsys, cls: type[BaseException], expected: Outcome) -> None:
    def boom(args: object, settings: object) -> int:
        raise _instance(cls)

    monkeypatch.setitem(shade.COMMANDS, "devices", boom)
    assert cli.main(["devices"]) == expected.exit
    err = capsys.readouterr().err
    assert err.startswith("terrashade: error: ") and "Traceback" not in err
    if expected is UNEXPECTED:
        assert "internal error" in err and expected.exit == EXIT_FAILURE


def test_subclasses_come_before_their_bases() -> None:
    classes = [cls for cls, _ in OUTCOMES]
    for i, a in enumerate(classes):
        for b in classes[i + 1:]:
            assert not issubclass(b, a), f"{b.__name__} is shadowed by {a.__name__}"
    assert outcome(ValueError("numpy broadcast")) is None  # a bare ValueError is a bug, not bad input
