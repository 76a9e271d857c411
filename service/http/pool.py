"""The compute pool of the HTTP service: jobs off the event loop, bounded, single flight per key.

Compute threads run at a lower CPU priority than the event loop, so that under load refusals and
warm tiles are answered in milliseconds while tiles shade on every cycle the loop leaves.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from terrashade.service.errors import Abandoned, QueueFull

COMPUTE_NICE = 10
"""CPU priority (nice) of compute threads: below the event loop's, so that under load refusals and
warm tiles are answered in milliseconds while tiles shade on every cycle the loop leaves."""


def _lower_priority(tids: list[int] | None = None) -> None:
    """Lower the CPU priority of the calling thread (or of threads ``tids``) to :data:`COMPUTE_NICE`
    (Linux, where nice is per thread); elsewhere nothing."""
    for tid in tids or [threading.get_native_id()]:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, max(os.getpriority(os.PRIO_PROCESS, tid), COMPUTE_NICE))
        except (AttributeError, OSError):
            return


def lower_other_threads() -> None:
    """Lower every thread of the process but the event loop's (the OpenCL driver's workers, made at
    start-up, included); threads made later by compute threads inherit the lower priority."""
    me = threading.get_native_id()
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task") if int(t) != me]
    except OSError:
        return
    _lower_priority(tids)


class _Flight:
    """One job in the pool and the requests waiting for it. ``counted``: the job holds a place in
    the queue (given back when it ends, or at once when it is abandoned before it starts)."""

    def __init__(self, deadline: float) -> None:
        self.future: asyncio.Future | None = None
        self.waiters = 0
        self.deadline = deadline
        self.abandoned = False
        self.started = False
        self.counted = True
        self.stop = threading.Event()
        """Set when every caller has gone: a stoppable job asks it at its checkpoints."""


class ComputePool:
    """Jobs off the event loop: a thread pool, a bound on waiting jobs and on their wait, single
    flight per key, and queued jobs dropped when every client asking for them has gone.

    A request is refused at once (:class:`QueueFull`) when ``limit`` jobs are waiting or running,
    or when the expected wait (jobs ahead × the mean job time / threads) passes ``max_wait_s``; a
    job that has not started ``max_wait_s`` after it was queued is dropped (:class:`Abandoned`).
    """

    def __init__(self, threads: int, limit: int, max_wait_s: float = 30.0, lanes: dict[str, int] | None = None) -> None:
        self.executor = ThreadPoolExecutor(threads, thread_name_prefix="terrashade-compute",
                                           initializer=_lower_priority)
        self.threads = threads
        self.limit = limit
        self.max_wait_s = max_wait_s
        self.pending = 0
        self.reserved = 0
        self.mean_s = 0.2
        """Moving mean of a job's run time, seconds (for the expected wait)."""
        self.dropped = 0
        self._flights: dict[str, _Flight] = {}
        self._lock = threading.Lock()
        self.lanes = dict(lanes or {})
        """Lanes and the threads each may hold at once (:meth:`run`'s ``lane``)."""
        self._lane_sems: dict[str, asyncio.Semaphore] = {}
        self.lane_waiting: dict[str, int] = dict.fromkeys(self.lanes, 0)

    @property
    def expected_wait_s(self) -> float:
        """Seconds a job queued now would wait before it starts (an estimate)."""
        return max(self.pending - self.threads + 1, 0) * self.mean_s / self.threads

    @property
    def full(self) -> bool:
        """Whether the jobs queued plus the requests still looking up their tile fill the queue."""
        return self.pending + self.reserved >= self.limit

    def check(self) -> None:
        """:class:`QueueFull` when a new job would not be admitted."""
        if self.pending >= self.limit or self.expected_wait_s > self.max_wait_s:
            raise QueueFull

    def reserve(self) -> None:
        """Hold a place for a request that may need a job once its look-ups are done (:meth:`release`
        it before :meth:`run`): a burst is refused at its first step, not after its look-ups."""
        if self.full or self.expected_wait_s > self.max_wait_s:
            raise QueueFull
        self.reserved += 1

    def release(self) -> None:
        """Give back a place held by :meth:`reserve`."""
        self.reserved -= 1

    async def run(self, key: str, fn: Callable[..., Any], gone: Callable[[], Awaitable[bool]] | None = None,
                  poll_s: float = 0.25, stoppable: bool = False, lane: str | None = None) -> Any:
        """``fn()`` in the pool; concurrent calls with one key share one run. ``gone`` is an async
        callable telling whether this caller's client has disconnected: a job whose callers have all
        gone before it starts is not run (and gives its queue place back at once). ``stoppable``: the
        job is called as ``fn(stop)``, ``stop()`` telling whether every caller has gone since it started
        (it then stops at its next checkpoint; a job whose result is kept for others, such as a tile,
        runs to its end instead). ``lane``: a job of a lane (:attr:`lanes`) waits, outside the pool,
        until fewer than the lane's threads run; at most ``limit`` wait (then :class:`QueueFull`), so a
        burst of one lane's long jobs (views) never takes the threads from the others (tiles)."""
        if lane is not None and key not in self._flights:
            async with self._lane(lane, gone, poll_s):
                return await self.run(key, fn, gone, poll_s, stoppable)
        flight = self._flights.get(key)
        if flight is not None and flight.abandoned and not self._revive(flight):
            flight = None
        if flight is None:
            self.check()
            flight = self._submit(key, fn, stoppable)
        flight.waiters += 1
        try:
            while True:
                assert flight.future is not None
                done, _ = await asyncio.wait({flight.future}, timeout=poll_s if gone is not None else None)
                if done:
                    return flight.future.result()
                if gone is not None and await gone():
                    if flight.waiters == 1:
                        self._abandon(flight)
                    raise Abandoned("the client went away")
        finally:
            flight.waiters -= 1

    @contextlib.asynccontextmanager
    async def _lane(self, lane: str, gone: Callable[[], Awaitable[bool]] | None, poll_s: float) -> AsyncIterator[None]:
        """Hold one of the lane's threads (waiting at most :attr:`max_wait_s`, and not for a client gone)."""
        sem = self._lane_sems.get(lane)
        if sem is None:
            sem = self._lane_sems[lane] = asyncio.Semaphore(max(1, self.lanes.get(lane, 1)))
        if sem.locked() and self.lane_waiting.get(lane, 0) >= self.limit:
            raise QueueFull
        self.lane_waiting[lane] = self.lane_waiting.get(lane, 0) + 1
        deadline = time.monotonic() + self.max_wait_s
        acquire = asyncio.ensure_future(sem.acquire())  # (one waiter, kept across polls: its place in line)
        try:
            while not (await asyncio.wait({acquire}, timeout=poll_s))[0]:
                if gone is not None and await gone():
                    raise Abandoned("the client went away")
                if time.monotonic() > deadline:
                    self.dropped += 1
                    raise Abandoned(f"waited more than {self.max_wait_s:g} s for a {lane} thread")
        except BaseException:
            acquire.cancel()
            if acquire.done() and not acquire.cancelled():
                sem.release()  # (granted as it was given up)
            raise
        finally:
            self.lane_waiting[lane] -= 1
        try:
            yield
        finally:
            sem.release()

    def _abandon(self, flight: _Flight) -> None:
        """Drop a flight nobody waits for: unstarted, it never runs and frees its place now."""
        with self._lock:
            flight.abandoned = True
            flight.stop.set()
            if not flight.started and flight.counted:
                flight.counted = False
                self.pending -= 1

    def _revive(self, flight: _Flight) -> bool:
        """Take back an abandoned flight that has not started (a client asks for it again)."""
        with self._lock:
            if flight.started or self.pending >= self.limit:
                return False
            flight.abandoned = False
            flight.stop.clear()
            if not flight.counted:
                flight.counted = True
                self.pending += 1
            return True

    def _submit(self, key: str, fn: Callable[..., Any], stoppable: bool = False) -> _Flight:
        loop = asyncio.get_running_loop()
        flight = _Flight(time.monotonic() + self.max_wait_s)

        def job() -> Any:
            with self._lock:
                late = time.monotonic() > flight.deadline
                if flight.abandoned or late:
                    self.dropped += 1
                    raise Abandoned(f"waited more than {self.max_wait_s:g} s in the queue" if late and
                                    not flight.abandoned else "every client asking for it went away")
                flight.started = True
            t0 = time.perf_counter()
            try:
                return fn(flight.stop.is_set) if stoppable else fn()
            finally:
                self.mean_s = 0.8 * self.mean_s + 0.2 * (time.perf_counter() - t0)

        self.pending += 1
        fut = flight.future = loop.run_in_executor(self.executor, job)
        self._flights[key] = flight

        def finished(f: asyncio.Future) -> None:
            with self._lock:
                if flight.counted:
                    flight.counted = False
                    self.pending -= 1
            if self._flights.get(key) is flight:
                del self._flights[key]
            if not f.cancelled():
                f.exception()  # retrieved: a dropped job is no "exception never retrieved"

        fut.add_done_callback(finished)
        return flight

    def close(self) -> None:
        """Stop the threads (running jobs finish, queued ones are dropped)."""
        self.executor.shutdown(wait=True, cancel_futures=True)
