"""The onboard node: the :class:`~drone_link.onboard.executive.FlightExecutive` on the zenoh link.

The node owns the transport (publishers, the reference subscriber, the command and info queryables, the liveliness
tokens), the clock and the loop; the executive owns modes, legs and control. The loop, per period:

- wall clock: sleep to the deadline, apply the queued commands, step.
- sim clock, lock-step: step once per state of ours the ground has answered with a reference. Commands are
  applied as they come (between steps, no time passes). While nobody answers, the node repeats its last state
  (flag REPEAT) every ``HEARTBEAT_S`` wall seconds and simulated time stands still, so a trial is the same at any
  machine load. Two things let time pass without the ground: a ground that was seen and has gone (an airborne
  vehicle then flies its failsafe as fast as the machine computes) and ``lockstep_timeout`` set on purpose.

CLI: ``agentic-diffusion onboard`` (``drone_link.onboard.cli``). With certificates the link is mutual TLS + access
control (only the ground identity may send references and commands); without them only loopback endpoints are
accepted (see docs/link.md).
"""

from __future__ import annotations

import functools
import json
import logging
import math
import queue
import threading
import time
from dataclasses import dataclass

import zenoh

from drone_link.onboard.clock import SimClock, WallClock, make_clock
from drone_link.onboard.executive import Controller, FlightExecutive, OnboardConfig
from drone_link.onboard.watchdog import AIRBORNE
from drone_link.transport.link_guard import LinkGuard, ZenohLogTap
from drone_link.transport.presence import Presence
from drone_link.transport.security import LinkSecurity
from drone_link.transport.session import EVENT_QOS, STATE_QOS, direct_callback, open_session
from drone_link.vehicles.base import FaultReporting, VehicleAdapter
from drone_link.wire.keys import COMMAND_BY_NAME, COMMANDS, Keys
from drone_link.wire.messages import (
    MAX_MESSAGE_BYTES,
    Command,
    Encoder,
    EventCode,
    EventMsg,
    MessageError,
    Mode,
    MsgType,
    Outcome,
    Reject,
    RejectCounter,
    ReplyMsg,
    StateMsg,
    StreamGuard,
    receive,
)

log = logging.getLogger(__name__)

HEARTBEAT_S = 0.05  # sim clock: how often a node waiting for the ground repeats its last state [wall s]
REJECT_REPORT_S = 1.0  # at most one rejection summary event per this many wall seconds


class _Publishers:
    """The executive's :class:`~drone_link.onboard.executive.ExecutiveOutput` on zenoh, and the replies' encoder."""

    def __init__(self, session, keys: Keys, clock) -> None:
        self._state = session.declare_publisher(keys.state, **STATE_QOS)
        self._events = session.declare_publisher(keys.events, **EVENT_QOS)
        self.enc = Encoder()
        self._clock = clock

    def state(self, body: StateMsg, stamp: float) -> None:
        try:
            self._state.put(self.enc.encode(body, stamp))
        except Exception:  # noqa: BLE001 - a closed session on shutdown; the loop must go on
            log.debug("state publish failed", exc_info=True)

    def event(self, body: EventMsg) -> None:
        try:
            self._events.put(self.enc.encode(body, self._clock.now()))
        except Exception:  # noqa: BLE001
            log.debug("event publish failed", exc_info=True)

    def undeclare(self) -> None:
        for pub in (self._state, self._events):
            pub.undeclare()


class _Inbox:
    """What the node receives, checked and counted: the reference stream, commands and paths, and the other drones'
    states (a fleet; order only: their stamps are their own clocks)."""

    def __init__(self, coast_after: float, fleet: tuple[str, ...]) -> None:
        self.counters = {"ref": RejectCounter(), "cmd": RejectCounter(), "path": RejectCounter()}
        if fleet:
            self.counters["fleet"] = RejectCounter()
        self.guards = {MsgType.REF: StreamGuard(max_age=coast_after), MsgType.CMD: StreamGuard(max_age=1.0),
                       MsgType.PATH: StreamGuard(max_age=1.0)}
        self.fleet_guards = {d: StreamGuard(max_age=math.inf) for d in fleet}

    @property
    def rejected(self) -> int:
        return sum(c.rejected for c in self.counters.values())


@dataclass
class _Pace:
    """When the loop steps. Wall clock: the next deadline; sim clock: the stamp of the newest reference (the
    state of ours it answers) and the wall time of the last step (for ``lockstep_timeout``)."""

    t_next: float = 0.0
    overruns: int = 0
    answered: float | None = None
    stepped_at: float = 0.0
    sent_at: float = 0.0  # wall time of the last state sent (a step's or a repeat)


