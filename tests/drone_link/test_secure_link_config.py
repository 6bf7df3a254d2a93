"""Certificates, the fail-closed rule and the ground side's access control (real zenoh sessions, the real CLI)."""

import datetime as dt
import json
import os
import stat
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from bench.intruders import WRONG_ROLE_CN, Intruder, intruder_config, make_intruder_certs
from drone_link.ground.client import DroneClient
from drone_link.simulated.drones import start_sim_drone
from drone_link.transport.certs import (
    GROUND_CN,
    CertificateError,
    Identity,
    check_identity,
    init_keys,
    make_ca,
    onboard_cn,
    write_pair,
)
from drone_link.transport.security import InsecureLinkError, LinkSecurity, check_endpoints, endpoint_is_loopback
from drone_link.transport.session import free_tcp_port, open_session
from drone_link.wire.keys import Keys
from drone_link.wire.messages import Encoder, Mode, StateFlags, StateMsg
from tests.drone_link.conftest import REPO
from world.scene import Scene


@pytest.fixture
def link_keys(tmp_path):
    folder = tmp_path / "keys"
    init_keys(folder, ["d1"])
    return folder


def test_keys_init_cli_writes_a_ca_and_both_roles_with_safe_modes(tmp_path):
    out = tmp_path / "k"
    r = subprocess.run([sys.executable, "-m", "server.cli", "keys", "init", "--out", str(out), "--drone-id", "d1",
                        "--drone-id", "d2"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o700
    for stem in ("ca", "ground", "onboard-d1", "onboard-d2"):
        assert stat.S_IMODE(os.stat(out / f"{stem}.key").st_mode) == 0o600
        assert (out / f"{stem}.pem").exists()
    check_identity(Identity.in_dir(out, "ground"), GROUND_CN)
    check_identity(Identity.in_dir(out, "onboard", "d2"), onboard_cn("d2"))
    again = subprocess.run([sys.executable, "-m", "server.cli", "keys", "init", "--out", str(out)], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "--force" in again.stdout  # never replaces a CA silently


def test_unusable_certificates_fail_with_the_reason(link_keys, tmp_path):
    ground = Identity.in_dir(link_keys, "ground")
    with pytest.raises(CertificateError, match="is for 'ad-ground'"):
        check_identity(ground, onboard_cn("d1"))  # right CA, wrong role
    with pytest.raises(CertificateError, match="cannot read"):
        check_identity(Identity(ground.ca, tmp_path / "missing.pem", ground.key), GROUND_CN)
    later = dt.datetime.now(dt.timezone.utc) + dt.timedelta(days=2000)
    with pytest.raises(CertificateError, match="valid only from"):
        check_identity(ground, GROUND_CN, now=later)  # expired
    o_key, o_ca = make_ca("other")
    write_pair(tmp_path, "otherca", o_key, o_ca)
    with pytest.raises(CertificateError, match="not signed by the CA"):
        check_identity(Identity(tmp_path / "otherca.pem", ground.cert, ground.key), GROUND_CN)
    onboard = Identity.in_dir(link_keys, "onboard", "d1")
    with pytest.raises(CertificateError, match="does not belong"):
        check_identity(Identity(ground.ca, ground.cert, onboard.key), GROUND_CN)
    os.chmod(ground.key, 0o644)
    with pytest.raises(CertificateError, match="readable by other users"):
        check_identity(ground, GROUND_CN)
    (tmp_path / "garbage.pem").write_text("not a certificate")
    with pytest.raises(CertificateError, match="not a PEM certificate"):
        check_identity(Identity(tmp_path / "garbage.pem", ground.cert, ground.key), GROUND_CN)


def test_fail_closed_rule(link_keys):
    sec = LinkSecurity.from_dir(link_keys, "onboard", "d1")
    assert endpoint_is_loopback("tcp/127.0.0.1:7447") and endpoint_is_loopback("tcp/[::1]:7447")
    assert not endpoint_is_loopback("tcp/0.0.0.0:7447") and not endpoint_is_loopback("tcp/[::]:7447")
    check_endpoints(["tcp/127.0.0.1:7447"], ["tcp/localhost:7448"], None)  # loopback: zero-config
    check_endpoints(["tls/0.0.0.0:7447"], ["tls/192.168.1.20:7447"], sec)
    for listen, connect, security, match in [
        (["tcp/0.0.0.0:7447"], [], None, "keys init"),
        ([], ["tcp/192.168.1.20:7447"], None, "keys init"),
        ([], ["tls/192.168.1.20:7447"], None, "no certificates"),
        (["tcp/0.0.0.0:7447"], [], sec, "TLS only"),
        ([], ["tcp/127.0.0.1:7447"], sec, "TLS only"),  # with keys, never a plain side door, not even loopback
    ]:
        with pytest.raises(InsecureLinkError, match=match):
            check_endpoints(listen, connect, security)
    with pytest.raises(InsecureLinkError):
        open_session(listen=["tcp/0.0.0.0:0"])  # nothing is opened


def test_onboard_cli_refuses_the_network_without_certificates_and_bad_certificates(link_keys, tmp_path):
    base = [sys.executable, "-m", "server.cli", "onboard", "--sim", "--drone-id", "d1"]
    env = {k: v for k, v in os.environ.items() if k != "AD_LINK_CERTS"}
    r = subprocess.run(base, cwd=REPO, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2 and "agentic-diffusion keys init" in r.stderr, r.stderr[-2000:]
    os.chmod(link_keys / "onboard-d1.key", 0o640)
    r = subprocess.run(base + ["--certs", str(link_keys), "--listen", f"tls/127.0.0.1:{free_tcp_port()}"],
                       cwd=REPO, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2 and "chmod 600" in r.stderr, r.stderr[-2000:]


def _impostor_config(ep: str, sec: LinkSecurity) -> zenoh.Config:
    """TLS with a CA-signed certificate but no access control of its own: it sends whatever it likes."""
    cfg = zenoh.Config()
    for path, value in [("mode", "peer"), ("scouting/multicast/enabled", False), ("connect/endpoints", [ep]),
                        ("transport/link/tls", sec.tls_config())]:
        cfg.insert_json5(path, json.dumps(value))
    return cfg


def test_ground_accepts_state_only_from_the_onboard_identity(link_keys):
    """An authenticated peer of the wrong role (a ground certificate) publishing state to a listening ground:
    zenoh drops it, the ground never decodes it, and the session is counted."""
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    ground = DroneClient("d1", listen=[ep], observer=True, security=LinkSecurity.from_dir(link_keys, "ground", "d1"))
    # an impostor "onboard" that holds the ground's own certificate (any CA-signed name but ad-onboard-d1)
    impostor = zenoh.open(_impostor_config(ep, LinkSecurity.from_dir(link_keys, "ground", "d1")))
    try:
        keys, enc = Keys("d1"), Encoder()
        x = np.zeros(13)
        x[6] = 1.0
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not ground.guard.unauthorised:
            time.sleep(0.05)
        for _ in range(50):
            impostor.put(keys.state, enc.encode(StateMsg(0.0, x, Mode.TRACK, StateFlags(0), 1, 0.0, 0, 0.0, 0.0),
                                                time.monotonic()))
            time.sleep(0.01)
        time.sleep(0.5)
        assert ground.state() is None and ground.counters["state"].as_dict() == {}
        stats = ground.link_stats()["security"]
        assert stats["unauthorised_by_name"] == {GROUND_CN: 1}, stats
    finally:
        impostor.close()
        ground.close()


def test_embedded_sim_drone_with_certificates_flies_and_admits_only_the_ground(link_keys, tmp_path):
    """``serve --link-certs``: the in-process drone's loopback port becomes mutual TLS + access control."""
    init_keys(link_keys, ["sim0"], force=True)
    h = start_sim_drone(Scene(), (-1.0, 0.0, 0.6), drone_id="sim0", certs=link_keys)
    intruder = None
    try:
        assert h.endpoint.startswith("tls/")
        obs = DroneClient("sim0", connect=[h.endpoint], observer=True,
                          security=LinkSecurity.from_dir(link_keys, "ground", "sim0"))
        assert obs.wait_connected(30), "a ground-certified process could not join the embedded link"
        obs.close()
        make_intruder_certs(link_keys, tmp_path / "intruders")
        intruder = Intruder(intruder_config("wrong_role", h.endpoint.partition("/")[2], link_keys,
                                            tmp_path / "intruders"), Keys("sim0")).start()
        res = h.client.fly_path(np.array([[-1.0, 0.0, 0.6], [0.0, 0.0, 0.6]]), timeout_s=20)
        assert res.status == "reached", res.reason
        sec = h.node.info()["security"]
        assert sec["unauthorised_by_name"] == {WRONG_ROLE_CN: 1} and sec["authorised_sessions"] >= 1, sec
    finally:
        if intruder is not None:
            intruder.stop()
        h.stop()


def test_the_certificate_folder_setting_is_one_variable(monkeypatch, tmp_path):
    from drone_link.transport.security import default_certs_dir
    from server.settings import Settings

    monkeypatch.setenv("AD_LINK_CERTS", str(tmp_path))
    assert Settings().link_certs == default_certs_dir() == tmp_path
