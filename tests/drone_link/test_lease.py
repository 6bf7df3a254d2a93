"""The drone's one lock: flights are refused (not queued) while another thread flies, re-entrant within one
thread; missions queue in arrival order (tests/server/test_tool_runtime.py: the runtime's side)."""

from __future__ import annotations

import asyncio
import threading

from drone_link.lease import DroneLease


def test_flight_slot_is_reentrant_in_one_thread_and_refused_in_another():
    lease = DroneLease()
    assert lease.flight.acquire() and lease.flight.acquire()  # the runtime, then the executor inside it
    refused = []
    t = threading.Thread(target=lambda: refused.append(not lease.flight.acquire()))
    t.start()
    t.join()
    assert refused == [True] and lease.flying
    lease.flight.release()
    assert lease.flying  # the outer holder still flies
    lease.flight.release()
    assert not lease.flying


def test_missions_queue_in_arrival_order():
    lease = DroneLease()
    order: list[int] = []

    async def mission(i: int) -> None:
        async with lease.missions():
            order.append(i)
            await asyncio.sleep(0.01)

    async def main() -> None:
        await asyncio.gather(*(mission(i) for i in range(4)))

    asyncio.run(main())
    asyncio.run(main())  # a second event loop gets its own queue
    assert order == [0, 1, 2, 3, 0, 1, 2, 3]
