"""One leg flown by :meth:`DroneClient.fly_path`: a state machine over the client's small public API
(:class:`FlightLink`), so a leg's memory never lives on the client and the client's insides never leak here."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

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
from drone_link.wire.messages import Cause, Command, Mode, Outcome


class FlightLink(Protocol):
    """What a leg needs of the client (:class:`drone_link.ground.client.DroneClient`)."""

    drone_id: str
    onboard_alive: bool

    def state(self) -> Telemetry | None: ...
    def wait_connected(self, timeout_s: float = 10.0) -> bool: ...
    def next_state(self, seen_seq: int, timeout_s: float) -> Telemetry | None: ...
    def judging(self, judge: Callable[[Telemetry], bool]) -> AbstractContextManager: ...
    def release(self, judge: Callable[[Telemetry], bool], st: Telemetry) -> None: ...
    def wait_for(self, pred: Callable[[Telemetry], bool], timeout_s: float, *,
                 sim_timeout_s: float | None = None) -> Telemetry | None: ...
    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply: ...
    def send_path(self, waypoints: np.ndarray, *, leg_id: int = 0, timeout_s: float = 2.0) -> None: ...
    def clear_path(self) -> None: ...
    def note(self, ev: LinkEvent) -> None: ...
    def stop_recording(self) -> None: ...


Verdict = tuple[FlightStatus, str]  # how a leg ends, and why
IN_LEG = (Mode.TRACK, Mode.COAST, Mode.HOVER)  # flying (or done flying) the current leg
TAKEN_OFF = (Mode.HOVER, Mode.TRACK, Mode.HOLD)  # a take-off has finished
LANDING = (Mode.LAND, Mode.LANDED)
RESUME_EVERY_S = 0.3     # node seconds between two resume commands while a failsafe hold lasts
FRESH_STATE_S = 0.2      # a wall-clock node's state is fresh enough to resume on when younger than this
LINK_LOST_AFTER_S = 2.0  # onboard liveliness gone this long (wall seconds): the flight is given up
WALL_GUARD_S = 10.0      # extra wall seconds on top of the leg's node-clock timeout
# a sim-clock node stands still while nobody waits on it: a leg cut short mid-flight is flown on until the drone
# hovers, as a real one would be while the caller thinks (at most this many node seconds, slower than this)
SETTLE_S = 3.0
SETTLED_MPS = 0.1
# a node on a flight controller answers a take-off once armed, after Betaflight's start-up blocks clear (up to
# 12 s, BetaflightVehicleAdapter.arm); a simulated one at once
TAKEOFF_REPLY_S = 15.0


def _last_transition(events: list[LinkEvent]) -> LinkEvent | None:
    """The node's latest mode change."""
    for e in reversed(events):
        if e.kind == "transition":
            return e
    return None


def _last_cause(events: list[LinkEvent]) -> str:
    """The sentence the node gave for its latest mode change."""
    tr = _last_transition(events)
    return tr.text if tr is not None else ""


def monitor_verdict(said: str | None) -> Verdict | None:
    if said == "reached":
        return FlightStatus.REACHED, "monitor: reached"
    if said == "stalled":
        return FlightStatus.STALLED, "monitor: stalled"
    if isinstance(said, str) and said.startswith("failed"):
        return FlightStatus.FAILED, said.partition(":")[2] or "monitor: failed"
    return None


