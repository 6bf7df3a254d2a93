"""A real Betaflight board on a serial port: ``agentic-diffusion onboard --vehicle betaflight-serial --port
/dev/ttyACM0 [--mocap-port 9005]``. MSP (telemetry + ``MSP_SET_RAW_RC``, receiver mode MSP) on one serial port; the
state estimate from motion-capture poses on UDP (``links.PoseReceiver``, fed by the motion-capture bridge; payload
in docs/fc.md) + the board's gyro."""

from __future__ import annotations

from drone_link.vehicles.betaflight.adapter import BetaflightVehicleAdapter, FlightControllerLost

MOCAP_PORT = 9005  # the onboard computer's UDP motion-capture input (the mocap bridge's default --to-udp)


def open_betaflight_serial_vehicle(port: str, *, baudrate: int = 115200, mocap_port: int = MOCAP_PORT,
                                   mocap_host: str = "127.0.0.1", pose_timeout: float = 3.0):
    """The adapter for a real board on ``port`` (a device path or a pyserial URL). Raises ``MspPortError`` for
    an absent port, ``MspTimeout`` for one that does not answer MSP (both within seconds, never a hang), and
    :class:`FlightControllerLost` when no motion-capture pose arrives on ``mocap_host:mocap_port``."""
    from control.quadrotor import QuadrotorParams
    from drone_link.vehicles.betaflight.links import PoseReceiver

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
    from drone_link.vehicles.betaflight.msp_client import MspPortError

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