class OnboardNode:
    """The node. ``run()`` blocks (the CLI); ``start()`` runs it in a thread (tests, ``start_sim_drone``).

    Args:
        vehicle: a :class:`~drone_link.vehicles.base.VehicleAdapter`.
        config: :class:`~drone_link.onboard.executive.OnboardConfig`.
        session: an open zenoh session to use (else one is opened with ``listen``/``connect``).
        controller: the executive's controller (default: the NMPC).
        security: the onboard :class:`~drone_link.transport.security.LinkSecurity` (mutual TLS + access control)
            of the session the node opens, or of ``session``; log_tap: a
            :class:`~drone_link.transport.link_guard.ZenohLogTap` to count refused TLS handshakes from (CLI only).
        mode: ``"peer"`` (the default: the ground connects to the node) or ``"client"`` (``connect`` is a fleet's
            router, ``agentic-diffusion router``; ``security`` then ``.through_router()``).
    """

    def __init__(self, vehicle: VehicleAdapter, config: OnboardConfig | None = None, *, session=None,
                 listen: list[str] | None = None, connect: list[str] | None = None,
                 controller: Controller | None = None, security: LinkSecurity | None = None,
                 log_tap: ZenohLogTap | None = None, mode: str = "peer") -> None:
        self.cfg = config or OnboardConfig()
        self.keys = Keys(self.cfg.drone_id)
        self.clock: SimClock | WallClock = make_clock(self.cfg.clock)
        self._own_session = session is None
        self.session = session if session is not None else open_session(listen=listen, connect=connect,
                                                                          security=security, mode=mode)
        # refused handshakes and wrong-role sessions: counted here, reported with the message rejections
        self.guard = LinkGuard(self.session, security, tap=log_tap)
        self._inbox = _Inbox(self.cfg.watchdog.coast_after, self.cfg.fleet)
        self._out = _Publishers(self.session, self.keys, self.clock)
        self.executive = FlightExecutive(vehicle, self.cfg, self._out, controller=controller)
        self.ground = Presence()
        self._commands: queue.Queue = queue.Queue()
        self._tick = threading.Event()  # a reference or a command arrived, or the ground changed
        self._pace = _Pace()
        self._arming = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.vehicle_fault: str | None = None
        self._last_reject_report = (0, -math.inf)
        s, k = self.session, self.keys
        self._entities = [s.declare_subscriber(k.ref, direct_callback(self._on_ref)),
                          s.declare_queryable(k.cmd_any, self._on_query),
                          s.declare_queryable(k.info, self._on_info),
                          s.liveliness().declare_token(k.alive_onboard),
                          s.liveliness().declare_subscriber(k.alive_ground, self._on_ground_alive, history=True)]
        for other in self.cfg.fleet:  # the other drones: obstacles the NMPC keeps clear of (onboard.fleet)
            self._entities.append(s.declare_subscriber(Keys(other).state, direct_callback(
                functools.partial(self._on_neighbour, other))))

    @property
    def vehicle(self) -> VehicleAdapter:
        return self.executive.vehicle

    @property
    def lockstep(self) -> bool:
        return self.cfg.clock == "sim"

    @property
    def counters(self) -> dict[str, RejectCounter]:
        return self._inbox.counters

    @property
    def overruns(self) -> int:
        return self._pace.overruns

    @property
    def steps(self) -> int:
        return self.executive.steps

    @property
    def step_times(self):
        return self.executive.step_times

    @property
    def ground_alive(self) -> bool:
        """True unless a ground was seen and has gone (before any ground, the reference age decides)."""
        return not self.ground.gone

    # ---- incoming ------------------------------------------------------------------------------------------------
    def _on_ground_alive(self, sample: zenoh.Sample) -> None:
        text = "ground liveliness token seen" if self.ground.update(sample) else "ground liveliness lost"
        self.executive.ground_alive = self.ground_alive
        m = self.executive.watchdog.mode
        self.executive.emit(EventCode.INFO, m, m, text)
        self._tick.set()  # a sim-clock node must not wait for a ground that just left

    def _on_ref(self, sample: zenoh.Sample) -> None:
        now = self.clock.now()
        msg = receive(sample.payload.to_bytes(), MsgType.REF, self.counters["ref"], self._inbox.guards[MsgType.REF],
                      now)
        if msg is None:
            return
        self.executive.set_reference(msg.body, msg.header.seq, msg.header.stamp, now)
        self._pace.answered = msg.header.stamp
        self._tick.set()

    def _on_neighbour(self, other: str, sample: zenoh.Sample) -> None:
        msg = receive(sample.payload.to_bytes(), MsgType.STATE, self.counters["fleet"], self._inbox.fleet_guards[other])
        if msg is not None:
            self.executive.fleet.update(other, msg.body.x, msg.body.mode, msg.body.t)

    def _on_query(self, query: zenoh.Query) -> None:
        # commands are applied by the loop's thread (the mode machine has one owner); paths need no loop state
        name = self.keys.command_name(str(query.key_expr))
        command = COMMAND_BY_NAME.get(name)
        is_path = command is Command.PATH
        ctr = self.counters["path" if is_path else "cmd"]
        mtype = MsgType.PATH if is_path else MsgType.CMD
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if len(payload) > MAX_MESSAGE_BYTES:
            ctr.reject(MessageError(Reject.OVERSIZED, f"{len(payload)} bytes"))
            self._reply(query, Outcome.REJECTED_MESSAGE, "rejected: oversized")
            return
        rejected = RejectCounter()
        msg = receive(payload, mtype, rejected, self._inbox.guards[mtype], self.clock.now())
        if msg is None:
            ctr.counts.update(rejected.counts)
            self._reply(query, Outcome.REJECTED_MESSAGE, f"rejected: {', '.join(rejected.counts)}")
            return
        if command is None:
            self._reply(query, Outcome.UNKNOWN_COMMAND, f"unknown command {name!r}; known: {', '.join(COMMANDS)}")
            return
        if is_path:
            self._answer_path(query, msg.body, ctr)
            return
        ctr.accept()
        if command is Command.TAKEOFF and self.executive.arming is not None and (
                self.executive.watchdog.mode is Mode.LANDED):
            self._arm_beside_the_loop(command, msg.body, query)
            return
        self._commands.put((command, msg.body, query))
        self._tick.set()

    def _answer_path(self, query: zenoh.Query, body, ctr: RejectCounter) -> None:
        outcome, why = self.executive.accept_path(body)
        if outcome is Outcome.ACCEPTED:
            ctr.accept()
        else:
            ctr.reject(MessageError(Reject.OUTSIDE_GEOFENCE if outcome is Outcome.OUTSIDE_GEOFENCE
                                    else Reject.MALFORMED, why))
        m = self.executive.watchdog.mode
        self.executive.emit(EventCode.PATH, m, m, f"path {body.leg_id} "
                            f"{'accepted' if outcome is Outcome.ACCEPTED else 'refused'}: {why}",
                            command=Command.PATH, outcome=outcome)
        self._reply(query, outcome, why)

    def _arm_beside_the_loop(self, command: Command, body, query: zenoh.Query) -> None:
        """A flight controller arms first; that waits on it (up to seconds), so it runs beside the control loop,
        which keeps stepping (and its watchdog keeps ticking) until the armed take-off is queued."""
        if not self._arming.acquire(blocking=False):
            self._reply(query, Outcome.ARMING_BUSY, "arming already in progress")
            return

        def arm_then_queue() -> None:
            try:
                try:
                    ok, why = self.executive.arming.arm()
                except Exception as e:  # noqa: BLE001 - a failed arm refuses the takeoff, it must not kill the node
                    ok, why = False, f"arming failed: {e}"
                if not ok:
                    m = self.executive.watchdog.mode
                    self._reply(query, Outcome.ARMING_FAILED, why)
                    self.executive.emit(EventCode.COMMAND, m, m, f"{command.label} refused: {why}", command=command,
                                        outcome=Outcome.ARMING_FAILED)
                    return
                self._commands.put((command, body, query))
                self._tick.set()
            finally:
                self._arming.release()

        threading.Thread(target=arm_then_queue, name="arming", daemon=True).start()

    def _on_info(self, query: zenoh.Query) -> None:
        try:
            query.reply(self.keys.info, json.dumps(self.info()).encode())
        except Exception:  # noqa: BLE001
            log.exception("info reply failed")
        finally:
            query.drop()

    def info(self) -> dict:
        return {
            "drone_id": self.cfg.drone_id, "clock": self.cfg.clock, "period": self.cfg.period,
            **self.executive.info(), "geofence": self.cfg.geofence.as_dict(),
            "counters": {k: c.as_dict() for k, c in self.counters.items()},
            "overruns": self.overruns, "ground_alive": self.ground_alive, "security": self.guard.as_dict(),
        }

    def _reply(self, query: zenoh.Query, outcome: Outcome, reason: str) -> None:
        try:
            body = ReplyMsg(outcome, self.executive.watchdog.mode, reason)
            query.reply(str(query.key_expr), self._out.enc.encode(body, self.clock.now()))
        except Exception:  # noqa: BLE001 - a querier that went away must not stop the node
            log.debug("reply failed", exc_info=True)
        finally:
            query.drop()

    # ---- life cycle ----------------------------------------------------------------------------------------------
    def start(self) -> "OnboardNode":
        self._thread = threading.Thread(target=self.run, name=f"onboard-{self.cfg.drone_id}", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask the loop to return (a signal handler may call this)."""
        self._stop.set()
        self._tick.set()

    def stop(self, timeout: float = 5.0) -> None:
        self.request_stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.guard.close()
        try:
            self.vehicle.close()
        finally:
            if self._own_session:
                try:
                    self.session.close()
                except Exception:  # noqa: BLE001
                    log.debug("session close failed", exc_info=True)

    def run(self) -> None:
        """The control loop; returns when :meth:`stop` is called or the vehicle is lost."""
        if self.cfg.realtime_thread:
            from drone_link.transport.session import enable_realtime

            log.warning("control thread scheduling: %s", enable_realtime(thread_only=True))
        self.executive.start(self.clock.now())
        self._pace = _Pace(t_next=self.clock.now(), stepped_at=time.monotonic())
        fault = self.vehicle if isinstance(self.vehicle, FaultReporting) else None
        wait = self._wait_lockstep if self.lockstep else self._wait_wall
        while not self._stop.is_set():
            self._apply_commands()
            due = wait()
            self._apply_commands()  # what arrived while waiting, before the step it belongs to
            if self._stop.is_set():
                break
            if not due:
                continue
            if fault is not None and fault.fault:  # the flight controller is gone: nothing to fly; report, stop
                self._vehicle_lost(fault.fault)
                break
            t = self.clock.now()
            try:
                self.executive.step(t)
            except Exception:  # noqa: BLE001 - the loop keeps the vehicle safe whatever happens
                log.exception("onboard step failed; commanding a level hover")
                self.executive.fail_safe_write(t)
            try:
                self._report_rejections()
            except Exception:  # noqa: BLE001 - a report must never stop the control loop
                log.exception("rejection report failed")
            self._pace.stepped_at = self._pace.sent_at = time.monotonic()
            if self.lockstep:
                self.clock.advance(self.cfg.period)

    def _wait_wall(self) -> bool:
        """Sleep to the next deadline; late: skip the missed periods instead of bursting."""
        pace, period = self._pace, self.cfg.period
        self.clock.sleep_until(pace.t_next, self._stop)
        now = self.clock.now()
        if now - pace.t_next > period:
            pace.overruns += 1
            pace.t_next = now
        pace.t_next += period
        return True

    def _wait_lockstep(self) -> bool:
        """Whether to step now: the ground answered our last state, or time may pass without it. While waiting,
        the last state is repeated every ``HEARTBEAT_S`` so a ground that joins (or lost a reference) can answer."""
        ex, pace = self.executive, self._pace
        last = ex.last_state_t
        if last is None:  # the first step runs at once: it gives the ground a state to answer
            return True
        if self.ground.gone and ex.watchdog.mode in AIRBORNE:
            return True  # the ground has gone: the failsafe flies as fast as the machine computes
        if pace.answered != last:
            timeout = self.cfg.lockstep_timeout
            self._tick.wait(HEARTBEAT_S if timeout is None else min(timeout, HEARTBEAT_S))
            self._tick.clear()
        if pace.answered == last:
            pace.answered = None
            return True
        now = time.monotonic()
        if self.cfg.lockstep_timeout is not None and now - pace.stepped_at >= self.cfg.lockstep_timeout:
            return True  # time passes on purpose
        if now - pace.sent_at >= HEARTBEAT_S:
            ex.repeat_state()
            pace.sent_at = now
        return False

    def _apply_commands(self) -> None:
        while True:
            try:
                command, body, query = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                outcome, why = self.executive.command(command, body.arg)
            except Exception as e:  # noqa: BLE001 - a failing command is refused; the loop goes on
                log.exception("command %s failed", command.label)
                outcome, why = Outcome.REFUSED_IN_MODE, f"{command.label} failed on the node: {e}"
            self._reply(query, outcome, why)

    def _vehicle_lost(self, why: str) -> None:
        self.vehicle_fault = why
        log.error("vehicle lost: %s", why)
        m = self.executive.watchdog.mode
        self.executive.emit(EventCode.INFO, m, m, f"vehicle lost: {why}")

    def _report_rejections(self) -> None:
        total = self._inbox.rejected + self.guard.rejected
        n_last, t_last = self._last_reject_report
        now = time.monotonic()
        if total > n_last and now - t_last >= REJECT_REPORT_S:
            self._last_reject_report = (total, now)
            parts = [f"{k}: {json.dumps({r: n for r, n in c.as_dict().items() if r != 'accepted'})}"
                     for k, c in self.counters.items() if c.rejected]
            if self.guard.rejected:
                g = self.guard.as_dict()
                parts.append(f"link: {json.dumps({k: g[k] for k in ('tls_refused', 'unauthorised_sessions')})}")
            m = self.executive.watchdog.mode
            self.executive.emit(EventCode.REJECT, m, m, f"rejected messages so far: {'; '.join(parts)}")
