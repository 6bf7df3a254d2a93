"""Shared fixtures of the sensors tests: the fixture site, a real onboard node for its drone, and real zenoh
sessions on loopback for the sensor streams (plain, or the drone link's mutual TLS + access control)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from drone_link.transport.certs import init_keys
from drone_link.transport.security import LinkSecurity
from drone_link.transport.session import free_tcp_port, open_session
from tests.drone_link.conftest import new_drone_id

LAB_SITE = Path(__file__).resolve().parent / "data" / "lab_site" / "site.yaml"


@pytest.fixture(scope="module")
def onboard_node():
    """An onboard node (NMPC, simulated vehicle, sim clock) listening on a free loopback port, in the scene the
    fixture site's frames show, at its start; ``(node, endpoint, scene)``."""
    from drone_link.simulated.node import build_sim_node
    from server.world import WorldSpec, load_scene

    scene, start, yaw = load_scene(WorldSpec(scenario="scenario1", seed=0))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    node = build_sim_node(scene, start, listen=[endpoint], clock="sim", start_yaw=yaw).start()
    yield node, endpoint, scene
    node.stop()


def lab_site_at(endpoint: str):
    """The fixture site with its drone at ``endpoint``."""
    from world.site import load_site

    site = load_site(LAB_SITE)
    return site.model_copy(update={"drone": site.drone.model_copy(update={"endpoint": endpoint})})



def wait_until(pred, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def zenoh_pair():
    """(listening session, connecting session, drone id) on a fresh loopback port."""
    port = free_tcp_port()
    a = open_session(listen=[f"tcp/127.0.0.1:{port}"])
    b = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    time.sleep(0.3)  # the connecting side finds the listener
    yield a, b, new_drone_id()
    b.close()
    a.close()


@pytest.fixture
def tls_sessions(tmp_path):
    """make(role, listen=True|False) -> a session with the link's certificates of that role, on one TLS port."""
    did = new_drone_id()
    init_keys(tmp_path / "link", [did])
    port = free_tcp_port()
    opened = []

    def make(role: str, listen: bool):
        sec = LinkSecurity.from_dir(tmp_path / "link", role, did)
        ep = [f"tls/127.0.0.1:{port}"]
        s = open_session(listen=ep, security=sec) if listen else open_session(connect=ep, security=sec)
        opened.append(s)
        return s

    make.drone_id = did
    yield make
    for s in reversed(opened):
        s.close()
