"""A ground process that flies one leg (fault-injection tests, manual flights)::

    python -m drone_link.ground --drone-id drone0 --connect tcp/127.0.0.1:7447 --path "0,0,1;1,0,1" --timeout 30
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from drone_link.drone import FlightStatus
from drone_link.ground.client import DroneClient, LinkFaults
from drone_link.transport.link_guard import ZenohLogTap
from drone_link.transport.security import add_certificate_arguments, security_from_args
from drone_link.transport.session import router_client


def _parse_path(text: str) -> np.ndarray:
    try:
        return np.array([[float(v) for v in p.split(",")] for p in text.split(";") if p.strip()])
    except ValueError:
        raise SystemExit(f"--path must look like 'x,y,z;x,y,z', got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drone_link.ground", description="fly one leg from a ground process")
    ap.add_argument("--drone-id", default="drone0")
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--router", default=None, metavar="ENDPOINT",
                    help="a fleet's zenoh router (agentic-diffusion router) to connect to as a client")
    ap.add_argument("--path", required=True, help="waypoints 'x,y,z;x,y,z;...' [m]")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--drop-refs", type=float, default=0.0, help="fraction of references to drop (fault injection)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-auto-resume", action="store_true")
    add_certificate_arguments(ap)
    args = ap.parse_args(argv)
    try:
        security = security_from_args(args, "ground", args.drone_id)
        link = (router_client(args.router, security, listen=args.listen, connect=args.connect) if args.router
                else dict(connect=args.connect, listen=args.listen, security=security))
        client = DroneClient(args.drone_id, faults=LinkFaults(drop_refs=args.drop_refs, seed=args.seed),
                             log_tap=ZenohLogTap.install() if security is not None else None, **link)
    except ValueError as e:  # fail closed: no certificates beyond loopback, unusable certificate files
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        print(json.dumps({"event": "ready"}), flush=True)
        res = client.fly_path(_parse_path(args.path), timeout_s=args.timeout, auto_resume=not args.no_auto_resume)
        out = res.summary()
        out.update(final_state=res.states[-1].tolist() if len(res.states) else None,
                   refs_sent=client.refs_sent, refs_dropped=client.refs_dropped, counters=client.link_stats())
        print(json.dumps(out), flush=True)
        return 0 if res.status is FlightStatus.REACHED else 1
    finally:
        client.close()


if __name__ == "__main__":
    sys.exit(main())
