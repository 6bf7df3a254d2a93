"""Our plant as Betaflight SITL's physics, in a process of its own (it must outlive an onboard node we kill).

    sim = FlightSim.start(FlightSimConfig(start=(0, 0, 0)))     # spawns: plant bridge process -> SITL process
    sim.ports                       # SitlPorts: RC and MSP go straight to the SITL
    sim.mocap_port                  # UDP: pose samples (sim.mocap model) for the onboard adapter
    sim.truth()                     # true state, contacts, loop statistics
    sim.close()                     # stops the bridge, which stops and reaps the SITL

The bridge loop runs at ``rate_hz`` (1 kHz) on the wall clock: it advances the motor/ESC model and the plant by the
elapsed time (1 ms RK4 substeps), sends the state packet, and takes the SITL's motor reply as the new rotor
commands. Every ``mocap_period`` it sends a motion-capture sample. Commands from the parent arrive on a pipe.
"""

from __future__ import annotations

import multiprocessing as mp
import socket
import threading
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from drone_link.vehicles.betaflight.sitl import HOST, SitlPorts
from drone_link.vehicles.betaflight.sitl_packets import MOCAP, mocap_unpack  # noqa: E402,F401 (re-exported)


@dataclass
class FlightSimConfig:
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw: float = 0.0
    seed: int = 0
    cylinders: list = field(default_factory=list)
    boxes: list = field(default_factory=list)
    rate_hz: float = 1000.0
    mocap_period: float = 0.005
    mocap_noise: bool = True
    ideal_plant: bool = False
    # how the warm-up feeds idle RC: "udp" (the SITL's UDP RC, which then becomes its receiver for good) or "msp"
    # (MSP_SET_RAW_RC on UART1: the SITL keeps its default receiver, MSP, as a board flown over the serial path)
    rc_link: str = "udp"
    # SCHED_FIFO for the bridge and the SITL it spawns (inherited), where permitted: they stand in for physics and
    # for the flight controller's own microcontroller, neither of which shares a CPU with other jobs. The onboard
    # node is not raised (its loaded computer is part of what is tested). AD_SITL_REALTIME=0 turns it off.
    realtime: bool = True
    realtime_priority: int = 30  # above the onboard node's --realtime (20): physics is never late


def _make_plant(cfg: FlightSimConfig):
    from control.quadrotor import QuadrotorParams, hover_state
    from sim.vehicle import PlantConfig, SimulatedQuadrotor

    params = QuadrotorParams()
    base = PlantConfig.ideal() if cfg.ideal_plant else PlantConfig()
    # the rotor lag lives in the motor/ESC model here, not in the plant's force lag
    plant_cfg = base.model_copy(update={"motor_tau": 0.0, "rate_hz": cfg.rate_hz})
    plant = SimulatedQuadrotor(params, plant_cfg, cfg.seed, cylinders=cfg.cylinders or None,
                               boxes=cfg.boxes or None)
    plant.reset(hover_state(tuple(cfg.start), yaw=cfg.start_yaw))
    return params, plant


def _make_mocap(cfg: FlightSimConfig):
    if not cfg.mocap_noise:
        return None
    try:
        from sim.mocap import MotionCapture
    except ImportError:  # the world/ redesign may have moved it; the pose is then exact
        return None
    return MotionCapture(seed=cfg.seed)


