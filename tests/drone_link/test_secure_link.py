"""The secured link with real processes: an onboard node (``agentic-diffusion onboard --sim --certs DIR``) on a TLS
loopback port, intruder zenoh sessions in this process, the legitimate ground as a process
(``python -m drone_link.ground --certs DIR``) through the same endpoint, and a ground-certified observer.

Intruders: no client certificate (but trusting the link's CA, whose certificate is public), a certificate from
another CA, a certificate of the link's CA with the wrong role (an onboard name), and plain TCP on the TLS port.
Each sends well-formed references (FOLLOW leg 666) and commands (takeoff, land, abort, a path for leg 666).
"""

import json
import threading
import time

import numpy as np
import pytest
import zenoh

from drone_link.certs import GROUND_CN, init_keys, make_ca, make_leaf, onboard_cn, write_pair
from drone_link.ground import DroneClient, spawn_onboard
from drone_link.keys import Keys
from drone_link.messages import CommandMsg, Encoder, PathMsg, RefFlags, RefMsg
from drone_link.security import LinkSecurity
from drone_link.session import free_tcp_port
from sim.scene import Scene
from tests.drone_link.conftest import EventLog, ground_result, new_drone_id, start_ground

from cryptography import x509
from cryptography.hazmat.primitives import serialization

START = (-1.0, 0.0, 0.0)  # on the floor: only an accepted take-off could lift it
LEG = "-1,0,0.6;1,0,0.6"
INTRUDER_LEG = 666


def _load_ca(folder):
    key = serialization.load_pem_private_key((folder / "ca.key").read_bytes(), password=None)
    return key, x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())


@pytest.fixture
def pki(tmp_path):
    """The link's keys (``keys init``) plus an other-CA ground certificate and a wrong-role certificate."""
    did = new_drone_id()
    link = tmp_path / "link"
    init_keys(link, [did])
    other = tmp_path / "other"
    other.mkdir()
    o_key, o_ca = make_ca("someone-else-ca")
    write_pair(other, "ca", o_key, o_ca)
    write_pair(other, "ground", *make_leaf(o_key, o_ca, GROUND_CN))  # the right name, the wrong CA
    wrong = tmp_path / "wrong"
    wrong.mkdir()
    write_pair(wrong, "peer", *make_leaf(*_load_ca(link), onboard_cn("elsewhere")))  # the right CA, the wrong role
    return {"did": did, "link": link, "other": other, "wrong": wrong}


def _intruder_config(ep: str, tls: dict | None) -> zenoh.Config:
    cfg = zenoh.Config()
    for path, value in [("mode", "peer"), ("scouting/multicast/enabled", False), ("connect/endpoints", [ep]),
                        ("connect/timeout_ms", -1), ("connect/exit_on_failure", False)]:
        cfg.insert_json5(path, json.dumps(value))
    if tls is not None:
        cfg.insert_json5("transport/link/tls", json.dumps({**tls, "verify_name_on_connect": False}))
    return cfg


def _intruders(pki, port: int) -> dict[str, zenoh.Config]:
    ep = f"tls/127.0.0.1:{port}"
    ca = str(pki["link"] / "ca.pem")

    def client_cert(folder, stem):
        return {"root_ca_certificate": ca, "enable_mtls": True,
                "connect_certificate": str(folder / f"{stem}.pem"), "connect_private_key": str(folder / f"{stem}.key")}

    return {"no_certificate": _intruder_config(ep, {"root_ca_certificate": ca}),
            "other_ca": _intruder_config(ep, client_cert(pki["other"], "ground")),
            "wrong_role": _intruder_config(ep, client_cert(pki["wrong"], "peer")),
            "plain_tcp": _intruder_config(f"tcp/127.0.0.1:{port}", None)}


