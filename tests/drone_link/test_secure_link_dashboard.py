"""The dashboard shows the link's rejection counts: in the hello snapshot and as ``link_security`` events when
they change (a real uvicorn on loopback; the drone is a stand-in with ``DroneClient.security_summary``'s shape)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import httpx

from tests.server.conftest import RunningServer, free_port
from tests.server.fakes import FakeContext
from tests.server.test_dashboard import AUTH, dashboard_app, sse_events


class CountingDrone:
    """``security_summary()`` like :meth:`drone_link.ground.client.DroneClient.security_summary`; one more refused
    handshake each time it is asked."""

    def __init__(self) -> None:
        self.refused = 0

    def security_summary(self) -> dict:
        self.refused += 1
        node = {"tls": True, "tls_refused": self.refused, "unauthorised_sessions": 1,
                "messages_rejected": {"ref": 0, "cmd": 0, "path": 0}, "recent": []}
        return {"onboard": node, "ground": {"tls": True, "rejected": 0}}


@dataclass
class SecuredContext(FakeContext):
    drone: CountingDrone = field(default_factory=CountingDrone)


def test_dashboard_streams_the_links_rejection_counts(tmp_path):
    app = dashboard_app(tmp_path, ctx=SecuredContext())
    with RunningServer(app, free_port()) as srv, httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as c, \
            c.stream("GET", "/events/stream") as stream:
        events = sse_events(stream)
        kind, hello = next(events)
        assert kind == "hello" and "link_security" in hello
        deadline = time.monotonic() + 15
        seen = []
        for kind, data in events:
            if kind == "link_security":
                seen.append(data["onboard"]["tls_refused"])
                if len(seen) >= 2:
                    break
            assert time.monotonic() < deadline, "no link_security events"
    assert seen[1] > seen[0] and all(n >= 1 for n in seen)
