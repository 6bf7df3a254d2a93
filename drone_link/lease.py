"""``DroneLease``: who may move one drone right now. One per drone, shared by everything that moves it.

    lease = DroneLease()
    async with lease.missions():        # the server's mission queue: one mission at a time, in submission order
        ...
    if not lease.flight.acquire():      # a tool that moves the drone: one flight at a time
        raise Busy(...)                 # refused, not queued: a queued flight would start wherever the first
    try:                                #   one left the drone, which is not where it was planned from
        ...                             # the flight loop stops at lease.abort
    finally:
        lease.flight.release()

The two levels are deliberate: a mission holds the drone for its whole agent conversation (observing and
planning between flights), while the flight slot is what a destructive tool takes. Holding the slot is
re-entrant within one thread, so the tool runtime can take it around a tool that takes it again itself.
"""

from __future__ import annotations

import asyncio
import threading


class FlightSlot:
    """A re-entrant, non-blocking lock with ``locked()``: held while a tool moves the drone."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._depth = 0

    def acquire(self, blocking: bool = False) -> bool:
        """Take the slot; False (at once, unless ``blocking``) when another thread holds it."""
        if not self._lock.acquire(blocking=blocking):
            return False
        self._depth += 1
        return True

    def release(self) -> None:
        self._depth -= 1
        self._lock.release()

    def locked(self) -> bool:
        return self._depth > 0


class DroneLease:
    """The one lock of one drone: the mission queue, the flight slot and the flight's stop signal.

    A ``tools.context.ToolContext`` has one for direct use (tests, benchmarks). The server's tool runtime serves
    one drone across world swaps (another simulated arena for the same drone id), so it owns that drone's lease
    and hands it to every context it runs: a mission that swaps worlds keeps its place in the queue.
    """

    def __init__(self) -> None:
        self.flight = FlightSlot()
        self.abort = threading.Event()  # set: the running flight stops and holds
        self._missions: asyncio.Lock | None = None
        self._missions_loop: asyncio.AbstractEventLoop | None = None

    @property
    def flying(self) -> bool:
        return self.flight.locked()

    def missions(self) -> asyncio.Lock:
        """The mission queue: an ``asyncio.Lock`` (waiters get it in arrival order) of the running event loop.
        An asyncio lock belongs to one loop, so a server started again in a new loop gets a new queue."""
        loop = asyncio.get_running_loop()
        if self._missions is None or self._missions_loop is not loop:
            self._missions, self._missions_loop = asyncio.Lock(), loop
        return self._missions
