"""The onboard flight executive: modes, legs and control, with no transport inside.

The node (:mod:`drone_link.onboard.node`) puts it on the link: it hands in references, paths and commands as they
arrive and calls :meth:`FlightExecutive.step` once per control period; the executive sends what it has to say
through an :class:`ExecutiveOutput` (state messages, events). A test drives it by calling it.

One step (period 10 ms on the node's clock)::

    read     vehicle reading: state estimate (motion capture) + IMU
    publish  the state (t, x, mode, ...) at once, so the ground computes the next reference while we solve
    watchdog geofence, watchdog chain (reference age, state age, ground liveliness) -> transitions -> events
    control  NMPC on the mode's target (leg / hold point / landing point), or blind descent, or idle
    write    motor thrusts to the vehicle (the sim adapter integrates the plant over one period)

Commands are applied between steps (:meth:`FlightExecutive.command`), on what the last step measured, and take
effect in the next one.

The reference stream carries (leg_id, s_auth, FOLLOW): "fly leg ``leg_id`` (sent before through the
``cmd/path`` queryable) but not past arc length ``s_auth``". While references are fresh the NMPC follows the
whole leg; in COAST it keeps going only to the last ``s_auth`` (the rest of the last horizon), then holds.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from control.nmpc import ControlCommand, NMPCConfig, NMPCController, hover_command
from control.quadrotor import P, V
from control.reference import ArcLengthPath, PathError, ProgressTracker
from drone_link.onboard.fleet import Fleet
from drone_link.onboard.geofence import Geofence
from drone_link.onboard.step_times import StepTimes
from drone_link.onboard.watchdog import AIRBORNE, Transition, Watchdog, WatchdogConfig
from drone_link.vehicles.base import Arming, ContactSensing, VehicleAdapter, VehicleReading
from drone_link.vehicles.blind_descent import BlindDescentController
from drone_link.wire.messages import (
    Cause,
    Command,
    EventCode,
    EventMsg,
    Mode,
    Outcome,
    PathMsg,
    RefFlags,
    RefMsg,
    StateFlags,
    StateMsg,
    state_flags,
)

log = logging.getLogger(__name__)

# flag bits as plain ints for the 100 Hz step: IntFlag operators cost ~2 µs each
_FOLLOW = int(RefFlags.FOLLOW)
_LOCKSTEP, _AIRBORNE, _COLLIDED, _STALLED, _SOLVER_FAIL, _STATE_STALE, _REPEAT = (
    int(f) for f in (StateFlags.LOCKSTEP, StateFlags.AIRBORNE, StateFlags.COLLIDED, StateFlags.STALLED,
                     StateFlags.SOLVER_FAIL, StateFlags.STATE_STALE, StateFlags.REPEAT))
KEPT_LEGS = 4  # legs the node remembers (the current one and the last few sent)


@dataclass
class OnboardConfig:
    """Settings of one onboard node.

    Attributes:
        drone_id: key chunk of this drone.
        clock: 'sim' (lock-step with the ground) or 'wall'.
        period: control period [s] (100 Hz).
        geofence: box the vehicle must stay in; paths leaving it are refused.
        obstacles: NMPC obstacle cylinders (c_x, c_y, r, h) [m].
        takeoff_altitude: [m] when a take-off command names none; land_rate: landing descent speed [m/s].
        lockstep_timeout: sim clock only. None (the default): simulated time advances only with the ground's
            steps while a ground is connected. A number: also step after that many wall seconds without one, which
            lets time pass on purpose (the fault tests of a lossy reference stream).
        watchdog: thresholds of the chain.
        nmpc: the NMPC's settings (geofence bounds are filled in from ``geofence``).
        realtime_thread: run the control loop's thread (only it) under SCHED_FIFO (``--realtime thread``).
        fleet: the other drones' ids in the same arena (keys ``ad/v2/<id>/state``): kept clear of as moving
            obstacles, held from below ``min_separation_m`` (centre to centre; two vehicle diameters and a margin).
    """

    drone_id: str = "drone0"
    clock: str = "sim"
    period: float = 0.01
    geofence: Geofence = field(default_factory=lambda: Geofence(-1.3, 1.3, -1.3, 1.3, 0.0, 2.2))
    obstacles: list[tuple[float, float, float, float]] = field(default_factory=list)
    takeoff_altitude: float = 1.0
    land_rate: float = 0.4
    lockstep_timeout: float | None = None
    geofence_tolerance: float = 0.15
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    nmpc: NMPCConfig | None = None
    realtime_thread: bool = False
    fleet: tuple[str, ...] = ()
    min_separation_m: float = 0.75


class Controller(Protocol):
    """What the executive flies with (:class:`control.nmpc.NMPCController`)."""

    def set_path(self, waypoints: np.ndarray) -> None: ...
    def set_obstacles(self, cylinders: list[tuple[float, float, float, float]]) -> None: ...
    def step(self, t: float, x: np.ndarray) -> ControlCommand: ...
    @property
    def lookahead(self) -> float: ...  # [m] the path length one horizon covers


class ExecutiveOutput(Protocol):
    """Where the executive's messages go (the node's publishers; a list in a test)."""

    def state(self, body: StateMsg, stamp: float) -> None: ...
    def event(self, body: EventMsg) -> None: ...


def build_controller(params, cfg: OnboardConfig) -> NMPCController:
    """The NMPC for this node, with the geofence as its state bounds."""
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


class LegBook:
    """The legs the ground sent, the one being flown and the progress along it."""

    def __init__(self) -> None:
        self.paths: dict[int, ArcLengthPath] = {}
        self.current = -1                        # the leg flown (or last flown), -1 before any
        self.tracker: ProgressTracker | None = None
        self.truncated = False                   # COAST cut the NMPC's path at the last authorised arc length
        self.abandoned: int | None = None        # an aborted leg, never resumed by a late reference
        self._lock = threading.Lock()            # paths arrive on a zenoh thread

    def add(self, leg_id: int, path: ArcLengthPath) -> None:
        with self._lock:
            self.paths[leg_id] = path
            for old in sorted(self.paths)[:-KEPT_LEGS]:
                if old != self.current:
                    self.paths.pop(old, None)

    def get(self, leg_id: int) -> ArcLengthPath | None:
        with self._lock:
            return self.paths.get(leg_id)

    def flyable(self, ref: RefMsg | None) -> bool:
        """The reference asks to follow a leg we have (and have not abandoned)."""
        return (ref is not None and bool(int(ref.flags) & _FOLLOW) and ref.leg_id != self.abandoned
                and self.get(ref.leg_id) is not None)

    @property
    def progress(self) -> float:
        return self.tracker.s if self.tracker is not None else 0.0


class _Newest:
    """One value handed from a zenoh thread to the loop's."""

    def __init__(self) -> None:
        self._value = None
        self._lock = threading.Lock()

    def set(self, value) -> None:
        with self._lock:
            self._value = value

    def get(self):
        with self._lock:
            return self._value


