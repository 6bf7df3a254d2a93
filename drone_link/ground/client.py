"""Ground side of one drone's link: send a leg, stream its references, watch state and events, command.

    client = DroneClient("drone0", connect=["tcp/192.168.1.20:7447"])
    result = client.fly_path(waypoints, timeout_s=30)        # (M, 3) world [m]
    result.status, result.states[-1], result.events

How a leg is flown (the per-leg state machine is :class:`drone_link.ground.leg_flight.LegFlight`):
1. ``send_path`` hands the whole leg to the node through the ``cmd/path`` queryable (reliable, answered:
   refused with the reason when it leaves the geofence or is malformed).
2. The client then streams references on ``ref``: (leg_id, s_auth, FOLLOW) — "fly this leg, not past arc
   length s_auth", with s_auth = the node's reported progress + ``ref_window``. The stream is the heartbeat
   the onboard watchdog times; when it stops the node coasts to s_auth, then holds, then lands.
3. Against a wall-clock node the stream runs at 100 Hz. Against a simulated-clock node (state flag LOCKSTEP)
   simulated time advances only with the ground: whoever waits on the drone (:meth:`wait_for`, a leg's watch
   loop) judges each state, which is then answered with one reference, and the node steps once per
   answered state. The judging runs where the state arrives (:meth:`judging`: on the node's own thread when both
   sides share a process), so a step costs no thread hand-over. The same seed gives the same flight at any
   machine load; while nobody waits, time stands still and an idle simulated drone costs nothing.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import zenoh

from control.reference import ArcLengthPath
from drone_link.drone import (
    CommandReply,
    FlightMonitor,
    FlightResult,
    FlightStatus,
    LinkError,
    LinkEvent,
    PathRefused,
    Telemetry,
)
from drone_link.ground.fleet_clock import FleetClock
from drone_link.ground.leg_flight import LegFlight
from drone_link.transport.link_guard import LinkGuard, ZenohLogTap
from drone_link.transport.presence import Presence
from drone_link.transport.security import LinkSecurity
from drone_link.transport.session import REF_QOS, direct_callback, open_session
from drone_link.wire.keys import COMMAND_BY_NAME, Keys
from drone_link.wire.messages import (
    MAX_PATH_POINTS,
    Command,
    CommandMsg,
    Encoder,
    EventMsg,
    MsgType,
    Outcome,
    PathMsg,
    RefFlags,
    RefMsg,
    RejectCounter,
    ReplyMsg,
    StateMsg,
    StreamGuard,
    receive,
)

log = logging.getLogger(__name__)

WALL_STATE_MAX_AGE_S = 0.5  # a wall-clock node's state older than this on arrival is stale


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


def check_waypoints(waypoints) -> np.ndarray:
    """``waypoints`` as a finite (M, 3) float array, or :class:`PathRefused` saying what is wrong."""
    try:
        w = np.asarray(waypoints, dtype=float)
    except (TypeError, ValueError):
        raise PathRefused("waypoints must be a numeric (M, 3) array of world x, y, z [m]") from None
    if w.ndim != 2 or w.shape[1] != 3 or len(w) < 1:
        raise PathRefused(f"waypoints must have shape (M, 3) with M >= 1, got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise PathRefused("waypoints contain NaN/inf; check the planner output")
    return w


class ReferenceStream:
    """The references one client sends: which leg to fly (or none), numbered per stamp domain (simulated seconds
    or wall monotonic: a change of domain starts a new epoch), with reference drops injected for tests."""

    def __init__(self, publisher, ref_window: float, faults: LinkFaults) -> None:
        self._pub = publisher
        self.ref_window = ref_window
        self.faults = faults
        self._rng = np.random.default_rng(faults.seed)
        self._lock = threading.Lock()
        self._enc = Encoder()
        self._lockstep: bool | None = None
        self._leg: int | None = None  # the leg to follow, None: hover
        self.sent = 0
        self.dropped = 0

    @property
    def epoch(self) -> int:
        return self._enc.epoch

    def follow(self, leg_id: int | None) -> None:
        self._leg = leg_id

    def publish(self, latest: Telemetry | None) -> None:
        """One reference for the node's state ``latest`` (stamped with its simulated time on a sim node)."""
        with self._lock:
            lockstep = latest is not None and latest.lockstep
            if lockstep != self._lockstep:
                self._enc, self._lockstep = Encoder(), lockstep
            stamp = latest.t if lockstep else time.monotonic()
            leg = self._leg
            if leg is None:
                body = RefMsg(0, 0.0, RefFlags(0))
            else:
                progress = latest.progress if latest is not None and latest.leg_id == leg else 0.0
                body = RefMsg(leg, float(progress + self.ref_window), RefFlags.FOLLOW)
            payload = self._enc.encode(body, stamp)  # numbered even when dropped: the node sees the gap
            if self.faults.drop_refs > 0 and self._rng.random() < self.faults.drop_refs:
                self.dropped += 1
                return
            try:
                self._pub.put(payload)
                self.sent += 1
            except Exception:  # noqa: BLE001 - a closed session on shutdown
                log.debug("reference publish failed", exc_info=True)


