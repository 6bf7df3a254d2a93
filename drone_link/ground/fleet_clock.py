"""One simulated clock for several sim-clock drones: a step barrier across their clients.

Each sim-clock node is in lock-step with its own ground (:class:`~drone_link.ground.client.DroneClient`): it steps
once per state the ground answers. For a fleet that is not enough: two drones' simulated times would drift apart
with the machine's scheduling, and neither separation nor throughput "on the simulated clock" would mean anything.
A :class:`FleetClock` shared by the clients answers the drones' states of step k together, once every drone has
one (a drone nobody waits on counts as ready: it hovers or stands on; at least one must be waited on, else time
stands still). With every node and client on one zenoh session (``drone_link.simulated.drones.start_sim_fleet``)
the other drones' states a node keeps clear of are then exactly those of the same step, so a fleet's trial is the
same at any machine load.

``hold()`` freezes the clock while a block runs, so flights started from several threads all begin at the same
simulated time.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Protocol

from drone_link.drone import Telemetry


class Member(Protocol):
    """What the clock needs of a drone's client (:class:`drone_link.ground.client.DroneClient`)."""

    drone_id: str
    waiting: bool
    onboard_gone: bool  # its node was seen and is gone (killed, crashed, its link lost)

    def answer(self, st: Telemetry) -> None: ...


class FleetClock:
    def __init__(self) -> None:
        self._members: list[Member] = []
        self._ready: dict[str, Telemetry] = {}
        self._held = 0
        self._lock = threading.Lock()

    def attach(self, client: Member) -> None:
        with self._lock:
            self._members.append(client)

    @property
    def drone_ids(self) -> list[str]:
        return [m.drone_id for m in self._members]

    def ready(self, client: Member, st: Telemetry) -> None:
        """``client``'s judges (or nobody) let ``st`` go: answer every drone once all are ready at the same time."""
        with self._lock:
            self._ready[client.drone_id] = st
            due = self._due()
        self._answer(due)

    @contextmanager
    def hold(self) -> Iterator[None]:
        """No step while the block runs (start several flights at one simulated time); the steps due go after."""
        with self._lock:
            self._held += 1
        try:
            yield
        finally:
            with self._lock:
                self._held -= 1
                due = self._due()
            self._answer(due)

    def member_lost(self) -> None:
        """A member's node is gone: the others step on without it (it never answers again at the fleet's time; if
        its node comes back it flies on its own clock, out of step, and stays out of the barrier)."""
        with self._lock:
            due = self._due()
        self._answer(due)

    def _due(self) -> list[tuple[Member, Telemetry]]:
        """(under the lock) The states to answer now, or none: every member still linked ready at one t, somebody
        waiting."""
        self._members = [m for m in self._members if not m.onboard_gone]
        members = self._members
        if self._held or any(m.drone_id not in self._ready for m in members):
            return []
        states = [self._ready[m.drone_id] for m in members]
        if len({s.t for s in states}) != 1 or not any(m.waiting for m in members):
            return []
        self._ready.clear()
        return list(zip(members, states))

    @staticmethod
    def _answer(due: list[tuple[Member, Telemetry]]) -> None:
        for client, st in due:
            client.answer(st)