class _Bridge:
    """The child process's state: plant, motors, sockets, statistics."""

    def __init__(self, cfg: FlightSimConfig, ports: SitlPorts, mocap_port: int) -> None:
        from sim.motor import MotorEscConfig, MotorEscModel

        self.cfg = cfg
        self.ports = ports
        self.params, self.plant = _make_plant(cfg)
        self.motors = MotorEscModel(MotorEscConfig.for_params(self.params))
        self.motors.reset(0.0)
        self.mocap = _make_mocap(cfg)
        self.mocap_port = mocap_port
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, ports.motors))
        self.sock.setblocking(False)
        self.command = np.zeros(4)
        self.acc = np.zeros(3)
        self.t0 = time.monotonic()
        self.t_last = self.t0
        self.steps = self.replies = 0
        self.sitl_start_ups = 1  # SITL processes started until one came up healthy (_warm_up)
        self.motor_log: list[tuple[float, float]] = []    # (monotonic, mean command) when it changes
        self.history: list[np.ndarray] = []               # [t, x (13), mean command] every 10 ms
        self._next_mocap = self._next_log = 0.0

    def tick(self) -> None:
        now = time.monotonic()
        dt = min(now - self.t_last, 0.02)
        self.t_last = now
        if dt > 0:
            v0 = self.plant.state[3:6]
            thrust = self.motors.step(self.command, dt)
            x = self.plant.step(thrust, dt)
            self.acc = (x[3:6] - v0) / dt
        x = self.plant.state
        from drone_link.vehicles.betaflight.sitl_packets import pack_state

        self.sock.sendto(pack_state(now - self.t0, x, self.acc), (HOST, self.ports.state))
        self.steps += 1
        self._drain_motors(now)
        if now >= self._next_mocap:
            self._next_mocap = now + self.cfg.mocap_period
            self._send_mocap(now, x)
        if now >= self._next_log:
            self._next_log = now + 0.01
            self.history.append(np.concatenate([[now - self.t0], x, [float(np.mean(self.command))]]))

    def _drain_motors(self, now: float) -> None:
        from drone_link.vehicles.betaflight.sitl_packets import unpack_motors

        while True:
            try:
                data = self.sock.recv(64)
            except BlockingIOError:
                return
            self.replies += 1
            m = unpack_motors(data)
            if not self.motor_log or abs(self.motor_log[-1][1] - float(np.mean(m))) > 1e-4:
                self.motor_log.append((now, float(np.mean(m))))
                del self.motor_log[:-5000]
            self.command = m

    def _send_mocap(self, now: float, x: np.ndarray) -> None:
        if self.mocap is not None:
            s = self.mocap.measure(now - self.t0, x)
            if s is None:
                return
            pkt = MOCAP.pack(self.t0 + s.t, *s.position, *s.quaternion)
        else:
            pkt = MOCAP.pack(now, *x[0:3], *x[6:10])
        self.sock.sendto(pkt, (HOST, self.mocap_port))

    def truth(self) -> dict:
        p = self.plant
        elapsed = max(time.monotonic() - self.t0, 1e-9)
        return {"t": time.monotonic() - self.t0, "x": p.state, "motor_command": self.command.copy(),
                "thrust": self.motors.thrust.copy(), "contacts": len(p.contacts), "collided": p.collided,
                "first_contact": asdict(p.contacts[0]) if p.contacts else None,
                "min_clearance": float(p.min_clearance), "steps": self.steps, "replies": self.replies,
                "loop_hz": self.steps / elapsed, "reply_ratio": self.replies / max(self.steps, 1),
                "realtime": _is_realtime(), "sitl_start_ups": self.sitl_start_ups}

    def reset(self, x0: np.ndarray, cylinders=None, boxes=None) -> None:
        from sim.vehicle import _as_rows

        if cylinders is not None:
            self.plant.obstacles.cylinders = _as_rows(cylinders, 4, "cylinders")
        if boxes is not None:
            self.plant.obstacles.boxes = _as_rows(boxes, 6, "boxes")
        airborne = x0[2] > 0.05
        self.plant.reset(np.asarray(x0, float))
        self.motors.reset(self.plant.mass * self.params.gravity / 4.0 if airborne else 0.0)
        self.history.clear()


def _is_realtime() -> bool:
    import os

    try:
        return os.sched_getscheduler(0) == os.SCHED_FIFO
    except (AttributeError, OSError):
        return False


