"""A fleet's zenoh router with real sessions on loopback: mutual TLS and one ACL subject per drone.

The router (``FleetRouter``, zenoh's own router mode) runs in this process on a TLS loopback port with the
certificates of ``keys init``; the ground and two drones (``d1``, ``d2``) connect to it as zenoh clients, each with
its own certificate (``open_session(mode="client")``). The forgeries come from ``rogue``: d2's certificate in a
session without the link's own client-side ACL (a drone whose software was replaced), so what stops them is the
router. One test runs ``agentic-diffusion router`` as a process.
Every wait is a poll with a deadline; a drop is shown by a later legitimate message that did arrive.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from bench.intruders import WRONG_ROLE_CN, make_intruder_certs
from drone_link.transport.certs import ROUTER_CN, CertificateError, init_keys
from drone_link.transport.link_guard import LinkGuard
from drone_link.transport.router import FleetRouter, RouterSecurity, fleet_acl
from drone_link.transport.security import LinkSecurity
from drone_link.transport.session import LinkConfigError, free_tcp_port, make_config, open_session
from drone_link.wire.keys import Keys

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 3.0  # a delivery through the router takes up to ~0.3 s; this is the bound, not the expectation
GRACE_S = 0.5  # after the legitimate message arrived: time a dropped one would have had to arrive too
K1, K2 = Keys("d1"), Keys("d2")


class Inbox:
    """Payloads of one subscriber, with a bounded wait."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.items: list[bytes] = []
        self._cond = threading.Condition()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        with self._cond:
            self.items.append(sample.payload.to_bytes())
            self._cond.notify_all()

    def wait_for(self, payload: bytes, timeout: float = WAIT_S) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: payload in self.items, timeout)


def deliver(send, inbox: Inbox | list[Inbox], payload: bytes, timeout: float = WAIT_S) -> bool:
    """Send ``payload`` every 50 ms until it arrived in every inbox (declarations take a moment to reach the router)
    or time is up."""
    inboxes = inbox if isinstance(inbox, list) else [inbox]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        send(payload)
        if all(box.wait_for(payload, 0.05) for box in inboxes):
            return True
    return False


def replies(session: zenoh.Session, key: str, timeout: float = 1.0) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(key, timeout=timeout) if r.ok is not None]


def client_config(endpoint: str, tls: dict) -> zenoh.Config:
    """A client that gives up after 1.5 s (the link's own sessions keep trying forever)."""
    cfg = zenoh.Config()
    for path, value in [("mode", "client"), ("scouting/multicast/enabled", False), ("connect/endpoints", [endpoint]),
                        ("connect/timeout_ms", 1500), ("connect/exit_on_failure", True),
                        ("transport/link/tls", {**tls, "verify_name_on_connect": False})]:
        cfg.insert_json5(path, json.dumps(value))
    return cfg


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    keys = tmp_path_factory.mktemp("fleet") / "keys"
    init_keys(keys, ["d1", "d2"])
    intruders = make_intruder_certs(keys, keys.parent / "intruders")
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    router = FleetRouter([ep], RouterSecurity.from_dir(keys, ["d1", "d2"]))
    ground_sec = LinkSecurity.from_dir(keys, "ground", ["d1", "d2"])
    sessions = {"ground": open_session(mode="client", connect=[ep], security=ground_sec),
                "d1": open_session(mode="client", connect=[ep], security=LinkSecurity.from_dir(keys, "onboard", "d1")),
                "d2": open_session(mode="client", connect=[ep], security=LinkSecurity.from_dir(keys, "onboard", "d2"))}
    rogue = make_config(mode="client", connect=[ep], security=LinkSecurity.from_dir(keys, "onboard", "d2"))
    rogue.insert_json5("access_control/enabled", "false")
    sessions["rogue"] = zenoh.open(rogue)
    yield {"keys": keys, "intruders": intruders, "ep": ep, "router": router, "ground_sec": ground_sec, **sessions}
    for s in sessions.values():
        s.close()
    router.close()


