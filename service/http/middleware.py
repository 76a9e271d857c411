"""The outer ASGI middleware of the HTTP service: request metrics, the one upload limit, and warm
tiles answered from memory before routing."""

from __future__ import annotations

import asyncio
import json
import logging
import time
from typing import Any

from fastapi.middleware.cors import CORSMiddleware

from terrashade.service.http.caching import etag_matches, scope_bearer, scope_token, strip_token
from terrashade.service.http.state import Service

log = logging.getLogger("terrashade")


class _TooLarge(Exception):
    """A request body past the upload limit."""


async def send_json(send: Any, status: int, detail: str, extra: list | None = None) -> None:
    """A JSON error answered from raw ASGI (``no-store``)."""
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *(extra or []),
               (b"cache-control", b"no-store")]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def token_routes(app: Any) -> list[tuple[set[str], Any, str | None]]:
    """``(methods, path regex, "write" | "read" | None)`` of every route of an app, nested routers walked:
    the token each needs, read off its dependencies (``Write``, ``Read``)."""
    from terrashade.service.http.state import require_read, require_write

    out: list[tuple[set[str], Any, str | None]] = []

    def walk(routes: Any) -> None:
        for r in routes:
            inner = getattr(r, "original_router", None)
            if inner is not None:
                walk(inner.routes)
                continue
            dep = getattr(r, "dependant", None)
            if dep is None or not hasattr(r, "path_regex"):
                continue
            calls: set = set()
            stack = list(dep.dependencies)
            while stack:
                d = stack.pop()
                calls.add(d.call)
                stack.extend(d.dependencies)
            needs = "write" if require_write in calls else "read" if require_read in calls else None
            out.append((set(r.methods or ()), r.path_regex, needs))

    walk(getattr(getattr(app, "router", None), "routes", ()))
    return out


