"""The onboard node's flight-controller vehicles: Betaflight SITL, or a real board on a serial port.

``agentic-diffusion onboard --vehicle betaflight-sitl``: without ``--sitl-offset`` the node spawns its own flight
sim (plant bridge + SITL, :class:`FlightSim`) and stops it on exit; with ``--sitl-offset N --mocap-port P`` it
attaches to one that someone else owns (the fault tests kill the node and watch the plant land on Betaflight's
failsafe). The node runs on the wall clock: the SITL free-runs in real time.

``agentic-diffusion onboard --vehicle betaflight-serial --port /dev/ttyACM0 [--mocap-port 9005]``: a real board,
MSP (telemetry + ``MSP_SET_RAW_RC``, receiver mode MSP) on one serial port; the state estimate from motion-capture
poses on UDP (``links.PoseReceiver``, fed by the motion-capture bridge; payload in docs/fc.md) + the board's gyro.
"""

from __future__ import annotations

import numpy as np

from drone_link.betaflight.adapter import BetaflightVehicleAdapter, FlightControllerLost
from drone_link.betaflight.flight_sim import FlightSim, FlightSimConfig
from drone_link.betaflight.sitl import SitlPorts


def _box_of(obj) -> tuple[float, float, float, float, float, float]:
    """Axis-aligned bounding box (x_min, y_min, z_min, x_max, y_max, z_max) of a scene box object."""
    poly = obj.footprint_polygon()
    return (float(poly[:, 0].min()), float(poly[:, 1].min()), obj.z0, float(poly[:, 0].max()),
            float(poly[:, 1].max()), obj.top)


def flight_sim_config(scene, start, *, seed: int = 0, start_yaw: float = 0.0) -> FlightSimConfig:
    return FlightSimConfig(start=tuple(float(v) for v in start), start_yaw=float(start_yaw), seed=seed,
                           cylinders=[tuple(c) for c in scene.obstacle_cylinders()],
                           boxes=[_box_of(w.as_box()) for w in scene.walls])


def open_betaflight_sitl_vehicle(scene, start, *, seed: int = 0, start_yaw: float = 0.0,
                                 sitl_offset: int | None = None, mocap_port: int | None = None):
    """(vehicle adapter, owned flight sim or None); the caller builds the onboard node on the adapter
    (drone_link.onboard.run). The vehicle starts on the floor at ``start`` (x, y)."""
    from control.quadrotor import QuadrotorParams

    start = np.asarray(start, float).reshape(3)
    if start[2] > 0.1:
        raise ValueError("through Betaflight the vehicle starts on the floor (z < 0.1) and arms there")
    owned = None
    if sitl_offset is None:
        owned = FlightSim.start(flight_sim_config(scene, start, seed=seed, start_yaw=start_yaw))
        ports, mocap_port = owned.ports, owned.mocap_port
    else:
        if mocap_port is None:
            raise ValueError("attaching to a running SITL needs its motion-capture port too")
        ports = SitlPorts(sitl_offset)
    try:
        vehicle = BetaflightVehicleAdapter.for_sitl(QuadrotorParams(), ports, mocap_port)
        vehicle.wait_for_pose()
    except Exception:
        if owned is not None:
            owned.close()
        raise
    return vehicle, owned


MOCAP_PORT = 9005  # the onboard computer's UDP motion-capture input (the mocap bridge's default --to-udp)


def open_betaflight_serial_vehicle(port: str, *, baudrate: int = 115200, mocap_port: int = MOCAP_PORT,
                                   mocap_host: str = "127.0.0.1", pose_timeout: float = 3.0):
    """The adapter for a real board on ``port`` (a device path or a pyserial URL). Raises ``MspPortError`` for
    an absent port, ``MspTimeout`` for one that does not answer MSP (both within seconds, never a hang), and
    :class:`FlightControllerLost` when no motion-capture pose arrives on ``mocap_host:mocap_port``."""
    from control.quadrotor import QuadrotorParams
    from drone_link.betaflight.links import PoseReceiver

    poses = PoseReceiver(mocap_port, host=mocap_host)
    try:
        vehicle = BetaflightVehicleAdapter.for_serial(QuadrotorParams(), port, poses, baudrate=baudrate)
    except Exception:
        poses.close()
        raise
    try:
        vehicle.wait_for_pose(pose_timeout)
    except FlightControllerLost as e:
        vehicle.close()
        raise FlightControllerLost(f"{e} on UDP {mocap_host}:{mocap_port}: start the motion-capture bridge "
                                   f"(agentic-diffusion mocap bridge ... --to-udp {mocap_host}:{mocap_port}) or "
                                   "pass --mocap-port") from None
    return vehicle


def open_serial_from_args(args) -> BetaflightVehicleAdapter:
    """``onboard --vehicle betaflight-serial``'s vehicle; ValueError (the CLI's "bad input", exit 2) with what was
    wrong and what to check when the port is missing, absent or silent, or no pose arrives."""
    from drone_link.betaflight.msp_client import MspPortError

    if not args.port:
        raise ValueError("--vehicle betaflight-serial needs --port DEV: the board's USB or UART device "
                         "(e.g. /dev/ttyACM0; `ls /dev/ttyACM* /dev/ttyUSB*` lists them)")
    mocap_port = args.mocap_port or MOCAP_PORT
    try:
        return open_betaflight_serial_vehicle(args.port, baudrate=args.baud, mocap_port=mocap_port)
    except (MspPortError, FlightControllerLost) as e:
        raise ValueError(str(e)) from e
    except OSError as e:  # the UDP motion-capture port is taken
        raise ValueError(f"cannot listen for motion capture on UDP 127.0.0.1:{mocap_port}: {e}; pass another "
                         "--mocap-port") from e
