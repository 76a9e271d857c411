"""The one in-memory cache type: a small, thread-safe, bounded LRU map.

Every in-memory cache of terrashade is an :class:`Lru` keyed by content: its key holds every input
that can change the value (store identity, versions, parameters), so an entry is never stale, only
unused, and nothing is invalidated by hand. docs/architecture.md lists them.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class Lru(Generic[K, V]):
    """At most ``size`` entries; the least recently used goes first. ``get_or_make`` computes outside
    the lock (two threads may both compute a missing value once; the values are equal by the key)."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"an Lru holds at least one entry, not {size}")
        self.size = size
        self._d: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._d)

    def __contains__(self, key: object) -> bool:
        with self._lock:
            return key in self._d

    def get(self, key: K) -> V | None:
        """The value of ``key`` (now the most recently used), or None."""
        with self._lock:
            v = self._d.get(key)
            if v is not None:
                self._d.move_to_end(key)
            return v

    def put(self, key: K, value: V) -> None:
        """Keep ``value`` under ``key``, dropping the least recently used past the bound."""
        with self._lock:
            self._d[key] = value
            self._d.move_to_end(key)
            while len(self._d) > self.size:
                self._d.popitem(last=False)

    def get_or_make(self, key: K, make: Callable[[], V]) -> V:
        """The value of ``key``, made (and kept) when missing."""
        v = self.get(key)
        if v is None:
            v = make()
            self.put(key, v)
        return v

    def clear(self) -> None:
        """Forget everything (tests)."""
        with self._lock:
            self._d.clear()
