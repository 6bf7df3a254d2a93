"""The clocks an onboard node can run on.

- :class:`WallClock`: seconds since the node started (``time.monotonic``); the loop sleeps to each deadline.
  For flight, real-time demos and the timing-sensitive fault tests.
- :class:`SimClock`: simulated seconds, advanced by exactly one control period per step, in lock-step with the
  ground's reference stream (see ``OnboardNode``). Runs as fast as the machine computes, and gives the same
  trajectory however loaded the machine is.
"""

from __future__ import annotations

import threading
import time


class WallClock:
    kind = "wall"

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t: float, stop: threading.Event) -> None:
        dt = t - self.now()
        if dt > 0:
            stop.wait(dt)


class SimClock:
    kind = "sim"

    def __init__(self, t0: float = 0.0) -> None:
        self._t = t0
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance(self, dt: float) -> float:
        with self._lock:
            self._t += dt
            return self._t


def make_clock(kind: str) -> WallClock | SimClock:
    if kind == "wall":
        return WallClock()
    if kind == "sim":
        return SimClock()
    raise ValueError(f"unknown clock {kind!r}; use 'sim' (simulated, lock-step) or 'wall' (real time)")