def test_keys_init_writes_a_router_certificate(fleet, tmp_path):
    assert (fleet["keys"] / "router.pem").exists() and (fleet["keys"] / "router.key").stat().st_mode & 0o077 == 0
    RouterSecurity.from_dir(fleet["keys"], "d1,d2").check()  # ad-router, signed by the link's CA
    old = tmp_path / "old"
    init_keys(old, ["d1"])
    (old / "router.pem").unlink()  # a folder made before routers had certificates
    with pytest.raises(CertificateError, match="keys init"):
        RouterSecurity.from_dir(old, "d1").check()
    with pytest.raises(CertificateError, match=ROUTER_CN):  # another role's certificate in the router's place
        RouterSecurity(LinkSecurity.from_dir(fleet["keys"], "ground", "d1").identity, ("d1",)).check()


def test_ground_references_reach_each_drone(fleet):
    g = fleet["ground"]
    at_d1, at_d2 = Inbox(fleet["d1"], K1.ref), Inbox(fleet["d2"], K2.ref)
    assert deliver(lambda p: g.put(K1.ref, p), at_d1, b"ref-for-d1")
    assert deliver(lambda p: g.put(K2.ref, p), at_d2, b"ref-for-d2")
    assert b"ref-for-d2" not in at_d1.items and b"ref-for-d1" not in at_d2.items


def test_a_drones_state_reaches_the_ground_and_the_other_drones(fleet):
    d1 = fleet["d1"]
    at_ground, at_d2 = Inbox(fleet["ground"], K1.state), Inbox(fleet["d2"], K1.state)
    assert deliver(lambda p: d1.put(K1.state, p), [at_ground, at_d2], b"d1-state")


def test_a_drone_can_neither_command_nor_spoof_another(fleet):
    g, d1, d2 = fleet["ground"], fleet["d1"], fleet["rogue"]
    refs_at_d1, states_at_ground = Inbox(d1, K1.ref), Inbox(g, K1.state)

    def spoof_then(send):  # d2's forgeries go first, then the legitimate message that proves the route works
        return lambda p: (d2.put(K1.ref, b"forged-ref"), d2.put(K1.state, b"forged-state"), send(p))

    assert deliver(spoof_then(lambda p: g.put(K1.ref, p)), refs_at_d1, b"genuine-ref")
    assert deliver(spoof_then(lambda p: d1.put(K1.state, p)), states_at_ground, b"genuine-state")
    time.sleep(GRACE_S)
    assert b"forged-ref" not in refs_at_d1.items  # dropped at the router: d2 may not put on d1's keys
    assert b"forged-state" not in states_at_ground.items


def test_only_the_ground_gets_answers_from_a_drones_commands(fleet):
    g, d1, d2 = fleet["ground"], fleet["d1"], fleet["rogue"]
    entities = [d1.declare_queryable(K1.cmd_any, lambda q: q.reply(q.key_expr, b"d1-accepts"))]
    try:
        deadline = time.monotonic() + WAIT_S
        got: list[bytes] = []
        while not got and time.monotonic() < deadline:
            got = replies(g, K1.cmd("takeoff"), timeout=0.5)
        assert got == [b"d1-accepts"]
        assert replies(d2, K1.cmd("takeoff")) == []  # d2's query is dropped at the router: no reply at all
        # d2 posing as d1's node: a queryable on d1's commands and d1's liveliness token (both refused ingress)
        entities += [d2.declare_queryable(K1.cmd_any, lambda q: q.reply(q.key_expr, b"d2-pretends")),
                     d2.liveliness().declare_token(K1.alive_onboard), d2.liveliness().declare_token(K2.alive_onboard)]
        alive = lambda: [str(r.ok.key_expr) for k in (K1, K2)
                         for r in g.liveliness().get(k.alive_onboard, timeout=0.3) if r.ok]
        deadline = time.monotonic() + WAIT_S
        while K2.alive_onboard not in alive() and time.monotonic() < deadline:
            pass
        assert alive() == [K2.alive_onboard]  # d2's own token is seen, the one it forged for d1 is not
        assert replies(g, K1.cmd("takeoff")) == [b"d1-accepts"]  # the impostor's queryable was never routed
    finally:
        for e in entities:
            e.undeclare()


