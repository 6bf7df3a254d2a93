"""``agentic-diffusion onboard``: the onboard node as a process."""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
from pathlib import Path

from drone_link.onboard.executive import OnboardConfig
from drone_link.onboard.geofence import Geofence
from drone_link.onboard.node import OnboardNode
from drone_link.transport.link_guard import ZenohLogTap
from drone_link.transport.security import add_certificate_arguments, security_from_args
from drone_link.transport.session import REALTIME_DEFAULT, REALTIME_MODES, router_client

log = logging.getLogger(__name__)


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
    parser.add_argument("--router", default=None, metavar="ENDPOINT",
                        help="a fleet's zenoh router (agentic-diffusion router), e.g. tls/192.168.1.10:7447: the node "
                             "connects to it as a client instead of listening (with --certs: the router's ACL)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="zenoh endpoint to connect to, e.g. tls/192.168.1.10:7447 (repeatable)")
    parser.add_argument("--fleet", default="", metavar="ID,ID",
                        help="the other drones in the arena (comma-separated ids): kept clear of, held from below "
                             "--min-separation")
    parser.add_argument("--min-separation", type=float, default=0.75,
                        help="closest centre-to-centre distance to another drone of --fleet [m] (default 0.75)")
    add_certificate_arguments(parser)
    parser.add_argument("--clock", choices=("sim", "wall"), default="wall",
                        help="sim: simulated clock, lock-step with the references; wall: real time (default)")
    parser.add_argument("--scene", type=Path, help="scene JSON (world.scene.Scene); default: the empty arena")
    parser.add_argument("--start", default="0,0,0", help="start position x,y,z [m] (z < 0.1: on the floor)")
    parser.add_argument("--start-yaw", type=float, default=0.0, help="start heading [rad] (0 = facing +x)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mocap-dropout", action="append", default=[], metavar="T0:T1",
                        help="simulated motion-capture outage from T0 to T1 [s of node time] (repeatable)")
    parser.add_argument("--lockstep-timeout", type=float, default=None,
                        help="sim clock: let simulated time pass without the ground, one step after this many wall "
                             "seconds without a reference (fault tests); default: time advances only with the ground")
    parser.add_argument("--ideal-plant", action="store_true", help="plant without mismatch, lag, drag, wind")
    parser.add_argument("--realtime", nargs="?", const=REALTIME_DEFAULT, default="off", choices=REALTIME_MODES,
                        help="SCHED_FIFO on an onboard computer (needs root or CAP_SYS_NICE): 'process' (the node "
                             "and zenoh's threads) or 'thread' (the control loop's thread alone); a bare --realtime "
                             f"means {REALTIME_DEFAULT!r}, the better of the two in bench link (docs/link.md)")
    parser.add_argument("--log-level", default="WARNING")


def parse_xyz(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise SystemExit(f"--start must be three numbers x,y,z in metres, got {text!r}")
    return vals  # type: ignore[return-value]


def run(args: argparse.Namespace) -> int:
    """A real vehicle: a Betaflight board on a serial port (``--vehicle betaflight-serial``). The simulated vehicles
    are built by ``drone_link.simulated.node.run``; ``server/onboard_cli.py`` picks one or the other."""
    if args.vehicle != "betaflight-serial":
        print(f"--vehicle {args.vehicle} is simulated: drone_link.simulated.node builds it", file=sys.stderr)
        return 2
    from drone_link.vehicles.betaflight.serial import open_serial_from_args

    scene = load_scene(args)
    return serve(args, lambda link: (flight_controller_node(open_serial_from_args(args), scene, args, link), None))


def parse_fleet(args: argparse.Namespace) -> tuple[str, ...]:
    """``--fleet``'s ids (ValueError, the CLI's bad input, for an invalid one or this drone's own)."""
    from drone_link.wire.keys import check_drone_id

    ids = tuple(check_drone_id(d.strip()) for d in args.fleet.split(",") if d.strip())
    if args.drone_id in ids:
        raise ValueError(f"--fleet lists this drone's own id {args.drone_id!r}: name the other drones only")
    return ids


def load_scene(args: argparse.Namespace):
    """``--scene`` (a ``world.scene.Scene`` JSON file: the arena's geofence and obstacles), else the empty arena."""
    from world.scene import Scene

    return Scene.model_validate_json(args.scene.read_text()) if args.scene else Scene()


def flight_controller_node(vehicle, scene, args: argparse.Namespace, link: dict) -> OnboardNode:
    """The node on a flight-controller vehicle, on the wall clock (the flight controller runs in real time), fenced
    and obstacle-aware from ``scene``; the vehicle is closed when the node cannot start."""
    try:
        cfg = OnboardConfig(drone_id=args.drone_id, clock="wall", geofence=Geofence.from_arena(scene.arena),
                            obstacles=scene.obstacle_cylinders(), fleet=parse_fleet(args),
                            min_separation_m=args.min_separation)
        return OnboardNode(vehicle, cfg, **link)
    except Exception:
        vehicle.close()
        raise


def link_options(args: argparse.Namespace, security) -> dict:
    """The session's keyword arguments: through ``--router`` as a client, else listening (by default on 7447)."""
    if args.router:
        return router_client(args.router, security, listen=args.listen, connect=args.connect)
    listen = args.listen or ([] if args.connect else [f"{'tls' if security else 'tcp'}/0.0.0.0:7447"])
    return dict(listen=listen, connect=args.connect, mode="peer", security=security)


def serve(args: argparse.Namespace, make_node) -> int:
    """Put a node on the link and run it until SIGTERM/SIGINT. ``make_node(link) -> (node, owned)`` builds the
    node with the link's keyword arguments (listen, connect, security, log_tap); ``owned`` (or None) is closed
    after the node. Exit status: 0 clean, 2 bad input (fail closed), 3 vehicle lost."""
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(asctime)s onboard %(levelname)s %(message)s")
    try:
        security = security_from_args(args, "onboard", args.drone_id)
        link = link_options(args, security)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.realtime == "process":
        from drone_link.transport.session import enable_realtime

        log.warning("scheduling: %s", enable_realtime())  # before the session: zenoh's threads inherit it
    log_tap = ZenohLogTap.install() if security is not None else None
    try:
        node, owned = make_node(dict(link, log_tap=log_tap))
    except ValueError as e:  # no certificates beyond loopback, unusable certificate files, a bad port: fail closed
        print(f"error: {e}", file=sys.stderr)
        return 2
    node.cfg.realtime_thread = args.realtime == "thread"  # applied by the loop's thread when it starts

    def _term(signum, frame):  # clean exit: the session closes, the ground sees the token go at once
        node.request_stop()

    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    print(json.dumps({"event": "ready", "drone_id": args.drone_id, "listen": link["listen"],
                      "connect": link["connect"], "mode": link["mode"],
                      "clock": node.cfg.clock, "vehicle": args.vehicle, "tls": security is not None}), flush=True)
    try:
        node.run()
    finally:
        node.close()
        if owned is not None:
            owned.close()
    if node.vehicle_fault:
        print(json.dumps({"event": "vehicle_lost", "reason": node.vehicle_fault}), flush=True)
        return 3
    return 0
