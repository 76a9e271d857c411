"""One classification of failures, installed by both edges.

Domain errors are raised where a failure is found: :class:`compute.errors.InvalidParameter` for
parameter checks in the core, the :mod:`tiles.errors` family for data and the store, and the
service's own below. :data:`OUTCOMES` gives each its HTTP status, CLI exit code and whether a retry
may succeed; the first class in the table that matches decides. The HTTP app
(:func:`service.http.errors.install`) and the CLI (:func:`service.cli.main`) look up the same table.
Anything else is a bug: HTTP 500 / exit 1 with a log line, never "bad input".
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from terrashade.compute.errors import Cancelled, DeviceUnavailable, InvalidParameter, KernelBuildError
from terrashade.tiles.errors import (
    BadParameter,
    BadTileData,
    CorruptTile,
    DiskFull,
    IngestTooLarge,
    StoreBusy,
    StoreError,
    TileError,
    TileNotFound,
    TileOutOfGrid,
)
from terrashade.tiles.meshes import MeshTooCostly

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INPUT, EXIT_DEVICE, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130


class ServiceError(Exception):
    """Root of the service's own errors; ``headers`` are added to an HTTP answer."""

    headers: dict[str, str] | None = None


class UsageError(ServiceError):
    """Options or requests that do not go together (CLI: bad usage, exit 2)."""


class Unauthorized(ServiceError):
    """A request without the token it needs."""

    headers = {"WWW-Authenticate": "Bearer"}


class Forbidden(ServiceError):
    """A request with a wrong token."""


class TooLarge(ServiceError):
    """A request whose cost (body, points, work) passes a limit, refused before the work starts."""


class OutsideData(TileNotFound):
    """A tile the data does not cover (no layer, no DEM tile, outside the grid): a 404 a cache may keep."""


class QueueFull(ServiceError):
    """Too many jobs waiting, or the queue's expected wait is past the bound: answer 503 now."""


class Abandoned(ServiceError):
    """A queued job dropped before it ran: every client asking for it had gone, or it waited past the bound."""


class StartingUp(ServiceError):
    """The service is not ready yet."""

    headers = {"Retry-After": "1"}


class BatchError(ServiceError):
    """A batch cannot run (no scheduler, workers lost)."""


class Interrupted(ServiceError):
    """A run stopped by the user (Ctrl-C); a batch's journal keeps the finished tiles."""


@dataclass(frozen=True)
class Outcome:
    """What a failure means at the edges."""

    status: int
    exit: int
    retry: bool = False


OUTCOMES: tuple[tuple[type[Exception], Outcome], ...] = (
    (UsageError, Outcome(400, EXIT_USAGE)),
    (Unauthorized, Outcome(401, EXIT_USAGE)),
    (Forbidden, Outcome(403, EXIT_USAGE)),
    (TooLarge, Outcome(413, EXIT_INPUT)),
    (IngestTooLarge, Outcome(413, EXIT_INPUT)),
    (MeshTooCostly, Outcome(413, EXIT_INPUT)),
    (CorruptTile, Outcome(400, EXIT_INPUT)),
    (TileOutOfGrid, Outcome(404, EXIT_INPUT)),
    (TileNotFound, Outcome(404, EXIT_INPUT)),
    (BadTileData, Outcome(422, EXIT_INPUT)),
    (InvalidParameter, Outcome(422, EXIT_INPUT)),
    (BadParameter, Outcome(422, EXIT_INPUT)),
    (StoreBusy, Outcome(503, EXIT_FAILURE, retry=True)),
    (DiskFull, Outcome(507, EXIT_FAILURE)),
    (StoreError, Outcome(503, EXIT_INPUT)),  # not a store, a newer schema: the CLI's input, the server's setup
    (TileError, Outcome(422, EXIT_INPUT)),
    (QueueFull, Outcome(503, EXIT_FAILURE, retry=True)),
    (Abandoned, Outcome(503, EXIT_FAILURE, retry=True)),
    (Cancelled, Outcome(503, EXIT_INTERRUPTED, retry=True)),
    (StartingUp, Outcome(503, EXIT_FAILURE, retry=True)),
    (DeviceUnavailable, Outcome(503, EXIT_DEVICE, retry=True)),
    (KernelBuildError, Outcome(500, EXIT_FAILURE)),
    (BatchError, Outcome(503, EXIT_FAILURE)),
    (Interrupted, Outcome(503, EXIT_INTERRUPTED)),
)
"""Each domain error class: HTTP status, exit code, retryable. Order matters: subclasses first."""

UNEXPECTED = Outcome(500, EXIT_FAILURE)
"""A bug: anything the table does not name."""


def outcome(exc: BaseException) -> Outcome | None:
    """The outcome of a domain error, or None for an unexpected one."""
    return next((o for cls, o in OUTCOMES if isinstance(exc, cls)), None)


_PARAMETER = re.compile(r"<([a-z][a-z0-9_]*)>")
CLI_FLAGS = {"radius_m": "--radius"}
"""Parameters whose command-line flag is not their name with dashes."""


def in_words_of(message: str, edge: Literal["cli", "http"]) -> str:
    """A domain error's message as an edge says it: the core and the jobs name a parameter as
    ``<sun_azimuth>``; the command line says ``--sun-azimuth``, the HTTP API ``sun_azimuth`` (its query
    parameter or field)."""
    if edge == "cli":
        return _PARAMETER.sub(lambda m: CLI_FLAGS.get(m[1], "--" + m[1].replace("_", "-")), message)
    return _PARAMETER.sub(lambda m: m[1], message)
