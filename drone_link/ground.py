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
from dataclasses import dataclass
from typing import Callable

import numpy as np
import zenoh
from pydantic import BaseModel

from control.reference import ArcLengthPath
from drone_link.keys import COMMANDS, Keys
from drone_link.messages import (
    MAX_PATH_POINTS,
    CommandMsg,
    Encoder,
    EventCode,
    EventMsg,
    MessageError,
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
from drone_link.session import REF_QOS, open_session

log = logging.getLogger(__name__)


class LinkError(RuntimeError):
    """The link could not do what was asked (no onboard node, no reply)."""


class PathRefused(ValueError):
    """The onboard node refused a path; the message says why (e.g. a waypoint outside the geofence)."""


@dataclass(frozen=True)
class DroneState:
    """One state message. t: node time [s] (simulated time on a sim-clock node); x: (13,) [p, v, q(w,x,y,z), ω];
    mode: watchdog mode ('landed', 'takeoff', 'hover', 'track', 'coast', 'hold', 'land', 'descend'); seq: message
    number; progress: arc length flown along leg ``leg_id`` [m]; received: ground monotonic time of arrival."""

    t: float
    x: np.ndarray
    mode: str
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
        return bool(self.flags & StateFlags.COLLIDED)

    @property
    def stalled(self) -> bool:
        return bool(self.flags & StateFlags.STALLED)

    @property
    def airborne(self) -> bool:
        return bool(self.flags & StateFlags.AIRBORNE)

    @property
    def lockstep(self) -> bool:
        return bool(self.flags & StateFlags.LOCKSTEP)

    @property
    def state_stale(self) -> bool:
        return bool(self.flags & StateFlags.STATE_STALE)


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
    """Answer of the onboard node to a command."""

    accepted: bool
    reason: str
    mode: str = ""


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
    """

    def __init__(self, drone_id: str = "drone0", *, connect: list[str] | None = None, listen: list[str] | None = None,
                 session=None, observer: bool = False, ref_window: float = 1.0, ref_rate_hz: float = 100.0,
                 idle_rate_hz: float = 20.0, faults: LinkFaults | None = None) -> None:
        self.keys = Keys(drone_id)
        self.drone_id = drone_id
        self.observer = observer
        self.ref_window = ref_window
        self.ref_period = 1.0 / ref_rate_hz
        self.idle_period = 1.0 / idle_rate_hz
        self.faults = faults or LinkFaults()
        self._rng = np.random.default_rng(self.faults.seed)
        self._own_session = session is None
        self.session = session if session is not None else open_session(listen=listen, connect=connect)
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
        self._sub_state = s.declare_subscriber(k.state, self._on_state)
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
        mode = st.mode if st is not None else ""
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
            self._state_guard.max_age = math.inf if body.flags & StateFlags.LOCKSTEP else 0.5
            self._state_guard.check(msg.header, now)
        except MessageError as e:
            ctr.reject(e)
            return
        except Exception as e:  # noqa: BLE001
            ctr.reject(MessageError(Reject.MALFORMED, repr(e)))
            return
        ctr.accept()
        st = DroneState(t=body.t, x=body.x, mode=body.mode.label, seq=msg.header.seq, flags=int(body.flags),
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
        return CommandReply(accepted=reply.accepted, reason=reply.reason, mode=reply.mode.label)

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

    def link_stats(self) -> dict:
        return {"ground": {k: c.as_dict() for k, c in self.counters.items()}, "refs_sent": self.refs_sent,
                "refs_dropped": self.refs_dropped}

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
    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor=None, on_state=None,
                 leg_id: int | None = None, auto_resume: bool = True, goal_tolerance: float = 0.15,
                 stall_timeout_s: float = 6.0, hold_timeout_s: float = 6.0) -> FlightResult:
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
        t_wall0 = time.monotonic()
        leg = next(self._leg_ids) if leg_id is None else int(leg_id)
        states: list[DroneState] = []
        events: list[LinkEvent] = []
        resumes = 0

        def finish(status: str, reason: str) -> FlightResult:
            status = FlightStatus(status)
            with self._cond:
                self._recording = None
                self._flight_cb = None
            if status in ("reached", "stalled", "timeout", "failed"):
                self.clear_path()
            escapes = max((s.escapes for s in states if s.leg_id == leg), default=0)
            return FlightResult(status=status, reason=reason,
                                t=np.array([s.t for s in states]), states=np.array([s.x for s in states]).reshape(-1, 13),
                                events=list(events), collided=any(s.collided for s in states), replans=escapes,
                                resumes=resumes, leg_id=leg, wall_s=time.monotonic() - t_wall0)

        try:
            w = _check_waypoints(waypoints)
        except PathRefused as e:
            return finish("failed", str(e))
        with self._cond:
            self._recording = (states, events)
            self._flight_cb = on_state
        self._busy += 1
        try:
            if not self.wait_connected(min(10.0, timeout_s + 10.0)):
                return finish("failed", f"no onboard node {self.drone_id!r} on the link")
            st = self._latest
            t_start = st.t
            if st.mode == "landed":
                rep = self.command("takeoff")
                if not rep.accepted:
                    return finish("failed", f"take-off refused: {rep.reason}")
                if self.wait_for(lambda s: s.mode in ("hover", "track", "hold"), timeout_s + 10.0,
                                 sim_timeout_s=timeout_s) is None:
                    return finish("timeout", "take-off did not finish in time")
            try:
                self.send_path(w, leg_id=leg)
            except (PathRefused, LinkError) as e:
                return finish("failed", str(e))
            goal = w[-1]
            wall_deadline = time.monotonic() + timeout_s + 10.0
            last_resume = -math.inf
            hold_since: float | None = None
            lost_since: float | None = None
            best_progress, best_progress_t = -math.inf, t_start
            seen_seq = -1
            with self._cond:
                while True:
                    self._cond.wait(0.01)
                    st = self._latest
                    if st is None or st.seq == seen_seq and self.onboard_alive:
                        if time.monotonic() > wall_deadline:
                            return finish("timeout", f"wall-clock guard: {timeout_s + 10:.0f} s")
                        continue
                    new = st.seq != seen_seq
                    seen_seq = st.seq
                    self._cond.release()
                    try:
                        verdict = None
                        if monitor is not None and new:
                            try:
                                verdict = monitor(st)
                            except Exception as e:  # noqa: BLE001
                                verdict = f"failed:monitor raised {type(e).__name__}: {e}"
                        if any(e.kind == "command" and e.text.startswith("abort accepted") for e in events):
                            return finish("aborted", "abort command accepted by the node")
                        if verdict == "reached":
                            return finish("reached", "monitor: reached")
                        if verdict == "stalled":
                            return finish("stalled", "monitor: stalled")
                        if isinstance(verdict, str) and verdict.startswith("failed"):
                            return finish("failed", verdict.partition(":")[2] or "monitor: failed")
                        in_leg = st.leg_id == leg and st.mode in ("track", "coast", "hover")
                        if monitor is None and in_leg:
                            if (np.linalg.norm(st.p - goal) < goal_tolerance and np.linalg.norm(st.v) < 0.3):
                                return finish("reached", f"within {goal_tolerance} m of the goal")
                            if st.progress > best_progress + 0.05:
                                best_progress, best_progress_t = st.progress, st.t
                            elif st.t - best_progress_t > stall_timeout_s:
                                return finish("stalled", f"no progress for {stall_timeout_s:.0f} s at "
                                                         f"s = {st.progress:.2f} m")
                        if st.mode in ("land", "landed"):
                            return finish("failsafe", f"node is {st.mode}: {self._last_cause(events)}")
                        if st.mode == "hold":
                            hold_since = st.t if hold_since is None else hold_since
                            operator = self._last_cause(events) == "hold commanded"
                            fresh = self.onboard_alive and (st.lockstep or time.monotonic() - st.received < 0.2)
                            if (auto_resume and not operator and fresh and not st.state_stale
                                    and time.monotonic() - last_resume > 0.3):
                                last_resume = time.monotonic()
                                rep = self.command("resume", timeout_s=1.0)
                                if rep.accepted:
                                    resumes += 1
                                    self._emit_event(LinkEvent(st.t, "link", "hold", rep.mode, "resume sent: "
                                                               + rep.reason))
                            if st.t - hold_since > hold_timeout_s:
                                return finish("failsafe", f"held for {hold_timeout_s:.0f} s: "
                                                          f"{self._last_cause(events)}")
                        elif st.mode != "descend":
                            hold_since = None
                        if not self.onboard_alive:
                            lost_since = time.monotonic() if lost_since is None else lost_since
                            if time.monotonic() - lost_since > 2.0:
                                return finish("failsafe", "onboard liveliness lost for 2 s")
                        else:
                            lost_since = None
                        if st.t - t_start > timeout_s:
                            return finish("timeout", f"leg not done after {timeout_s:.0f} s")
                        if time.monotonic() > wall_deadline:
                            return finish("timeout", f"wall-clock guard: {timeout_s + 10:.0f} s")
                    finally:
                        self._cond.acquire()
        finally:
            self._busy -= 1

    @staticmethod
    def _last_cause(events: list[LinkEvent]) -> str:
        for e in reversed(events):
            if e.kind == "transition":
                return e.text
        return ""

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
        if self._own_session:
            try:
                self.session.close()
            except Exception:  # noqa: BLE001
                pass

    def __enter__(self) -> "DroneClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---- simulated drone on loopback -------------------------------------------------------------------------------

class SimDroneHandle:
    """A simulated drone and a connected :class:`DroneClient`. ``stop()`` ends both."""

    def __init__(self, client: DroneClient, *, node=None, process=None, endpoint: str = "", session=None) -> None:
        self.client = client
        self.session = session
        self.node = node
        self.process = process
        self.endpoint = endpoint

    def true_state(self) -> np.ndarray | None:
        """The plant's ground-truth state (in-process only; for benchmarks, never for control)."""
        return None if self.node is None else self.node.vehicle.true_state()

    @property
    def collided(self) -> bool:
        if self.node is not None:
            return bool(self.node.vehicle.collided)
        st = self.client.state()
        return bool(st is not None and st.collided)

    def stop(self) -> None:
        try:
            self.client.close()
        finally:
            if self.node is not None:
                self.node.stop()
            if self.session is not None:
                try:
                    self.session.close()
                except Exception:  # noqa: BLE001
                    pass
            if self.process is not None:
                import signal

                if self.process.poll() is None:
                    self.process.send_signal(signal.SIGTERM)
                    try:
                        self.process.wait(5.0)
                    except Exception:  # noqa: BLE001
                        self.process.kill()

    def __enter__(self) -> "SimDroneHandle":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_sim_drone(scene, start_xyz, *, drone_id: str = "drone0", clock: str = "sim", seed: int = 0,
                    plant_config=None, mocap=None, in_process: bool = True, connect_timeout_s: float = 60.0,
                    mocap_dropouts: list[tuple[float, float]] | None = None, faults: LinkFaults | None = None,
                    start_yaw: float = 0.0) -> SimDroneHandle:
    """An onboard node flying the simulated vehicle in ``scene`` from ``start_xyz`` [m] (z < 0.1: on the floor),
    heading ``start_yaw`` [rad], linked over zenoh on a free loopback port, and a connected client
    (``handle.client``).

    ``in_process=True`` runs the node in a thread of this process; ``False`` starts the
    ``agentic-diffusion onboard --sim`` subprocess (then ``plant_config``/``mocap`` objects cannot be passed:
    the process builds its defaults; ``mocap_dropouts`` still can).
    """
    from drone_link.session import loopback_endpoint

    endpoint = loopback_endpoint()
    if in_process:
        from drone_link.onboard import build_sim_node
        from drone_link.session import open_session

        # One zenoh session for both sides: samples are delivered inside the process, in the publisher's
        # thread, with no socket and no thread hand-over per step (what makes the sim clock fast). It still
        # listens on loopback, so other processes (dashboard, observers) can join the link.
        session = open_session(listen=[endpoint])
        node = build_sim_node(scene, start_xyz, drone_id=drone_id, clock=clock, seed=seed, plant_config=plant_config,
                              mocap=mocap, session=session, mocap_dropouts=mocap_dropouts,
                              start_yaw=start_yaw).start()
        client = DroneClient(drone_id, session=session, faults=faults)
        handle = SimDroneHandle(client, node=node, endpoint=endpoint, session=session)
    else:
        proc = spawn_onboard(scene, start_xyz, drone_id=drone_id, clock=clock, seed=seed, listen=endpoint,
                             mocap_dropouts=mocap_dropouts, extra=[f"--start-yaw={float(start_yaw):.6f}"])
        client = DroneClient(drone_id, connect=[endpoint], faults=faults)
        handle = SimDroneHandle(client, process=proc, endpoint=endpoint)
    if not client.wait_connected(connect_timeout_s):
        handle.stop()
        raise LinkError(f"simulated drone {drone_id!r} did not come up on {endpoint} within {connect_timeout_s} s")
    return handle


def spawn_onboard(scene, start_xyz, *, drone_id: str, clock: str, seed: int, listen: str,
                  mocap_dropouts=None, extra: list[str] | None = None):
    """Start ``agentic-diffusion onboard --sim`` as a subprocess (scene passed as a JSON file; its output goes to
    ``proc.log_path``)."""
    import os
    import subprocess
    import tempfile
    from pathlib import Path

    fd, scene_file = tempfile.mkstemp(prefix="ad_scene_", suffix=".json")
    with os.fdopen(fd, "w") as f:
        f.write(scene.model_dump_json())
    repo_root = str(Path(__file__).resolve().parents[1])
    cmd = [sys.executable, "-m", "server.cli", "onboard", "--sim", "--drone-id", drone_id, "--listen", listen,
           "--clock", clock, "--seed", str(seed), "--scene", scene_file,
           "--start=" + ",".join(f"{v:.4f}" for v in np.asarray(start_xyz, float).reshape(3))]
    for a, b in mocap_dropouts or []:
        cmd += [f"--mocap-dropout={a}:{b}"]
    cmd += list(extra or [])
    env = dict(os.environ)
    env["PYTHONPATH"] = repo_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    # output to a log file, never a pipe nobody reads (a full pipe would block the node mid-flight)
    log_path = scene_file[:-5] + ".log"
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen(cmd, cwd=repo_root, env=env, stdout=log_file, stderr=subprocess.STDOUT, text=True)
    proc.log_path = log_path  # type: ignore[attr-defined]
    return proc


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
    args = ap.parse_args(argv)
    client = DroneClient(args.drone_id, connect=args.connect, listen=args.listen,
                         faults=LinkFaults(drop_refs=args.drop_refs, seed=args.seed))
    try:
        print(json.dumps({"event": "ready"}), flush=True)
        res = client.fly_path(_parse_path(args.path), timeout_s=args.timeout, auto_resume=not args.no_auto_resume)
        out = res.summary()
        out.update(final_state=res.states[-1].tolist() if len(res.states) else None,
                   refs_sent=client.refs_sent, refs_dropped=client.refs_dropped, counters=client.link_stats())
        print(json.dumps(out), flush=True)
        return 0 if res.status == "reached" else 1
    finally:
        client.close()


if __name__ == "__main__":
    sys.exit(main())
