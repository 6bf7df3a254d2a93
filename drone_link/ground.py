"""Ground side of one drone's link: send a leg, stream its references, watch state and events, command.

    client = DroneClient("drone0", connect=["tcp/192.168.1.20:7447"])
    result = client.fly_path(waypoints, timeout_s=30)        # (M, 3) world [m]
    result.status, result.states[-1], result.events

How a leg is flown:
1. ``send_path`` hands the whole leg to the node through the ``cmd/path`` queryable (reliable, answered:
   refused with the reason when it leaves the geofence or is malformed).
2. The client then streams references on ``ref``: (leg_id, s_auth, FOLLOW) — "fly this leg, not past arc
   length s_auth", with s_auth = the node's reported progress + ``ref_window``. The stream is the heartbeat
   the onboard watchdog times; when it stops the node coasts to s_auth, then holds, then lands.
3. Against a wall-clock node the stream runs at 100 Hz. Against a simulated-clock node (state flag LOCKSTEP)
   each state received is answered at once with the next reference, and the node steps once per reference:
   the simulation runs as fast as both sides compute. While no flight or command is in progress the client
   ticks a sim node at ``idle_rate_hz`` only, so an idle simulated drone costs almost no CPU.

Run as a process (fault-injection tests, manual flights)::

    python -m drone_link.ground --drone-id drone0 --connect tcp/127.0.0.1:7447 --path "0,0,1;1,0,1" --timeout 30
"""

from __future__ import annotations

import argparse
import enum
import itertools
import json
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import zenoh
from pydantic import BaseModel

from control.reference import ArcLengthPath
from drone_link.keys import COMMANDS, Keys
from drone_link.link_guard import LinkGuard, ZenohLogTap
from drone_link.messages import (
    MAX_PATH_POINTS,
    CommandMsg,
    Encoder,
    EventCode,
    EventMsg,
    MessageError,
    Mode,
    MsgType,
    PathMsg,
    RefFlags,
    RefMsg,
    Reject,
    RejectCounter,
    ReplyMsg,
    StateFlags,
    StateMsg,
    StreamGuard,
    decode,
)
from drone_link.security import LinkSecurity, add_certificate_arguments, security_from_args
from drone_link.session import REF_QOS, direct_callback, open_session

log = logging.getLogger(__name__)


class LinkError(RuntimeError):
    """The link could not do what was asked (no onboard node, no reply)."""


class PathRefused(ValueError):
    """The onboard node refused a path; the message says why (e.g. a waypoint outside the geofence)."""


# the state flags as plain ints: an IntFlag operator runs the enum module's Python code (~2 µs each), and these
# are tested on every state message
_COLLIDED, _STALLED, _AIRBORNE, _LOCKSTEP, _STATE_STALE = (
    int(f) for f in (StateFlags.COLLIDED, StateFlags.STALLED, StateFlags.AIRBORNE, StateFlags.LOCKSTEP,
                     StateFlags.STATE_STALE))


