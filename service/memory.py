"""The process's memory given back to the system after large work (glibc's allocator).

By default glibc raises its mmap threshold as large blocks are freed, so that after one large job
(an ingest of a 16-band GeoTIFF, a big mesh fit) later arrays of a few hundred KiB come from the
heap, whose freed pages stay with the process: RSS stayed at 553 MB after one ingest, from 150 MB
(issue 25). :func:`tune` pins the threshold, so blocks of :data:`MMAP_THRESHOLD` and more are
mapped and unmapped on their own, and :func:`give_back` returns the heap's free pages after a large
job. Measured: RSS after a 4000² 16-band ingest 383 MB without, 237 MB with (from 214 MB at start).
Elsewhere than glibc both do nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import threading
from functools import lru_cache

MMAP_THRESHOLD = 256 * 1024
"""Bytes from which a block is its own mapping (glibc's initial default, kept fixed)."""
TRIM_THRESHOLD = 1024 * 1024
"""Free bytes at the top of the heap beyond which glibc gives them back at once."""
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_lock = threading.Lock()


@lru_cache(maxsize=1)
def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        lib = ctypes.CDLL(name or "libc.so.6")
        lib.mallopt  # noqa: B018 - glibc only
        lib.malloc_trim  # noqa: B018
    except (OSError, AttributeError):
        return None
    return lib


def tune() -> bool:
    """Pin glibc's mmap and trim thresholds for this process; whether it applied (glibc only)."""
    lib = _libc()
    if lib is None:
        return False
    return bool(lib.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(lib.mallopt(_M_TRIM_THRESHOLD,
                                                                                      TRIM_THRESHOLD))


def give_back() -> bool:
    """Return the heap's free pages to the system (``malloc_trim``); whether any were (glibc only).
    Call it off the event loop: it walks the heap."""
    lib = _libc()
    if lib is None:
        return False
    with _lock:
        return bool(lib.malloc_trim(0))
