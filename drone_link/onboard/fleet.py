"""The other drones of a fleet as the onboard node sees them: moving obstacles the NMPC keeps clear of, and the
minimum separation that makes the node hold.

Each node hears the other drones' states on the link (``ad/v2/<other>/state``) and keeps the last one of each. A
neighbour is an obstacle from its first airborne state until a state says it landed: a drone whose link is lost
stays where it was last seen (it may be hovering there on its own failsafe), never forgotten by age. The NMPC gets
each airborne neighbour as a vertical cylinder at its position a short lookahead ahead, sized so that the NMPC's
inflation keeps the centres ``min_separation_m`` apart; the cost is soft, so the executive also holds (and refuses
a resume) while any neighbour is closer than that.

On the simulated clock a fleet shares one clock (``drone_link.ground.fleet_clock``), and a neighbour's state of the
step being flown may arrive while this node flies the same step, or just after. So at node time ``now`` a node uses
each neighbour's newest state from before ``now``: the same one whatever the threads' timing.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from drone_link.wire.messages import Mode

KEPT_STATES = 4    # states kept per neighbour (the sim clock picks the newest from before the step)
STEP_WAIT_S = 0.2  # [wall s] at most this long for a neighbour's state of the step before (it is microseconds away)
LOOKAHEAD_S = 0.3  # [s] a neighbour's obstacle sits where its velocity takes it this much later
BRAKE_S = 0.4      # [s] closing this long at the current rate must not cross the separation (the hold's stop)


@dataclass
class Neighbour:
    p: np.ndarray       # (3,) last known position [m]
    v: np.ndarray       # (3,) last known velocity [m/s]
    t: float            # the neighbour's own time of the state [s] (the fleet's clock on the sim clock)
    airborne: bool


class Fleet:
    """The neighbours of one drone. ``inflation``: the NMPC's r_safe - r (its own radius plus clearance)."""

    def __init__(self, drone_ids: tuple[str, ...], min_separation_m: float, inflation: float) -> None:
        self.ids = tuple(drone_ids)
        self.min_separation_m = float(min_separation_m)
        self.radius = max(self.min_separation_m - inflation, 0.0)  # the cylinder that keeps the centres apart
        self._known: dict[str, deque[Neighbour]] = {}  # the last few states of each, oldest first
        self.before: float | None = None  # sim clock: use states from before this node time (set each step)
        # states arrive on the other drones' threads while this one reads them
        self._lock = threading.Condition(threading.Lock())

    def __bool__(self) -> bool:
        return bool(self.ids)

    def update(self, drone_id: str, x: np.ndarray, mode: Mode, t: float) -> None:
        """A neighbour's state of its time ``t`` (any thread): position, velocity, whether it is in the air."""
        if drone_id not in self.ids:
            return
        n = Neighbour(np.array(x[0:3], float), np.array(x[3:6], float), float(t), mode is not Mode.LANDED)
        with self._lock:
            states = self._known.setdefault(drone_id, deque(maxlen=KEPT_STATES))
            if states and states[-1].t == n.t:
                return  # a repeat of its last state (a sim node waiting for its ground): nothing new, and it
                # must not push the states of earlier steps out
            states.append(n)
            self._lock.notify_all()

    def wait_for_step(self, t: float, period: float, timeout_s: float = STEP_WAIT_S) -> None:
        """Sim clock, one fleet clock: before flying node time ``t``, wait (briefly) for each neighbour that is in
        step with us to deliver its state of ``t - period``. The fleet's clock answers every drone's state of a
        step at once, so that state may still be on its way to us on the other drone's thread; a neighbour not in
        step (another clock, or gone) is never waited for."""
        deadline = None
        with self._lock:
            for states in self._known.values():
                while states and abs(states[-1].t - (t - 2 * period)) < 1e-9:
                    deadline = deadline or time.monotonic() + timeout_s
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return
                    self._lock.wait(left)

    def _current(self, states: deque[Neighbour]) -> Neighbour | None:
        with self._lock:
            snapshot = list(states)
        if self.before is None:
            return snapshot[-1] if snapshot else None
        older = [n for n in snapshot if n.t < self.before - 1e-9]
        return older[-1] if older else None

    def airborne(self) -> dict[str, Neighbour]:
        out = {}
        with self._lock:
            known = list(self._known.items())
        for k, states in known:
            n = self._current(states)
            if n is not None and n.airborne:
                out[k] = n
        return out

    def cylinders(self, arm_radius: float) -> list[tuple[float, float, float, float]]:
        """(c_x, c_y, r, h) of each airborne neighbour, a little ahead of where it was seen, standing up to its
        top (its z plus its own radius)."""
        out = []
        for n in self.airborne().values():
            c = n.p + LOOKAHEAD_S * n.v
            out.append((float(c[0]), float(c[1]), self.radius, float(n.p[2] + arm_radius)))
        return out

    def too_close(self, p: np.ndarray, v: np.ndarray | None = None) -> tuple[str, float] | None:
        """The neighbour closer than the separation, or (with our velocity ``v``) closing so fast that it will be
        within ``BRAKE_S``: (id, centre distance now) or None."""
        for k, n in self.airborne().items():
            d = math.dist(p, n.p)
            closing = 0.0
            if v is not None and d > 1e-6:
                closing = max(0.0, float(np.dot(np.asarray(v, float) - n.v, n.p - np.asarray(p, float))) / d)
            if d - closing * BRAKE_S < self.min_separation_m:
                return k, d
        return None
