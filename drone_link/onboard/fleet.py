"""The other drones of a fleet as the onboard node sees them: moving obstacles the NMPC keeps clear of, and the
minimum separation that makes the node hold.

Each node hears the other drones' states on the link (``ad/v2/<other>/state``) and keeps the last one of each. A
neighbour is an obstacle from its first airborne state until a state says it landed: a drone whose link is lost
stays where it was last seen (it may be hovering there on its own failsafe), never forgotten by age. The NMPC gets
each airborne neighbour as a vertical cylinder at its position a short lookahead ahead, sized so that the NMPC's
inflation keeps the centres ``min_separation_m`` apart; the cost is soft, so the executive also holds (and refuses
a resume) while any neighbour is closer than that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drone_link.wire.messages import Mode

LOOKAHEAD_S = 0.3  # [s] a neighbour's obstacle sits where its velocity takes it this much later
BRAKE_S = 0.4      # [s] closing this long at the current rate must not cross the separation (the hold's stop)


@dataclass
class Neighbour:
    p: np.ndarray       # (3,) last known position [m]
    v: np.ndarray       # (3,) last known velocity [m/s]
    t: float            # node time it arrived [s]
    airborne: bool


class Fleet:
    """The neighbours of one drone. ``inflation``: the NMPC's r_safe - r (its own radius plus clearance)."""

    def __init__(self, drone_ids: tuple[str, ...], min_separation_m: float, inflation: float) -> None:
        self.ids = tuple(drone_ids)
        self.min_separation_m = float(min_separation_m)
        self.radius = max(self.min_separation_m - inflation, 0.0)  # the cylinder that keeps the centres apart
        self._known: dict[str, Neighbour] = {}

    def __bool__(self) -> bool:
        return bool(self.ids)

    def update(self, drone_id: str, x: np.ndarray, mode: Mode, t: float) -> None:
        """A neighbour's state (any thread): its position, velocity and whether it is in the air."""
        if drone_id in self.ids:
            self._known[drone_id] = Neighbour(np.array(x[0:3], float), np.array(x[3:6], float), t,
                                              mode is not Mode.LANDED)

    def airborne(self) -> dict[str, Neighbour]:
        return {k: n for k, n in list(self._known.items()) if n.airborne}

    def cylinders(self, arm_radius: float) -> list[tuple[float, float, float, float]]:
        """(c_x, c_y, r, h) of each airborne neighbour, a little ahead of where it was seen, standing up to its
        top (its z plus its own radius)."""
        out = []
        for n in self.airborne().values():
            c = n.p + LOOKAHEAD_S * n.v
            out.append((float(c[0]), float(c[1]), self.radius, float(n.p[2] + arm_radius)))
        return out

    def nearest(self, p: np.ndarray) -> tuple[str, float] | None:
        """The closest airborne neighbour to ``p`` and its centre distance [m] (None without one)."""
        best = None
        for k, n in self.airborne().items():
            d = math.dist(p, n.p)
            if best is None or d < best[1]:
                best = (k, d)
        return best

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