class HotPathMiddleware:
    """Pure ASGI: request metrics for every route, the upload limit for every body (413 before the
    body is read when its length is declared, as soon as it passes the limit when streamed), and
    warm tiles answered from :class:`HotTiles` before routing (one clock read, nothing else)."""

    def __init__(self, app: Any, service: Service, cors: CORSMiddleware | None = None) -> None:
        self.app = app
        self.svc = service
        self.cors = cors
        self._token_routes: list[tuple[set[str], Any, str | None]] | None = None
        simple = {} if cors is None else cors.simple_headers
        self._simple = [(k.lower().encode(), v.encode()) for k, v in simple.items()]

    def cors_headers(self, scope: dict) -> list[tuple[bytes, bytes]]:
        """The CORS headers the CORS middleware (inside) would add, for answers made here: the same
        configuration, without its per-request wrapping (the hot path answers in microseconds)."""
        cors = self.cors
        if cors is None:
            return []
        origin = next((v for k, v in scope["headers"] if k == b"origin"), None)
        if origin is None:
            return [(b"vary", b"Origin")]
        out = list(self._simple)
        if not cors.allow_all_origins and cors.is_allowed_origin(origin.decode("latin-1")):
            out += [(b"access-control-allow-origin", origin)]
        return [*out, (b"vary", b"Origin")]

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        """The ASGI entry point."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        if scope["method"] in ("GET", "HEAD") and "/tiles/" in scope["path"] and self.svc.store is not None:
            if await self._hot(scope, send, t0) or await self._refused(scope, send, t0):
                return
        if await self._declared_too_large(scope, send, t0):
            return
        if scope["method"] in ("POST", "PUT", "PATCH", "DELETE") and await self._unauthorized(scope, send, t0):
            return
        await self._routed(scope, receive, send, t0)

    def _needs(self, scope: dict) -> str | None:
        """The token the route a request goes to needs: "write", "read" or None (none, or no route)."""
        if self._token_routes is None:
            self._token_routes = token_routes(scope.get("app"))
        path, method = scope["path"], scope["method"]
        for methods, regex, needs in self._token_routes:
            if method in methods and regex.match(path):
                return needs
        return None

    async def _unauthorized(self, scope: dict, send: Any, t0: float) -> bool:
        """401/403 before a body is read: a write without the write token, a read-token route without a
        token that may read (six 60 MB bodies took 12 s to refuse when the route's check came after them)."""
        import hmac

        svc = self.svc
        needs = self._needs(scope)
        if needs is None:
            return False  # no token needed, or the router answers (404/405)
        need = needs == "write"
        query = scope["query_string"].decode("latin-1")
        token = scope_bearer(scope) if need else scope_token(scope, query)  # writes: the header only
        if need:
            if token is None:
                status, detail = 401, "this write needs 'Authorization: Bearer <token>'"
            elif not hmac.compare_digest(token.encode(), svc.write_token.encode()):
                status, detail = 403, "wrong token"
            else:
                return False
        elif svc.may_read(token):
            return False
        else:
            status, detail = (401, "reads need 'Authorization: Bearer <token>' or ?access_token=<token>") \
                if token is None else (403, "wrong token")
        extra = [(b"www-authenticate", b"Bearer")] if status == 401 else []
        await send_json(send, status, detail, extra=[*extra, *self.cors_headers(scope)])
        svc.metrics.latency.labels(scope["method"], "unauthorized", str(status)).observe(time.perf_counter() - t0)
        return True

    async def _hot(self, scope: dict, send: Any, t0: float) -> bool:
        """Answer a warm tile from memory (200 or 304): one clock read, nothing else."""
        svc = self.svc
        assert svc.store is not None
        query = scope["query_string"].decode("latin-1")
        try:
            store = svc.store  # a database's clock is a network round trip: off the event loop
            clock = await asyncio.to_thread(lambda: store.clock) if svc.store_is_remote else store.clock
            hot = svc.hot.get((scope["path"], strip_token(query)), clock)
        except Exception:  # noqa: BLE001 - a store that does not answer: the route answers (503)
            return False
        if hot is None or (svc.settings.read_token is not None and not svc.may_read(scope_token(scope, query))):
            return False  # not warm, or the route answers 401/403
        etag, media, data = hot
        inm = next((v.decode("latin-1") for k, v in scope["headers"] if k == b"if-none-match"), None)
        headers = [(b"etag", etag.encode()), (b"cache-control", svc.cache_control.encode()),
                   (b"vary", b"Accept-Encoding"), *self.cors_headers(scope)]
        m = svc.metrics
        if etag_matches(inm, etag):
            m.hot_304.inc()
            await send({"type": "http.response.start", "status": 304, "headers": headers})
            await send({"type": "http.response.body", "body": b""})
            m.hot_304_s.observe(time.perf_counter() - t0)
            return True
        m.hot_hit.inc()
        headers += [(b"content-type", media.encode()), (b"content-length", str(len(data)).encode())]
        await send({"type": "http.response.start", "status": 200, "headers": headers})
        await send({"type": "http.response.body", "body": b"" if scope["method"] == "HEAD" else data})
        m.hot_200_s.observe(time.perf_counter() - t0)
        return True

    async def _refused(self, scope: dict, send: Any, t0: float) -> bool:
        """A full queue refuses a tile that is not in memory before any routing or look-up."""
        svc = self.svc
        pool = svc.pool
        if pool is None or not pool.full or scope["method"] != "GET":
            return False
        retry = str(svc.settings.retry_after_s).encode()
        await send_json(send, 503, "too many tiles in the queue; retry",
                        extra=[(b"retry-after", retry), *self.cors_headers(scope)])
        svc.metrics.latency.labels("GET", "refused (queue full)", "503").observe(time.perf_counter() - t0)
        return True

    async def _declared_too_large(self, scope: dict, send: Any, t0: float) -> bool:
        """413 before the body is read when its declared length passes the limit."""
        limit = self.svc.settings.max_upload_bytes
        if scope["method"] not in ("POST", "PUT", "PATCH"):
            return False
        cl = next((v for k, v in scope["headers"] if k == b"content-length"), None)
        if cl is None or not cl.isdigit() or int(cl) <= limit:
            return False
        await send_json(send, 413, f"the body of {int(cl)} bytes exceeds the {limit} byte limit",
                        extra=self.cors_headers(scope))
        self.svc.metrics.latency.labels(scope["method"], "too large", "413").observe(time.perf_counter() - t0)
        return True

    async def _routed(self, scope: dict, receive: Any, send: Any, t0: float) -> None:
        """The app behind, with the body limit on a streamed body, ``no-store`` on errors and metrics."""
        svc = self.svc
        limit = svc.settings.max_upload_bytes
        status = {"code": 500}
        seen = {"bytes": 0}

        async def receive_limited() -> dict:
            message = await receive()
            if message["type"] == "http.request":
                seen["bytes"] += len(message.get("body", b""))
                if seen["bytes"] > limit:
                    raise _TooLarge
            return message

        async def send_wrapper(message: dict) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                if message["status"] >= 400 and not any(k == b"cache-control" for k, _ in message["headers"]):
                    message["headers"] = [*message["headers"], (b"cache-control", b"no-store")]
            await send(message)

        try:
            await self.app(scope, receive_limited, send_wrapper)
        except _TooLarge:
            if status["code"] == 500:  # nothing sent yet
                status["code"] = 413
                await send_json(send, 413, f"the body exceeds the {limit} byte limit", extra=self.cors_headers(scope))
        except Exception as exc:  # noqa: BLE001 - a bug: answered here, inside CORS (Starlette's 500 is outside it)
            log.exception("unexpected error on %s %s", scope["method"], scope["path"])
            if status["code"] == 500:
                await send_json(send, 500, f"internal error ({type(exc).__name__})", extra=self.cors_headers(scope))
        finally:
            route = scope.get("route")
            svc.metrics.latency.labels(scope["method"], getattr(route, "path", "unmatched"),
                                       str(status["code"])).observe(time.perf_counter() - t0)
