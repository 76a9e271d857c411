"""uvicorn's HTTP/1.1 protocol with the limits a public server needs (issue 25): a deadline on the
request line and headers, so a client that opens a connection and sends its headers slowly, or
not at all, is dropped (uvicorn's keep-alive timeout stops counting as soon as any byte arrives).
``terrashade serve`` names it with the other limits (:meth:`service.settings.Settings.uvicorn_options`)."""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.h11_impl import H11Protocol

from terrashade.service import facts


class GuardedH11(H11Protocol):
    """:class:`H11Protocol` that closes a connection whose next request line and headers have not all
    arrived :attr:`header_timeout_s` after it opened or after its previous response."""

    header_timeout_s: float = facts.HEADER_TIMEOUT_S

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        """The deadline for the first request's head starts with the connection."""
        super().connection_made(transport)
        self._arm()

    def _arm(self) -> None:
        self.loop.call_later(self.header_timeout_s, self._expire, self.cycle)

    def _expire(self, cycle: Any) -> None:
        """Close unless a request has started since the timer was armed."""
        waiting = self.cycle is cycle and (cycle is None or cycle.response_complete)
        if waiting and not self.transport.is_closing():
            self.transport.close()

    def on_response_complete(self) -> None:
        """The deadline for the next request's head starts with the end of a response."""
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm()