class Intruder:
    """One intruder session that keeps sending references and commands until stopped."""

    def __init__(self, cfg: zenoh.Config, keys: Keys) -> None:
        self.session = zenoh.open(cfg)
        self.keys = keys
        self.enc = Encoder()
        self.pub = self.session.declare_publisher(keys.ref)
        self.sent = 0
        self.replies = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def burst(self) -> None:
        now = time.monotonic()
        for _ in range(10):
            self.pub.put(self.enc.encode(RefMsg(INTRUDER_LEG, 5.0, RefFlags.FOLLOW), now))
            self.sent += 1
        path = self.enc.encode(PathMsg(INTRUDER_LEG, np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]])), now)
        queries = [("path", path)] + [(n, self.enc.encode(CommandMsg(None), now)) for n in ("takeoff", "land", "abort")]
        for name, payload in queries:
            self.replies += sum(1 for r in self.session.get(self.keys.cmd(name), payload=payload, timeout=0.2)
                                if r.ok is not None)
            self.sent += 1

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            self.burst()

    def start(self) -> "Intruder":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5)
        self.session.close()


def _start_secure_node(procs, pki, port: int):
    p = spawn_onboard(Scene(), START, drone_id=pki["did"], clock="sim", seed=0, listen=f"tls/127.0.0.1:{port}",
                      extra=["--certs", str(pki["link"])])
    procs.append(p)
    return p


def _messages_reaching_node(info: dict) -> int:
    return sum(sum(c.values()) for c in info["counters"].values())


def test_intruders_never_reach_the_controller_and_the_ground_still_flies(procs, clients, pki):
    did, port = pki["did"], free_tcp_port()
    _start_secure_node(procs, pki, port)
    ground_id = LinkSecurity.from_dir(pki["link"], "ground", did)
    obs = DroneClient(did, connect=[f"tls/127.0.0.1:{port}"], observer=True, security=ground_id)
    clients.append(obs)
    events = EventLog(obs)
    assert obs.wait_connected(60), "secured onboard node did not come up"
    keys = Keys(did)

    # phase 1: intruders alone, each for ~2 s (zenoh retries a refused handshake about once a second)
    intruders = {name: Intruder(cfg, keys) for name, cfg in _intruders(pki, port).items()}
    for it in intruders.values():
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            it.burst()
            time.sleep(0.05)
    time.sleep(0.5)
    info = obs.onboard_info()
    assert info is not None
    assert _messages_reaching_node(info) == 0, info["counters"]  # not one intruder message reached the node
    assert info["mode"] == "landed", info  # the intruders' take-off never happened
    assert sum(it.replies for it in intruders.values()) == 0
    sec = info["security"]
    assert sec["tls"] and sec["identity"] == onboard_cn(did), sec
    assert sec["tls_refused_by_reason"].get("no_certificate", 0) >= 1, sec
    assert sec["tls_refused_by_reason"].get("untrusted_certificate", 0) >= 1, sec
    assert sec["tls_refused_by_reason"].get("not_tls", 0) >= 1, sec
    assert sec["unauthorised_by_name"].get(onboard_cn("elsewhere"), 0) >= 1, sec
    assert sec["authorised_sessions"] >= 1  # the observer

    # phase 2: the legitimate ground flies a leg through the same endpoint while the intruders keep at it
    for it in intruders.values():
        it.start()
    try:
        ground = start_ground(procs, f"tls/127.0.0.1:{port}", did, LEG, timeout_s=30,
                              extra=["--certs", str(pki["link"])])
        res = ground_result(ground, timeout_s=90)
    finally:
        for it in intruders.values():
            it.stop()
    assert res["status"] == "reached", res
    assert res["counters"]["security"]["tls"] is True
    texts = [e["text"] for e in res["events"]]
    assert not any(f"path {INTRUDER_LEG}" in t or t.startswith(("land accepted", "abort accepted")) for t in texts), texts
    assert sum(it.sent for it in intruders.values()) > 200
    assert sum(it.replies for it in intruders.values()) == 0

    info = obs.onboard_info()
    assert info["counters"]["path"] == {"accepted": 1}, info["counters"]  # the ground's leg, nothing else
    assert info["security"]["unauthorised_sessions"] >= 1 and info["security"]["tls_refused"] >= 3
    assert info["security"]["authorised_sessions"] >= 2  # observer + ground
    st = obs.state()
    assert st is not None and st.leg_id != INTRUDER_LEG
    # the node reported the refusals on its event stream too
    assert events.first(lambda e: e.kind == "reject" and "tls_refused" in e.text) is not None, events.dump()
