"""``agentic-diffusion mocap bridge``: republish a motion-capture source to where the vehicle needs it.

A real board flies on the Betaflight adapter, whose motion-capture input is the onboard node's
:class:`drone_link.vehicles.betaflight.links.PoseReceiver` (UDP on the onboard computer, ``sitl_packets.MOCAP`` samples
stamped on that machine's ``time.monotonic``). The bridge runs on the onboard computer and feeds it::

    # the lab's Motive multicasts NatNet to the onboard computer's Wi-Fi address
    agentic-diffusion mocap bridge --natnet 192.168.1.5 --local 192.168.1.30 --drone-body drone --to-udp 127.0.0.1:9005
    # or the ground reads NatNet and forwards the poses over the drone link (mutual TLS)
    agentic-diffusion mocap bridge --natnet 192.168.1.5 --local 192.168.1.10 --to-zenoh --drone-id drone0 \\
        --connect tls/192.168.1.30:7447 --certs keys/           # on the ground: role ground
    agentic-diffusion mocap bridge --zenoh --drone-id drone0 --listen tls/0.0.0.0:7448 --certs keys/ \\
        --drone-body drone --to-udp 127.0.0.1:9005             # on the onboard computer: role onboard

Only fresh, tracked poses of the drone's body go to the UDP input: a body Motive lost, or a stream that stops,
sends nothing, so the adapter's state estimate goes stale and the onboard watchdog handles it as it handles any
motion-capture dropout (DESCEND / hold, docs/link.md).
"""

from __future__ import annotations

import argparse
import logging
import socket
import sys
import time

from drone_link.transport.security import add_certificate_arguments, security_from_args
from drone_link.vehicles.betaflight.sitl_packets import mocap_pack
from sensors.base import PoseSource, RigidBodyPose, SensorError

log = logging.getLogger(__name__)


class PoseForwarder:
    """Each new tracked pose of ``source`` once: the drone body's to a UDP ``PoseReceiver``, every body to a
    zenoh publisher. ``step()`` forwards what is new and returns how many poses it sent."""

    def __init__(self, source: PoseSource, *, drone_body: str | None, udp_target: tuple[str, int] | None = None,
                 publisher=None) -> None:
        if udp_target is not None and not drone_body:
            raise ValueError("the UDP motion-capture input carries one body: name it with --drone-body")
        self.source, self.drone_body, self.udp_target, self.publisher = source, drone_body, udp_target, publisher
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if udp_target else None
        self._sent_stamp: dict[str, float] = {}
        self.sent_udp = 0
        self.sent_zenoh = 0

    def step(self) -> int:
        n = 0
        for name, pose in self.source.latest().items():
            if not pose.tracked or self._sent_stamp.get(name) == pose.stamp_s:
                continue
            self._sent_stamp[name] = pose.stamp_s
            n += self._forward(pose)
        return n

    def _forward(self, pose: RigidBodyPose) -> int:
        n = 0
        if self._sock is not None and pose.name == self.drone_body:
            self._sock.sendto(mocap_pack(pose.stamp_s, pose.position, pose.quaternion), self.udp_target)
            self.sent_udp += 1
            n += 1
        if self.publisher is not None:
            self.publisher.publish(pose)
            self.sent_zenoh += 1
            n += 1
        return n

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--natnet", metavar="SERVER", help="read OptiTrack Motive's NatNet stream from this address")
    src.add_argument("--zenoh", action="store_true", help="read poses from the drone link's motion-capture keys")
    parser.add_argument("--local", default="0.0.0.0", help="NatNet: this machine's address facing Motive")
    parser.add_argument("--unicast", action="store_true", help="NatNet: unicast instead of multicast")
    parser.add_argument("--up-axis", choices=("y", "z"), default="y", help="NatNet: Motive's up axis (default y)")
    parser.add_argument("--drone-id", default="drone0", help="the drone whose link keys carry the poses")
    parser.add_argument("--drone-body", help="the rigid body that is the drone (required with --to-udp)")
    parser.add_argument("--to-udp", metavar="HOST:PORT", help="the onboard node's motion-capture UDP input")
    parser.add_argument("--to-zenoh", action="store_true", help="publish on the drone link's motion-capture keys")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="zenoh endpoint to listen on")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="zenoh endpoint to connect to")
    add_certificate_arguments(parser)
    parser.add_argument("--rate", type=float, default=200.0, help="poll rate [Hz] (default 200)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default never)")


def _udp_target(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--to-udp must look like HOST:PORT, got {text!r}")
    return host, int(port)


def _open(args: argparse.Namespace):
    """(pose source, zenoh publisher or None, things to close)."""
    from sensors.natnet import NatNetConfig, NatNetPoseSource

    session = None
    if args.zenoh or args.to_zenoh:
        from drone_link.transport.session import open_session

        role = "onboard" if args.zenoh else "ground"  # who reads the keys on the vehicle, who writes them
        session = open_session(listen=args.listen, connect=args.connect,
                               security=security_from_args(args, role, args.drone_id))
    if args.zenoh:
        from sensors.zenoh_pose import ZenohPoseSource

        source = ZenohPoseSource(session, args.drone_id)
    else:
        source = NatNetPoseSource(NatNetConfig(server_address=args.natnet, local_address=args.local,
                                               multicast_group=None if args.unicast else "239.255.42.99",
                                               up_axis=args.up_axis))
    publisher = None
    if args.to_zenoh:
        from sensors.zenoh_pose import ZenohPosePublisher

        publisher = ZenohPosePublisher(session, args.drone_id)
    return source, publisher, session


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s mocap-bridge %(levelname)s %(message)s")
    if not args.to_udp and not args.to_zenoh:
        print("error: say where the poses go: --to-udp HOST:PORT and/or --to-zenoh", file=sys.stderr)
        return 2
    try:
        source, publisher, session = _open(args)
        forwarder = PoseForwarder(source, drone_body=args.drone_body, publisher=publisher,
                                  udp_target=_udp_target(args.to_udp) if args.to_udp else None)
    except (ValueError, SensorError) as e:  # bad endpoint, no certificates beyond loopback, no NatNet server
        print(f"error: {e}", file=sys.stderr)
        return 2
    period, end = 1.0 / args.rate, None if args.duration is None else time.monotonic() + args.duration
    try:
        while end is None or time.monotonic() < end:
            forwarder.step()
            time.sleep(period)
    except KeyboardInterrupt:
        pass
    finally:
        print(f"forwarded {forwarder.sent_udp} poses over UDP, {forwarder.sent_zenoh} over zenoh", file=sys.stderr)
        forwarder.close()
        source.close()
        if publisher is not None:
            publisher.close()
        if session is not None:
            session.close()
    return 0