def test_certificates_outside_the_fleet_get_nothing(fleet):
    ca = str(fleet["keys"] / "ca.pem")
    intr = fleet["intruders"]

    def with_cert(stem: str) -> dict:
        return {"root_ca_certificate": ca, "enable_mtls": True, "connect_certificate": str(intr / f"{stem}.pem"),
                "connect_private_key": str(intr / f"{stem}.key")}

    with pytest.raises(zenoh.ZError):  # another CA's certificate (even named ad-ground): the handshake fails
        zenoh.open(client_config(fleet["ep"], with_cert("other-ca-ground")))
    with pytest.raises(zenoh.ZError):  # no client certificate at all
        zenoh.open(client_config(fleet["ep"], {"root_ca_certificate": ca}))
    # a certificate of the link's CA with a name outside the fleet connects, and matches no ACL subject
    stranger = zenoh.open(client_config(fleet["ep"], with_cert("wrong-role")))
    try:
        heard = Inbox(stranger, "ad/**")
        at_d1 = Inbox(fleet["d1"], K1.ref)
        assert deliver(lambda p: fleet["ground"].put(K1.ref, p), at_d1, b"not-for-strangers")
        stranger.put(K1.ref, b"stranger-ref")
        assert deliver(lambda p: fleet["ground"].put(K1.ref, p), at_d1, b"after-the-stranger")
        time.sleep(GRACE_S)
        assert heard.items == [b"stranger-ref"]  # only its own put, heard locally
        assert b"stranger-ref" not in at_d1.items
        sec = fleet["router"].as_dict()
        assert sec["unauthorised_by_name"].get(WRONG_ROLE_CN, 0) >= 1, sec
        assert sec["authorised_sessions"] >= 3, sec
    finally:
        stranger.close()


def test_clients_accept_the_router_certificate_only(fleet):
    guard = LinkGuard(fleet["ground"], fleet["ground_sec"].through_router())
    try:
        deadline = time.monotonic() + WAIT_S  # the link's history comes on zenoh's thread
        while guard.authorised_sessions == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert guard.authorised_sessions == 1 and not guard.unauthorised  # the link to the router, ad-router
    finally:
        guard.close()
    acl = LinkSecurity.from_dir(fleet["keys"], "ground", "d1").through_router().acl_config()
    assert acl["subjects"] == [{"id": "peer-role", "cert_common_names": [ROUTER_CN]}]


def test_client_and_peer_modes(fleet):
    ep = "tcp/127.0.0.1:7447"
    with pytest.raises(LinkConfigError, match="connect"):
        make_config(mode="client", listen=[ep])
    with pytest.raises(LinkConfigError, match="mode"):
        make_config(mode="broker", connect=[ep])
    with pytest.raises(ValueError, match="keys init"):  # a client beyond loopback fails closed as a peer does
        make_config(mode="client", connect=["tcp/192.168.1.20:7447"])
    assert json.loads(make_config(connect=[ep]).get_json("mode")) == "peer"  # the default is unchanged
    acl = fleet_acl(["d1", "d2"])
    assert acl["default_permission"] == "deny"
    assert [s["cert_common_names"] for s in acl["subjects"]] == [["ad-ground"], ["ad-onboard-d1"], ["ad-onboard-d2"]]


def _cli(*argv: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("AD_LINK_CERTS", None)
    return subprocess.Popen([sys.executable, "-m", "server.cli", "router", *argv], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.parametrize("argv, says", [
    (["--listen", "tcp/0.0.0.0:7447"], "without certificates"),
    (["--listen", "tcp/192.168.1.20:7447"], "without certificates"),
    (["--listen", "tls/0.0.0.0:7447"], "no certificates were given"),
])
def test_cli_refuses_an_open_router(argv, says):
    p = _cli(*argv)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 2, out + err
    assert says in err and "keys init" in err, err


def test_cli_router_serves_the_fleet_and_counts_refused_handshakes(fleet, tmp_path):
    keys = fleet["keys"]
    assert "--drones" in _cli("--certs", str(keys)).communicate(timeout=30)[1]  # the fleet must be named
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    p = _cli("--listen", ep, "--certs", str(keys), "--drones", "d1,d2", "--report-every", "0.2")
    lines: queue.Queue[dict] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(json.loads(ln)) for ln in p.stdout if ln.startswith("{")],
                     daemon=True).start()

    def next_event(name: str, pred=lambda e: True, timeout: float = 15.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                e = lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            if e.get("event") == name and pred(e):
                return e
        raise AssertionError(f"no {name!r} event from the router within {timeout} s")

    try:
        ready = next_event("ready")
        assert ready["tls"] and ready["identity"] == ROUTER_CN and ready["drones"] == ["d1", "d2"]
        g = open_session(mode="client", connect=[ep], security=LinkSecurity.from_dir(keys, "ground", ["d1", "d2"]))
        d1 = open_session(mode="client", connect=[ep], security=LinkSecurity.from_dir(keys, "onboard", "d1"))
        try:
            assert deliver(lambda b: g.put(K1.ref, b), Inbox(d1, K1.ref), b"through-the-cli-router")
        finally:
            g.close()
            d1.close()
        other_ca = {"root_ca_certificate": str(keys / "ca.pem"), "enable_mtls": True,
                    "connect_certificate": str(fleet["intruders"] / "other-ca-ground.pem"),
                    "connect_private_key": str(fleet["intruders"] / "other-ca-ground.key")}
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_config(ep, other_ca))
        seen = next_event("security", lambda e: e["tls_refused_by_reason"].get("untrusted_certificate", 0) >= 1)
        assert seen["authorised_sessions"] >= 2 and seen["handshakes_counted"], seen
    finally:
        p.send_signal(signal.SIGTERM)
        p.wait(15)
    assert p.returncode == 0
    assert "TLS handshake refused (untrusted_certificate)" in p.stderr.read()