@dataclass
class LegFlight:
    """One leg flown by :meth:`DroneClient.fly_path`: its settings, what it recorded, and what the watch loop
    remembers between states.

    Phases, each returning None to go on or the :data:`Verdict` that ends the flight: :meth:`connect` ->
    :meth:`take_off` (only when on the floor) -> :meth:`send` the path -> :meth:`watch` each new state
    (monitor, goal, failsafe hold / resume, link, time) -> :meth:`finish` builds the :class:`FlightResult`.
    On a simulated-clock node every state is judged before it is answered: the node steps only after the leg has
    seen where it is, so a flight is the same at any machine load.
    """

    client: FlightLink
    leg: int
    timeout_s: float
    monitor: FlightMonitor | None
    auto_resume: bool
    goal_tolerance: float
    stall_timeout_s: float
    hold_timeout_s: float
    t_wall0: float = field(default_factory=time.monotonic)
    states: list[Telemetry] = field(default_factory=list)   # the client's recording of this flight
    events: list[LinkEvent] = field(default_factory=list)
    resumes: int = 0
    start: Telemetry | None = None      # the state the flight connected on
    goal: np.ndarray | None = None
    wall_deadline: float = math.inf
    seen_seq: int = -1                   # the last state judged
    last_resume: float = -math.inf       # node time of the last resume sent
    hold_since: float | None = None      # node time the current hold began
    lost_since: float | None = None      # monotonic time the onboard token went away
    best: tuple[float, float] = (-math.inf, 0.0)  # the furthest progress along the leg [m], and its node time

    # ---- phases --------------------------------------------------------------------------------------------
    def record(self, recording) -> None:
        """Share the client's :class:`~drone_link.ground.client.Recording` of this flight."""
        self.states, self.events = recording.states, recording.events

    def connect(self) -> Verdict | None:
        c = self.client
        if not c.wait_connected(min(10.0, self.timeout_s + 10.0)):
            return FlightStatus.FAILED, f"no onboard node {c.drone_id!r} on the link"
        self.start = c.state()
        self.best = (-math.inf, self.start.t)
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
        """Judge every new state (and, while the link is down, keep judging the last one) until a verdict."""
        st = self.client.state()
        if st is not None and st.lockstep:
            return self._watch_lockstep(st)
        c = self.client
        while True:
            st = c.next_state(self.seen_seq, 0.01)
            if st is None or (st.seq == self.seen_seq and c.onboard_alive):
                if time.monotonic() > self.wall_deadline:
                    return self._wall_guard()
                continue
            new = st.seq != self.seen_seq
            self.seen_seq = st.seq
            verdict = self.judge(st, new)
            if verdict is not None:
                return verdict

    def _watch_lockstep(self, start: Telemetry) -> Verdict:
        """On a sim-clock node each state is judged where it arrives and answered at once when the leg goes on
        (``client.judging``); a hold, which may need a resume command, and every verdict come back to this thread."""
        c = self.client
        handed: list[tuple[Telemetry, Verdict | None]] = []
        back = threading.Event()

        def judge(st: Telemetry) -> bool:
            if st.mode is not Mode.HOLD and c.onboard_alive:
                verdict = self.judge(st, True)
                if verdict is None:
                    return True
                handed.append((st, verdict))
            else:
                handed.append((st, None))
            back.set()
            return False

        with c.judging(judge):
            handed.append((start, None))  # the state we start on is this thread's to judge
            while True:
                if handed:
                    st, verdict = handed.pop()
                    verdict = verdict or self.judge(st, True)
                    if verdict is not None:
                        return verdict
                    back.clear()
                    c.release(judge, st)
                elif not back.wait(0.01):
                    verdict = self._link_lost() or (self._wall_guard() if time.monotonic() > self.wall_deadline
                                                    else None)
                    if verdict is not None:
                        return verdict

    def finish(self, verdict: Verdict) -> FlightResult:
        status, reason = verdict
        c, states = self.client, self.states
        if status in (FlightStatus.REACHED, FlightStatus.STALLED, FlightStatus.TIMEOUT, FlightStatus.FAILED):
            c.clear_path()  # aborted / failsafe: the node is holding or landing; leave its leg alone
            if status is not FlightStatus.REACHED:
                self._settle()
        c.stop_recording()
        escapes = max((s.escapes for s in states if s.leg_id == self.leg), default=0)
        return FlightResult(status=status, reason=reason, t=np.array([s.t for s in states]),
                            states=np.array([s.x for s in states]).reshape(-1, 13), events=list(self.events),
                            collided=any(s.collided for s in states), replans=escapes, resumes=self.resumes,
                            leg_id=self.leg, wall_s=time.monotonic() - self.t_wall0)

    def _settle(self) -> None:
        """On a sim-clock node: step it until the cleared leg has become a hover and the drone is still."""
        st = self.client.state()
        if st is None or not st.lockstep or not self.client.onboard_alive:
            return
        self.client.wait_for(lambda s: s.mode not in (Mode.TRACK, Mode.COAST)
                             and float(np.linalg.norm(s.v)) < SETTLED_MPS, WALL_GUARD_S, sim_timeout_s=SETTLE_S)

    # ---- judging one state ---------------------------------------------------------------------------------
    def judge(self, st: Telemetry, new: bool) -> Verdict | None:
        said = self._ask_monitor(st) if new else None
        if any(e.command is Command.ABORT and e.outcome is Outcome.ACCEPTED for e in self.events):
            return FlightStatus.ABORTED, "abort command accepted by the node"
        if st.mode in LANDING and any(e.kind == "link" and e.command is Command.ABORT for e in self.events):
            return FlightStatus.ABORTED, "abort command sent; the node is landing"
        return (monitor_verdict(said) or self._at_goal_or_stalled(st) or self._failsafe(st) or self._link_lost()
                or self._out_of_time(st))

    def _ask_monitor(self, st: Telemetry) -> str | None:
        if self.monitor is None:
            return None
        try:
            return self.monitor(st)
        except Exception as e:  # noqa: BLE001 - a monitor's bug ends the leg, not the link
            return f"failed:monitor raised {type(e).__name__}: {e}"

    def _at_goal_or_stalled(self, st: Telemetry) -> Verdict | None:
        """The client's own judgement, used only without a monitor."""
        if self.monitor is not None or st.leg_id != self.leg or st.mode not in IN_LEG:
            return None
        if np.linalg.norm(st.p - self.goal) < self.goal_tolerance and np.linalg.norm(st.v) < 0.3:
            return FlightStatus.REACHED, f"within {self.goal_tolerance} m of the goal"
        if st.progress > self.best[0] + 0.05:
            self.best = (st.progress, st.t)
        elif st.t - self.best[1] > self.stall_timeout_s:
            return FlightStatus.STALLED, f"no progress for {self.stall_timeout_s:.0f} s at s = {st.progress:.2f} m"
        return None

    def _failsafe(self, st: Telemetry) -> Verdict | None:
        if st.mode in LANDING:
            return FlightStatus.FAILSAFE, f"node is {st.mode.label}: {_last_cause(self.events)}"
        if st.mode is Mode.HOLD:
            return self._hold(st)
        if st.mode is not Mode.DESCEND:  # a blind descent usually ends in a hold: it does not restart the count
            self.hold_since = None
        return None

    def _hold(self, st: Telemetry) -> Verdict | None:
        """A failsafe hold: ask to resume while it is safe to, give up when it lasts too long."""
        since = self.hold_since = st.t if self.hold_since is None else self.hold_since
        if self._may_resume(st):
            self._resume(st)
        # ``since``, not the attribute: the resume's reply can take a newer state through ``_failsafe`` on the
        # thread it arrives on (lock-step judging), which ends the hold (None) before this line runs
        if st.t - since > self.hold_timeout_s:
            return FlightStatus.FAILSAFE, f"held for {self.hold_timeout_s:.0f} s: {_last_cause(self.events)}"
        return None

    def _may_resume(self, st: Telemetry) -> bool:
        c = self.client
        last = _last_transition(self.events)
        operator = last is not None and last.cause is Cause.HOLD_COMMANDED  # an operator's hold is theirs to end
        fresh = c.onboard_alive and (st.lockstep or time.monotonic() - st.received < FRESH_STATE_S)
        return (self.auto_resume and not operator and fresh and not st.state_stale
                and st.t - self.last_resume > RESUME_EVERY_S)

    def _resume(self, st: Telemetry) -> None:
        c = self.client
        self.last_resume = st.t
        rep = c.command("resume", timeout_s=1.0)
        if rep.accepted:
            self.resumes += 1
            to = rep.mode.label if rep.mode is not None else ""
            c.note(LinkEvent(st.t, "link", Mode.HOLD.label, to, "resume sent: " + rep.reason,
                             command=Command.RESUME, outcome=Outcome.ACCEPTED))

    def _link_lost(self) -> Verdict | None:
        if self.client.onboard_alive:
            self.lost_since = None
            return None
        self.lost_since = time.monotonic() if self.lost_since is None else self.lost_since
        if time.monotonic() - self.lost_since > LINK_LOST_AFTER_S:
            return FlightStatus.FAILSAFE, f"onboard liveliness lost for {LINK_LOST_AFTER_S:.0f} s"
        return None

    def _out_of_time(self, st: Telemetry) -> Verdict | None:
        if st.t - self.start.t > self.timeout_s:
            return FlightStatus.TIMEOUT, f"leg not done after {self.timeout_s:.0f} s"
        if time.monotonic() > self.wall_deadline:
            return self._wall_guard()
        return None

    def _wall_guard(self) -> Verdict:
        return FlightStatus.TIMEOUT, f"wall-clock guard: {self.timeout_s + WALL_GUARD_S:.0f} s"


