"""Request bodies: read whole, within a route's own limit (the app-wide upload limit is the
middleware's, :class:`service.http.middleware.HotPathMiddleware`)."""

from __future__ import annotations

from fastapi import Request

from terrashade.service.errors import TooLarge


async def read_body(request: Request, limit: int | None = None) -> bytes:
    """The request body; past ``limit`` bytes (when a route has a tighter one) 413 before reading it all."""
    if limit is not None:
        cl = request.headers.get("content-length")
        if cl is not None and cl.isdigit() and int(cl) > limit:
            raise TooLarge(f"the body of {int(cl)} bytes exceeds the {limit} byte limit")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if limit is not None and size > limit:
            raise TooLarge(f"the body exceeds the {limit} byte limit")
        chunks.append(chunk)
    return b"".join(chunks)
