"""``agentic-diffusion keys init --out DIR [--drone-id ID ...]``: the drone link's CA and certificates.

Writes a CA, the ground certificate, one onboard certificate per drone id and the router certificate of a fleet
(``router.pem/.key``, used by ``agentic-diffusion router``; see ``drone_link.transport.certs``) into DIR (mode 0700;
private keys 0600). Copy ``ca.pem`` + ``onboard-<id>.pem/.key`` to the drone's computer, ``ca.pem`` +
``router.pem/.key`` to the router's, keep ``ca.key`` off all of them once done, and point ``onboard``/``serve``/
``router`` at the folder with ``--certs DIR`` or ``AD_LINK_CERTS=DIR``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from drone_link.transport.certs import DEFAULT_DAYS, CertificateError, init_keys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="folder for the CA, keys and certificates")
    parser.add_argument("--drone-id", action="append", default=[], metavar="ID",
                        help="a drone to make an onboard certificate for (repeatable; default sim0)")
    parser.add_argument("--days", type=int, default=DEFAULT_DAYS, help=f"validity [days] (default {DEFAULT_DAYS})")
    parser.add_argument("--san", action="append", default=[], metavar="NAME_OR_IP",
                        help="extra DNS name or IP address in every certificate (repeatable)")
    parser.add_argument("--force", action="store_true", help="replace an existing CA (re-issues everything)")


def run(args: argparse.Namespace) -> int:
    try:
        written = init_keys(args.out, args.drone_id or ["sim0"], days=args.days, sans=args.san, force=args.force)
    except (CertificateError, ValueError, OSError) as e:
        print(f"error: {e}")
        return 2
    print(json.dumps({k: str(v) for k, v in written.items()}, indent=2))
    print(f"keep {args.out / 'ca.key'} offline once the certificates are issued; copy ca.pem and "
          "onboard-<id>.pem/.key to each drone (and router.pem/.key to a fleet's router)")
    return 0
