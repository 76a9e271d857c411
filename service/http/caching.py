"""What the HTTP edge caches and how it matches: warm tiles in memory, ETags, token-free keys."""

from __future__ import annotations

import threading
from collections import OrderedDict
from urllib.parse import parse_qs


class HotTiles:
    """The most recently served tiles in memory, valid while the store's clock stands still: a warm
    request then costs one clock read instead of the version queries, the key hash and a blob read."""

    def __init__(self, size: int = 2048) -> None:
        self.size = size
        self._d: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple, clock: int) -> tuple[str, str, bytes] | None:
        """``(etag, media type, data)`` when cached at this clock."""
        with self._lock:
            hit = self._d.get(key)
            if hit is None or hit[0] != clock:
                return None
            self._d.move_to_end(key)
            return hit[1:]

    def put(self, key: tuple, clock: int, etag: str, media: str, data: bytes) -> None:
        """Remember a served tile."""
        with self._lock:
            self._d[key] = (clock, etag, media, data)
            self._d.move_to_end(key)
            while len(self._d) > self.size:
                self._d.popitem(last=False)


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


def scope_token(scope: dict, query: str) -> str | None:
    """The bearer token of a raw ASGI request, else its ``access_token`` query parameter."""
    for k, v in scope["headers"]:
        if k == b"authorization" and v[:7].lower() == b"bearer ":
            return v[7:].decode("latin-1").strip()
    got = parse_qs(query).get("access_token")
    return got[0] if got else None


def private_if(cache_control: str, private: bool) -> str:
    """``Cache-Control`` with ``public`` turned ``private`` when ``private``."""
    if not private:
        return cache_control
    parts = [p.strip() for p in cache_control.split(",") if p.strip().lower() != "public"]
    return ", ".join(["private", *[p for p in parts if p.lower() != "private"]])
