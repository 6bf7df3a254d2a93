"""Intruder zenoh sessions against a drone link, for ``bench link`` and the secure-link tests.

Kinds (TLS endpoint ``tls/HOST:PORT`` of a node made with ``keys init`` certificates in ``link_dir``):

    no_certificate   trusts the link's CA (its certificate is public) but has no client certificate
    other_ca         a certificate named ``ad-ground`` — the right name — from another CA
    wrong_role       a certificate of the link's own CA with an onboard name (``ad-onboard-elsewhere``)
    plain_tcp        plain TCP to the TLS port

Against a plain link every kind is just a plain session (what anyone on the network could do before).
Each intruder sends well-formed references for leg :data:`INTRUDER_LEG` and, on request, commands.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from drone_link.transport.certs import GROUND_CN, make_ca, make_leaf, onboard_cn, write_pair
from drone_link.wire.keys import Keys
from drone_link.wire.messages import CommandMsg, Encoder, PathMsg, RefFlags, RefMsg

INTRUDER_LEG = 666
KINDS = ("no_certificate", "other_ca", "wrong_role", "plain_tcp")
WRONG_ROLE_CN = onboard_cn("elsewhere")


def make_intruder_certs(link_dir: Path, out_dir: Path) -> Path:
    """An other-CA ``ad-ground`` certificate and a wrong-role certificate of the link's CA, in ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    o_key, o_ca = make_ca("someone-else-ca")
    write_pair(out_dir, "other-ca", o_key, o_ca)
    write_pair(out_dir, "other-ca-ground", *make_leaf(o_key, o_ca, GROUND_CN))
    ca_key = serialization.load_pem_private_key((Path(link_dir) / "ca.key").read_bytes(), password=None)
    ca_cert = x509.load_pem_x509_certificate((Path(link_dir) / "ca.pem").read_bytes())
    write_pair(out_dir, "wrong-role", *make_leaf(ca_key, ca_cert, WRONG_ROLE_CN))
    return out_dir


def _config(endpoint: str, tls: dict | None) -> zenoh.Config:
    cfg = zenoh.Config()
    for path, value in [("mode", "peer"), ("scouting/multicast/enabled", False), ("connect/endpoints", [endpoint]),
                        ("connect/timeout_ms", -1), ("connect/exit_on_failure", False)]:
        cfg.insert_json5(path, json.dumps(value))
    if tls is not None:
        cfg.insert_json5("transport/link/tls", json.dumps({**tls, "verify_name_on_connect": False}))
    return cfg


def intruder_config(kind: str, host_port: str, link_dir: Path | None, certs_dir: Path | None) -> zenoh.Config:
    """The zenoh config of intruder ``kind`` against ``host_port``; a plain session when ``link_dir`` is None."""
    if link_dir is None:
        return _config(f"tcp/{host_port}", None)
    ca = str(Path(link_dir) / "ca.pem")

    def with_cert(stem: str) -> dict:
        return {"root_ca_certificate": ca, "enable_mtls": True, "connect_certificate": str(certs_dir / f"{stem}.pem"),
                "connect_private_key": str(certs_dir / f"{stem}.key")}

    tls = {"no_certificate": {"root_ca_certificate": ca}, "other_ca": with_cert("other-ca-ground"),
           "wrong_role": with_cert("wrong-role"), "plain_tcp": None}[kind]
    return _config(f"tcp/{host_port}" if kind == "plain_tcp" else f"tls/{host_port}", tls)


class Intruder:
    """One intruder session; :meth:`burst` sends once, :meth:`start` keeps sending every ``period`` s."""

    def __init__(self, cfg: zenoh.Config, keys: Keys, *, commands: bool = True, period: float = 0.05) -> None:
        self.session = zenoh.open(cfg)
        self.keys = keys
        self.commands = commands
        self.period = period
        self.enc = Encoder()
        self.pub = self.session.declare_publisher(keys.ref)
        self.sent = 0
        self.replies = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="intruder", daemon=True)

    def burst(self, refs: int = 10) -> None:
        now = time.monotonic()
        for _ in range(refs):
            self.pub.put(self.enc.encode(RefMsg(INTRUDER_LEG, 5.0, RefFlags.FOLLOW), now))
            self.sent += 1
        if not self.commands:
            return
        path = self.enc.encode(PathMsg(INTRUDER_LEG, np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]])), now)
        queries = [("path", path)] + [(n, self.enc.encode(CommandMsg(None), now)) for n in ("takeoff", "land", "abort")]
        for name, payload in queries:
            self.replies += sum(1 for r in self.session.get(self.keys.cmd(name), payload=payload, timeout=0.2)
                                if r.ok is not None)
            self.sent += 1

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self.burst(refs=1 if not self.commands else 10)

    def start(self) -> "Intruder":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5)
        self.session.close()
