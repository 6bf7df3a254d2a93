"""Every drone the tools and the server are handed satisfies ``drone_link.drone.Drone``: the link's client, the
tools' standing drone, the flight record's recording and replaying drones and the server tests' in-memory fake. Checked on method signatures (names, kinds,
defaults), so a fake that drifts from the real client fails here, not in a test that happens to call the
drifted method."""

from __future__ import annotations

import inspect

import pytest

from drone_link.drone import Drone
from drone_link.ground.client import DroneClient
from server.flight_record import RecordingDrone
from server.replay import RecordedDrone
from tests.server.fakes import FakeDrone
from tools.context import StandingDrone

PROTOCOL_METHODS = ("state", "wait_for", "fly_path", "command", "subscribe_events", "close")


def signature_mismatches(impl: type, protocol: type = Drone) -> list[str]:
    """What ``impl`` lacks of ``protocol``'s methods: a missing method, a missing parameter, a parameter of
    another kind (positional vs keyword-only) or default, or an extra parameter without a default."""
    problems = []
    for name in PROTOCOL_METHODS:
        fn = getattr(impl, name, None)
        if not callable(fn):
            problems.append(f"{impl.__name__}.{name} is missing")
            continue
        want = inspect.signature(getattr(protocol, name)).parameters
        have = inspect.signature(fn).parameters
        for pname, p in want.items():
            q = have.get(pname)
            if q is None:
                problems.append(f"{impl.__name__}.{name} has no parameter {pname!r}")
            elif q.kind != p.kind:
                problems.append(f"{impl.__name__}.{name}({pname}) is {q.kind.description}, not {p.kind.description}")
            elif q.default != p.default:
                problems.append(f"{impl.__name__}.{name}({pname}) defaults to {q.default!r}, not {p.default!r}")
        for pname, q in have.items():
            if pname not in want and q.default is inspect.Parameter.empty and q.kind not in (
                    inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD):
                problems.append(f"{impl.__name__}.{name} needs {pname!r}, which callers never pass")
    return problems


@pytest.mark.parametrize("impl", [DroneClient, StandingDrone, FakeDrone, RecordingDrone, RecordedDrone],
                         ids=lambda c: c.__name__)
def test_implementations_match_the_protocol(impl):
    assert signature_mismatches(impl) == []


@pytest.mark.parametrize("drone", [StandingDrone((0.0, 0.0, 1.0)), FakeDrone()], ids=lambda d: type(d).__name__)
def test_in_memory_drones_are_drones(drone):
    assert isinstance(drone, Drone)
    assert isinstance(drone.drone_id, str)
    assert drone.wait_for(lambda s: True, 1.0) is not None


def test_a_drifted_fake_is_caught():
    class Drifted:
        drone_id = "x"

        def state(self): ...

        def wait_for(self, pred, timeout_s): ...  # lost sim_timeout_s

        def fly_path(self, waypoints, timeout_s, *, monitor=None, on_state=None): ...  # timeout_s positional

        def command(self, name, timeout_s=5.0, *, arg=None): ...  # another default

        def subscribe_events(self, cb, tag): ...  # a parameter nobody passes

    problems = signature_mismatches(Drifted)
    assert problems == ["Drifted.wait_for has no parameter 'sim_timeout_s'",
                        "Drifted.fly_path(timeout_s) is positional or keyword, not keyword-only",
                        "Drifted.command(timeout_s) defaults to 5.0, not 2.0",
                        "Drifted.subscribe_events needs 'tag', which callers never pass",
                        "Drifted.close is missing"]
