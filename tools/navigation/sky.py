"""One sky: the ground's layer of fleet deconfliction.

Onboard, each node's NMPC keeps clear of the other drones and holds when one comes closer than the minimum
separation; that is the last line. This is the ground's line before it: a drone reserves the polyline it is
about to fly, and waits (is sequenced) while that polyline would come within the minimum separation of another
drone's reservation, so two legs that cross are flown one after the other instead of meeting head-on and
holding. One :class:`Sky` serves a fleet; :class:`SkyDrone` puts it in front of one drone behind the ordinary
``Drone`` protocol, so the tools' executor needs no change.

    sky = Sky(min_separation_m=0.75)
    with sky.claim("drone1", path) as c:   # blocks until the corridor is clear; SkyBlocked when it will not be
        res = fly()
        c.done(final_position_or_None)      # the drone now hovers there (or, None, has landed)

A drone's reservation is nothing (landed or unknown: no obstacle in the flight band), a parked point (hovering),
a landing (the segment straight down from where it was told to land, until it reports 'landed') or an active path
(the polyline it flies, from where it was through the waypoints). A parked or landing drone whose telemetry says
it stands on the floor (a failsafe landed it, a person did) holds nothing, whatever it reserved. Distances are 3-D:
segment to segment, a parked point being a segment of length zero.
"""

from __future__ import annotations

import contextlib
import enum
import itertools
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, Self, runtime_checkable

import numpy as np

from drone_link.drone import (
    CommandReply,
    Drone,
    FlightMonitor,
    FlightResult,
    FlightStatus,
    LinkEvent,
    PathRefused,
    Telemetry,
)
from drone_link.onboard.geofence import CEILING_MARGIN_M
from drone_link.wire.messages import Mode, Outcome
from tools.context import ToolContext
from tools.errors import ToolError
from tools.navigation.flight import floor_clear

DEFAULT_TAKEOFF_ALTITUDE_M = 1.0  # the onboard node's take-off altitude when a take-off names none
ABORT_POLL_S = 0.02               # how often a waiting claim looks at its abort event (an Event cannot wake it)
FLOWN_LOOKAHEAD_SEGMENTS = 8     # how far along its path a flying drone is looked for (Claim.flown_to)
WATCH_POLL_S = 0.1                # how often any waiting claim looks again at what no call tells the sky: a link
                                  # lost, a drone that a failsafe landed
_EPS = 1e-12                      # [m²] a squared segment length below this is a point


# every refusal of a claim that another drone's airspace caused (waited too long, deadlock) says this, an aborted
# wait does not: a fleet mission flies such a share again once the others are down (server.agents.fleet_split)
WAITED_FOR_AIRSPACE = "for airspace held by"
GIVE_WAY_CLIMB_S = 15.0  # sim seconds a drone giving way may take to climb out of the flight band
GIVE_WAY_LAND_S = 20.0  # sim seconds a drone giving way may take to land (1 m at the node's 0.4 m/s, and margin)
SEPARATION_SLACK_M = 0.02  # how much nearer than it starts a path from too close a neighbour may come [m]


class SkyBlocked(ToolError):
    """A claim that will not be granted: it waited longer than the sky's timeout, its abort was set, or waiting
    would deadlock. ``blockers``: the drones whose reservations stood in the way; ``cause``: 'timeout' |
    'aborted' | 'deadlock'."""

    code = "sky_blocked"

    def __init__(self, message: str, blockers: Sequence[str], hint: str | None = None, *,
                 cause: str = "timeout") -> None:
        super().__init__(message, hint)
        self.blockers = tuple(blockers)
        self.cause = cause

    def to_dict(self) -> dict:
        return {**super().to_dict(), "blockers": list(self.blockers), "cause": self.cause}