class Lockstep:
    """Who steps a sim-clock node: the waiters' judges, each run on every state where it arrives. A state is
    answered (the node takes its next step) once every judge has let it go: at once when all return True, else
    when the waiters whose judges held it call :meth:`DroneClient.release`. ``answered``: the t of the last state
    answered; a repeat of it (the answer was lost) is answered again without judging. ``fleet``: the clock shared
    with other drones' clients, which answers them all together (:mod:`drone_link.ground.fleet_clock`)."""

    def __init__(self, fleet: FleetClock | None = None) -> None:
        self.judges: list[Callable[[Telemetry], bool]] = []
        self.holding: set[int] = set()  # ids of the judges that held the latest state
        self.answered: float | None = None
        self.fleet = fleet
        self.busy = 0  # flights in progress: between their phases (no judge yet) the drone is not idle


@dataclass
class Recording:
    """What one flight heard: every state and event while it lasted; ``on_state`` is called with each state."""

    on_state: Callable[[Telemetry], None] | None = None
    states: list[Telemetry] = field(default_factory=list)
    events: list[LinkEvent] = field(default_factory=list)


class DroneClient:
    """Ground side of one drone's link.

    Args:
        drone_id: the drone's key chunk.
        connect / listen: zenoh endpoints (e.g. ``["tcp/192.168.1.20:7447"]``); ignored with ``session``.
        session: an open zenoh session to share (it is not closed by :meth:`close`).
        observer: watch only: no liveliness token, no reference stream (dashboards, tests).
        ref_window: [m] how far past the reported progress each reference authorises the node to fly.
        faults: :class:`LinkFaults` to inject (tests, benchmarks).
        security: the ground :class:`~drone_link.transport.security.LinkSecurity` (mutual TLS + access control;
            required for endpoints beyond loopback); log_tap: count refused TLS handshakes from zenoh's log (CLI
            process only).
        mode: ``"peer"`` (default) or ``"client"``: ``connect`` is a fleet's router (``agentic-diffusion router``;
            ``security`` then ``.through_router()``).
        fleet_clock: a :class:`~drone_link.ground.fleet_clock.FleetClock` shared with the other drones' clients:
            one simulated clock for them all (sim-clock nodes).
    """

    def __init__(self, drone_id: str = "drone0", *, connect: list[str] | None = None, listen: list[str] | None = None,
                 session=None, observer: bool = False, ref_window: float = 1.0, ref_rate_hz: float = 100.0,
                 faults: LinkFaults | None = None, security: LinkSecurity | None = None,
                 log_tap: ZenohLogTap | None = None, mode: str = "peer", fleet_clock: FleetClock | None = None
                 ) -> None:
        self.keys = Keys(drone_id)
        self.ref_period = 1.0 / ref_rate_hz
        self._own_session = session is None
        self.session = session if session is not None else open_session(listen=listen, connect=connect,
                                                                          security=security, mode=mode)
        self.guard = LinkGuard(self.session, security, tap=log_tap)
        self.enc = Encoder()  # commands and paths
        self.counters = {"state": RejectCounter(), "events": RejectCounter()}
        self._guards = {"state": StreamGuard(max_age=WALL_STATE_MAX_AGE_S), "events": StreamGuard(max_age=5.0)}
        self._cond = threading.Condition(threading.RLock())
        self._latest: Telemetry | None = None
        self._listeners: dict[str, list[Callable]] = {"state": [], "events": []}
        self._recording: Recording | None = None
        self._lockstep = Lockstep(fleet_clock)
        if fleet_clock is not None:
            fleet_clock.attach(self)
        self.onboard = Presence()
        self._closed = False
        self._leg_ids = itertools.count(1)
        s, k = self.session, self.keys
        self._entities = [s.declare_subscriber(k.state, direct_callback(self._on_state)),
                          s.declare_subscriber(k.events, self._on_event),
                          s.liveliness().declare_subscriber(k.alive_onboard, self._on_onboard_alive, history=True)]
        self._refs: ReferenceStream | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if not observer:
            pub = s.declare_publisher(k.ref, **REF_QOS)
            self._entities += [pub, s.liveliness().declare_token(k.alive_ground)]
            self._refs = ReferenceStream(pub, ref_window, faults or LinkFaults())
            self._thread = threading.Thread(target=self._stream, name=f"ref-stream-{drone_id}", daemon=True)
            self._thread.start()

    @property
    def drone_id(self) -> str:
        return self.keys.drone_id

    @property
    def observer(self) -> bool:
        return self._refs is None

    @property
    def onboard_alive(self) -> bool:
        return self.onboard.alive

    @property
    def refs_sent(self) -> int:
        return self._refs.sent if self._refs is not None else 0

    @property
    def refs_dropped(self) -> int:
        return self._refs.dropped if self._refs is not None else 0

    @property
    def ref_epoch(self) -> int:
        """The epoch of the reference stream's current stamp domain (0 for an observer)."""
        return self._refs.epoch if self._refs is not None else 0

    # ---- incoming --------------------------------------------------------------------------------------------------
    @property
    def onboard_gone(self) -> bool:
        """The onboard node was seen and its liveliness token is gone (killed, crashed, its link lost)."""
        return self.onboard.gone

    def _on_onboard_alive(self, sample: zenoh.Sample) -> None:
        text = "onboard liveliness token seen" if self.onboard.update(sample) else "onboard liveliness lost"
        st = self._latest
        mode = st.mode.label if st is not None else ""
        self.note(LinkEvent(st.t if st is not None else 0.0, "link", mode, mode, text))
        if self.onboard.gone and self._lockstep.fleet is not None:
            self._lockstep.fleet.member_lost()  # the rest of the fleet must not wait on a node that is gone

    def _on_state(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        guard = self._guards["state"]
        # a sim-clock node's stamps are simulated seconds: only their order means something
        prev = self._latest
        guard.max_age = math.inf if prev is not None and prev.lockstep else WALL_STATE_MAX_AGE_S
        msg = receive(sample.payload.to_bytes(), MsgType.STATE, self.counters["state"], guard, now)
        if msg is None:
            return
        body: StateMsg = msg.body
        st = Telemetry(t=body.t, x=body.x, mode=body.mode, seq=msg.header.seq, flags=int(body.flags),
                       leg_id=body.leg_id, progress=body.progress, solve_ms=body.solve_ms, escapes=body.escapes,
                       ref_seq=body.ref_seq, ref_stamp=body.ref_stamp, received=now)
        with self._cond:
            prev = self._latest
            self._latest = st
            rec = self._recording
            if rec is not None and not st.repeat:
                rec.states.append(st)
                if rec.on_state is not None:  # under the lock: every recorded state reaches on_state
                    try:
                        rec.on_state(st)
                    except Exception:  # noqa: BLE001
                        log.exception("on_state failed")
            if st.lockstep:
                self._judge(st)
            # waiters poll every 10 ms anyway: waking them on every state of a sim node (hundreds per wall second)
            # only adds GIL traffic; a lock-step waiter is woken by its judge
            if prev is None or prev.mode != st.mode or not st.lockstep:
                self._cond.notify_all()
        for cb in list(self._listeners["state"]):
            try:
                cb(st)
            except Exception:  # noqa: BLE001 - a subscriber's bug must not stop the link
                log.exception("state callback failed")

    def _on_event(self, sample: zenoh.Sample) -> None:
        # order only (now=None: the guard's clock is the stamps themselves), sim or wall stamps alike
        msg = receive(sample.payload.to_bytes(), MsgType.EVENT, self.counters["events"], self._guards["events"])
        if msg is None:
            return
        b: EventMsg = msg.body
        self.note(LinkEvent(b.t, b.code.label, b.from_mode.label, b.to_mode.label, b.text, cause=b.cause,
                            command=b.command, outcome=b.outcome))

    def note(self, ev: LinkEvent) -> None:
        """Hand ``ev`` to the flight recording and every event subscriber (the node's events, and the ground's own:
        link lost / back, resume sent)."""
        with self._cond:
            if self._recording is not None:
                self._recording.events.append(ev)
            self._cond.notify_all()
        for cb in list(self._listeners["events"]):
            try:
                cb(ev)
            except Exception:  # noqa: BLE001
                log.exception("event callback failed")

    # ---- reference stream ------------------------------------------------------------------------------------------
    def _stream(self) -> None:
        """100 Hz references to a wall-clock node (and before the node has said which clock it runs). A sim-clock
        node is answered by its waiters alone (:meth:`judging`)."""
        t_next = time.monotonic()
        while not self._stop.is_set():
            st = self._latest
            if (st is None and self.onboard.alive) or (st is not None and not st.lockstep):
                self._refs.publish(st)
            t_next += self.ref_period
            delay = t_next - time.monotonic()
            if delay < -self.ref_period:
                t_next = time.monotonic()  # we were frozen (SIGSTOP) or starved: do not burst
                delay = 0.0
            if delay > 0:
                self._stop.wait(delay)

    def answer(self, st: Telemetry) -> None:
        """Let a simulated-clock node take its next step: answer its state ``st`` with one reference (the node
        steps once per state answered, so a repeated answer is harmless). Called when every judge let ``st`` go,
        or by the fleet's clock."""
        if self._refs is not None and not self._closed:
            self._lockstep.answered = st.t
            self._refs.publish(st)

    @property
    def waiting(self) -> bool:
        """Somebody waits on this drone (a judge is in place): its simulated time may advance."""
        return bool(self._lockstep.judges)

    def _let_go(self, st: Telemetry) -> None:
        """Every judge let ``st`` go: answer it (somebody waits), or tell the fleet's clock this drone is ready. A
        flight between two of its phases has no judge and is not idle: the fleet waits for it."""
        ls = self._lockstep
        if ls.fleet is not None:
            if ls.judges or not ls.busy:
                ls.fleet.ready(self, st)
        elif ls.judges:
            self.answer(st)

    @contextmanager
    def busy(self) -> Iterator[None]:
        """A flight (or any caller's own sequence of waits) in progress on a drone of a fleet: between its waits the
        fleet's clock does not treat the drone as idle, so no time passes that the flight did not wait for."""
        with self._cond:
            self._lockstep.busy += 1
        try:
            yield
        finally:
            with self._cond:
                self._lockstep.busy -= 1
            latest = self._latest
            if latest is not None and latest.lockstep and self._lockstep.answered != latest.t:
                with self._cond:
                    self._let_go(latest)

    def _judge(self, st: Telemetry) -> None:
        """A lock-step state where it arrived (under the condition): every judge's verdict, answered if all go on."""
        ls = self._lockstep
        if st.repeat:
            if ls.answered == st.t:
                self.answer(st)
            elif ls.fleet is not None and not ls.judges:
                # a state nobody judged (it came before this client listened): the fleet's clock still has to know
                # this idle drone is ready at it, or no other drone of the fleet could step
                self._let_go(st)
            return
        if not ls.judges:
            self._let_go(st)  # nobody waits on the drone: time stands still (unless its fleet moves on)
            return
        ls.holding = set()
        for judge in list(ls.judges):
            try:
                go_on = judge(st)
            except Exception:  # noqa: BLE001 - a judge's bug leaves the state to its waiter, never kills the link
                log.exception("lock-step judge failed")
                go_on = False
            if not go_on:
                ls.holding.add(id(judge))
        if not ls.holding:
            self._let_go(st)

    def release(self, judge: Callable[[Telemetry], bool], st: Telemetry) -> None:
        """The waiter of ``judge`` lets ``st`` go: answered once no other judge holds it (sim clock; nothing on a
        wall-clock node)."""
        with self._cond:
            ls = self._lockstep
            ls.holding.discard(id(judge))
            # let go when no judge holds it (a waiter that has finished lets time stand, unless others wait)
            latest = self._latest  # the state the node waits on (a repeat of it carries the same t)
            if st.lockstep and latest is not None and latest.t == st.t and ls.answered != st.t and not ls.holding:
                self._let_go(latest)

    @contextmanager
    def judging(self, judge: Callable[[Telemetry], bool]) -> Iterator[None]:
        """While the block runs, ``judge`` is called on every new state of a sim-clock node where it arrives (a zenoh
        thread, or the node's own in one process: keep it short, never blocking). True lets the state go; False
        holds it until this waiter calls :meth:`release`. The state the block starts on is the waiter's to judge
        and release. Several waiters may judge at once (a flight and a bystander's :meth:`wait_for`)."""
        with self._cond:
            self._lockstep.judges.append(judge)
        try:
            yield
        finally:
            with self._cond:
                self._lockstep.judges.remove(judge)
            latest = self._latest
            if latest is not None:
                self.release(judge, latest)

    # ---- public API ------------------------------------------------------------------------------------------------
    def state(self) -> Telemetry | None:
        """The latest state, or None before the first one."""
        return self._latest

    def subscribe_state(self, cb: Callable[[Telemetry], None]) -> Callable[[], None]:
        """Call ``cb(state)`` for every state (on a zenoh thread: keep it short). Returns an unsubscribe."""
        return self._subscribe("state", cb)

    def subscribe_events(self, cb: Callable[[LinkEvent], None]) -> Callable[[], None]:
        """Call ``cb(event)`` for every :class:`LinkEvent`. Returns an unsubscribe."""
        return self._subscribe("events", cb)

    def _subscribe(self, kind: str, cb: Callable) -> Callable[[], None]:
        cbs = self._listeners[kind]
        cbs.append(cb)
        return lambda: cbs.remove(cb) if cb in cbs else None

    def start_recording(self, on_state: Callable[[Telemetry], None] | None = None) -> Recording:
        """Record every state (not the repeats of a waiting sim node) and event from now until
        :meth:`stop_recording`; one recording at a time."""
        with self._cond:
            self._recording = Recording(on_state)
            return self._recording

    def stop_recording(self) -> None:
        with self._cond:
            self._recording = None

    def wait_connected(self, timeout_s: float = 10.0) -> bool:
        """Block until the onboard node's token and a state have been seen (wall seconds)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not (self.onboard.alive and self._latest is not None):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.01))
        return True

    def next_state(self, seen_seq: int, timeout_s: float) -> Telemetry | None:
        """The latest state once it is another than message ``seen_seq``, or the same one after ``timeout_s`` wall
        seconds (or at once when the onboard link changes). None before any state."""
        with self._cond:
            st = self._latest
            if st is None or st.seq == seen_seq:
                self._cond.wait(timeout_s)
            return self._latest

    def wait_for(self, pred: Callable[[Telemetry], bool], timeout_s: float, *, sim_timeout_s: float | None = None
                 ) -> Telemetry | None:
        """Block until ``pred(state)``, stepping a sim-clock node one judged state at a time (as fast as both sides
        compute); None after ``timeout_s`` wall seconds or ``sim_timeout_s`` node seconds."""
        deadline = time.monotonic() + timeout_s
        st = self._latest
        if st is not None and st.lockstep and not self.observer:
            return self._wait_lockstep(pred, st, deadline, sim_timeout_s)
        t0 = st.t if st is not None else None
        seen = -1
        while True:
            st = self.next_state(seen, min(max(deadline - time.monotonic(), 0.0), 0.01))
            if st is not None and st.seq != seen:
                seen = st.seq
                if pred(st):
                    return st
                t0 = st.t if t0 is None else t0
                if sim_timeout_s is not None and st.t - t0 > sim_timeout_s:
                    return None
            if time.monotonic() >= deadline:
                return None

    def _wait_lockstep(self, pred, start: Telemetry, deadline: float, sim_timeout_s: float | None
                       ) -> Telemetry | None:
        """``wait_for`` on a sim-clock node: ``pred`` judges each state where it arrives (:meth:`judging`)."""
        found: list[Telemetry | None] = []
        done = threading.Event()

        def judge(st: Telemetry) -> bool:
            if pred(st):
                found.append(st)
            elif sim_timeout_s is not None and st.t - start.t > sim_timeout_s:
                found.append(None)
            else:
                return True
            done.set()
            return False

        with self.judging(judge):
            if judge(start):  # the state we start on is ours to judge
                self.release(judge, start)
            while not done.wait(min(max(deadline - time.monotonic(), 0.0), 0.05)):
                if time.monotonic() >= deadline:
                    return None
        return found[0]

    def send_path(self, waypoints: np.ndarray, *, leg_id: int = 0, timeout_s: float = 2.0) -> None:
        """Give the node leg ``leg_id`` (waypoints (M, 3) world [m]) and stream references to fly it.
        Raises :class:`PathRefused` (with the node's reason) or :class:`LinkError` (no reply)."""
        w = resample_path(check_waypoints(waypoints))
        reply = self._query("path", PathMsg(int(leg_id), w), timeout_s)
        if reply is None:
            raise LinkError(f"no reply from drone {self.drone_id!r} to the path within {timeout_s} s; is the onboard "
                            "node running and connected?")
        if not reply.accepted:
            raise PathRefused(f"drone {self.drone_id!r} refused leg {leg_id}: {reply.reason}")
        if self._refs is not None:
            self._refs.follow(int(leg_id))

    def clear_path(self) -> None:
        """Stop following the leg: the node hovers where it is."""
        if self._refs is not None:
            self._refs.follow(None)

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply:
        """Send 'takeoff' | 'land' | 'hold' | 'abort' | 'resume'; the node's answer (never raises)."""
        if COMMAND_BY_NAME.get(name) is None or name == "path":
            return CommandReply(accepted=False, reason=f"unknown command {name!r}; use one of "
                                                         "takeoff, land, hold, abort, resume",
                                outcome=Outcome.UNKNOWN_COMMAND)
        if name == "abort":
            # the node's landing state can arrive before its command event (two streams): a flight watching it
            # learns from this ground event that the landing is the abort's, not a failsafe
            st = self._latest
            mode = st.mode.label if st is not None else ""
            self.note(LinkEvent(st.t if st is not None else 0.0, "link", mode, mode, "abort sent",
                                command=Command.ABORT, outcome=Outcome.NO_REPLY))
        reply = self._query(name, CommandMsg(arg), timeout_s)
        if reply is None:
            return CommandReply(accepted=False, reason=f"no reply within {timeout_s} s (link down?)",
                                outcome=Outcome.NO_REPLY)
        return CommandReply(accepted=reply.accepted, reason=reply.reason, mode=reply.mode, outcome=reply.outcome)

    def onboard_info(self, timeout_s: float = 2.0) -> dict | None:
        """The node's self-description: geofence, clock, mode, rejection counters (JSON dict)."""
        try:
            for r in self.session.get(self.keys.info, timeout=timeout_s):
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

    def _query(self, name: str, body, timeout_s: float) -> ReplyMsg | None:
        st = self._latest
        payload = self.enc.encode(body, st.t if st is not None and st.lockstep else time.monotonic())
        key = self.keys.cmd(name)
        replies = RejectCounter()
        try:
            for r in self.session.get(key, payload=payload, timeout=timeout_s):
                if r.ok is None:
                    continue
                msg = receive(r.ok.payload.to_bytes(), MsgType.REPLY, replies)
                if msg is None:
                    log.warning("malformed reply on %s: %s", key, replies.as_dict())
                    continue
                return msg.body
        except Exception:  # noqa: BLE001 - a closed session, a timeout: no reply
            log.debug("query %s failed", key, exc_info=True)
        return None

    # ---- flying a leg ----------------------------------------------------------------------------------------------
    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor: FlightMonitor | None = None,
                 on_state: Callable[[Telemetry], None] | None = None, leg_id: int | None = None,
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
                called from this thread on the latest state whenever one arrived (on a sim node: on every state).
            auto_resume: after a failsafe hold (not an operator's), send ``resume`` once the link and the state
                are fresh again — the ground "asking to resume" of the watchdog chain.
        Returns:
            :class:`FlightResult`; 'failsafe' when the node landed or held for longer than ``hold_timeout_s``
            or the link was lost for good, 'aborted' after an abort command.
        """
        flight = LegFlight(self, next(self._leg_ids) if leg_id is None else int(leg_id), timeout_s=timeout_s,
                           monitor=monitor, auto_resume=auto_resume, goal_tolerance=goal_tolerance,
                           stall_timeout_s=stall_timeout_s, hold_timeout_s=hold_timeout_s)
        try:
            w = check_waypoints(waypoints)
        except PathRefused as e:
            return flight.finish((FlightStatus.FAILED, str(e)))
        flight.record(self.start_recording(on_state))
        with self.busy():
            return flight.finish(flight.connect() or flight.take_off() or flight.send(w) or flight.watch())

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        for ent in self._entities:
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001 - a session already closed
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