def _serve(conn, cfg: FlightSimConfig, mocap_port: int) -> None:
    """Child process entry: own the SITL, run the bridge until told to stop or the parent vanishes."""
    import os


    if cfg.realtime and os.environ.get("AD_SITL_REALTIME", "1") != "0":
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.realtime_priority))
        except (AttributeError, PermissionError, OSError) as e:
            print(f"flight sim: real-time scheduling not available ({e}); normal priority", flush=True)
    try:
        sitl, bridge = _start_healthy_sitl(cfg, mocap_port)
    except Exception as e:  # noqa: BLE001 - report to the parent instead of dying silently
        conn.send(("error", f"{type(e).__name__}: {e}"))
        return
    try:
        conn.send(("ready", sitl.ports.offset))
        _loop(conn, bridge, sitl)
    finally:
        sitl.close()


def _start_healthy_sitl(cfg: FlightSimConfig, mocap_port: int):
    """(SITL, bridge) once a start-up passes :func:`_warm_up`; a start-up that fails (no MSP reply, a port taken
    meanwhile) or stays unhealthy is replaced by a fresh one, up to ``WARM_UP_ATTEMPTS`` in all."""
    from drone_link.vehicles.betaflight.sitl import SitlError, SitlProcess

    why = ""
    for attempt in range(WARM_UP_ATTEMPTS):
        try:
            sitl = SitlProcess.configured()
        except SitlError as e:
            why = str(e)
            print(f"flight sim: SITL start-up {attempt + 1} failed ({why}); starting another", flush=True)
            continue
        try:
            bridge = _Bridge(cfg, sitl.ports, mocap_port)
            why = _warm_up(bridge)
        except BaseException:
            sitl.close()
            raise
        if why is None:
            bridge.sitl_start_ups = attempt + 1
            return sitl, bridge
        bridge.sock.close()
        sitl.close()
        print(f"flight sim: SITL start-up {attempt + 1} unhealthy ({why}); restarting it", flush=True)
    raise FlightSimError(f"no healthy SITL in {WARM_UP_ATTEMPTS} start-ups: {why}")


WARM_UP_ATTEMPTS = 3
START_UP_BLOCKS = {"BOOTGRACE", "CALIB", "RXLOSS"}


def _warm_up(bridge: _Bridge, timeout: float = 9.0) -> str | None:
    """Run the bridge with idle RC frames until Betaflight's start-up arming blocks clear (boot grace 5 s, gyro
    calibration, RX). They clear only if the firmware's gyro/PID/RX tasks run: the scheduler defect of the stock
    SITL (tasks parked at 0 Hz after a preempted start, docs/fc.md) shows up here, and then the SITL is
    restarted. Returns None when healthy, else why not."""
    from drone_link.vehicles.betaflight.links import MspRcLink, UdpRcLink
    from drone_link.vehicles.betaflight.msp_client import MspClient, MspPortError
    from drone_link.vehicles.betaflight.rc import Sticks

    msp = MspClient(bridge.ports.msp_url, timeout=0.5)
    rc = MspRcLink(msp) if bridge.cfg.rc_link == "msp" else UdpRcLink(HOST, bridge.ports.rc)
    idle = Sticks().channels()
    deadline, next_rc, next_poll = time.monotonic() + timeout, 0.0, 0.0
    blocks: list[str] = ["no status yet"]
    try:
        while time.monotonic() < deadline:
            now = time.monotonic()
            bridge.tick()
            if now >= next_rc:
                try:
                    rc.send(idle)
                except MspPortError:
                    pass  # the status poll below says what is wrong
                next_rc = now + 0.01
            if now >= next_poll:
                next_poll = now + 0.2
                try:
                    blocks = msp.status_ex().arming_blocks
                except MspPortError as e:
                    blocks = [str(e)]
                if not START_UP_BLOCKS & set(blocks) and bridge.replies > 0.5 * bridge.steps:
                    return None
            time.sleep(0.0008)
    finally:
        msp.close()
        rc.close()
    return f"after {timeout:.0f} s: blocks {', '.join(blocks)}, motor replies {bridge.replies}/{bridge.steps}"


