"""One drone as the ground sees it: the :class:`Drone` protocol and the values it speaks in.

:class:`drone_link.ground.client.DroneClient` implements it over zenoh; ``tools.context.StandingDrone`` (no link:
it never moves) and test doubles implement it in memory. Modes are the wire's
:class:`drone_link.wire.messages.Mode`; a flight ends with a :class:`FlightStatus`.
tests/drone_link/test_drone_contract.py checks every implementation's method signatures against this protocol.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel

from drone_link.wire.messages import Cause, Command, Mode, Outcome, StateFlags


class LinkError(RuntimeError):
    """The link could not do what was asked (no onboard node, no reply)."""


class PathRefused(ValueError):
    """The onboard node refused a path; the message says why (e.g. a waypoint outside the geofence)."""



# the state flags as plain ints: an IntFlag operator runs the enum module's Python code (~2 µs each), and these
# are tested on every state message
_COLLIDED, _STALLED, _AIRBORNE, _LOCKSTEP, _STATE_STALE, _REPEAT = (
    int(f) for f in (StateFlags.COLLIDED, StateFlags.STALLED, StateFlags.AIRBORNE, StateFlags.LOCKSTEP,
                     StateFlags.STATE_STALE, StateFlags.REPEAT))


@dataclass(frozen=True)
class Telemetry:
    """One state message of the drone. t: node time [s] (simulated time on a sim-clock node);
    x: (13,) [p, v, q(w,x,y,z), ω];
    mode: the onboard watchdog's :class:`Mode` (``mode.label`` for people and JSON); seq: message number;
    progress: arc length flown along leg ``leg_id`` [m]; received: ground monotonic time of arrival."""

    t: float
    x: np.ndarray
    mode: Mode
    seq: int
    flags: int = 0
    leg_id: int = 0
    progress: float = 0.0
    solve_ms: float = 0.0
    escapes: int = 0
    ref_seq: int = 0
    ref_stamp: float = 0.0
    received: float = 0.0

    @property
    def p(self) -> np.ndarray:
        return self.x[0:3]

    @property
    def v(self) -> np.ndarray:
        return self.x[3:6]

    @property
    def collided(self) -> bool:
        return bool(self.flags & _COLLIDED)

    @property
    def stalled(self) -> bool:
        return bool(self.flags & _STALLED)

    @property
    def airborne(self) -> bool:
        return bool(self.flags & _AIRBORNE)

    @property
    def lockstep(self) -> bool:
        return bool(self.flags & _LOCKSTEP)

    @property
    def state_stale(self) -> bool:
        return bool(self.flags & _STATE_STALE)

    @property
    def repeat(self) -> bool:
        """A simulated-clock node waiting for the ground sent its last state again (same t): nothing flew."""
        return bool(self.flags & _REPEAT)


@dataclass(frozen=True)
class LinkEvent:
    """An onboard event (kind 'transition' | 'command' | 'reject' | 'info' | 'path') or a ground-side one
    (kind 'link': onboard liveliness lost / back, resume sent). t: node time [s] (ground events: the last
    state's t); from_mode/to_mode: mode labels. The codes are what code acts on; ``text`` is for people:
    ``cause`` of a transition, ``command`` and ``outcome`` of a command or path event."""

    t: float
    kind: str
    from_mode: str
    to_mode: str
    text: str
    cause: Cause = Cause.NONE
    command: Command = Command.NONE
    outcome: Outcome = Outcome.ACCEPTED

    def as_dict(self) -> dict:
        d = {"t": self.t, "kind": self.kind, "from": self.from_mode, "to": self.to_mode, "text": self.text}
        if self.cause is not Cause.NONE:
            d["cause"] = self.cause.label
        if self.command is not Command.NONE:
            d.update(command=self.command.label, outcome=self.outcome.label)
        return d


class CommandReply(BaseModel):
    """Answer of the onboard node to a command. outcome: the node's code (``Outcome.NO_REPLY`` when none answered;
    None from a drone without a link); mode: the node's mode after it, None when no node answered."""

    accepted: bool
    reason: str
    mode: Mode | None = None
    outcome: Outcome | None = None


class FlightStatus(enum.StrEnum):
    """How :meth:`DroneClient.fly_path` ended."""

    REACHED = "reached"    # at the goal (the monitor's verdict, or within the goal tolerance and slow)
    STALLED = "stalled"    # no progress: the caller may replan
    FAILSAFE = "failsafe"  # the node landed, held too long, or the link was lost for good
    ABORTED = "aborted"    # an abort command was accepted
    TIMEOUT = "timeout"    # the leg was not done in time
    FAILED = "failed"      # refused before or while flying (bad path, no node, take-off refused, monitor)


@dataclass
class FlightResult:
    """Outcome of :meth:`DroneClient.fly_path`.

    status: a :class:`FlightStatus`; reason: a sentence;
    t: (T,) node times [s]; states: (T, 13); events: everything the node (and the link) reported meanwhile;
    collided: the simulated vehicle touched an obstacle; replans: onboard re-routes (NMPC escapes) on this leg;
    resumes: resume commands the client sent after failsafe holds; wall_s: wall time of the flight [s].
    """

    status: FlightStatus
    t: np.ndarray
    states: np.ndarray
    events: list[LinkEvent]
    collided: bool
    replans: int
    reason: str = ""
    resumes: int = 0
    leg_id: int = 0
    wall_s: float = 0.0

    @property
    def sim_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0

    def summary(self) -> dict:
        return {"status": self.status, "reason": self.reason, "duration_s": self.sim_s, "wall_s": self.wall_s,
                "collided": self.collided, "replans": self.replans, "resumes": self.resumes,
                "events": [e.as_dict() for e in self.events]}



class FlightMonitor(Protocol):
    """Called on the latest state while a leg flies: None to go on, or 'reached' | 'stalled' | 'failed:<why>'."""

    def __call__(self, state: Telemetry) -> str | None: ...


@runtime_checkable
class Drone(Protocol):
    """One drone as the ground sees it."""

    drone_id: str

    def state(self) -> Telemetry | None: ...

    def wait_for(self, pred: Callable[[Telemetry], bool], timeout_s: float, *,
                 sim_timeout_s: float | None = None) -> Telemetry | None: ...

    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor: FlightMonitor | None = None,
                 on_state: Callable[[Telemetry], None] | None = None) -> FlightResult: ...

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply: ...

    def subscribe_events(self, cb: Callable[[LinkEvent], None]) -> Callable[[], None]: ...

    def close(self) -> None: ...
