"""Failures as HTTP answers: the one table (:data:`service.errors.OUTCOMES`) installed on the app.

Every domain error is JSON ``{"detail": message}`` with its table status (``Retry-After`` when a
retry may succeed; a cacheable ``Cache-Control`` for tiles outside the data). Anything else is a
bug: the outer middleware (:class:`service.http.middleware.HotPathMiddleware`) answers it with a
500 and logs its traceback.
"""

from __future__ import annotations

import logging
import math

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from terrashade.service.errors import OUTCOMES, Abandoned, OutsideData, QueueFull, in_words_of, outcome
from terrashade.service.http.state import Service
from terrashade.tiles.errors import StoreBusy

log = logging.getLogger("terrashade")


def detail(exc: BaseException) -> str:
    """The message of a domain error as users see it."""
    if isinstance(exc, QueueFull):
        return "too many tiles in the queue; retry"
    if isinstance(exc, Abandoned):
        return f"not computed: {exc}; retry"
    if isinstance(exc, StoreBusy):  # (its message names the store: a path or a database's address)
        return "the tile store is busy or unreachable; retry"
    return in_words_of(str(exc), "http")


def finite_json(v: object) -> object:
    """A JSON-ready value whose non-finite floats are written as text ("nan", "inf"): JSON has no such
    numbers, and a validation error echoes the input it refuses."""
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, dict):
        return {k: finite_json(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [finite_json(x) for x in v]
    return v


def install(app: FastAPI, svc: Service) -> None:
    """The exception handlers of every class in the table, and of request validation (422)."""

    async def invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": finite_json(jsonable_encoder(exc.errors()))}, status_code=422)

    app.add_exception_handler(RequestValidationError, invalid)  # type: ignore[arg-type]

    async def known(request: Request, exc: Exception) -> JSONResponse:
        o = outcome(exc)
        assert o is not None, exc
        headers = dict(getattr(exc, "headers", None) or {})
        if o.retry:
            headers.setdefault("Retry-After", str(svc.settings.retry_after_s))
        if isinstance(exc, OutsideData):
            headers["Cache-Control"] = svc.missing_cache_control
        if o.status >= 500 and not o.retry:  # (refusals under load are not worth a log line each)
            log.warning("%s %s: %d %s", request.method, request.url.path, o.status, detail(exc))
        return JSONResponse({"detail": detail(exc)}, status_code=o.status, headers=headers or None)
    for cls, _ in OUTCOMES:
        app.add_exception_handler(cls, known)