@dataclass
class Situation:
    """What the last step measured, which commands between steps are judged on."""

    t: float = 0.0
    reading: VehicleReading | None = None
    x: np.ndarray | None = None
    ref_age: float = math.inf
    state_age: float = math.inf
    follow: bool = False


class FlightExecutive:
    """Modes (the :class:`Watchdog`), legs (:class:`LegBook`) and control for one vehicle.

    Args:
        vehicle: the :class:`~drone_link.vehicles.base.VehicleAdapter`; what else it can do (arm, sense contact)
            is read from the capability protocols it implements.
        cfg: :class:`OnboardConfig`; out: the :class:`ExecutiveOutput`; controller: default the NMPC.
    """

    def __init__(self, vehicle: VehicleAdapter, cfg: OnboardConfig, out: ExecutiveOutput, *,
                 controller: Controller | None = None) -> None:
        self.vehicle = vehicle
        self.cfg = cfg
        self.out = out
        self.arming = vehicle if isinstance(vehicle, Arming) else None
        self.contact = vehicle if isinstance(vehicle, ContactSensing) else None
        self.ctrl: Controller = controller or build_controller(vehicle.params, cfg)
        self.descent = BlindDescentController(vehicle.params)
        x0 = vehicle.read(0.0).state
        self.watchdog = Watchdog(cfg.watchdog, Mode.HOVER if x0 is not None and x0[2] > 0.1 else Mode.LANDED)
        self.legs = LegBook()
        if cfg.drone_id in cfg.fleet:
            raise ValueError(f"the fleet of drone {cfg.drone_id!r} lists its own id: name the other drones only")
        inflation = (cfg.nmpc or NMPCConfig()).obstacle.inflation
        self.fleet = Fleet(cfg.fleet, cfg.min_separation_m, inflation)
        self.ground_alive = True                  # set by the node from the ground's liveliness
        self._ref = _Newest()                     # the newest reference: (RefMsg, seq, stamp, arrival)
        self._now = Situation(x=x0)
        self._on_leg = False                       # the NMPC is flying a leg (not a hold point or a landing)
        self._takeoff_z = cfg.takeoff_altitude
        self._landing: np.ndarray | None = None   # (x, y, z) the descent is heading for, z falling
        self._last_cmd: ControlCommand | None = None
        self._last_state: StateMsg | None = None
        self._t_start = 0.0
        self.step_times = StepTimes()

    # ---- inputs ------------------------------------------------------------------------------------------------
    def set_reference(self, ref: RefMsg, seq: int, stamp: float, arrival: float) -> None:
        """The newest reference (any thread): leg, authorised arc length; ``arrival`` on the node's clock."""
        self._ref.set((ref, seq, stamp, arrival))

    def reference(self) -> tuple[RefMsg, int, float, float] | None:
        return self._ref.get()

    @property
    def lockstep(self) -> bool:
        return self.cfg.clock == "sim"

    @property
    def steps(self) -> int:
        return self.step_times.count

    def accept_path(self, body: PathMsg) -> tuple[Outcome, str]:
        """Store a leg the ground sent (any thread) when it stays inside the geofence and is a usable polyline."""
        points, why = self.cfg.geofence.admit_path(body.points, self.cfg.geofence_tolerance)
        if why is not None:
            return Outcome.OUTSIDE_GEOFENCE, why
        try:
            path = ArcLengthPath(points)
        except PathError as e:
            return Outcome.BAD_PATH, str(e)
        self.legs.add(body.leg_id, path)
        return Outcome.ACCEPTED, f"{len(body.points)} points, {path.length:.2f} m"

    def command(self, command: Command, arg: float | None) -> tuple[Outcome, str]:
        """Apply a command between steps (the loop's thread), on what the last step measured."""
        now = self._now
        mode = self.watchdog.mode
        close = self.fleet.too_close(now.x[P]) if self.fleet and now.x is not None else None
        if command is Command.RESUME and close is not None:
            why = f"drone {close[0]} is {close[1]:.2f} m away (< {self.fleet.min_separation_m:.2f} m): still holding"
            self.emit(EventCode.COMMAND, mode, mode, f"resume refused: {why}", command=command,
                      outcome=Outcome.TOO_CLOSE)
            return Outcome.TOO_CLOSE, why
        outcome, why, trs = self.watchdog.command(now.t, command, ref_age=now.ref_age, state_age=now.state_age,
                                                  ground_alive=self.ground_alive, follow=now.follow)
        ok = outcome is Outcome.ACCEPTED
        if not ok and command is Command.TAKEOFF and self.watchdog.mode is Mode.LANDED and self.arming is not None:
            self.arming.disarm()  # armed for a takeoff the watchdog refused
        ref = self.reference()
        if ok and command is Command.ABORT and ref is not None:
            self.legs.abandoned = ref[0].leg_id
        if ok and command is Command.TAKEOFF:  # every take-off names its altitude or takes the default
            z = self.cfg.takeoff_altitude if arg is None else arg
            self._takeoff_z = float(np.clip(z, 0.3, self.cfg.geofence.zmax))
        self.emit(EventCode.COMMAND, mode, self.watchdog.mode, f"{command.label} {'accepted' if ok else 'refused'}: "
                  f"{why}", command=command, outcome=outcome)
        self._enter(trs, now.x, now.reading)
        return outcome, why

    # ---- outputs -----------------------------------------------------------------------------------------------
    def emit(self, code: EventCode, from_mode: Mode, to_mode: Mode, text: str, *, cause: Cause = Cause.NONE,
             command: Command = Command.NONE, outcome: Outcome = Outcome.ACCEPTED) -> None:
        self.out.event(EventMsg(self._now.t, code, from_mode, to_mode, text, cause, command, outcome))

    def repeat_state(self) -> bool:
        """Send the last state again, flagged REPEAT (a sim node waiting for the ground); False before any."""
        last = self._last_state
        if last is None:
            return False
        self.out.state(StateMsg(last.t, last.x, last.mode, state_flags(int(last.flags) | _REPEAT), last.leg_id,
                                last.progress, last.ref_seq, last.ref_stamp, last.solve_ms, last.escapes), last.t)
        return True

    @property
    def last_state_t(self) -> float | None:
        """Node time of the last state sent (the state a sim-clock ground answers), None before any."""
        last = self._last_state
        return None if last is None else last.t

    def info(self) -> dict:
        return {"mode": self.watchdog.mode.label, "cause": self.watchdog.cause_text,
                "cause_code": self.watchdog.cause.label, "takeoff_altitude": self.cfg.takeoff_altitude,
                "steps": self.steps}

    # ---- life cycle ----------------------------------------------------------------------------------------------
    def start(self, t: float) -> None:
        self._t_start = t  # the reference age counts from here until the first reference arrives
        self._now.t = t
        m = self.watchdog.mode
        self.emit(EventCode.INFO, m, m, f"node up: clock={self.cfg.clock}, mode={m.label}")

    def fail_safe_write(self, t: float) -> None:
        """After a step raised: a level hover command, so the vehicle is never left on a stale one."""
        try:
            self.vehicle.write(hover_command(self.vehicle.params, self._now.x), t, self.cfg.period)
        except Exception:  # noqa: BLE001 - the loop goes on; the watchdog chain still runs next step
            log.exception("fallback write failed")

    # ---- one step ----------------------------------------------------------------------------------------------------
    def step(self, t: float) -> None:
        t_read = time.perf_counter()
        reading = self.vehicle.read(t)
        t_publish = time.perf_counter()
        x = reading.state
        ref_entry = self.reference()
        ref = ref_entry[0] if ref_entry is not None else None
        ref_age = t - (ref_entry[3] if ref_entry is not None else self._t_start)
        state_age = t - reading.state_stamp if x is not None else math.inf
        self._publish_state(t, x if x is not None else self._now.x, ref_entry, state_age)
        t_watchdog = time.perf_counter()
        follow = self.legs.flyable(ref)
        self._now = Situation(t, reading, x if x is not None else self._now.x, ref_age, state_age, follow)
        mode = self.watchdog.mode
        # geofence, on the estimate (the vehicle can be pushed out by wind or a bad path)
        if x is not None and state_age <= self.cfg.watchdog.state_stale_after and mode in (
                Mode.TRACK, Mode.COAST, Mode.HOVER, Mode.TAKEOFF):
            if not self.cfg.geofence.contains(x[P], self.cfg.geofence_tolerance):
                self._enter(self.watchdog.force(t, Mode.HOLD, Cause.GEOFENCE_BREACH,
                                                "geofence breach: holding inside the fence"), x, reading)
        if self.fleet and x is not None:
            self._keep_separation(t, x, reading, fresh=state_age <= self.cfg.watchdog.state_stale_after)
        takeoff_done = x is not None and mode is Mode.TAKEOFF and abs(x[2] - self._takeoff_z) < 0.1
        trs = self.watchdog.step(t, ref_age=ref_age, state_age=state_age, ground_alive=self.ground_alive,
                                 follow=follow, takeoff_done=takeoff_done,
                                 touched_down=self._touched_down(mode, x, reading))
        self._enter(trs, x, reading)
        mode = self.watchdog.mode
        if mode is Mode.TRACK and follow and ref.leg_id != self.legs.current:
            self._start_leg(ref.leg_id, x)
        t_control = time.perf_counter()
        u, cmd = self._control(t, mode, x, reading, ref)
        t_write = time.perf_counter()
        self.vehicle.write(u, t, self.cfg.period)
        t_end = time.perf_counter()
        self.step_times.record(t_read, t_publish, t_watchdog, t_control, t_write, t_end,
                               cmd.reference_ms if cmd is not None else math.nan,
                               cmd.qp_ms if cmd is not None else math.nan)

    def _keep_separation(self, t: float, x: np.ndarray, reading: VehicleReading, *, fresh: bool) -> None:
        """The other drones as the NMPC's moving obstacles; a hold when one is closer than the separation."""
        if self.lockstep:
            self.fleet.wait_for_step(t, self.cfg.period)
            self.fleet.before = t  # one fleet clock: the neighbours' states of the steps before this one
        self.ctrl.set_obstacles(list(self.cfg.obstacles) + self.fleet.cylinders(self.vehicle.params.arm_radius))
        close = self.fleet.too_close(x[P], x[V]) if fresh else None
        if close is not None and self.watchdog.mode in (Mode.TRACK, Mode.COAST, Mode.HOVER, Mode.TAKEOFF):
            self._enter(self.watchdog.force(t, Mode.HOLD, Cause.SEPARATION,
                                            f"drone {close[0]} {close[1]:.2f} m away, closing on "
                                            f"{self.fleet.min_separation_m:.2f} m: holding"), x, reading)

    def _touched_down(self, mode: Mode, x, reading: VehicleReading) -> bool:
        if mode is Mode.DESCEND:
            return reading.on_ground or self.descent.elapsed > self.descent.expected_touchdown()
        if mode is Mode.LAND and x is not None:
            return reading.on_ground or (x[2] < 0.06 and abs(x[5]) < 0.15)
        return False

    def _enter(self, transitions: list[Transition], x, reading: VehicleReading | None) -> None:
        """Entry actions of each new mode, and its event."""
        for tr in transitions:
            to = tr.to_mode
            known = x if x is not None else self._now.x
            p = known[P] if known is not None else np.zeros(3)
            if to in (Mode.HOLD, Mode.HOVER):
                self._hold_at(self.cfg.geofence.clamp(p))
            elif to is Mode.TAKEOFF:
                self._hold_at(np.array([p[0], p[1], self._takeoff_z]), path_from=p)
            elif to is Mode.LAND:
                self._landing = np.array([p[0], p[1], p[2]], float)
                self._on_leg = False
            elif to is Mode.DESCEND:
                self.descent.start(known, reading.imu_q if reading is not None else np.array([1.0, 0, 0, 0]))
            elif to is Mode.LANDED and self.arming is not None:
                self.arming.disarm()
            elif to is Mode.TRACK:
                entry = self.reference()
                legs = self.legs
                if entry is not None and legs.get(entry[0].leg_id) is not None:
                    leg_id = entry[0].leg_id
                    if leg_id != legs.current or legs.truncated or not self._on_leg:
                        self._start_leg(leg_id, x, keep_progress=leg_id == legs.current)
            self.emit(EventCode.TRANSITION, tr.from_mode, tr.to_mode, tr.text, cause=tr.cause)
            log.info("t=%.2f %s -> %s: %s", tr.t, tr.from_mode.label, tr.to_mode.label, tr.text)

    def _hold_at(self, p: np.ndarray, path_from: np.ndarray | None = None) -> None:
        point = np.asarray(p, float)
        self.ctrl.set_path(point[None] if path_from is None else np.vstack([path_from, point]))
        self._on_leg = False

    def _start_leg(self, leg_id: int, x, keep_progress: bool = False) -> None:
        legs = self.legs
        path = legs.get(leg_id)
        if not keep_progress or legs.tracker is None or legs.current != leg_id:
            legs.tracker = ProgressTracker(path)
            legs.tracker.reset(x[P] if x is not None else None)
        legs.current = leg_id
        legs.abandoned = None
        self._on_leg = True
        self._set_leg_path(legs.tracker.s, None)
        legs.truncated = False

    def _set_leg_path(self, s_from: float, s_to: float | None) -> None:
        path = self.legs.get(self.legs.current)
        s_to = path.length if s_to is None else min(s_to, path.length)
        s_from = min(s_from, s_to)
        inner = path.s_knots[(path.s_knots > s_from) & (path.s_knots < s_to)]
        self.ctrl.set_path(path.position(np.concatenate([[s_from], inner, [s_to]])))

    def _control(self, t: float, mode: Mode, x, reading: VehicleReading, ref: RefMsg | None
                 ) -> tuple[np.ndarray, ControlCommand | None]:
        params = self.vehicle.params
        if mode is Mode.LANDED:
            self._last_cmd = None
            return np.full(4, params.u_min), None
        if mode is Mode.DESCEND or x is None:
            return self.descent.command(reading, self.cfg.period), None
        legs = self.legs
        if mode in (Mode.TRACK, Mode.COAST) and legs.tracker is not None and legs.get(legs.current) is not None:
            s_now = legs.tracker.update(x[P])
            if mode is Mode.COAST and ref is not None and not legs.truncated:
                if s_now + self.ctrl.lookahead >= ref.s_auth:
                    self._set_leg_path(s_now, max(ref.s_auth, s_now))
                    legs.truncated = True
        elif mode is Mode.LAND:
            land = self._landing if self._landing is not None else np.array([x[0], x[1], x[2]], float)
            land[2] = max(land[2] - self.cfg.land_rate * self.cfg.period, 0.0)
            self._landing = land
            self.ctrl.set_path(land[None].copy())
        cmd = self.ctrl.step(t, x)
        self._last_cmd = cmd
        if mode is Mode.LAND and x[2] < 0.12 and self._landing[2] <= 0.0:
            return np.full(4, params.u_min), cmd  # last centimetres: cut to idle, the floor takes it
        return cmd.u, cmd

    def _publish_state(self, t: float, x, ref_entry, state_age: float) -> None:
        if x is None:
            return
        mode = self.watchdog.mode
        flags = _LOCKSTEP if self.lockstep else 0
        if mode in AIRBORNE:
            flags |= _AIRBORNE
        if self.contact is not None and self.contact.collided:
            flags |= _COLLIDED
        cmd = self._last_cmd
        if cmd is not None and cmd.stalled:
            flags |= _STALLED
        if cmd is not None and not cmd.ok:
            flags |= _SOLVER_FAIL
        if state_age > self.cfg.watchdog.state_stale_after:
            flags |= _STATE_STALE
        body = StateMsg(t=t, x=np.asarray(x, float), mode=mode, flags=state_flags(flags),
                        leg_id=max(self.legs.current, 0), progress=float(self.legs.progress),
                        ref_seq=ref_entry[1] if ref_entry is not None else 0,
                        ref_stamp=ref_entry[2] if ref_entry is not None else 0.0,
                        solve_ms=float(cmd.solve_ms) if cmd is not None else 0.0,
                        escapes=int(cmd.escapes) if cmd is not None else 0)
        self._last_state = body
        self.out.state(body, t)