# ---- geometry ---------------------------------------------------------------------------------------------------
def as_path(points) -> np.ndarray:
    """``points`` as a finite (K, 3) float array (a single (3,) point becomes (1, 3)), or :class:`PathRefused`."""
    try:
        p = np.array(points, dtype=float)  # a copy: a reservation must not change with the caller's array
    except (TypeError, ValueError):
        raise PathRefused("a path must be a numeric (K, 3) array of world x, y, z [m]") from None
    if p.ndim == 1 and p.shape == (3,):
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 1:
        raise PathRefused(f"a path must have shape (K, 3) with K >= 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise PathRefused("a path contains NaN/inf")
    return p


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Distance between segments p1-q1 and p2-q2 (arrays (..., 3), broadcast); a segment of length zero is its
    point. The closest points of the two lines, clamped to the segments (Ericson, Real-Time Collision Detection
    5.1.9); the pair found is always a pair of points on the segments, so the distance is never under-estimated."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("...i,...i", d1, d1)
    e = np.einsum("...i,...i", d2, d2)
    b = np.einsum("...i,...i", d1, d2)
    c = np.einsum("...i,...i", d1, r)
    f = np.einsum("...i,...i", d2, r)
    a, b, c, e, f = np.broadcast_arrays(a, b, c, e, f)
    denom = a * e - b * b
    line = a > _EPS
    # s of the infinite lines' closest points (0 when parallel or a point), then t for it, clamped, then s again
    s = np.where((denom > _EPS) & line, np.clip((b * f - c * e) / np.where(denom > _EPS, denom, 1.0), 0.0, 1.0), 0.0)
    t = np.where(e > _EPS, np.clip((b * s + f) / np.where(e > _EPS, e, 1.0), 0.0, 1.0), 0.0)
    s = np.where(line, np.clip((b * t - c) / np.where(line, a, 1.0), 0.0, 1.0), 0.0)
    gap = (p1 + s[..., None] * d1) - (p2 + t[..., None] * d2)
    return np.sqrt(np.einsum("...i,...i", gap, gap))


def clearance(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest 3-D distance [m] between polylines a (K, 3) and b (M, 3); one point is a polyline too."""
    sa = np.stack([a[:-1], a[1:]], axis=1) if len(a) > 1 else np.stack([a, a], axis=1)
    sb = np.stack([b[:-1], b[1:]], axis=1) if len(b) > 1 else np.stack([b, b], axis=1)
    d = segment_distances(sa[:, None, 0], sa[:, None, 1], sb[None, :, 0], sb[None, :, 1])
    return float(d.min())


# ---- reservations -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Reservation:
    """What one drone holds of the sky. kind: 'none' | 'parked' | 'landing' | 'path'; points: (0, 3), (1, 3),
    (2, 3) (from where it was told to land down to the floor) or (K, 3)."""

    kind: str
    points: np.ndarray

    def describe(self, drone_id: str) -> str:
        if self.kind == "parked":
            x, y, z = self.points[0]
            return f"{drone_id} hovering at ({x:.2f}, {y:.2f}, {z:.2f})"
        if self.kind == "landing":
            x, y, _ = self.points[0]
            return f"{drone_id} landing at ({x:.2f}, {y:.2f})"
        return f"{drone_id}'s path"


NOTHING = Reservation("none", np.zeros((0, 3)))


@dataclass
class _Pending:
    """A claim that is waiting: its path, its age in the order of claims, who blocks it, who it has been told of."""

    path: np.ndarray
    order: int
    started: float
    blockers: tuple[str, ...] = ()
    told: set[str] = field(default_factory=set)
    yield_to: str | None = None  # a newer claim of its cycle whose drone cannot give way asked this one to
    may_yield: bool = False      # its drone gives way when refused (a SkyDrone's flight; not a take-off)


class _End(enum.Enum):
    LAST_POINT = 0  # Claim.done's default: the drone hovers at the end of the path it claimed


LAST_POINT = _End.LAST_POINT


class Claim:
    """A granted path. Leaving it (or :meth:`done`) parks the drone: at ``position``, at the path's last point by
    default, or nowhere (None: landed). Only the first ``done`` counts."""

    def __init__(self, sky: Sky, drone_id: str, path: np.ndarray, waited_s: float) -> None:
        self.sky = sky
        self.drone_id = drone_id
        self.path = path
        self.waited_s = waited_s
        self._done = False
        self._segment = 0  # the segment of ``path`` the drone was last seen on

    def flown_to(self, position: np.ndarray | Sequence[float]) -> None:
        """The drone is at ``position`` (each tracked state of the flight): once it is on a later segment of its
        path, its reservation shrinks to what is left, from where it is (``Sky.progress``), so the others wait
        only for the part still to be flown. Looks a few segments ahead only: a path passing near itself later
        does not skip its middle."""
        if self._done or len(self.path) < 3:
            return
        p = np.asarray(position, float)
        last = min(len(self.path) - 1, self._segment + FLOWN_LOOKAHEAD_SEGMENTS)
        a, b = self.path[self._segment:last], self.path[self._segment + 1:last + 1]
        if not len(a):
            return
        j = self._segment + int(np.argmin(segment_distances(p, p, a, b)))
        if j > self._segment:
            self._segment = j
            self.sky.progress(self.drone_id, np.concatenate([p[None], self.path[j + 1:]]))

    def done(self, position: np.ndarray | Sequence[float] | None | _End = LAST_POINT, *,
             landing: bool = False) -> None:
        """Park the drone at ``position``; ``landing``: it is on its way down from there (``Sky.landing``)."""
        if self._done:
            return
        self._done = True
        at = self.path[-1] if position is LAST_POINT else position
        if landing and at is not None:
            self.sky.landing(self.drone_id, at)
        else:
            self.sky.park(self.drone_id, at)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.done()


class Sky:
    """The fleet's reservations, shared by every drone's tools (each on its own threads); thread-safe.

    min_separation_m: the 3-D clearance a claimed path keeps from every other reservation; wait_timeout_s: the
    longest a claim waits (wall clock) before :class:`SkyBlocked`.
    """

    def __init__(self, min_separation_m: float = 0.75, *, wait_timeout_s: float = 120.0) -> None:
        if not (min_separation_m >= 0 and wait_timeout_s >= 0):
            raise ValueError("min_separation_m and wait_timeout_s must be >= 0")
        self.min_separation_m = float(min_separation_m)
        self.wait_timeout_s = float(wait_timeout_s)
        self._cond = threading.Condition()
        self._gone: dict[str, Callable[[], bool]] = {}  # drone -> whether its link is lost (watch_presence)
        self._can_give_way: dict[str, Callable[[], bool]] = {}  # drone -> whether it may land now (watch_landing)
        self._on_floor: dict[str, Callable[[], bool]] = {}  # drone -> whether it reports 'landed' (watch_floor)
        self._spots: dict[str, Callable[[], list]] = {}  # drone -> its pad and where it is (watch_spots)
        self._res: dict[str, Reservation] = {}
        self._pending: dict[str, _Pending] = {}
        self._order = itertools.count()
        self._version = 0  # bumped on every change, so a waiter that was busy outside the lock misses none
        self._waits = 0
        self._blocked = 0
        self._max_wait_s = 0.0

    # ---- counters ---------------------------------------------------------------------------------------------
    @property
    def waits(self) -> int:
        """Claims that had to wait (granted or not)."""
        return self._waits

    @property
    def blocked(self) -> int:
        """SkyBlocked raised."""
        return self._blocked

    @property
    def max_wait_s(self) -> float:
        """The longest any claim waited [s] (granted or not)."""
        return self._max_wait_s

    # ---- reservations -----------------------------------------------------------------------------------------
    def park(self, drone_id: str, position_xyz: np.ndarray | Sequence[float] | None) -> None:
        """The drone hovers at ``position_xyz`` (3,), or (None) has landed / is unknown; wakes the waiters."""
        r = NOTHING if position_xyz is None else Reservation("parked", as_path(position_xyz)[-1:].copy())
        with self._cond:
            self._res[drone_id] = r
            self._bump()

    def watch_presence(self, drone_id: str, gone: Callable[[], bool]) -> None:
        """``gone()`` tells whether ``drone_id``'s onboard node is gone (its link lost): from then on its
        reservation is 'lost' and nobody waits for it, as nothing will move it out of the way; the onboard nodes
        keep clear of where it was last seen (``drone_link.onboard.fleet``)."""
        with self._cond:
            self._gone[drone_id] = gone

    def landing(self, drone_id: str, position_xyz: np.ndarray | Sequence[float]) -> None:
        """The drone was told to land at ``position_xyz``: it holds the segment down to the floor until its
        telemetry says 'landed' (``watch_floor``) or it is parked again; wakes the waiters."""
        top = as_path(position_xyz)[-1]
        r = Reservation("landing", np.stack([top, [top[0], top[1], 0.0]]))
        with self._cond:
            self._res[drone_id] = r
            self._bump()

    def progress(self, drone_id: str, remaining_xyz: np.ndarray) -> None:
        """A flying drone's path reservation is now ``remaining_xyz`` (K, 3), what is left of it from where it is
        (``Claim.flown_to``); wakes the waiters. Nothing happens unless it holds a path."""
        remaining = as_path(remaining_xyz)
        with self._cond:
            if self._res.get(drone_id, NOTHING).kind == "path":
                self._res[drone_id] = Reservation("path", remaining)
                self._bump()

    def reserve(self, drone_id: str, path_xyz) -> None:
        """Make ``path_xyz`` (K, 3) the drone's reservation without waiting: only for a drone giving way, which
        moves away from the others (its climb out of the flight band)."""
        path = as_path(path_xyz)
        with self._cond:
            self._res[drone_id] = Reservation("path", path)
            self._bump()

    def watch_floor(self, drone_id: str, on_floor: Callable[[], bool]) -> None:
        """``on_floor()`` tells whether ``drone_id`` reports that it stands on the floor: a parked or landing
        reservation of it then holds nothing (a failsafe landing, or the end of a landing). Called under the
        sky's lock, so it must not call into the sky."""
        with self._cond:
            self._on_floor[drone_id] = on_floor

    def watch_spots(self, drone_id: str, spots: Callable[[], list]) -> None:
        """``spots()`` lists the floor points (x, y, ...) another drone must not land near: ``drone_id``'s pad and
        where it is now (:meth:`floor_free`). Called under the sky's lock, so it must not call into the sky."""
        with self._cond:
            self._spots[drone_id] = spots

    def floor_free(self, drone_id: str, xy, spacing_m: float | None = None) -> bool:
        """Whether ``drone_id`` may land at ``xy``: ``spacing_m`` (default the drones' separation, the sky's less
        its tracking margin) or farther from every other drone's pad and position."""
        spacing = self.min_separation_m - TRACKING_MARGIN_M if spacing_m is None else spacing_m
        x, y = float(xy[0]), float(xy[1])
        with self._cond:
            others = [f for d, f in self._spots.items() if d != drone_id]
        return all(math.hypot(x - float(p[0]), y - float(p[1])) >= spacing
                   for f in others for p in f() if p is not None)

    def watch_landing(self, drone_id: str, can_give_way: Callable[[], bool]) -> None:
        """``can_give_way()`` tells whether ``drone_id`` could land where it is now to break a deadlock (it is in
        the air over clear floor). It is called under the sky's lock, so it must not call into the sky."""
        with self._cond:
            self._can_give_way[drone_id] = can_give_way

    def _lost(self, drone_id: str) -> bool:
        gone = self._gone.get(drone_id)
        return gone is not None and gone()

    def _holds(self, drone_id: str, r: Reservation) -> bool:
        """Whether ``r`` stands in anyone's way: not nothing, not a lost drone's, not a hover or a landing that
        has ended on the floor (a path from the floor is a take-off: it holds while the drone still stands)."""
        if r.kind == "none" or self._lost(drone_id):
            return False
        on_floor = self._on_floor.get(drone_id)
        return r.kind == "path" or on_floor is None or not on_floor()

    def wait_settled(self, drone_ids: Sequence[str], timeout_s: float, abort: threading.Event | None = None) -> bool:
        """Block until none of ``drone_ids`` has a claim waiting (each was granted or gave up); False on timeout
        or abort. A drone that gave way to them waits here before it claims again."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while any(d in self._pending for d in drone_ids):
                left = deadline - time.monotonic()
                if left <= 0 or (abort is not None and abort.is_set()):
                    return False
                self._cond.wait(min(left, 0.05))
        return True

    def reservation(self, drone_id: str) -> Reservation:
        with self._cond:
            return self._res.get(drone_id, NOTHING)

    def snapshot(self) -> dict[str, dict]:
        """Every known drone: {'kind': 'none'|'parked'|'path'|'lost', 'points': [[x, y, z], ...], 'waiting_for':
        [ids], 'waiting_s': s}, JSON-ready (for a REST endpoint); 'lost': its link is gone where it was last seen."""
        with self._cond:
            now = time.monotonic()
            out = {}
            for d in sorted(set(self._res) | set(self._pending)):
                r, p = self._res.get(d, NOTHING), self._pending.get(d)
                kind = "lost" if r.kind != "none" and self._lost(d) else r.kind if self._holds(d, r) else "none"
                out[d] = {"kind": kind, "points": r.points.tolist(),
                          "waiting_for": list(p.blockers) if p else [],
                          "waiting_s": round(now - p.started, 3) if p and p.blockers else 0.0}
            return out

    # ---- claims -----------------------------------------------------------------------------------------------
    def claim(self, drone_id: str, path_xyz, *, abort: threading.Event | None = None,
              on_wait: Callable[[str], None] | None = None, may_yield: bool = False) -> Claim:
        """Block until ``path_xyz`` (K, 3) keeps ``min_separation_m`` from every other drone's reservation, then
        make it this drone's active path. ``on_wait(text)`` is called (outside the lock) once per new blocker.
        :class:`SkyBlocked` on timeout, on ``abort``, or when waiting would close a cycle: the newest claim of the
        cycle whose drone can land where it is (``watch_landing``) is refused, at once or on its next look, and
        gives way; the others keep waiting until it moves or lands.
        :class:`PathRefused` for a path that is not a finite (K, 3) array."""
        path = as_path(path_xyz)
        with self._cond:
            if drone_id in self._pending:
                raise PathRefused(f"{drone_id} already has a claim waiting (one flight per drone)")
            pending = _Pending(path, next(self._order), time.monotonic(), may_yield=may_yield)
            self._pending[drone_id] = pending
            self._bump()
        try:
            while True:
                with self._cond:
                    notices = self._evaluate(drone_id, pending, abort)
                    if notices is None:
                        return Claim(self, drone_id, path, self._waited(pending))
                    seen = self._version
                for text in notices if on_wait is not None else ():
                    on_wait(text)
                with self._cond:
                    self._cond.wait_for(lambda v=seen: self._version != v, timeout=self._nap(pending, abort))
        finally:
            with self._cond:
                if self._pending.get(drone_id) is pending:
                    del self._pending[drone_id]
                    self._bump()

    def _evaluate(self, drone_id: str, pending: _Pending, abort: threading.Event | None) -> list[str] | None:
        """Under the lock: grant the claim (None), raise SkyBlocked, or the notices of its new blockers."""
        if abort is not None and abort.is_set():
            raise self._refuse(drone_id, pending, "aborted", f"{drone_id}: aborted while waiting for airspace",
                               pending.blockers, "the operator stopped it; start the flight again when wanted")
        conflicts, turns = self._blockers(drone_id, pending.path)
        if not conflicts:
            self._res[drone_id] = Reservation("path", pending.path)
            del self._pending[drone_id]
            self._bump()
            return None
        pending.blockers = tuple(sorted(conflicts))
        if pending.yield_to is not None and pending.yield_to not in self._pending:
            pending.yield_to = None  # the claim that asked was granted or gave up: no cycle to break any more
        if pending.yield_to is not None:
            raise self._refuse(
                drone_id, pending, "deadlock",
                f"{drone_id} gives way: it and {', '.join(pending.blockers)} wait {WAITED_FOR_AIRSPACE} each other, "
                f"and the newer cannot land where it is (min separation {self.min_separation_m:.2f} m)",
                pending.blockers, f"land {drone_id} so that {', '.join(pending.blockers)} can pass, then fly again")
        cycle = self._cycle(drone_id)
        yielder = None if cycle is None else self._yielder(cycle)
        if yielder is not None and yielder != drone_id:
            if self._pending[yielder].yield_to is None:
                self._pending[yielder].yield_to = drone_id  # it raises on its next look; this claim waits on
                self._bump()
            cycle = None
        if cycle is not None:
            others = ", ".join(cycle[1:])
            raise self._refuse(
                drone_id, pending, "deadlock",
                f"{drone_id} cannot wait {WAITED_FOR_AIRSPACE} {others}: {' -> '.join([*cycle, drone_id])} would "
                f"wait for each other "
                f"(min separation {self.min_separation_m:.2f} m)", cycle[1:],
                f"move or land {others} first, or plan a path for {drone_id} that keeps "
                f"{self.min_separation_m:.2f} m from them; the older claim goes once {drone_id} moves or lands")
        if time.monotonic() - pending.started >= self.wait_timeout_s:
            named = ", ".join(r.describe(b) for b, r in ((b, self._res.get(b, NOTHING)) for b in pending.blockers))
            raise self._refuse(
                drone_id, pending, "timeout",
                f"{drone_id} waited {self.wait_timeout_s:.0f} s {WAITED_FOR_AIRSPACE} {named}", pending.blockers,
                f"try again later, land or move {', '.join(pending.blockers)}, or plan a path that keeps "
                f"{self.min_separation_m:.2f} m from them")
        if not pending.told:
            self._waits += 1
        fresh = [b for b in pending.blockers if b not in pending.told]
        pending.told.update(fresh)
        return [f"waiting for {b}'s turn: {b} waits to fly a path that ours comes within {conflicts[b]:.2f} m of "
                f"(min {self.min_separation_m:.2f} m)" if b in turns else
                f"waiting for {self._res[b].describe(b)}: ours comes within {conflicts[b]:.2f} m of it "
                f"(min {self.min_separation_m:.2f} m)" for b in fresh]

    def _blockers(self, drone_id: str, path: np.ndarray) -> tuple[dict[str, float], set[str]]:
        """Whom a claim of ``path`` waits for: the drones whose reservations it comes too near
        (:meth:`_conflicts`), and the older waiting claims whose paths it comes too near (their turns: first come,
        first flown, so a long wait is not starved by newer paths slipping past it), unless such an older claim
        waits for this drone (then this one goes first, as that is what the older one waits for). Returns
        (id -> clearance, the ids waited for as turns)."""
        out = self._conflicts(drone_id, path)
        me = self._pending.get(drone_id)
        turns = set()
        for other, p in self._pending.items() if me is not None else ():
            if other == drone_id or other in out or p.order > me.order or drone_id in p.blockers or self._lost(other):
                continue
            d = clearance(path, p.path)
            if d < self.min_separation_m:
                out[other] = d
                turns.add(other)
        return out, turns

    def _conflicts(self, drone_id: str, path: np.ndarray) -> dict[str, float]:
        """Other drones whose reservations ``path`` comes closer to than the minimum separation: id -> clearance."""
        out = {}
        for other, r in self._res.items():
            if other != drone_id and self._holds(other, r):
                d = clearance(path, r.points)
                # a drone that already stands closer (it tracked its last path a little off) may still fly a
                # path that never brings it closer than it is: otherwise two such neighbours could never part
                allowed = min(self.min_separation_m, clearance(path[:1], r.points) - SEPARATION_SLACK_M)
                if d < allowed:
                    out[other] = d
        return out

    def _cycle(self, drone_id: str) -> list[str] | None:
        """A wait-for cycle through ``drone_id`` among older pending claims: [drone_id, ..., last] where last waits
        for ``drone_id``; None when there is none. Only pending claims have out-edges, so a drone that merely
        hovers (or flies a granted path) closes no cycle. Each cycle is found by its newest claim alone."""
        me = self._pending[drone_id].order
        stack, seen = [[drone_id]], {drone_id}
        while stack:
            trail = stack.pop()
            node = self._pending[trail[-1]]
            for nxt in self._blockers(trail[-1], node.path)[0]:
                if nxt == drone_id:
                    return trail
                p = self._pending.get(nxt)
                if p is not None and p.order < me and nxt not in seen:
                    seen.add(nxt)
                    stack.append([*trail, nxt])
        return None

    def _yielder(self, cycle: list[str]) -> str:
        """Who of a wait-for ``cycle`` is refused, to give way: the newest claim whose drone can land where it is
        (``watch_landing``), else the newest (``cycle[0]``), whose flight then fails as nobody can clear the way."""
        able = [d for d in cycle if self._pending[d].may_yield and (f := self._can_give_way.get(d)) is not None
                and f()]
        return max(able, key=lambda d: self._pending[d].order) if able else cycle[0]

    def _refuse(self, drone_id: str, pending: _Pending, cause: str, message: str, blockers: Sequence[str],
                hint: str) -> SkyBlocked:
        self._blocked += 1
        self._waited(pending)
        return SkyBlocked(message, blockers, hint, cause=cause)

    def _waited(self, pending: _Pending) -> float:
        """How long the claim waited [s] (0 when it never had a blocker); counted into max_wait_s."""
        if not pending.told:
            return 0.0
        w = time.monotonic() - pending.started
        self._max_wait_s = max(self._max_wait_s, w)
        return w

    def _nap(self, pending: _Pending, abort: threading.Event | None) -> float:
        left = max(0.0, pending.started + self.wait_timeout_s - time.monotonic())
        return min(left, ABORT_POLL_S if abort is not None else WATCH_POLL_S)

    def _bump(self) -> None:
        self._version += 1
        self._cond.notify_all()


# ---- the drone decorator ----------------------------------------------------------------------------------------
def _airborne(st: Telemetry) -> bool:
    """An obstacle in the flight band unless it says plainly that it stands on the floor (either sign counts)."""
    return st.airborne or st.mode is not Mode.LANDED


@runtime_checkable
class ReportsPresence(Protocol):
    """A drone whose link tells when its onboard node is gone (``drone_link.ground.client.DroneClient``)."""

    onboard_gone: bool


class SkyDrone:
    """A :class:`drone_link.drone.Drone` that reserves its airspace in ``sky`` before it moves: ``fly_path`` and
    ``takeoff`` claim their polyline (and wait their turn), ``land`` gives the reservation up; everything else
    passes through to ``inner``. A blocked claim comes back as a refused flight or command, never an exception,
    just like a path the onboard node refuses. ``abort``: the drone's lease abort, which stops a waiting claim."""

    def __init__(self, inner: Drone, sky: Sky, *, abort: threading.Event | None = None,
                 on_wait: Callable[[str], None] | None = None,
                 takeoff_altitude_m: float = DEFAULT_TAKEOFF_ALTITUDE_M,
                 may_land_at: Callable[[np.ndarray], bool] | None = None, climb_to_z: float | None = None) -> None:
        self.inner = inner
        # whether the floor under a point (x, y) is clear enough to land on while giving way (None: never land)
        self.may_land_at = may_land_at
        # how high it may climb to give way where it may not land (None: never climb), below the geofence's top
        self.climb_to_z = climb_to_z
        self.sky = sky
        self.drone_id = inner.drone_id
        self.abort = abort
        self.on_wait = on_wait
        self.takeoff_altitude_m = float(takeoff_altitude_m)
        st = inner.state()
        sky.park(self.drone_id, st.p if st is not None and _airborne(st) else None)
        if isinstance(inner, ReportsPresence):
            sky.watch_presence(self.drone_id, lambda: inner.onboard_gone)
        if may_land_at is not None or climb_to_z is not None:
            sky.watch_landing(self.drone_id, self._may_give_way)
        sky.watch_floor(self.drone_id, self._on_floor)

    def state(self) -> Telemetry | None:
        return self.inner.state()

    def wait_for(self, pred: Callable[[Telemetry], bool], timeout_s: float, *,
                 sim_timeout_s: float | None = None) -> Telemetry | None:
        return self.inner.wait_for(pred, timeout_s, sim_timeout_s=sim_timeout_s)

    def subscribe_events(self, cb: Callable[[LinkEvent], None]) -> Callable[[], None]:
        return self.inner.subscribe_events(cb)

    def close(self) -> None:
        self.inner.close()

    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor: FlightMonitor | None = None,
                 on_state: Callable[[Telemetry], None] | None = None) -> FlightResult:
        """Claim [where the drone is (and, on the floor, the climb the link makes first)] + waypoints, fly through
        ``inner``, then park where the flight ended. A blocked claim is a FAILED flight (ABORTED on abort)."""
        try:
            claim = self.sky.claim(self.drone_id, self._route(waypoints), abort=self.abort, on_wait=self.on_wait,
                                   may_yield=True)
        except PathRefused as e:
            return self._not_flown(FlightStatus.FAILED, str(e))
        except SkyBlocked as e:
            aborted = e.cause == "aborted" or (self.abort is not None and self.abort.is_set())
            if not aborted and e.cause == "deadlock" and self._give_way(e.blockers):
                return self.fly_path(waypoints, timeout_s=timeout_s, monitor=monitor, on_state=on_state)
            return self._not_flown(FlightStatus.ABORTED if aborted else FlightStatus.FAILED, e.message)

        def tracked(st: Telemetry) -> None:
            claim.flown_to(st.p)
            if on_state is not None:
                on_state(st)

        res = None
        try:
            res = self.inner.fly_path(waypoints, timeout_s=timeout_s, monitor=monitor, on_state=tracked)
        finally:
            at, landing = self._after_flight(res)
            claim.done(at, landing=landing)
        return res

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply:
        """'takeoff' claims the climb first; an accepted 'land' gives the reservation up; the rest pass through."""
        if name == "takeoff":
            return self._take_off(timeout_s, arg)
        st = self.inner.state() if name == "land" else None
        reply = self.inner.command(name, timeout_s, arg=arg)
        if name == "land" and reply.accepted:
            self._landing(st)
        return reply

    def _landing(self, st: Telemetry | None) -> None:
        """Told to land: the way down is held until the drone reports 'landed' (then it holds nothing, in the
        flight band or onboard)."""
        if st is None or not _airborne(st):
            self.sky.park(self.drone_id, None)
        else:
            self.sky.landing(self.drone_id, st.p)

    def _on_floor(self) -> bool:
        st = self.inner.state()
        return st is not None and st.mode is Mode.LANDED

    def _take_off(self, timeout_s: float, arg: float | None) -> CommandReply:
        st = self.inner.state()
        if st is None:
            return CommandReply(accepted=False, reason="take-off: no state from the drone yet, so its airspace "
                                "cannot be reserved", outcome=Outcome.NO_STATE)
        top = np.array([st.p[0], st.p[1], self.takeoff_altitude_m if arg is None else float(arg)])
        try:
            claim = self.sky.claim(self.drone_id, np.stack([st.p, top]), abort=self.abort, on_wait=self.on_wait)
        except PathRefused as e:
            return CommandReply(accepted=False, reason=f"take-off: {e}", mode=st.mode)
        except SkyBlocked as e:
            return CommandReply(accepted=False, reason=f"take-off: {e.message}", mode=st.mode,
                                outcome=None if e.cause == "aborted" else Outcome.TOO_CLOSE)
        reply = None
        try:
            reply = self.inner.command("takeoff", timeout_s, arg=arg)
        finally:
            accepted = reply is not None and reply.accepted
            claim.done(top if accepted else (st.p if _airborne(st) else None))
        return reply

    def _may_give_way(self) -> bool:
        """In the air, over floor it may land on (``may_land_at``) or low enough to climb out of the others' way."""
        return self._way_to_give() is not None

    def _way_to_give(self) -> str | None:
        """'land' | 'climb' | None: how this drone can give way from where it is now."""
        st = self.inner.state()
        if st is None or not _airborne(st):
            return None
        if self.may_land_at is not None and self.may_land_at(st.p[:2]):
            return "land"
        if self.climb_to_z is not None and self.climb_to_z - float(st.p[2]) >= self.sky.min_separation_m:
            return "climb"
        return None

    def _give_way(self, blockers: Sequence[str]) -> bool:
        """The side of a deadlock the sky refused (the newest claim of the cycle that can give way, see
        ``Sky._yielder``; it and ``blockers`` each wait for the other's airspace) stops holding the airspace they
        wait for: it lands where it is, over clear floor, or else climbs straight up out of the flight band (to
        ``climb_to_z``, the separation or more above it: beside furniture a landing can hang over it). Then it
        waits until the blockers' claims are granted, and its own claim (from the floor or from up there) waits
        its turn as any other. False (nothing more to give: it stands on the floor already, it may neither land
        nor climb there, or the move failed) leaves the flight refused. Each refusal gives way once at most."""
        st = self.inner.state()
        how = self._way_to_give()
        if how is None or st is None:
            return False
        if how == "land":
            if not self.inner.command("land").accepted:
                return False
            self._landing(st)
            if self.inner.wait_for(lambda s: s.mode is Mode.LANDED, GIVE_WAY_LAND_S + 30.0,
                                   sim_timeout_s=GIVE_WAY_LAND_S) is None:
                return False
        else:
            top = np.array([st.p[0], st.p[1], self.climb_to_z])
            self.sky.reserve(self.drone_id, np.stack([st.p, top]))  # straight up: away from everyone below
            res = self.inner.fly_path(top[None], timeout_s=GIVE_WAY_CLIMB_S)
            self.sky.park(self.drone_id, self._after_flight(res)[0])
            if res.status is not FlightStatus.REACHED:
                return False
        return self.sky.wait_settled(blockers, self.sky.wait_timeout_s, self.abort)

    def _route(self, waypoints) -> np.ndarray:
        """The polyline the flight will sweep: from the drone's position (climbing to the take-off altitude first
        when it stands on the floor, as the link does), through the waypoints."""
        w = as_path(waypoints)
        st = self.inner.state()
        if st is None:
            return w
        start = [st.p]
        if st.mode is Mode.LANDED:
            start.append(np.array([st.p[0], st.p[1], self.takeoff_altitude_m]))
        return np.concatenate([np.stack(start), w])

    def _after_flight(self, res: FlightResult | None) -> tuple[np.ndarray | None, bool]:
        """Where the drone is after a flight, and whether it is landing (one look at its state): its last state
        of the flight, else its state now; None when it stands on the floor or nothing says where. A drone
        landing (a failsafe landing, a land command meanwhile) is where it is now: its landing is held from
        there."""
        st = self.inner.state()
        if st is not None and not _airborne(st):
            return None, False
        if st is not None and st.mode is Mode.LAND:
            return np.asarray(st.p, float), True
        if res is not None and len(res.states):
            return np.asarray(res.states[-1][:3], float), False
        return (None if st is None else np.asarray(st.p, float)), False

    @staticmethod
    def _not_flown(status: FlightStatus, reason: str) -> FlightResult:
        return FlightResult(status=status, t=np.zeros(0), states=np.zeros((0, 13)), events=[], collided=False,
                            replans=0, reason=reason)


# The sky reserves paths this much farther apart than the drones' separation: a drone tracks its path to within
# about this (the NMPC on the simulated plant; a real vehicle in a draught may need more) and the onboard node
# holds already when a neighbour is closing on the separation within its 0.4 s stop, so reserved paths 1.1 m apart
# keep drones 0.75 m apart without making them hold.
TRACKING_MARGIN_M = 0.35
GIVE_WAY_BELOW_TOP_M = 0.05  # a drone climbing to give way stops this far below the onboard geofence's top


@contextlib.contextmanager
def waits_told(drone: Any, say: Callable[[str], None]):
    """While inside, a :class:`SkyDrone` ``drone`` tells ``say`` of each drone whose airspace its flight waits
    for (a progress message of the tool that flies); any other drone has nothing to tell."""
    if not isinstance(drone, SkyDrone):
        yield
        return
    before, drone.on_wait = drone.on_wait, say
    try:
        yield
    finally:
        drone.on_wait = before


class _LeaseAbort:
    """The abort signal of whatever lease the context's runtime gives it (it gets one after construction)."""

    def __init__(self, ctx: ToolContext) -> None:
        self._ctx = ctx

    def is_set(self) -> bool:
        return self._ctx.abort_event.is_set()


def share_sky(contexts: dict[str, ToolContext], min_separation_m: float = 0.75) -> Sky:
    """Put the drones of ``contexts`` (one fleet in one arena) in one sky: each context's drone flies behind a
    :class:`SkyDrone` (a path is flown once it keeps ``min_separation_m`` + ``TRACKING_MARGIN_M`` from the others'
    reservations; the wait ends on the context's abort) and ``ctx.sky`` is the shared :class:`Sky`."""
    sky = Sky(min_separation_m + TRACKING_MARGIN_M)
    for ctx in contexts.values():
        ctx.drone = SkyDrone(ctx.drone, sky, abort=_LeaseAbort(ctx),
                             may_land_at=lambda xy, ctx=ctx: floor_clear(ctx, xy),
                             climb_to_z=ctx.arena.ceiling - CEILING_MARGIN_M - GIVE_WAY_BELOW_TOP_M)
        ctx.sky = sky
        sky.watch_spots(ctx.drone.drone_id, lambda ctx=ctx: [ctx.home, _position(ctx.drone)])
    return sky


def _position(drone: Drone) -> np.ndarray | None:
    st = drone.state()
    return None if st is None else st.p
