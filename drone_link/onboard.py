"""The onboard node: NMPC loop at 100 Hz, watchdog chain, geofence, command queryables, over zenoh.

One step of the loop (period 10 ms on the node's clock)::

    1 wait   wall clock: sleep to the deadline · sim clock: wait for the next reference (lock-step), at most
             ``lockstep_timeout`` wall seconds, then step anyway (a lost reference must not stop time)
    2 read   vehicle reading: state estimate (motion capture) + IMU
    3 publish the state (t, x, mode, ...) at once, so the ground computes the next reference while we solve
    4 commands queued by the queryables are applied and answered
    5 watchdog chain (reference age, state age, ground liveliness, geofence) → transitions → events
    6 control: NMPC on the mode's target (leg / hold point / landing point), or blind descent, or idle
    7 write  motor thrusts to the vehicle (the sim adapter integrates the plant over one period)

The reference stream carries (leg_id, s_auth, FOLLOW): "fly leg ``leg_id`` (sent before through the
``cmd/path`` queryable) but not past arc length ``s_auth``". While references are fresh the NMPC follows the
whole leg; in COAST it keeps going only to the last ``s_auth`` (the rest of the last horizon), then holds.

CLI: ``agentic-diffusion onboard [--sim] [--drone-id ID] [--connect/--listen ENDPOINT] [--clock sim|wall]
[--certs DIR]``. With certificates the link is mutual TLS + access control (only the ground identity may send
references and commands); without them only loopback endpoints are accepted (see docs/link.md).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from control.quadrotor import P
from control.reference import ArcLengthPath, PathError, ProgressTracker
from drone_link.clock import SimClock, WallClock, make_clock
from drone_link.geofence import Geofence
from drone_link.keys import COMMANDS, Keys
from drone_link.link_guard import LinkGuard, ZenohLogTap
from drone_link.messages import (
    MAX_MESSAGE_BYTES,
    Encoder,
    EventCode,
    EventMsg,
    MessageError,
    Mode,
    MsgType,
    PathMsg,
    RefFlags,
    Reject,
    RejectCounter,
    ReplyMsg,
    StateFlags,
    StateMsg,
    StreamGuard,
    decode,
    state_flags,
)
from drone_link.security import LinkSecurity, add_certificate_arguments, security_from_args
from drone_link.session import (
    EVENT_QOS,
    REALTIME_DEFAULT,
    REALTIME_MODES,
    STATE_QOS,
    direct_callback,
    open_session,
)
from drone_link.vehicle import BlindDescentController, VehicleAdapter, VehicleReading
from drone_link.watchdog import AIRBORNE, Transition, Watchdog, WatchdogConfig

log = logging.getLogger(__name__)

# flag bits as plain ints for the 100 Hz step (see _publish_state)
_FOLLOW = int(RefFlags.FOLLOW)
_LOCKSTEP, _AIRBORNE, _COLLIDED, _STALLED, _SOLVER_FAIL, _STATE_STALE = (
    int(f) for f in (StateFlags.LOCKSTEP, StateFlags.AIRBORNE, StateFlags.COLLIDED, StateFlags.STALLED,
                     StateFlags.SOLVER_FAIL, StateFlags.STATE_STALE))


@dataclass
class OnboardConfig:
    """Settings of one onboard node.

    Attributes:
        drone_id: key chunk of this drone.
        clock: 'sim' (lock-step with the reference stream) or 'wall'.
        period: control period [s] (100 Hz).
        geofence: box the vehicle must stay in; paths leaving it are refused.
        obstacles: NMPC obstacle cylinders (c_x, c_y, r, h) [m].
        takeoff_altitude: [m]; land_rate: landing descent speed [m/s].
        lockstep_timeout: sim clock only: wall seconds to wait for a reference before stepping without one.
        watchdog: thresholds of the chain.
        nmpc: optional ``control.nmpc.NMPCConfig`` (geofence bounds are filled in from ``geofence``).
        realtime_thread: run the control loop's thread (only it) under SCHED_FIFO (``--realtime thread``).
    """

    drone_id: str = "drone0"
    clock: str = "sim"
    period: float = 0.01
    geofence: Geofence = field(default_factory=lambda: Geofence(-1.3, 1.3, -1.3, 1.3, 0.0, 2.2))
    obstacles: list[tuple[float, float, float, float]] = field(default_factory=list)
    takeoff_altitude: float = 1.0
    land_rate: float = 0.4
    lockstep_timeout: float = 0.05
    geofence_tolerance: float = 0.15
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    nmpc: object | None = None
    realtime_thread: bool = False


class StepTimes:
    """Wall time of each stage of the last ``capacity`` control steps [ms], in preallocated arrays (nothing
    allocated per step): read (vehicle reading), publish (state message), watchdog (commands, geofence,
    watchdog chain), control (the controller, of which ``reference`` and ``solve`` as the NMPC reports them),
    write (motor command to the vehicle). In the simulator, read and write include the mocap and plant models.
    """

    STAGES = ("read", "publish", "watchdog", "control", "write", "reference", "solve")

    def __init__(self, capacity: int = 4096) -> None:
        self.ms = np.full((capacity, len(self.STAGES)), np.nan)
        self.count = 0

    def record(self, t_read: float, t_publish: float, t_watchdog: float, t_control: float, t_write: float,
               t_end: float, reference_ms: float, solve_ms: float) -> None:
        row = self.ms[self.count % len(self.ms)]
        row[0], row[1], row[2] = (t_publish - t_read) * 1e3, (t_watchdog - t_publish) * 1e3, (t_control - t_watchdog) * 1e3
        row[3], row[4] = (t_write - t_control) * 1e3, (t_end - t_write) * 1e3
        row[5], row[6] = reference_ms, solve_ms
        self.count += 1

    def rows(self) -> np.ndarray:
        """(n, 7) stage times of the recorded steps, oldest first (at most ``capacity``)."""
        n = min(self.count, len(self.ms))
        return np.roll(self.ms, -(self.count % len(self.ms)), axis=0)[-n:] if self.count > len(self.ms) else self.ms[:n]


def build_controller(params, cfg: OnboardConfig):
    """The NMPC for this node (imported lazily: CasADi start-up is paid only by the node)."""
    from control.nmpc import NMPCConfig, NMPCController

    base = cfg.nmpc or NMPCConfig()
    g = cfg.geofence
    tol = cfg.geofence_tolerance + 0.1
    nmpc_cfg = base.model_copy(update={
        "control_period": cfg.period,
        # the state bounds give the QP room beyond the fence (a vehicle pushed outside stays feasible), but a
        # detour is planned inside the fence proper: one through that room put the vehicle past the breach
        # tolerance, the node held, and the leg stalled against the fence (generated scenario 137)
        "geofence_min": (g.xmin - tol, g.ymin - tol, min(base.geofence_min[2], 0.05)),
        "geofence_max": (g.xmax + tol, g.ymax + tol, g.zmax + tol),
        "detour_fence_inset": tol + base.detour_fence_inset,
    })
    ctrl = NMPCController(params, nmpc_cfg, solver="rti")
    ctrl.set_obstacles(list(cfg.obstacles))
    return ctrl


class OnboardNode:
    """The node. ``run()`` blocks (the CLI); ``start()`` runs it in a thread (tests, ``start_sim_drone``).

    Args:
        vehicle: a :class:`~drone_link.vehicle.VehicleAdapter`.
        config: :class:`OnboardConfig`.
        session: an open zenoh session to use (else one is opened with ``listen``/``connect``).
        controller: anything with ``set_path``, ``set_obstacles``, ``step(t, x) -> ControlCommand`` (default:
            the NMPC).
        security: the onboard :class:`~drone_link.security.LinkSecurity` (mutual TLS + access control) of the
            session the node opens, or of ``session``; log_tap: a :class:`~drone_link.link_guard.ZenohLogTap` to
            count refused TLS handshakes from (CLI process only).
    """

    def __init__(self, vehicle: VehicleAdapter, config: OnboardConfig | None = None, *, session=None,
                 listen: list[str] | None = None, connect: list[str] | None = None, controller=None,
                 security: LinkSecurity | None = None, log_tap: ZenohLogTap | None = None) -> None:
        self.vehicle = vehicle
        self.cfg = config or OnboardConfig()
        self.keys = Keys(self.cfg.drone_id)
        self.params = vehicle.params
        self.clock: SimClock | WallClock = make_clock(self.cfg.clock)
        self.lockstep = self.cfg.clock == "sim"
        self.ctrl = controller or build_controller(self.params, self.cfg)
        self.descent = BlindDescentController(self.params)
        x0 = vehicle.read(0.0).state
        start_airborne = x0 is not None and x0[2] > 0.1
        self.watchdog = Watchdog(self.cfg.watchdog, Mode.HOVER if start_airborne else Mode.LANDED)
        self.enc = Encoder()
        self.counters = {"ref": RejectCounter(), "cmd": RejectCounter(), "path": RejectCounter()}
        self._ref_guard = StreamGuard(max_age=self.cfg.watchdog.coast_after)
        self._query_guards = {MsgType.CMD: StreamGuard(max_age=1.0), MsgType.PATH: StreamGuard(max_age=1.0)}
        # newest accepted reference: (RefMsg, header, arrival time on the node clock)
        self._ref = None
        self._ref_lock = threading.Lock()
        self._tick = threading.Event()
        self._commands: queue.Queue = queue.Queue()
        self._legs: dict[int, ArcLengthPath] = {}
        self._ground_tokens = 0
        self._ground_seen = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._own_session = session is None
        self.session = session if session is not None else open_session(listen=listen, connect=connect,
                                                                          security=security)
        # refused handshakes and wrong-role sessions: counted here, reported with the message rejections
        self.guard = LinkGuard(self.session, security, tap=log_tap)
        # what the NMPC follows now
        self._target: tuple = ("none",)
        self._leg_id = -1
        self._tracker: ProgressTracker | None = None
        self._truncated = False
        self._hold_point = None if x0 is None else self.cfg.geofence.clamp(x0[P])
        self._land_z = 0.0
        self._last_x = x0
        self._last_cmd = None
        self._abandoned_leg: int | None = None
        self._geofence_breach = False
        self._t_start = 0.0
        self.steps = 0
        self.overruns = 0
        self.step_times = StepTimes()
        self._cmd_this_step = None
        self.vehicle_fault: str | None = None
        self._arming = threading.Lock()
        self._last_reject_report = (0, -math.inf)
        self._declare()

    # ---- zenoh entities ------------------------------------------------------------------------------------------
    def _declare(self) -> None:
        s, k = self.session, self.keys
        self._pub_state = s.declare_publisher(k.state, **STATE_QOS)
        self._pub_events = s.declare_publisher(k.events, **EVENT_QOS)
        self._sub_ref = s.declare_subscriber(k.ref, direct_callback(self._on_ref))
        self._q_cmd = s.declare_queryable(k.cmd_any, self._on_query)
        self._q_info = s.declare_queryable(k.info, self._on_info)
        self._token = s.liveliness().declare_token(k.alive_onboard)
        self._sub_alive = s.liveliness().declare_subscriber(k.alive_ground, self._on_ground_alive, history=True)

    def _on_ground_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._ground_tokens += 1
            self._ground_seen = True
            text = "ground liveliness token seen"
        else:
            self._ground_tokens = max(0, self._ground_tokens - 1)
            text = "ground liveliness lost"
        m = self.watchdog.mode
        self._publish_event(EventCode.INFO, m, m, text)
        self._tick.set()  # a sim-clock node must not wait for a ground that just left

    @property
    def ground_alive(self) -> bool:
        """True unless a ground was seen and has gone (before any ground, the reference age decides)."""
        return self._ground_tokens > 0 or not self._ground_seen

    def _on_ref(self, sample: zenoh.Sample) -> None:
        ctr = self.counters["ref"]
        try:
            payload = sample.payload.to_bytes()
            msg = decode(payload, MsgType.REF)
            self._ref_guard.check(msg.header, self.clock.now())
        except MessageError as e:
            ctr.reject(e)
            return
        except Exception as e:  # noqa: BLE001 - never let a payload kill the subscriber
            ctr.reject(MessageError(Reject.MALFORMED, repr(e)))
            return
        ctr.accept()
        with self._ref_lock:
            self._ref = (msg.body, msg.header, self.clock.now())
        self._tick.set()

    def _on_query(self, query: zenoh.Query) -> None:
        # answered from the control loop (the mode machine has one owner); path checks need no loop state
        name = self.keys.command_name(str(query.key_expr))
        ctr = self.counters["path" if name == "path" else "cmd"]
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if len(payload) > MAX_MESSAGE_BYTES:
                raise MessageError(Reject.OVERSIZED, f"{len(payload)} bytes")
            mtype = MsgType.PATH if name == "path" else MsgType.CMD
            msg = decode(payload, mtype)
            self._query_guards[mtype].check(msg.header, self.clock.now())
        except MessageError as e:
            ctr.reject(e)
            self._reply(query, False, f"rejected: {e}")
            return
        except Exception as e:  # noqa: BLE001
            ctr.reject(MessageError(Reject.MALFORMED, repr(e)))
            self._reply(query, False, "rejected: malformed")
            return
        if name not in COMMANDS:
            self._reply(query, False, f"unknown command {name!r}; known: {', '.join(COMMANDS)}")
            return
        if name == "path":
            ok, why = self._accept_path(msg.body)
            if not ok:
                ctr.reject(MessageError(Reject.OUTSIDE_GEOFENCE if "geofence" in why else Reject.MALFORMED, why))
            else:
                ctr.accept()
            self._publish_event(EventCode.PATH, self.watchdog.mode, self.watchdog.mode,
                                f"path {msg.body.leg_id} {'accepted' if ok else 'refused'}: {why}")
            self._reply(query, ok, why)
            return
        ctr.accept()
        if name == "takeoff" and getattr(self.vehicle, "arm", None) is not None and self.watchdog.mode is Mode.LANDED:
            # a flight controller arms first; that waits on it (up to seconds), so it runs beside the control
            # loop, which keeps stepping (and its watchdog keeps ticking) until the armed takeoff is queued
            if not self._arming.acquire(blocking=False):
                self._reply(query, False, "arming already in progress")
                return
            threading.Thread(target=self._arm_then_queue, args=(name, msg.body, query), name="arming",
                             daemon=True).start()
            return
        self._commands.put((name, msg.body, query))
        self._tick.set()

    def _arm_then_queue(self, name: str, body, query) -> None:
        try:
            try:
                ok, why = self.vehicle.arm()
            except Exception as e:  # noqa: BLE001 - a failed arm refuses the takeoff, it must not kill the node
                ok, why = False, f"arming failed: {e}"
            if not ok:
                mode = self.watchdog.mode
                self._reply(query, False, why)
                self._publish_event(EventCode.COMMAND, mode, mode, f"{name} refused: {why}")
                return
            self._commands.put((name, body, query))
            self._tick.set()
        finally:
            self._arming.release()

    def _accept_path(self, body: PathMsg) -> tuple[bool, str]:
        points, why = self.cfg.geofence.admit_path(body.points, self.cfg.geofence_tolerance)
        if why is not None:
            return False, why
        try:
            path = ArcLengthPath(points)
        except PathError as e:
            return False, str(e)
        self._legs[body.leg_id] = path
        for old in sorted(self._legs)[:-4]:  # keep the last few legs only
            if old != self._leg_id:
                self._legs.pop(old, None)
        return True, f"{len(body.points)} points, {path.length:.2f} m"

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
            "mode": self.watchdog.mode.label, "cause": self.watchdog.cause,
            "geofence": self.cfg.geofence.as_dict(), "takeoff_altitude": self.cfg.takeoff_altitude,
            "counters": {k: c.as_dict() for k, c in self.counters.items()},
            "steps": self.steps, "overruns": self.overruns, "ground_alive": self.ground_alive,
            "security": self.guard.as_dict(),
        }

    def _reply(self, query: zenoh.Query, accepted: bool, reason: str) -> None:
        try:
            body = ReplyMsg(accepted, self.watchdog.mode, reason)
            query.reply(str(query.key_expr), self.enc.encode(body, self.clock.now()))
        except Exception:  # noqa: BLE001 - a querier that went away must not stop the node
            log.debug("reply failed", exc_info=True)
        finally:
            query.drop()

    def _publish_event(self, code: EventCode, from_mode: Mode, to_mode: Mode, text: str) -> None:
        try:
            self._pub_events.put(self.enc.encode(EventMsg(self.clock.now(), code, from_mode, to_mode, text),
                                                 self.clock.now()))
        except Exception:  # noqa: BLE001
            log.debug("event publish failed", exc_info=True)

    # ---- life cycle ----------------------------------------------------------------------------------------------
    def start(self) -> "OnboardNode":
        self._thread = threading.Thread(target=self.run, name=f"onboard-{self.cfg.drone_id}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._tick.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self.close()

    def close(self) -> None:
        if getattr(self, "_closed", False):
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
                    pass

    def run(self) -> None:
        """The control loop; returns when :meth:`stop` is called."""
        period = self.cfg.period
        if self.cfg.realtime_thread:
            from drone_link.session import enable_realtime

            log.warning("control thread scheduling: %s", enable_realtime(thread_only=True))
        t_next = self.clock.now()
        self._t_start = t_next  # the reference age counts from here until the first reference arrives
        self._publish_event(EventCode.INFO, self.watchdog.mode, self.watchdog.mode,
                            f"node up: clock={self.cfg.clock}, mode={self.watchdog.mode.label}")
        while not self._stop.is_set():
            if self.lockstep:
                # one step per reference. Once the ground has gone, an airborne vehicle runs its failsafe
                # as fast as it computes; otherwise a missing reference costs at most lockstep_timeout.
                ground_gone = self._ground_seen and self._ground_tokens == 0
                if not (ground_gone and self.watchdog.mode in AIRBORNE):
                    self._tick.wait(self.cfg.lockstep_timeout)
                self._tick.clear()
            else:
                self.clock.sleep_until(t_next, self._stop)
                if self._stop.is_set():
                    break
                now = self.clock.now()
                if now - t_next > period:
                    self.overruns += 1
                    t_next = now  # late: skip the missed periods instead of bursting
            t = self.clock.now()
            fault = getattr(self.vehicle, "fault", None)
            if fault:  # the flight controller is gone: nothing to fly; report and stop
                self.vehicle_fault = fault
                log.error("vehicle lost: %s", fault)
                m = self.watchdog.mode
                self._publish_event(EventCode.INFO, m, m, f"vehicle lost: {fault}")
                break
            try:
                self.step(t)
            except Exception:  # noqa: BLE001 - the loop keeps the vehicle safe whatever happens
                log.exception("onboard step failed; commanding a level hover")
                try:
                    from control.nmpc import hover_command

                    self.vehicle.write(hover_command(self.params, self._last_x), t, period)
                except Exception:  # noqa: BLE001
                    log.exception("fallback write failed")
            if self.lockstep:
                self.clock.advance(period)
            t_next += period

    # ---- one step ----------------------------------------------------------------------------------------------------
    def _ages(self, t: float, reading: VehicleReading) -> tuple[float, float, object]:
        with self._ref_lock:
            ref = self._ref
        ref_age = t - (ref[2] if ref is not None else self._t_start)
        state_age = t - reading.state_stamp if reading.state is not None else math.inf
        return ref_age, state_age, ref

    def _follow(self, ref) -> bool:
        if ref is None:
            return False
        body = ref[0]
        return bool(int(body.flags) & _FOLLOW) and body.leg_id in self._legs and body.leg_id != self._abandoned_leg

    def step(self, t: float) -> None:
        period = self.cfg.period
        t_read = time.perf_counter()
        reading = self.vehicle.read(t)
        t_publish = time.perf_counter()
        x = reading.state
        ref_age, state_age, ref = self._ages(t, reading)
        mode = self.watchdog.mode
        self._publish_state(t, x if x is not None else self._last_x, ref, state_age)
        t_watchdog = time.perf_counter()
        follow = self._follow(ref)

        # commands
        while True:
            try:
                name, body, query = self._commands.get_nowait()
            except queue.Empty:
                break
            ok, why, trs = self.watchdog.command(t, name, ref_age=ref_age, state_age=state_age,
                                                 ground_alive=self.ground_alive, follow=follow)
            if not ok and name == "takeoff" and self.watchdog.mode is Mode.LANDED and hasattr(self.vehicle, "disarm"):
                self.vehicle.disarm()  # armed for a takeoff the watchdog refused
            if ok and name == "abort" and ref is not None:
                self._abandoned_leg = ref[0].leg_id
            if ok and name == "takeoff" and body.arg is not None:
                self._takeoff_alt = float(np.clip(body.arg, 0.3, self.cfg.geofence.zmax))
            self._reply(query, ok, why)
            self._publish_event(EventCode.COMMAND, mode, self.watchdog.mode,
                                f"{name} {'accepted' if ok else 'refused'}: {why}")
            self._enter(trs, t, x, reading)
            mode = self.watchdog.mode

        # geofence, on the estimate (the vehicle can be pushed out by wind or a bad path)
        if x is not None and state_age <= self.cfg.watchdog.state_stale_after and mode in (
                Mode.TRACK, Mode.COAST, Mode.HOVER, Mode.TAKEOFF):
            if not self.cfg.geofence.contains(x[P], self.cfg.geofence_tolerance):
                self._enter(self.watchdog.force(t, Mode.HOLD, "geofence breach: holding inside the fence"),
                            t, x, reading)

        takeoff_done = x is not None and mode is Mode.TAKEOFF and abs(x[2] - self._target_z()) < 0.1
        touched_down = self._touched_down(mode, x, reading, state_age)
        trs = self.watchdog.step(t, ref_age=ref_age, state_age=state_age, ground_alive=self.ground_alive,
                                 follow=follow, takeoff_done=takeoff_done, touched_down=touched_down)
        self._enter(trs, t, x, reading)
        mode = self.watchdog.mode
        if mode in (Mode.TRACK,) and ref is not None and ref[0].leg_id != self._leg_id and follow:
            self._start_leg(ref[0].leg_id, x)
        self._report_rejections()

        # control
        t_control = time.perf_counter()
        u = self._control(t, mode, x, reading, ref)
        t_write = time.perf_counter()
        self.vehicle.write(u, t, period)
        t_end = time.perf_counter()
        if x is not None:
            self._last_x = x
        self.steps += 1
        cmd = self._cmd_this_step
        self.step_times.record(t_read, t_publish, t_watchdog, t_control, t_write, t_end,
                               getattr(cmd, "reference_ms", math.nan), getattr(cmd, "qp_ms", math.nan))

    def _target_z(self) -> float:
        return getattr(self, "_takeoff_alt", self.cfg.takeoff_altitude)

    def _touched_down(self, mode: Mode, x, reading: VehicleReading, state_age: float) -> bool:
        if mode is Mode.DESCEND:
            return reading.on_ground or self.descent.elapsed > self.descent.expected_touchdown()
        if mode is Mode.LAND and x is not None:
            return reading.on_ground or (x[2] < 0.06 and abs(x[5]) < 0.15)
        return False

    def _enter(self, transitions: list[Transition], t: float, x, reading: VehicleReading) -> None:
        """Entry actions of each new mode, and its event."""
        for tr in transitions:
            to = tr.to_mode
            p = x[P] if x is not None else (self._last_x[P] if self._last_x is not None else np.zeros(3))
            if to in (Mode.HOLD, Mode.HOVER):
                self._hold_at(self.cfg.geofence.clamp(p))
            elif to is Mode.TAKEOFF:
                self._hold_at(np.array([p[0], p[1], self._target_z()]), path_from=p)
            elif to is Mode.LAND:
                self._land_z = float(p[2])
                self._land_xy = np.array(p[:2])
            elif to is Mode.DESCEND:
                self.descent.start(self._last_x if x is None else x, reading.imu_q)
            elif to is Mode.LANDED and hasattr(self.vehicle, "disarm"):
                self.vehicle.disarm()
            elif to is Mode.TRACK:
                with self._ref_lock:
                    ref = self._ref
                if ref is not None and ref[0].leg_id in self._legs:
                    if ref[0].leg_id != self._leg_id or self._target[0] != "leg" or self._truncated:
                        self._start_leg(ref[0].leg_id, x, keep_progress=ref[0].leg_id == self._leg_id)
            self._publish_event(EventCode.TRANSITION, tr.from_mode, tr.to_mode, tr.cause)
            log.info("t=%.2f %s -> %s: %s", tr.t, tr.from_mode.label, tr.to_mode.label, tr.cause)

    def _hold_at(self, p: np.ndarray, path_from: np.ndarray | None = None) -> None:
        self._hold_point = np.asarray(p, float)
        pts = self._hold_point[None] if path_from is None else np.vstack([path_from, self._hold_point])
        self.ctrl.set_path(pts)
        self._target = ("point", self._hold_point)

    def _start_leg(self, leg_id: int, x, keep_progress: bool = False) -> None:
        path = self._legs[leg_id]
        if not keep_progress or self._tracker is None or self._leg_id != leg_id:
            self._tracker = ProgressTracker(path)
            self._tracker.reset(x[P] if x is not None else None)
        self._leg_id = leg_id
        self._abandoned_leg = None
        self._set_leg_path(self._tracker.s, None)
        self._truncated = False
        self._target = ("leg", leg_id)

    def _set_leg_path(self, s_from: float, s_to: float | None) -> None:
        path = self._legs[self._leg_id]
        s_to = path.length if s_to is None else min(s_to, path.length)
        s_from = min(s_from, s_to)
        inner = path.s_knots[(path.s_knots > s_from) & (path.s_knots < s_to)]
        s = np.concatenate([[s_from], inner, [s_to]])
        self.ctrl.set_path(path.position(s))

    def _control(self, t: float, mode: Mode, x, reading: VehicleReading, ref) -> np.ndarray:
        p = self.params
        self._cmd_this_step = None
        if mode is Mode.LANDED:
            self._last_cmd = None
            return np.full(4, p.u_min)
        if mode is Mode.DESCEND or x is None:
            return self.descent.command(reading, self.cfg.period)
        if mode in (Mode.TRACK, Mode.COAST) and self._tracker is not None and self._leg_id in self._legs:
            s_now = self._tracker.update(x[P])
            if mode is Mode.COAST and ref is not None and not self._truncated:
                lookahead = self._nmpc_lookahead()
                if s_now + lookahead >= ref[0].s_auth:
                    self._set_leg_path(s_now, max(ref[0].s_auth, s_now))
                    self._truncated = True
        elif mode is Mode.LAND:
            self._land_z = max(self._land_z - self.cfg.land_rate * self.cfg.period, 0.0)
            xy = getattr(self, "_land_xy", x[:2])
            self.ctrl.set_path(np.array([[xy[0], xy[1], self._land_z]]))
            self._target = ("land",)
        cmd = self.ctrl.step(t, x)
        self._last_cmd = self._cmd_this_step = cmd
        if mode is Mode.LAND and x[2] < 0.12 and self._land_z <= 0.0:
            return np.full(4, p.u_min)  # last centimetres: cut to idle, the floor takes it
        return cmd.u

    def _nmpc_lookahead(self) -> float:
        c = getattr(self.ctrl, "cfg", None)
        return float(c.speed * c.dt * c.horizon) if c is not None else 0.5

    def _publish_state(self, t: float, x, ref, state_age: float) -> None:
        if x is None:
            return
        mode = self.watchdog.mode
        flags = _LOCKSTEP if self.lockstep else 0  # int bits: IntFlag operators cost ~2 µs each at 100 Hz
        if mode in AIRBORNE:
            flags |= _AIRBORNE
        if getattr(self.vehicle, "collided", False):
            flags |= _COLLIDED
        cmd = self._last_cmd
        if cmd is not None and getattr(cmd, "stalled", False):
            flags |= _STALLED
        if cmd is not None and not getattr(cmd, "ok", True):
            flags |= _SOLVER_FAIL
        if state_age > self.cfg.watchdog.state_stale_after:
            flags |= _STATE_STALE
        progress = self._tracker.s if self._tracker is not None else 0.0
        body = StateMsg(t=t, x=np.asarray(x, float), mode=mode, flags=state_flags(flags),
                        leg_id=max(self._leg_id, 0), progress=float(progress),
                        ref_seq=ref[1].seq if ref is not None else 0,
                        ref_stamp=ref[1].stamp if ref is not None else 0.0,
                        solve_ms=float(cmd.solve_ms) if cmd is not None else 0.0,
                        escapes=int(getattr(cmd, "escapes", 0)) if cmd is not None else 0)
        try:
            self._pub_state.put(self.enc.encode(body, t))
        except Exception:  # noqa: BLE001
            log.debug("state publish failed", exc_info=True)

    def _report_rejections(self) -> None:
        total = sum(c.rejected for c in self.counters.values()) + self.guard.rejected
        n_last, t_last = self._last_reject_report
        now = time.monotonic()
        if total > n_last and now - t_last >= 1.0:
            self._last_reject_report = (total, now)
            parts = [f"{k}: {json.dumps({r: n for r, n in c.as_dict().items() if r != 'accepted'})}"
                     for k, c in self.counters.items() if c.rejected]
            if self.guard.rejected:
                g = self.guard.as_dict()
                link = {k: g[k] for k in ("tls_refused", "unauthorised_sessions")}
                parts.append(f"link: {json.dumps(link)}")
            text = "; ".join(parts)
            m = self.watchdog.mode
            self._publish_event(EventCode.REJECT, m, m, f"rejected messages so far: {text}")


# ---- the simulated vehicle and the CLI ---------------------------------------------------------------------------

def build_sim_node(scene, start_xyz, *, drone_id: str = "drone0", clock: str = "sim", seed: int = 0,
                   plant_config=None, mocap=None, listen=None, connect=None, session=None,
                   mocap_dropouts: list[tuple[float, float]] | None = None,
                   lockstep_timeout: float = 0.05, nmpc=None, start_yaw: float = 0.0,
                   security: LinkSecurity | None = None, log_tap: ZenohLogTap | None = None) -> OnboardNode:
    """An onboard node flying the simulated plant in ``scene`` from ``start_xyz`` (z < 0.1: on the floor), heading
    ``start_yaw`` [rad]."""
    from control.quadrotor import QuadrotorParams, hover_state
    from drone_link.vehicle import SimVehicleAdapter
    from sim.vehicle import PlantConfig, SimulatedQuadrotor

    params = QuadrotorParams()
    cyl = scene.obstacle_cylinders()
    boxes = [_box_of(w.as_box()) for w in scene.walls]
    plant = SimulatedQuadrotor(params, plant_config or PlantConfig(rate_hz=500.0), seed, cylinders=cyl,
                               boxes=boxes)
    start = np.asarray(start_xyz, float).reshape(3)
    plant.reset(hover_state(tuple(start), yaw=float(start_yaw)))
    if mocap is None:
        mocap = default_mocap(seed, mocap_dropouts)
    vehicle = SimVehicleAdapter(plant, mocap, seed=seed)
    cfg = OnboardConfig(drone_id=drone_id, clock=clock, geofence=Geofence.from_arena(scene.arena), obstacles=cyl,
                        lockstep_timeout=lockstep_timeout, nmpc=nmpc)
    return OnboardNode(vehicle, cfg, session=session, listen=listen, connect=connect, security=security,
                       log_tap=log_tap)


def _box_of(obj) -> tuple[float, float, float, float, float, float]:
    """Axis-aligned bounding box (x_min, y_min, z_min, x_max, y_max, z_max) of a scene box object."""
    poly = obj.footprint_polygon()
    return (float(poly[:, 0].min()), float(poly[:, 1].min()), obj.z0, float(poly[:, 0].max()),
            float(poly[:, 1].max()), obj.top)


def default_mocap(seed: int, dropouts: list[tuple[float, float]] | None = None):
    """``sim.mocap.MotionCapture`` when the simulator provides it."""
    try:
        from sim.mocap import MotionCapture
    except ImportError:
        if dropouts:
            raise RuntimeError("motion-capture dropouts need sim.mocap.MotionCapture, which is not installed")
        log.warning("sim.mocap is not available: the node flies on the plant's pose without a mocap model")
        return None
    return MotionCapture(seed=seed, dropouts=list(dropouts or []))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sim", action="store_true", help="fly the simulated vehicle (with --vehicle sim)")
    parser.add_argument("--vehicle", choices=("sim", "betaflight-sitl", "betaflight-serial"), default="sim",
                        help="sim: NMPC motor thrusts straight into the plant (default, fast); betaflight-sitl: "
                             "through Betaflight 4.6 SITL in ACRO, the plant as its physics (wall clock); "
                             "betaflight-serial: a real Betaflight board on --port, motion capture on --mocap-port")
    parser.add_argument("--port", default=None, help="betaflight-serial: the board's MSP port (/dev/ttyACM0, ...)")
    parser.add_argument("--baud", type=int, default=115200, help="betaflight-serial: baud rate (default 115200)")
    parser.add_argument("--sitl-offset", type=int, default=None,
                        help="betaflight-sitl: attach to a running flight sim with this port offset")
    parser.add_argument("--mocap-port", type=int, default=None,
                        help="UDP motion-capture input: betaflight-sitl: the flight sim's; betaflight-serial: "
                             "where the motion-capture bridge sends (default 9005)")
    parser.add_argument("--drone-id", default="drone0",
                        help="key chunk of this drone (default drone0, the server's AD_DRONE_ID)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint to listen on (repeatable); default tls/0.0.0.0:7447 with "
                             "certificates, beyond loopback only with them")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint to connect to, e.g. tls/192.168.1.10:7447 (repeatable)")
    add_certificate_arguments(parser)
    parser.add_argument("--clock", choices=("sim", "wall"), default="wall",
                        help="sim: simulated clock, lock-step with the references; wall: real time (default)")
    parser.add_argument("--scene", type=Path, help="scene JSON (world.scene.Scene); default: the empty arena")
    parser.add_argument("--start", default="0,0,0", help="start position x,y,z [m] (z < 0.1: on the floor)")
    parser.add_argument("--start-yaw", type=float, default=0.0, help="start heading [rad] (0 = facing +x)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mocap-dropout", action="append", default=[], metavar="T0:T1",
                        help="simulated motion-capture outage from T0 to T1 [s of node time] (repeatable)")
    parser.add_argument("--lockstep-timeout", type=float, default=0.05,
                        help="sim clock: wall seconds to wait for a reference before stepping without one")
    parser.add_argument("--ideal-plant", action="store_true", help="plant without mismatch, lag, drag, wind")
    parser.add_argument("--realtime", nargs="?", const=REALTIME_DEFAULT, default="off", choices=REALTIME_MODES,
                        help="SCHED_FIFO on an onboard computer (needs root or CAP_SYS_NICE): 'process' (the node "
                             "and zenoh's threads) or 'thread' (the control loop's thread alone); a bare --realtime "
                             f"means {REALTIME_DEFAULT!r}, the better of the two in bench link (docs/link.md)")
    parser.add_argument("--log-level", default="WARNING")


def _parse_xyz(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise SystemExit(f"--start must be three numbers x,y,z in metres, got {text!r}")
    return vals  # type: ignore[return-value]


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(asctime)s onboard %(levelname)s %(message)s")
    if not args.sim and args.vehicle == "sim":
        print("pass --sim (the simulated vehicle) or --vehicle betaflight-sitl (see docs/link.md and docs/fc.md "
              "for the flight-controller adapter)", file=sys.stderr)
        return 2
    from sim.vehicle import PlantConfig
    from world.scene import Scene

    scene = Scene.model_validate_json(args.scene.read_text()) if args.scene else Scene()
    dropouts = []
    for d in args.mocap_dropout:
        try:
            a, b = (float(v) for v in d.split(":"))
        except ValueError:
            print(f"--mocap-dropout must look like T0:T1, got {d!r}", file=sys.stderr)
            return 2
        dropouts.append((a, b))
    try:
        security = security_from_args(args, "onboard", args.drone_id)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    listen = args.listen or ([] if args.connect else [f"{'tls' if security else 'tcp'}/0.0.0.0:7447"])
    if args.realtime == "process":
        from drone_link.session import enable_realtime

        log.warning("scheduling: %s", enable_realtime())  # before the session: zenoh's threads inherit it
    owned_sim = None
    log_tap = ZenohLogTap.install() if security is not None else None
    try:
        if args.vehicle.startswith("betaflight"):
            from drone_link.betaflight import node as fc_node

            if args.vehicle == "betaflight-sitl":
                vehicle, owned_sim = fc_node.open_betaflight_sitl_vehicle(
                    scene, _parse_xyz(args.start), seed=args.seed, start_yaw=args.start_yaw,
                    sitl_offset=args.sitl_offset, mocap_port=args.mocap_port)
            else:
                vehicle = fc_node.open_serial_from_args(args)
            try:  # through Betaflight the node runs on the wall clock: the SITL free-runs in real time
                cfg = OnboardConfig(drone_id=args.drone_id, clock="wall", geofence=Geofence.from_arena(scene.arena),
                                    obstacles=scene.obstacle_cylinders())
                node = OnboardNode(vehicle, cfg, listen=listen, connect=args.connect, security=security,
                                   log_tap=log_tap)
            except Exception:
                vehicle.close()
                if owned_sim is not None:
                    owned_sim.close()
                raise
        else:
            node = build_sim_node(scene, _parse_xyz(args.start), drone_id=args.drone_id, clock=args.clock,
                                  seed=args.seed, plant_config=PlantConfig.ideal().model_copy(update={"rate_hz": 500.0})
                                  if args.ideal_plant else None,
                                  listen=listen, connect=args.connect, mocap_dropouts=dropouts,
                                  lockstep_timeout=args.lockstep_timeout, start_yaw=args.start_yaw, security=security,
                                  log_tap=log_tap)
    except ValueError as e:  # no certificates beyond loopback, unusable certificate files: fail closed
        print(f"error: {e}", file=sys.stderr)
        return 2
    node.cfg.realtime_thread = args.realtime == "thread"  # applied by the loop's thread when it starts
    stop = threading.Event()

    def _term(signum, frame):  # clean exit: the session closes, the ground sees the token go at once
        stop.set()
        node._stop.set()
        node._tick.set()

    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    print(json.dumps({"event": "ready", "drone_id": args.drone_id, "listen": listen, "connect": args.connect,
                      "clock": node.cfg.clock, "vehicle": args.vehicle, "tls": security is not None}), flush=True)
    try:
        node.run()
    finally:
        node.close()
        if owned_sim is not None:
            owned_sim.close()
    if node.vehicle_fault:
        print(json.dumps({"event": "vehicle_lost", "reason": node.vehicle_fault}), flush=True)
        return 3
    return 0