@dataclass(frozen=True)
class DroneState:
    """One state message. t: node time [s] (simulated time on a sim-clock node); x: (13,) [p, v, q(w,x,y,z), ω];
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


@dataclass(frozen=True)
class LinkEvent:
    """An onboard event (kind 'transition' | 'command' | 'reject' | 'info' | 'path') or a ground-side one
    (kind 'link': onboard liveliness lost / back, resume sent). t: node time [s] (ground events: the last
    state's t); from_mode/to_mode: mode labels."""

    t: float
    kind: str
    from_mode: str
    to_mode: str
    text: str

    def as_dict(self) -> dict:
        return {"t": self.t, "kind": self.kind, "from": self.from_mode, "to": self.to_mode, "text": self.text}


class CommandReply(BaseModel):
    """Answer of the onboard node to a command. mode: the node's mode after it; None when no node answered."""

    accepted: bool
    reason: str
    mode: Mode | None = None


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


@dataclass
class LinkFaults:
    """Fault injection on the ground side (tests and benchmarks): drop this fraction of references."""

    drop_refs: float = 0.0
    seed: int = 0


Monitor = Callable[[DroneState], "str | None"]  # see DroneClient.fly_path: None | 'reached' | 'stalled' | 'failed:<why>'
Verdict = tuple[FlightStatus, str]  # how a leg ends, and why
IN_LEG = (Mode.TRACK, Mode.COAST, Mode.HOVER)  # flying (or done flying) the current leg
TAKEN_OFF = (Mode.HOVER, Mode.TRACK, Mode.HOLD)  # a take-off has finished
LANDING = (Mode.LAND, Mode.LANDED)
RESUME_EVERY_S = 0.3     # wall seconds between two resume commands while a failsafe hold lasts
FRESH_STATE_S = 0.2      # a wall-clock node's state is fresh enough to resume on when younger than this
LINK_LOST_AFTER_S = 2.0  # onboard liveliness gone this long (wall seconds): the flight is given up
WALL_GUARD_S = 10.0      # extra wall seconds on top of the leg's node-clock timeout
# a node on a flight controller answers a take-off once armed, after Betaflight's start-up blocks clear (up to
# 12 s, BetaflightVehicleAdapter.arm); a simulated one at once
TAKEOFF_REPLY_S = 15.0


def resample_path(waypoints: np.ndarray, max_points: int = MAX_PATH_POINTS) -> np.ndarray:
    """At most ``max_points`` points along the same polyline: uniform in arc length, end points kept."""
    w = np.asarray(waypoints, float)
    if len(w) <= max_points:
        return w
    path = ArcLengthPath(w)
    return path.position(np.linspace(0.0, path.length, max_points))


def _check_waypoints(waypoints) -> np.ndarray:
    try:
        w = np.asarray(waypoints, dtype=float)
    except (TypeError, ValueError):
        raise PathRefused("waypoints must be a numeric (M, 3) array of world x, y, z [m]") from None
    if w.ndim != 2 or w.shape[1] != 3 or len(w) < 1:
        raise PathRefused(f"waypoints must have shape (M, 3) with M >= 1, got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise PathRefused("waypoints contain NaN/inf; check the planner output")
    return w


class DroneClient:
    """Ground side of one drone's link.

    Args:
        drone_id: the drone's key chunk.
        connect / listen: zenoh endpoints (e.g. ``["tcp/192.168.1.20:7447"]``); ignored with ``session``.
        session: an open zenoh session to share (it is not closed by :meth:`close`).
        observer: watch only: no liveliness token, no reference stream (dashboards, tests).
        ref_window: [m] how far past the reported progress each reference authorises the node to fly.
        faults: :class:`LinkFaults` to inject (tests, benchmarks).
        security: the ground :class:`~drone_link.security.LinkSecurity` (mutual TLS + access control; required for
            endpoints beyond loopback); log_tap: count refused TLS handshakes from zenoh's log (CLI process only).
    """

    def __init__(self, drone_id: str = "drone0", *, connect: list[str] | None = None, listen: list[str] | None = None,
                 session=None, observer: bool = False, ref_window: float = 1.0, ref_rate_hz: float = 100.0,
                 idle_rate_hz: float = 20.0, faults: LinkFaults | None = None, security: LinkSecurity | None = None,
                 log_tap: ZenohLogTap | None = None) -> None:
        self.keys = Keys(drone_id)
        self.drone_id = drone_id
        self.observer = observer
        self.ref_window = ref_window
        self.ref_period = 1.0 / ref_rate_hz
        self.idle_period = 1.0 / idle_rate_hz
        self.faults = faults or LinkFaults()
        self._rng = np.random.default_rng(self.faults.seed)
        self._own_session = session is None
        self.session = session if session is not None else open_session(listen=listen, connect=connect,
                                                                          security=security)
        self.guard = LinkGuard(self.session, security, tap=log_tap)
        self.enc = Encoder()
        self._enc_lockstep: bool | None = None
        self.counters = {"state": RejectCounter(), "events": RejectCounter()}
        self._state_guard = StreamGuard(max_age=0.5)
        self._event_guard = StreamGuard(max_age=5.0)
        self._lock = threading.RLock()
        self._pub_lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._latest: DroneState | None = None
        self._state_cbs: list[Callable[[DroneState], None]] = []
        self._event_cbs: list[Callable[[LinkEvent], None]] = []
        self._recording: tuple[list[DroneState], list[LinkEvent]] | None = None
        self._flight_cb: Callable[[DroneState], None] | None = None
        self._path: tuple[int, ArcLengthPath] | None = None
        self._follow = False
        self._busy = 0
        self._onboard_tokens = 0
        self._onboard_seen = False
        self._closed = False
        self._leg_ids = itertools.count(1)
        self.refs_sent = 0
        self.refs_dropped = 0
        s, k = self.session, self.keys
        self._sub_state = s.declare_subscriber(k.state, direct_callback(self._on_state))
        self._sub_events = s.declare_subscriber(k.events, self._on_event)
        self._sub_alive = s.liveliness().declare_subscriber(k.alive_onboard, self._on_onboard_alive, history=True)
        self._token = None
        self._pub_ref = None
        self._stop = threading.Event()
        self._thread = None
        if not observer:
            self._pub_ref = s.declare_publisher(k.ref, **REF_QOS)
            self._token = s.liveliness().declare_token(k.alive_ground)
            self._thread = threading.Thread(target=self._stream, name=f"ref-stream-{drone_id}", daemon=True)
            self._thread.start()

    # ---- incoming --------------------------------------------------------------------------------------------------
    def _on_onboard_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._onboard_tokens += 1
            self._onboard_seen = True
            text = "onboard liveliness token seen"
        else:
            self._onboard_tokens = max(0, self._onboard_tokens - 1)
            text = "onboard liveliness lost"
        st = self._latest
        mode = st.mode.label if st is not None else ""
        self._emit_event(LinkEvent(st.t if st is not None else 0.0, "link", mode, mode, text))
        with self._cond:
            self._cond.notify_all()

    @property
    def onboard_alive(self) -> bool:
        return self._onboard_tokens > 0

    def _on_state(self, sample: zenoh.Sample) -> None:
        ctr = self.counters["state"]
        now = time.monotonic()
        try:
            msg = decode(sample.payload.to_bytes(), MsgType.STATE)
            body: StateMsg = msg.body
            # a sim-clock node's stamps are simulated seconds: only order is meaningful
            self._state_guard.max_age = math.inf if int(body.flags) & _LOCKSTEP else 0.5
            self._state_guard.check(msg.header, now)
        except MessageError as e:
            ctr.reject(e)
            return
        except Exception as e:  # noqa: BLE001
            ctr.reject(MessageError(Reject.MALFORMED, repr(e)))
            return
        ctr.accept()
        st = DroneState(t=body.t, x=body.x, mode=body.mode, seq=msg.header.seq, flags=int(body.flags),
                        leg_id=body.leg_id, progress=body.progress, solve_ms=body.solve_ms, escapes=body.escapes,
                        ref_seq=body.ref_seq, ref_stamp=body.ref_stamp, received=now)
        with self._cond:
            prev = self._latest
            self._latest = st
            if self._recording is not None:
                self._recording[0].append(st)
                if self._flight_cb is not None:  # under the lock: every recorded state reaches on_state
                    try:
                        self._flight_cb(st)
                    except Exception:  # noqa: BLE001
                        log.exception("on_state failed")
            # waiters poll every 10 ms anyway; waking them on every state only adds GIL traffic (a sim-clock
            # node sends several hundred states per wall second)
            if prev is None or prev.mode != st.mode or not st.lockstep:
                self._cond.notify_all()
        if st.lockstep and self._busy > 0 and not self.observer:
            self._publish_ref()
        for cb in list(self._state_cbs):
            try:
                cb(st)
            except Exception:  # noqa: BLE001 - a subscriber's bug must not stop the link
                log.exception("state callback failed")

    def _on_event(self, sample: zenoh.Sample) -> None:
        ctr = self.counters["events"]
        try:
            msg = decode(sample.payload.to_bytes(), MsgType.EVENT)
            self._event_guard.check(msg.header, msg.header.stamp)  # order only: sim or wall stamps alike
        except MessageError as e:
            ctr.reject(e)
            return
        except Exception as e:  # noqa: BLE001
            ctr.reject(MessageError(Reject.MALFORMED, repr(e)))
            return
        ctr.accept()
        b: EventMsg = msg.body
        kinds = {EventCode.TRANSITION: "transition", EventCode.COMMAND: "command", EventCode.REJECT: "reject",
                 EventCode.INFO: "info", EventCode.PATH: "path"}
        self._emit_event(LinkEvent(b.t, kinds[b.code], b.from_mode.label, b.to_mode.label, b.text))

    def _emit_event(self, ev: LinkEvent) -> None:
        with self._cond:
            if self._recording is not None:
                self._recording[1].append(ev)
            self._cond.notify_all()
        for cb in list(self._event_cbs):
            try:
                cb(ev)
            except Exception:  # noqa: BLE001
                log.exception("event callback failed")

    # ---- reference stream ------------------------------------------------------------------------------------------
    def _make_ref(self) -> tuple[RefMsg, float] | None:
        st = self._latest
        lockstep = st is not None and st.lockstep
        if lockstep != self._enc_lockstep:
            self.enc = Encoder()  # a new stamp domain (sim seconds vs monotonic) starts a new epoch
            self._enc_lockstep = lockstep
        stamp = st.t if lockstep else time.monotonic()
        path = self._path
        if self._follow and path is not None:
            leg_id = path[0]
            progress = st.progress if st is not None and st.leg_id == leg_id else 0.0
            return RefMsg(leg_id, float(progress + self.ref_window), RefFlags.FOLLOW), stamp
        return RefMsg(0, 0.0, RefFlags(0)), stamp

    def _publish_ref(self) -> None:
        if self._pub_ref is None or self._closed:
            return
        with self._pub_lock:
            made = self._make_ref()
            if made is None:
                return
            body, stamp = made
            payload = self.enc.encode(body, stamp)  # numbered even when dropped: the node sees the gap
            if self.faults.drop_refs > 0 and self._rng.random() < self.faults.drop_refs:
                self.refs_dropped += 1
                return
            try:
                self._pub_ref.put(payload)
                self.refs_sent += 1
            except Exception:  # noqa: BLE001
                log.debug("reference publish failed", exc_info=True)

    def _stream(self) -> None:
        t_next = time.monotonic()
        while not self._stop.is_set():
            st = self._latest
            if st is None:
                period = self.ref_period
                if self._onboard_tokens > 0:
                    self._publish_ref()  # wall-clock stamps until the node says which clock it runs
            elif st.lockstep:
                period = self.idle_period
                # busy: the state callback answers each state; tick only if the node went quiet
                if self._busy == 0 or time.monotonic() - st.received > self.idle_period:
                    self._publish_ref()
            else:
                period = self.ref_period
                self._publish_ref()
            t_next += period
            delay = t_next - time.monotonic()
            if delay < -period:
                t_next = time.monotonic()  # we were frozen (SIGSTOP) or starved: do not burst
                delay = 0.0
            if delay > 0:
                self._stop.wait(delay)

    # ---- public API ------------------------------------------------------------------------------------------------
    def state(self) -> DroneState | None:
        """The latest state, or None before the first one."""
        return self._latest

    def subscribe_state(self, cb: Callable[[DroneState], None]) -> Callable[[], None]:
        """Call ``cb(state)`` for every state (on a zenoh thread: keep it short). Returns an unsubscribe."""
        self._state_cbs.append(cb)
        return lambda: self._state_cbs.remove(cb) if cb in self._state_cbs else None

    def subscribe_events(self, cb: Callable[[LinkEvent], None]) -> Callable[[], None]:
        """Call ``cb(event)`` for every :class:`LinkEvent`. Returns an unsubscribe."""
        self._event_cbs.append(cb)
        return lambda: self._event_cbs.remove(cb) if cb in self._event_cbs else None

    def wait_connected(self, timeout_s: float = 10.0) -> bool:
        """Block until the onboard node's token and a state have been seen (wall seconds)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not (self._onboard_tokens > 0 and self._latest is not None):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.01))
        return True

    def wait_for(self, pred: Callable[[DroneState], bool], timeout_s: float, *, sim_timeout_s: float | None = None
                 ) -> DroneState | None:
        """Block (stepping a sim-clock node at full speed) until ``pred(state)``; None on timeout."""
        deadline = time.monotonic() + timeout_s
        self._busy += 1
        try:
            t0 = self._latest.t if self._latest is not None else None
            with self._cond:
                while True:
                    st = self._latest
                    if st is not None and pred(st):
                        return st
                    if sim_timeout_s is not None and st is not None and t0 is not None and st.t - t0 > sim_timeout_s:
                        return None
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return None
                    self._cond.wait(min(left, 0.01))
        finally:
            self._busy -= 1

    def send_path(self, waypoints: np.ndarray, *, leg_id: int = 0, timeout_s: float = 2.0) -> None:
        """Give the node leg ``leg_id`` (waypoints (M, 3) world [m]) and stream references to fly it.
        Raises :class:`PathRefused` (with the node's reason) or :class:`LinkError` (no reply)."""
        w = resample_path(_check_waypoints(waypoints))
        payload = self.enc.encode(PathMsg(int(leg_id), w), self._stamp_now())
        reply = self._query(self.keys.cmd("path"), payload, timeout_s)
        if reply is None:
            raise LinkError(f"no reply from drone {self.drone_id!r} to the path within {timeout_s} s; is the onboard "
                            "node running and connected?")
        if not reply.accepted:
            raise PathRefused(f"drone {self.drone_id!r} refused leg {leg_id}: {reply.reason}")
        self._path = (int(leg_id), ArcLengthPath(w))
        self._follow = True

    def clear_path(self) -> None:
        """Stop following the leg: the node hovers where it is."""
        self._follow = False

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply:
        """Send 'takeoff' | 'land' | 'hold' | 'abort' | 'resume'; the node's answer (never raises)."""
        if name not in COMMANDS or name == "path":
            return CommandReply(accepted=False, reason=f"unknown command {name!r}; use one of "
                                                         "takeoff, land, hold, abort, resume")
        payload = self.enc.encode(CommandMsg(arg), self._stamp_now())
        reply = self._query(self.keys.cmd(name), payload, timeout_s)
        if reply is None:
            return CommandReply(accepted=False, reason=f"no reply within {timeout_s} s (link down?)")
        return CommandReply(accepted=reply.accepted, reason=reply.reason, mode=reply.mode)

    def onboard_info(self, timeout_s: float = 2.0) -> dict | None:
        """The node's self-description: geofence, clock, mode, rejection counters (JSON dict)."""
        try:
            replies = self.session.get(self.keys.info, timeout=timeout_s)
            for r in replies:
                if r.ok is not None:
                    return json.loads(r.ok.payload.to_bytes())
        except Exception:  # noqa: BLE001
            log.debug("info query failed", exc_info=True)
        return None

    def security_summary(self, timeout_s: float = 1.0) -> dict:
        """What the link refused, on both sides: the node's refused handshakes, wrong-role sessions and rejected
        messages (None when it does not answer), and this client's own."""
        info = self.onboard_info(timeout_s)
        node = None
        if info is not None:
            node = {**info.get("security", {}),
                    "messages_rejected": {k: sum(n for r, n in c.items() if r != "accepted")
                                          for k, c in info.get("counters", {}).items()}}
        return {"onboard": node, "ground": self.guard.as_dict()}

    def link_stats(self) -> dict:
        return {"ground": {k: c.as_dict() for k, c in self.counters.items()}, "refs_sent": self.refs_sent,
                "refs_dropped": self.refs_dropped, "security": self.guard.as_dict()}

    def _stamp_now(self) -> float:
        st = self._latest
        return st.t if st is not None and st.lockstep else time.monotonic()

    def _query(self, key: str, payload: bytes, timeout_s: float) -> ReplyMsg | None:
        self._busy += 1
        try:
            replies = self.session.get(key, payload=payload, timeout=timeout_s)
            for r in replies:
                if r.ok is None:
                    continue
                try:
                    msg = decode(r.ok.payload.to_bytes(), MsgType.REPLY)
                except MessageError as e:
                    log.warning("malformed reply on %s: %s", key, e)
                    continue
                return msg.body
        except Exception:  # noqa: BLE001
            log.debug("query %s failed", key, exc_info=True)
        finally:
            self._busy -= 1
        return None

    # ---- flying a leg ----------------------------------------------------------------------------------------------
    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor: Monitor | None = None,
                 on_state: Callable[[DroneState], None] | None = None, leg_id: int | None = None,
                 auto_resume: bool = True, goal_tolerance: float = 0.15, stall_timeout_s: float = 6.0,
                 hold_timeout_s: float = 6.0) -> FlightResult:
        """Fly one leg and watch it. Takes off first when the drone is on the floor.

        Args:
            waypoints: (M, 3) world [m].
            timeout_s: limit on the node's clock [s] (simulated seconds on a sim node); a wall-clock guard of
                timeout_s + 10 s also applies.
            monitor: ``monitor(state) -> None | 'reached' | 'stalled' | 'failed:<why>'``; when given it alone
                decides reached/stalled; otherwise reached = within ``goal_tolerance`` of the last waypoint and
                slower than 0.3 m/s, stalled = < 5 cm progress in ``stall_timeout_s``.
            on_state: called with every state of the flight (on the zenoh thread; keep it short). ``monitor`` is
                called from this thread on the latest state whenever one arrived (it may skip states).
            auto_resume: after a failsafe hold (not an operator's), send ``resume`` once the link and the state
                are fresh again — the ground "asking to resume" of the watchdog chain.
        Returns:
            :class:`FlightResult`; 'failsafe' when the node landed or held for longer than ``hold_timeout_s``
            or the link was lost for good, 'aborted' after an abort command.
        """
        flight = _LegFlight(self, next(self._leg_ids) if leg_id is None else int(leg_id), timeout_s=timeout_s,
                            monitor=monitor, auto_resume=auto_resume, goal_tolerance=goal_tolerance,
                            stall_timeout_s=stall_timeout_s, hold_timeout_s=hold_timeout_s)
        try:
            w = _check_waypoints(waypoints)
        except PathRefused as e:
            return flight.finish((FlightStatus.FAILED, str(e)))
        with self._cond:
            self._recording = (flight.states, flight.events)
            self._flight_cb = on_state
        self._busy += 1
        try:
            return flight.finish(flight.connect() or flight.take_off() or flight.send(w) or flight.watch())
        finally:
            self._busy -= 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        try:
            if self._token is not None:
                self._token.undeclare()
            for ent in (self._sub_state, self._sub_events, self._sub_alive, self._pub_ref):
                if ent is not None:
                    ent.undeclare()
        except Exception:  # noqa: BLE001
            pass
        self.guard.close()
        if self._own_session:
            try:
                self.session.close()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self) -> "DroneClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _last_cause(events: list[LinkEvent]) -> str:
    """The cause the node gave for its latest mode change."""
    for e in reversed(events):
        if e.kind == "transition":
            return e.text
    return ""


def _monitor_verdict(said: str | None) -> Verdict | None:
    if said == "reached":
        return FlightStatus.REACHED, "monitor: reached"
    if said == "stalled":
        return FlightStatus.STALLED, "monitor: stalled"
    if isinstance(said, str) and said.startswith("failed"):
        return FlightStatus.FAILED, said.partition(":")[2] or "monitor: failed"
    return None


@dataclass
class _LegFlight:
    """One leg flown by :meth:`DroneClient.fly_path`: its settings, what it recorded, and what the watch loop
    remembers between states.

    Phases, each returning None to go on or the :data:`Verdict` that ends the flight: :meth:`connect` ->
    :meth:`take_off` (only when on the floor) -> :meth:`send` the path -> :meth:`watch` each new state
    (monitor, goal, failsafe hold / resume, link, time) -> :meth:`finish` builds the :class:`FlightResult`.
    A part of the client, kept apart so one leg's memory does not live on the client: it waits on the client's
    condition and records into the client's recording directly.
    """

    client: DroneClient
    leg: int
    timeout_s: float
    monitor: Monitor | None
    auto_resume: bool
    goal_tolerance: float
    stall_timeout_s: float
    hold_timeout_s: float
    t_wall0: float = field(default_factory=time.monotonic)
    states: list[DroneState] = field(default_factory=list)
    events: list[LinkEvent] = field(default_factory=list)
    resumes: int = 0
    start: DroneState | None = None      # the state the flight connected on
    goal: np.ndarray | None = None
    wall_deadline: float = math.inf
    seen_seq: int = -1                   # the last state judged
    last_resume: float = -math.inf       # monotonic time of the last resume sent
    hold_since: float | None = None      # node time the current hold began
    lost_since: float | None = None      # monotonic time the onboard token went away
    best_progress: float = -math.inf     # [m] along the leg, and its node time
    best_progress_t: float = 0.0

    # ---- phases --------------------------------------------------------------------------------------------
    def connect(self) -> Verdict | None:
        c = self.client
        if not c.wait_connected(min(10.0, self.timeout_s + 10.0)):
            return FlightStatus.FAILED, f"no onboard node {c.drone_id!r} on the link"
        self.start = c.state()
        self.best_progress_t = self.start.t
        return None

    def take_off(self) -> Verdict | None:
        if self.start.mode is not Mode.LANDED:
            return None
        rep = self.client.command("takeoff", timeout_s=TAKEOFF_REPLY_S)
        if not rep.accepted:
            return FlightStatus.FAILED, f"take-off refused: {rep.reason}"
        if self.client.wait_for(lambda s: s.mode in TAKEN_OFF, self.timeout_s + WALL_GUARD_S,
                                sim_timeout_s=self.timeout_s) is None:
            return FlightStatus.TIMEOUT, "take-off did not finish in time"
        return None

    def send(self, waypoints: np.ndarray) -> Verdict | None:
        try:
            self.client.send_path(waypoints, leg_id=self.leg)
        except (PathRefused, LinkError) as e:
            return FlightStatus.FAILED, str(e)
        self.goal = waypoints[-1]
        self.wall_deadline = time.monotonic() + self.timeout_s + WALL_GUARD_S
        return None

    def watch(self) -> Verdict:
        """Judge every new state (and, while the link is down, keep judging the last one) until a verdict.
        The client's condition is held only while waiting: judging may send commands."""
        c = self.client
        with c._cond:
            while True:
                c._cond.wait(0.01)
                st = c._latest
                if st is None or (st.seq == self.seen_seq and c.onboard_alive):
                    if time.monotonic() > self.wall_deadline:
                        return self._wall_guard()
                    continue
                new = st.seq != self.seen_seq
                self.seen_seq = st.seq
                c._cond.release()
                try:
                    verdict = self.judge(st, new)
                finally:
                    c._cond.acquire()
                if verdict is not None:
                    return verdict

    def finish(self, verdict: Verdict) -> FlightResult:
        status, reason = verdict
        c, states = self.client, self.states
        with c._cond:
            c._recording = None
            c._flight_cb = None
        if status in (FlightStatus.REACHED, FlightStatus.STALLED, FlightStatus.TIMEOUT, FlightStatus.FAILED):
            c.clear_path()  # aborted / failsafe: the node is holding or landing; leave its leg alone
        escapes = max((s.escapes for s in states if s.leg_id == self.leg), default=0)
        return FlightResult(status=status, reason=reason, t=np.array([s.t for s in states]),
                            states=np.array([s.x for s in states]).reshape(-1, 13), events=list(self.events),
                            collided=any(s.collided for s in states), replans=escapes, resumes=self.resumes,
                            leg_id=self.leg, wall_s=time.monotonic() - self.t_wall0)

    # ---- judging one state ---------------------------------------------------------------------------------
    def judge(self, st: DroneState, new: bool) -> Verdict | None:
        said = self._ask_monitor(st) if new else None
        if any(e.kind == "command" and e.text.startswith("abort accepted") for e in self.events):
            return FlightStatus.ABORTED, "abort command accepted by the node"
        return (_monitor_verdict(said) or self._at_goal_or_stalled(st) or self._failsafe(st) or self._link_lost()
                or self._out_of_time(st))

    def _ask_monitor(self, st: DroneState) -> str | None:
        if self.monitor is None:
            return None
        try:
            return self.monitor(st)
        except Exception as e:  # noqa: BLE001 - a monitor's bug ends the leg, not the link
            return f"failed:monitor raised {type(e).__name__}: {e}"

    def _at_goal_or_stalled(self, st: DroneState) -> Verdict | None:
        """The client's own judgement, used only without a monitor."""
        if self.monitor is not None or st.leg_id != self.leg or st.mode not in IN_LEG:
            return None
        if np.linalg.norm(st.p - self.goal) < self.goal_tolerance and np.linalg.norm(st.v) < 0.3:
            return FlightStatus.REACHED, f"within {self.goal_tolerance} m of the goal"
        if st.progress > self.best_progress + 0.05:
            self.best_progress, self.best_progress_t = st.progress, st.t
        elif st.t - self.best_progress_t > self.stall_timeout_s:
            return FlightStatus.STALLED, f"no progress for {self.stall_timeout_s:.0f} s at s = {st.progress:.2f} m"
        return None

    def _failsafe(self, st: DroneState) -> Verdict | None:
        if st.mode in LANDING:
            return FlightStatus.FAILSAFE, f"node is {st.mode.label}: {_last_cause(self.events)}"
        if st.mode is Mode.HOLD:
            return self._hold(st)
        if st.mode is not Mode.DESCEND:  # a blind descent usually ends in a hold: it does not restart the count
            self.hold_since = None
        return None

    def _hold(self, st: DroneState) -> Verdict | None:
        """A failsafe hold: ask to resume while it is safe to, give up when it lasts too long."""
        self.hold_since = st.t if self.hold_since is None else self.hold_since
        if self._may_resume(st):
            self._resume(st)
        if st.t - self.hold_since > self.hold_timeout_s:
            return FlightStatus.FAILSAFE, f"held for {self.hold_timeout_s:.0f} s: {_last_cause(self.events)}"
        return None

    def _may_resume(self, st: DroneState) -> bool:
        c = self.client
        operator = _last_cause(self.events) == "hold commanded"  # an operator's hold is theirs to end
        fresh = c.onboard_alive and (st.lockstep or time.monotonic() - st.received < FRESH_STATE_S)
        return (self.auto_resume and not operator and fresh and not st.state_stale
                and time.monotonic() - self.last_resume > RESUME_EVERY_S)

    def _resume(self, st: DroneState) -> None:
        c = self.client
        self.last_resume = time.monotonic()
        rep = c.command("resume", timeout_s=1.0)
        if rep.accepted:
            self.resumes += 1
            to = rep.mode.label if rep.mode is not None else ""
            c._emit_event(LinkEvent(st.t, "link", Mode.HOLD.label, to, "resume sent: " + rep.reason))

    def _link_lost(self) -> Verdict | None:
        if self.client.onboard_alive:
            self.lost_since = None
            return None
        self.lost_since = time.monotonic() if self.lost_since is None else self.lost_since
        if time.monotonic() - self.lost_since > LINK_LOST_AFTER_S:
            return FlightStatus.FAILSAFE, f"onboard liveliness lost for {LINK_LOST_AFTER_S:.0f} s"
        return None

    def _out_of_time(self, st: DroneState) -> Verdict | None:
        if st.t - self.start.t > self.timeout_s:
            return FlightStatus.TIMEOUT, f"leg not done after {self.timeout_s:.0f} s"
        if time.monotonic() > self.wall_deadline:
            return self._wall_guard()
        return None

    def _wall_guard(self) -> Verdict:
        return FlightStatus.TIMEOUT, f"wall-clock guard: {self.timeout_s + WALL_GUARD_S:.0f} s"


# ---- CLI: a ground process (fault-injection tests, manual flights) -----------------------------------------------

def _parse_path(text: str) -> np.ndarray:
    try:
        return np.array([[float(v) for v in p.split(",")] for p in text.split(";") if p.strip()])
    except ValueError:
        raise SystemExit(f"--path must look like 'x,y,z;x,y,z', got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drone_link.ground", description="fly one leg from a ground process")
    ap.add_argument("--drone-id", default="drone0")
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--path", required=True, help="waypoints 'x,y,z;x,y,z;...' [m]")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--drop-refs", type=float, default=0.0, help="fraction of references to drop (fault injection)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-auto-resume", action="store_true")
    add_certificate_arguments(ap)
    args = ap.parse_args(argv)
    try:
        security = security_from_args(args, "ground", args.drone_id)
        client = DroneClient(args.drone_id, connect=args.connect, listen=args.listen,
                             faults=LinkFaults(drop_refs=args.drop_refs, seed=args.seed), security=security,
                             log_tap=ZenohLogTap.install() if security is not None else None)
    except ValueError as e:  # fail closed: no certificates beyond loopback, unusable certificate files
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        print(json.dumps({"event": "ready"}), flush=True)
        res = client.fly_path(_parse_path(args.path), timeout_s=args.timeout, auto_resume=not args.no_auto_resume)
        out = res.summary()
        out.update(final_state=res.states[-1].tolist() if len(res.states) else None,
                   refs_sent=client.refs_sent, refs_dropped=client.refs_dropped, counters=client.link_stats())
        print(json.dumps(out), flush=True)
        return 0 if res.status is FlightStatus.REACHED else 1
    finally:
        client.close()


if __name__ == "__main__":
    sys.exit(main())
