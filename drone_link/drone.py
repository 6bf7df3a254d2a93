"""What the tools and the server need of one drone, as a protocol: :class:`drone_link.ground.DroneClient` implements
it over zenoh; ``tools.context.StandingDrone`` (no link: it never moves) and test doubles implement it in memory.

Modes are the wire's :class:`drone_link.messages.Mode`; a flight ends with a
:class:`drone_link.ground.FlightStatus`. tests/drone_link/test_drone_contract.py checks every implementation's
method signatures against this protocol.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from drone_link.ground import CommandReply, DroneState, FlightResult, LinkEvent


class FlightMonitor(Protocol):
    """Called on the latest state while a leg flies: None to go on, or 'reached' | 'stalled' | 'failed:<why>'."""

    def __call__(self, state: DroneState) -> str | None: ...


@runtime_checkable
class Drone(Protocol):
    """One drone as the ground sees it."""

    drone_id: str

    def state(self) -> DroneState | None: ...

    def wait_for(self, pred: Callable[[DroneState], bool], timeout_s: float, *,
                 sim_timeout_s: float | None = None) -> DroneState | None: ...

    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor: FlightMonitor | None = None,
                 on_state: Callable[[DroneState], None] | None = None) -> FlightResult: ...

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply: ...

    def subscribe_events(self, cb: Callable[[LinkEvent], None]) -> Callable[[], None]: ...

    def close(self) -> None: ...