def test_the_links_own_node_and_client_fly_a_fleet_through_the_router(tmp_path):
    """Two simulated onboard nodes (``--fleet``: each hears the other's state) and one ground session with a
    DroneClient per drone, all clients of a TLS router: a take-off reaches its drone only, and each node hears
    the other through the router (which peer to peer over TLS their own ACLs would not let in)."""
    from drone_link.ground.client import DroneClient
    from drone_link.simulated.node import build_sim_node
    from world.scene import Scene

    ids = ("n1", "n2")
    init_keys(tmp_path / "keys", list(ids))
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    router = FleetRouter([ep], RouterSecurity.from_dir(tmp_path / "keys", ids))
    sessions, nodes, clients = [], [], []
    try:
        for d, start in zip(ids, ((-1.0, 0.0, 0.0), (1.0, 0.0, 0.0))):
            sec = LinkSecurity.from_dir(tmp_path / "keys", "onboard", d).through_router()
            sessions.append(open_session(mode="client", connect=[ep], security=sec))
            others = tuple(o for o in ids if o != d)
            nodes.append(build_sim_node(Scene(), start, drone_id=d, clock="sim", session=sessions[-1], security=sec,
                                        fleet=others).start())
        ground_sec = LinkSecurity.from_dir(tmp_path / "keys", "ground", list(ids)).through_router()
        sessions.append(open_session(mode="client", connect=[ep], security=ground_sec))
        clients = [DroneClient(d, session=sessions[-1], security=ground_sec) for d in ids]
        assert all(c.wait_connected(20) for c in clients)
        reply = clients[0].command("takeoff")
        assert reply.accepted, reply
        assert clients[0].wait_for(lambda st: st.p[2] > 0.3, 20) is not None
        assert clients[1].state() is not None and clients[1].state().p[2] < 0.1  # n2 stayed on the floor
        heard = [n.counters["fleet"].counts["accepted"] for n in nodes]
        assert all(h > 0 for h in heard), heard
        assert all(n.counters["fleet"].rejected == 0 for n in nodes)
        assert router.as_dict()["authorised_sessions"] == 3 and router.as_dict()["unauthorised_sessions"] == 0
    finally:
        for c in clients:
            c.close()
        for n in nodes:
            n.stop()
        for s in sessions:
            s.close()
        router.close()


def test_the_onboard_and_ground_processes_fly_through_a_router_with_router(tmp_path):
    """``onboard --sim --router EP`` and ``python -m drone_link.ground --router EP``: two processes that never
    meet, a router between them (plain TCP on loopback)."""
    import subprocess
    import sys

    from drone_link.simulated.drones import spawn_onboard
    from world.scene import Scene

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = FleetRouter([ep], None)
    node = spawn_onboard(Scene(), (0.0, 0.0, 0.0), drone_id="rt1", clock="sim", seed=0, listen=None,
                         extra=["--router", ep])
    try:
        out = subprocess.run([sys.executable, "-m", "drone_link.ground", "--drone-id", "rt1", "--router", ep,
                              "--path=0,0,1;0.6,0,1", "--timeout", "30"], capture_output=True, text=True,
                             timeout=120, cwd=REPO)
    finally:
        node.terminate()
        node.wait(10)
        router.close()
    log = Path(node.log_path).read_text()
    assert out.returncode == 0, out.stdout + out.stderr + log
    assert json.loads(out.stdout.splitlines()[-1])["status"] == "reached"
    assert '"mode": "client"' in log
