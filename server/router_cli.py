"""``agentic-diffusion router --listen tls/0.0.0.0:7447 --certs DIR --drones d0,d1,d2``: a fleet's zenoh router.

The ground and every drone connect to it as zenoh clients; its access control (``drone_link.transport.router``)
lets each drone's certificate publish on its own keys only and read the others' state, and the ground's command
them all. Without certificates it listens on loopback only (``tcp/127.0.0.1:PORT``); anything else fails closed
with exit status 2.

Output (stdout, one JSON object a line): ``ready`` once listening, ``security`` whenever a count changes (refused
TLS handshakes by reason, sessions of certificates outside the fleet, admitted sessions), ``stopped`` at the end.
Each refusal is also logged on stderr (logger ``drone_link.transport.link_guard``).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading

from drone_link.transport.link_guard import ZenohLogTap
from drone_link.transport.router import FleetRouter, default_listen, router_config, router_security_from_args
from drone_link.transport.security import add_certificate_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to listen on (repeatable); default tls/0.0.0.0:7447 with certificates, "
                             "tcp/127.0.0.1:7447 without (plain TCP only on loopback)")
    add_certificate_arguments(parser)  # --certs DIR: ca.pem + router.pem/.key of `keys init`
    parser.add_argument("--drones", default="", metavar="ID,ID,...",
                        help="the fleet's drone ids (required with certificates: only these onboard certificates "
                             "are admitted, each to its own keys)")
    parser.add_argument("--report-every", type=float, default=1.0, metavar="S",
                        help="how often to check the security counters and print them when they changed [s]")
    parser.add_argument("--log-level", default="WARNING")


def _summary(router: FleetRouter) -> dict:
    d = router.as_dict()
    d.pop("recent", None)
    return d


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.WARNING),
                        format="%(asctime)s router %(levelname)s %(name)s: %(message)s")
    try:
        security = router_security_from_args(args)
        listen = args.listen or default_listen(security)
        router_config(listen, security)  # every check (endpoints, certificate files) before any socket or log tap
    except ValueError as e:  # InsecureLinkError, CertificateError, LinkConfigError, a bad drone id
        print(f"error: {e}", file=sys.stderr)
        return 2
    tap = ZenohLogTap.install() if security is not None else None  # counts refused TLS handshakes
    try:
        router = FleetRouter(listen, security, tap=tap)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print(json.dumps({"event": "ready", **_summary(router)}), flush=True)
    last = None
    try:
        while not stop.wait(max(0.1, args.report_every)):
            now = _summary(router)
            key = (now.get("rejected"), now.get("authorised_sessions"))
            if key != last and security is not None:
                print(json.dumps({"event": "security", **now}), flush=True)
                last = key
    finally:
        final = _summary(router)
        router.close()
        print(json.dumps({"event": "stopped", **final}), flush=True)
    return 0