def _loop(conn, bridge: _Bridge, sitl) -> None:
    period = 1.0 / bridge.cfg.rate_hz
    next_t = time.monotonic()
    while True:
        bridge.tick()
        if conn.poll():
            try:
                msg = conn.recv()
            except EOFError:
                return
            if not _handle(conn, bridge, sitl, msg):
                return
        if not sitl.alive:
            conn.send(("sitl_exited", sitl.proc.returncode))
            return
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.05:
            next_t = time.monotonic()  # far behind (preempted): do not burst


def _handle(conn, bridge: _Bridge, sitl, msg) -> bool:
    kind = msg[0]
    if kind == "stop":
        conn.send(("stopped",))
        return False
    if kind == "truth":
        conn.send(("truth", bridge.truth()))
    elif kind == "history":
        conn.send(("history", np.array(bridge.history)))
        bridge.history.clear()
    elif kind == "motor_log":
        conn.send(("motor_log", list(bridge.motor_log)))
    elif kind == "reset":
        bridge.reset(*msg[1:])
        conn.send(("reset",))
    elif kind == "sitl_pid":
        conn.send(("sitl_pid", sitl.proc.pid))
    return True


class FlightSimError(RuntimeError):
    pass


class FlightSim:
    """Parent-side handle of the bridge process."""

    def __init__(self, proc, conn, ports: SitlPorts, mocap_port: int) -> None:
        self.proc, self._conn, self.ports, self.mocap_port = proc, conn, ports, mocap_port
        self._lock = threading.Lock()  # one question at a time on the pipe (a recorder asks from zenoh's thread)

    @classmethod
    def start(cls, cfg: FlightSimConfig | None = None, *, mocap_port: int | None = None,
              timeout: float = 120.0) -> "FlightSim":
        cfg = cfg or FlightSimConfig()
        mocap_port = mocap_port or _free_udp_port()
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_serve, args=(child, cfg, mocap_port), name="fc-flight-sim", daemon=True)
        proc.start()
        if not parent.poll(timeout):
            proc.kill()
            raise FlightSimError(f"flight sim did not start within {timeout:.0f} s")
        msg = parent.recv()
        if msg[0] != "ready":
            proc.join(2.0)
            raise FlightSimError(f"flight sim failed to start: {msg[1]}")
        return cls(proc, parent, SitlPorts(msg[1]), mocap_port)

    def _ask(self, *msg, timeout: float = 5.0):
        with self._lock:
            if not self.proc.is_alive():
                raise FlightSimError(f"flight sim process exited ({self.proc.exitcode})")
            self._conn.send(msg)
            while self._conn.poll(timeout):
                reply = self._conn.recv()
                if reply[0] == "sitl_exited":
                    raise FlightSimError(f"the SITL exited with {reply[1]}")
                if reply[0] == msg[0] or (msg[0] == "stop" and reply[0] == "stopped"):
                    return reply[1] if len(reply) > 1 else None
            raise FlightSimError(f"flight sim did not answer {msg[0]!r} within {timeout} s")

    def truth(self) -> dict:
        return self._ask("truth")

    def history(self) -> np.ndarray:
        return self._ask("history")

    def motor_log(self) -> list[tuple[float, float]]:
        return self._ask("motor_log")

    def reset(self, x0: np.ndarray, cylinders=None, boxes=None) -> None:
        self._ask("reset", np.asarray(x0, float), cylinders, boxes)

    def sitl_pid(self) -> int:
        return self._ask("sitl_pid")

    @property
    def alive(self) -> bool:
        return self.proc.is_alive()

    def close(self) -> None:
        if self.proc.is_alive():
            try:
                self._ask("stop", timeout=3.0)
            except (FlightSimError, OSError, EOFError):
                pass
            self.proc.join(3.0)
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(2.0)

    def __enter__(self) -> "FlightSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]
