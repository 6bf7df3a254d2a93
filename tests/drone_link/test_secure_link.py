"""The secured link with real processes: an onboard node (``agentic-diffusion onboard --sim --certs DIR``) on a TLS
loopback port, intruder zenoh sessions in this process, the legitimate ground as a process
(``python -m drone_link.ground --certs DIR``) through the same endpoint, and a ground-certified observer.

Intruders: no client certificate (but trusting the link's CA, whose certificate is public), a certificate from
another CA, a certificate of the link's CA with the wrong role (an onboard name), and plain TCP on the TLS port.
Each sends well-formed references (FOLLOW leg 666) and commands (takeoff, land, abort, a path for leg 666).
"""

import time

import pytest

from bench.intruders import INTRUDER_LEG, KINDS, WRONG_ROLE_CN, Intruder, intruder_config, make_intruder_certs
from drone_link.ground.client import DroneClient
from drone_link.simulated.drones import spawn_onboard
from drone_link.transport.certs import init_keys, onboard_cn
from drone_link.transport.security import LinkSecurity
from drone_link.transport.session import free_tcp_port
from drone_link.wire.keys import Keys
from tests.drone_link.conftest import EventLog, ground_result, new_drone_id, start_ground
from world.scene import Scene

START = (-1.0, 0.0, 0.0)  # on the floor: only an accepted take-off could lift it
LEG = "-1,0,0.6;1,0,0.6"


@pytest.fixture
def pki(tmp_path):
    """The link's keys (``keys init``) plus the intruders' other-CA and wrong-role certificates."""
    did = new_drone_id()
    init_keys(tmp_path / "link", [did])
    make_intruder_certs(tmp_path / "link", tmp_path / "intruders")
    return {"did": did, "link": tmp_path / "link", "intruders": tmp_path / "intruders"}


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
    intruders = {kind: Intruder(intruder_config(kind, f"127.0.0.1:{port}", pki["link"], pki["intruders"]), keys)
                 for kind in KINDS}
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
    assert sec["unauthorised_by_name"].get(WRONG_ROLE_CN, 0) >= 1, sec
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
    intruder_effects = [t for t in texts if f"path {INTRUDER_LEG}" in t or t.startswith(("land acc", "abort acc"))]
    assert intruder_effects == [], texts
    assert sum(it.sent for it in intruders.values()) > 200
    assert sum(it.replies for it in intruders.values()) == 0

    info = obs.onboard_info()
    assert info["counters"]["path"] == {"accepted": 1}, info["counters"]  # the ground's leg, nothing else
    assert info["security"]["unauthorised_sessions"] >= 1 and info["security"]["tls_refused"] >= 3
    assert info["security"]["authorised_sessions"] >= 2  # observer + ground
    summary = obs.security_summary()  # what the dashboard shows
    assert summary["onboard"]["unauthorised_sessions"] >= 1 and summary["onboard"]["messages_rejected"]["ref"] == 0
    st = obs.state()
    assert st is not None and st.leg_id != INTRUDER_LEG
    # the node reported the refusals on its event stream too
    assert events.first(lambda e: e.kind == "reject" and "tls_refused" in e.text) is not None, events.dump()
