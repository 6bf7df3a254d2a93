"""Real zenoh sessions on loopback for the sensor streams: plain, or the drone link's mutual TLS + access control."""

from __future__ import annotations

import time

import pytest

from drone_link.certs import init_keys
from drone_link.security import LinkSecurity
from drone_link.session import free_tcp_port, open_session
from tests.drone_link.conftest import new_drone_id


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
