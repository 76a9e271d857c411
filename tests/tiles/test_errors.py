"""The error family of :mod:`tiles`: what DiskFull and StoreBusy are, and what counts as a full disk."""

from __future__ import annotations

import errno
import pickle
import sqlite3

import pytest

from terrashade.tiles.errors import DiskFull, StoreBusy, StoreError, TileError, disk_full_as_error, is_disk_full


def test_disk_full_is_an_enospc_os_error_of_the_family() -> None:
    e = DiskFull("/data/out.mbtiles", "database or disk is full")
    assert isinstance(e, TileError) and isinstance(e, OSError) and not isinstance(e, StoreError)
    assert (e.errno, e.filename, e.path) == (errno.ENOSPC, "/data/out.mbtiles", "/data/out.mbtiles")
    assert str(e) == "/data/out.mbtiles: the disk is full (database or disk is full)"
    back = pickle.loads(pickle.dumps(e))  # crosses process boundaries (Dask workers) intact
    assert type(back) is DiskFull and str(back) == str(e) and back.errno == errno.ENOSPC
    assert issubclass(StoreBusy, StoreError)


@pytest.mark.parametrize(("exc", "full"), [
    (OSError(errno.ENOSPC, "No space left on device"), True),
    (OSError(errno.EIO, "Input/output error"), False),
    (sqlite3.OperationalError("database or disk is full"), True),
    (sqlite3.OperationalError("database is locked"), False),
    (ValueError("disk is full"), False),
    (DiskFull("x"), True),
])
def test_what_counts_as_a_full_disk(exc, full) -> None:
    assert is_disk_full(exc) is full


def test_disk_full_as_error_names_the_path_and_lets_others_pass() -> None:
    with pytest.raises(DiskFull) as info:
        with disk_full_as_error("/out/t.png"):
            raise OSError(errno.ENOSPC, "No space left on device")
    assert info.value.path == "/out/t.png" and isinstance(info.value.__cause__, OSError)
    inner = DiskFull("/inner")
    with pytest.raises(DiskFull) as info, disk_full_as_error("/outer"):
        raise inner
    assert info.value is inner  # the first file named stays
    with pytest.raises(sqlite3.OperationalError, match="locked"), disk_full_as_error("/out"):
        raise sqlite3.OperationalError("database is locked")
