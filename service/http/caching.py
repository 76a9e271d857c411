"""What the HTTP edge caches and how it matches: warm tiles in memory, ETags, token-free keys."""

from __future__ import annotations

import threading
from collections import OrderedDict
from urllib.parse import parse_qs


class HotTiles:
    """The most recently served tiles in memory, valid while the store's clock stands still: a warm
    request then costs one clock read instead of the version queries, the key hash and a blob read.

    Keyed by the request (path and query without the token) but holding each body once per ETag, so
    queries that differ only in what does not change the tile (a junk parameter, the order of the
    parameters) share one body; bounded in keys (``size``) and in the bytes of the bodies
    (``max_bytes``): the oldest keys go first, and a body goes with its last key.
    """

    def __init__(self, size: int = 2048, max_bytes: int = 64 << 20) -> None:
        self.size, self.max_bytes = size, max_bytes
        self._keys: OrderedDict = OrderedDict()  # key -> (clock, etag)
        self._bodies: dict[str, list] = {}  # etag -> [media, data, keys referring to it]
        self.bytes = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._keys)

    def get(self, key: tuple, clock: int) -> tuple[str, str, bytes] | None:
        """``(etag, media type, data)`` when cached at this clock."""
        with self._lock:
            hit = self._keys.get(key)
            if hit is None or hit[0] != clock:
                return None
            self._keys.move_to_end(key)
            media, data, _ = self._bodies[hit[1]]
            return hit[1], media, data

    def put(self, key: tuple, clock: int, etag: str, media: str, data: bytes) -> None:
        """Remember a served tile (a body larger than the whole bound is not kept)."""
        if len(data) > self.max_bytes:
            return
        with self._lock:
            old = self._keys.pop(key, None)
            if old is not None:
                self._release(old[1])
            body = self._bodies.get(etag)
            if body is None:
                self._bodies[etag] = [media, data, 1]
                self.bytes += len(data)
            else:
                body[2] += 1
            self._keys[key] = (clock, etag)
            while len(self._keys) > self.size or self.bytes > self.max_bytes:
                _, (_, e) = self._keys.popitem(last=False)
                self._release(e)

    def _release(self, etag: str) -> None:
        body = self._bodies[etag]
        body[2] -= 1
        if body[2] == 0:
            del self._bodies[etag]
            self.bytes -= len(body[1])


def etag_matches(if_none_match: str | None, etag: str) -> bool:
    """Whether an ``If-None-Match`` header matches an ETag (weak tags and ``*`` included)."""
    if not if_none_match:
        return False
    return any(t.strip() in (etag, f"W/{etag}", "*") for t in if_none_match.split(","))


def strip_token(query: str) -> str:
    """A query string without the access token (the hot cache's key: one entry whatever the token)."""
    if "access_token" not in query:
        return query
    return "&".join(p for p in query.split("&") if not p.startswith("access_token="))


def scope_bearer(scope: dict) -> str | None:
    """The bearer token of a raw ASGI request's ``Authorization`` header."""
    for k, v in scope["headers"]:
        if k == b"authorization" and v[:7].lower() == b"bearer ":
            return v[7:].decode("latin-1").strip()
    return None


def scope_token(scope: dict, query: str) -> str | None:
    """The bearer token of a raw ASGI request, else its ``access_token`` query parameter."""
    tok = scope_bearer(scope)
    if tok is not None:
        return tok
    got = parse_qs(query).get("access_token")
    return got[0] if got else None


def private_if(cache_control: str, private: bool) -> str:
    """``Cache-Control`` with ``public`` turned ``private`` when ``private``."""
    if not private:
        return cache_control
    parts = [p.strip() for p in cache_control.split(",") if p.strip().lower() != "public"]
    return ", ".join(["private", *[p for p in parts if p.lower() != "private"]])
