"""The ground's fleet deconfliction (tools/navigation/sky.py): claims wait for crossing reservations, cycles and
timeouts and aborts end in SkyBlocked, and SkyDrone turns a blocked claim into a refused flight. Waiting is
observed with threads and Events (on_wait fires, the grant does not), never with sleeps as assertions."""

from __future__ import annotations

import inspect
import threading
import time

import numpy as np
import pytest

from drone_link.drone import CommandReply, Drone, FlightResult, FlightStatus, Telemetry
from drone_link.wire.messages import Mode, StateFlags
from tools.errors import ToolError
from tools.navigation.sky import Sky, SkyBlocked, SkyDrone, clearance, segment_distances, waits_told

GRANT_S = 2.0  # the most a test waits for something that must happen (it happens in milliseconds)


class InstantDrone:
    """A Drone that is at the end of a path as soon as it is flown; ``gate`` (when set) holds a flight open until
    it is set, so a test can look at the sky mid-flight."""

    def __init__(self, drone_id: str, position, airborne: bool = True) -> None:
        self.drone_id = drone_id
        self.position = np.asarray(position, float)
        self.airborne = airborne
        self.flown: list[np.ndarray] = []
        self.commands: list[tuple[str, float | None]] = []
        self.gate: threading.Event | None = None
        self.in_flight = threading.Event()

    def state(self) -> Telemetry:
        x = np.zeros(13)
        x[:3], x[6] = self.position, 1.0
        return Telemetry(t=0.0, x=x, mode=Mode.HOVER if self.airborne else Mode.LANDED, seq=0,
                         flags=int(StateFlags.AIRBORNE) if self.airborne else 0)

    def wait_for(self, pred, timeout_s: float, *, sim_timeout_s: float | None = None) -> Telemetry | None:
        st = self.state()
        return st if pred(st) else None

    def fly_path(self, waypoints: np.ndarray, *, timeout_s: float, monitor=None, on_state=None) -> FlightResult:
        w = np.asarray(waypoints, float)
        self.flown.append(w)
        self.in_flight.set()
        if self.gate is not None:
            assert self.gate.wait(GRANT_S)
        self.position, self.airborne = w[-1].copy(), True
        return FlightResult(status=FlightStatus.REACHED, t=np.zeros(1), states=self.state().x[None], events=[],
                            collided=False, replans=0)

    def command(self, name: str, timeout_s: float = 2.0, *, arg: float | None = None) -> CommandReply:
        self.commands.append((name, arg))
        if name == "takeoff":
            self.position, self.airborne = np.array([*self.position[:2], 1.0 if arg is None else arg]), True
        elif name == "land":
            self.position, self.airborne = np.array([*self.position[:2], 0.0]), False
        return CommandReply(accepted=True, reason="ok", mode=self.state().mode)

    def subscribe_events(self, cb):
        return lambda: None

    def close(self) -> None:
        pass


class Waiter:
    """``sky.claim`` on its own thread: ``waiting`` is set by on_wait, ``granted`` when the claim returns,
    ``error`` holds a SkyBlocked. With ``hold``, the first on_wait blocks until it is set (the claim's thread is
    then busy outside the sky's lock, so it evaluates nothing meanwhile)."""

    def __init__(self, sky: Sky, drone_id: str, path, abort: threading.Event | None = None,
                 hold: threading.Event | None = None, may_yield: bool = False) -> None:
        self.waiting, self.granted, self.hold = threading.Event(), threading.Event(), hold
        self.notices: list[str] = []
        self.noticed = threading.Condition()
        self.claim = self.error = None

        def run() -> None:
            try:
                self.claim = sky.claim(drone_id, path, abort=abort, on_wait=self.note, may_yield=may_yield)
                self.granted.set()
            except SkyBlocked as e:
                self.error = e
                self.granted.set()

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def note(self, text: str) -> None:
        with self.noticed:
            self.notices.append(text)
            self.noticed.notify_all()
        self.waiting.set()
        if self.hold is not None:
            assert self.hold.wait(GRANT_S)
            self.hold = None

    def wait_notice(self, word: str) -> bool:
        """Until a notice names ``word`` or the claim ended; whether one does."""
        with self.noticed:
            self.noticed.wait_for(lambda: self.granted.is_set() or any(word in n for n in self.notices), GRANT_S)
            return any(word in n for n in self.notices)

    def join(self) -> None:
        self.thread.join(GRANT_S)
        assert not self.thread.is_alive()


def line(*pts) -> np.ndarray:
    return np.array(pts, float)


# ---- geometry -----------------------------------------------------------------------------------------------------
def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(3)
    s = np.linspace(0.0, 1.0, 401)
    for _ in range(40):
        p1, q1, p2, q2 = rng.uniform(-1, 1, (4, 3))
        if rng.random() < 0.2:
            q2 = p2.copy()  # a point
        if rng.random() < 0.2:
            q1 = p1 + 0.5 * (q2 - p2)  # parallel
        a = p1 + s[:, None] * (q1 - p1)
        b = p2 + s[:, None] * (q2 - p2)
        sampled = np.linalg.norm(a[:, None] - b[None], axis=-1).min()
        exact = float(segment_distances(p1, q1, p2, q2))
        assert exact <= sampled + 1e-9
        assert sampled - exact < 0.01  # the samples are 5 mm apart on segments shorter than 3.5 m


def test_clearance_is_three_dimensional():
    parked = line([0.0, 0.0, 0.0])
    assert clearance(line([-1, 0, 1.0], [1, 0, 1.0]), parked) == pytest.approx(1.0)
    assert clearance(line([-1, 0, 0.5], [1, 0, 0.5]), parked) == pytest.approx(0.5)
    # two skew segments crossing 0.3 m apart in height, and a vertical climb beside a point
    assert clearance(line([-1, 0, 1], [1, 0, 1]), line([0, -1, 1.3], [0, 1, 1.3])) == pytest.approx(0.3)
    assert clearance(line([0, 0, 0], [0, 0, 1]), line([0.4, 0, 2.0])) == pytest.approx(np.hypot(0.4, 1.0))


# ---- claims -------------------------------------------------------------------------------------------------------
def test_crossing_paths_are_flown_one_after_the_other():
    sky = Sky(0.75, wait_timeout_s=GRANT_S)
    first = sky.claim("drone1", line([-2, 0, 1], [2, 0, 1]))
    second = Waiter(sky, "drone2", line([0, -2, 1], [0, 2, 1]))
    assert second.waiting.wait(GRANT_S)
    assert not second.granted.is_set()
    assert "drone1's path" in second.notices[0]
    assert sky.snapshot()["drone2"]["waiting_for"] == ["drone1"]
    first.done(np.array([3.0, 3.0, 1.0]))  # drone1 hovers far from drone2's path now
    assert second.granted.wait(GRANT_S) and second.error is None
    assert sky.reservation("drone2").kind == "path"
    assert sky.waits == 1 and sky.blocked == 0 and sky.max_wait_s > 0.0


def test_a_path_through_a_hovering_drone_waits_until_it_lands():
    sky = Sky(0.75, wait_timeout_s=GRANT_S)
    sky.park("drone1", (0.0, 0.0, 1.0))
    w = Waiter(sky, "drone2", line([-2, 0, 1], [2, 0, 1]))
    assert w.waiting.wait(GRANT_S)
    assert "drone1 hovering at (0.00, 0.00, 1.00)" in w.notices[0]
    assert not w.granted.is_set()
    sky.park("drone1", None)
    assert w.granted.wait(GRANT_S) and w.error is None


def test_disjoint_paths_do_not_wait():
    sky = Sky(0.75, wait_timeout_s=0.0)  # any wait at all would raise at once
    sky.park("drone1", (0.0, 0.0, 1.0))
    a = sky.claim("drone2", line([-2, 1, 1], [2, 1, 1]))
    b = sky.claim("drone3", line([-2, -1, 1], [2, -1, 1]))
    assert a.waited_s == 0.0 and b.waited_s == 0.0
    assert sky.waits == 0 and sky.blocked == 0


def test_separation_is_three_dimensional():
    sky = Sky(0.75, wait_timeout_s=0.0)
    sky.park("drone1", (0.0, 0.0, 0.0))
    sky.claim("drone2", line([-2, 0, 1.0], [2, 0, 1.0]))  # 1.0 m above it: clear
    with pytest.raises(SkyBlocked):
        sky.claim("drone3", line([-2, 0, 0.5], [2, 0, 0.5]))  # 0.5 m above it: too close


def test_own_reservation_is_ignored():
    sky = Sky(0.75, wait_timeout_s=0.0)
    sky.park("drone1", (0.0, 0.0, 1.0))
    with sky.claim("drone1", line([0, 0, 1], [0.2, 0, 1])):
        pass
    assert sky.reservation("drone1").kind == "parked"


def test_a_cycle_blocks_the_newer_claimant_at_once():
    sky = Sky(0.75, wait_timeout_s=30.0)
    sky.park("drone1", (0.0, 0.0, 1.0))
    sky.park("drone2", (2.0, 0.0, 1.0))
    older = Waiter(sky, "drone1", line([0, 0, 1], [2, 0, 1]))  # through drone2's point
    assert older.waiting.wait(GRANT_S)
    t0 = time.monotonic()
    with pytest.raises(SkyBlocked) as e:
        sky.claim("drone2", line([2, 0, 1], [0, 0, 1]))  # through drone1's point: each would wait for the other
    assert time.monotonic() - t0 < 1.0  # at once, not after the 30 s timeout
    assert e.value.cause == "deadlock" and e.value.blockers == ("drone1",)
    assert "drone1" in e.value.message and "drone2" in e.value.message
    assert isinstance(e.value, ToolError) and "land" in e.value.hint
    assert not older.granted.is_set()  # the older keeps waiting...
    sky.park("drone2", None)           # ...until the newer lands
    assert older.granted.wait(GRANT_S) and older.error is None
    assert sky.blocked == 1


def test_the_older_claim_of_a_cycle_keeps_waiting_when_the_cycle_forms_later():
    sky = Sky(0.75, wait_timeout_s=30.0)
    sky.park("drone1", (0.0, 0.0, 1.0))
    sky.park("drone2", (0.0, 5.0, 1.0))
    sky.park("drone3", (1.0, 0.0, 1.0))
    older = Waiter(sky, "drone1", line([0, 0, 1], [2, 0, 1]))  # waits for drone3, hovering on its path
    assert older.wait_notice("drone3")
    gate = threading.Event()
    newer = Waiter(sky, "drone2", line([0, 5, 1], [0, 0, 1]), hold=gate)  # waits for drone1: no cycle yet
    assert newer.waiting.wait(GRANT_S)
    sky.park("drone2", (2.0, 0.0, 1.0))  # drone2 drifts onto drone1's path: now each waits for the other
    assert older.wait_notice("drone2")    # drone1 saw the cycle and, being older, goes on waiting
    assert older.error is None and not older.granted.is_set()
    gate.set()                            # drone2, the newer, looks again: it is the one refused
    assert newer.granted.wait(GRANT_S)
    assert isinstance(newer.error, SkyBlocked) and newer.error.cause == "deadlock"
    sky.park("drone2", None)
    sky.park("drone3", None)
    assert older.granted.wait(GRANT_S) and older.error is None


def test_a_merely_parked_blocker_is_waited_for_not_a_cycle():
    sky = Sky(0.75, wait_timeout_s=0.15)
    sky.park("drone1", (0.0, 0.0, 1.0))
    sky.park("drone2", (2.0, 0.0, 1.0))
    with pytest.raises(SkyBlocked) as e:  # drone2 hovers on drone1's path but claims nothing: it may move next
        sky.claim("drone1", line([0, 0, 1], [2, 0, 1]))
    assert e.value.cause == "timeout"


def test_the_wait_times_out():
    sky = Sky(0.75, wait_timeout_s=0.1)
    sky.park("drone1", (0.0, 0.0, 1.0))
    t0 = time.monotonic()
    with pytest.raises(SkyBlocked) as e:
        sky.claim("drone2", line([-2, 0, 1], [2, 0, 1]))
    assert time.monotonic() - t0 >= 0.1
    assert e.value.cause == "timeout" and e.value.blockers == ("drone1",)
    assert "drone1" in e.value.message and e.value.to_dict()["code"] == "sky_blocked"
    assert sky.blocked == 1 and sky.waits == 1 and sky.max_wait_s >= 0.1
    assert "drone2" not in sky.snapshot()  # the failed claim left nothing behind


def test_abort_stops_a_waiting_claim():
    sky = Sky(0.75, wait_timeout_s=30.0)
    sky.park("drone1", (0.0, 0.0, 1.0))
    abort = threading.Event()
    w = Waiter(sky, "drone2", line([-2, 0, 1], [2, 0, 1]), abort=abort)
    assert w.waiting.wait(GRANT_S)
    abort.set()
    assert w.granted.wait(GRANT_S)
    assert isinstance(w.error, SkyBlocked) and w.error.cause == "aborted"


def test_on_wait_is_told_once_per_new_blocker():
    sky = Sky(0.75, wait_timeout_s=GRANT_S)
    sky.park("drone1", (-1.0, 0.0, 1.0))
    sky.park("drone3", (1.0, 0.0, 1.0))
    w = Waiter(sky, "drone2", line([-2, 0, 1], [2, 0, 1]))
    assert w.wait_notice("drone3")
    sky.park("drone5", (1.5, 0.0, 1.0))  # a third blocker: the waiter looks again
    assert w.wait_notice("drone5")
    assert [n.split()[2] for n in w.notices] == ["drone1", "drone3", "drone5"]  # each once
    for d in ("drone1", "drone3", "drone5"):
        sky.park(d, None)
    assert w.granted.wait(GRANT_S) and w.error is None
    assert sky.waits == 1  # one claim waited, however often it looked


def test_leaving_a_claim_parks_at_its_last_point_and_done_none_lands():
    sky = Sky(0.75)
    with sky.claim("drone1", line([0, 0, 1], [1, 2, 1])):
        assert sky.reservation("drone1").kind == "path"
    assert sky.reservation("drone1").kind == "parked"
    assert sky.reservation("drone1").points.tolist() == [[1.0, 2.0, 1.0]]
    with sky.claim("drone1", line([1, 2, 1], [1, 2, 0])) as c:
        c.done(None)
    assert sky.reservation("drone1").kind == "none"


def test_snapshot_reflects_the_sky():
    sky = Sky(0.75, wait_timeout_s=GRANT_S)
    sky.park("landed", None)
    sky.park("hover", (0.0, 0.0, 1.0))
    flying = sky.claim("flying", line([3, 0, 1], [3, 2, 1]))
    w = Waiter(sky, "waiter", line([-1, 0, 1], [1, 0, 1]))
    assert w.waiting.wait(GRANT_S)
    snap = sky.snapshot()
    assert snap["landed"] == {"kind": "none", "points": [], "waiting_for": [], "waiting_s": 0.0}
    assert snap["hover"]["kind"] == "parked" and snap["hover"]["points"] == [[0.0, 0.0, 1.0]]
    assert snap["flying"]["kind"] == "path" and snap["flying"]["points"] == [[3.0, 0.0, 1.0], [3.0, 2.0, 1.0]]
    assert snap["waiter"]["kind"] == "none" and snap["waiter"]["waiting_for"] == ["hover"]
    flying.done()
    sky.park("hover", None)
    assert w.granted.wait(GRANT_S)


def test_a_bad_path_is_refused():
    with pytest.raises(ValueError):
        Sky().claim("drone1", np.array([[0.0, np.nan, 1.0]]))


# ---- SkyDrone -----------------------------------------------------------------------------------------------------
def test_sky_drone_matches_the_drone_protocol():
    d = SkyDrone(InstantDrone("drone1", (0, 0, 1)), Sky())
    assert isinstance(d, Drone) and d.drone_id == "drone1"
    for name in ("state", "wait_for", "fly_path", "command", "subscribe_events", "close"):
        want = inspect.signature(getattr(Drone, name)).parameters
        have = inspect.signature(getattr(SkyDrone, name)).parameters
        assert [(p.name, p.kind, p.default) for p in want.values()] == \
               [(p.name, p.kind, p.default) for p in have.values() if p.name in want], name


def test_sky_drone_parks_where_it_stands_at_construction():
    sky = Sky()
    SkyDrone(InstantDrone("up", (0, 0, 1)), sky)
    SkyDrone(InstantDrone("down", (2, 0, 0), airborne=False), sky)
    assert sky.reservation("up").kind == "parked" and sky.reservation("down").kind == "none"


def test_sky_drone_reserves_its_flight_and_parks_at_the_end():
    sky = Sky()
    inner = InstantDrone("drone1", (0, 0, 0), airborne=False)
    d = SkyDrone(inner, sky)
    inner.gate = threading.Event()
    result: list[FlightResult] = []
    t = threading.Thread(target=lambda: result.append(d.fly_path(line([2, 0, 1]), timeout_s=5.0)), daemon=True)
    t.start()
    assert inner.in_flight.wait(GRANT_S)
    # mid-flight: from the floor, up the link's climb, to the waypoint
    assert sky.snapshot()["drone1"]["points"] == [[0, 0, 0], [0, 0, 1], [2, 0, 1]]
    inner.gate.set()
    t.join(GRANT_S)
    assert result[0].status is FlightStatus.REACHED
    assert sky.reservation("drone1").points.tolist() == [[2.0, 0.0, 1.0]]


def test_a_blocked_flight_is_a_failed_result_not_an_exception():
    sky = Sky(0.75, wait_timeout_s=0.05)
    sky.park("drone2", (1.0, 0.0, 1.0))
    inner = InstantDrone("drone1", (0, 0, 1))
    res = SkyDrone(inner, sky).fly_path(line([2, 0, 1]), timeout_s=5.0)
    assert res.status is FlightStatus.FAILED and "drone2" in res.reason
    assert res.t.shape == (0,) and res.states.shape == (0, 13) and res.events == []
    assert not res.collided and res.replans == 0
    assert inner.flown == []  # it never flew
    assert sky.reservation("drone1").points.tolist() == [[0.0, 0.0, 1.0]]  # still where it hovers


def test_an_aborted_wait_is_an_aborted_result():
    sky = Sky(0.75, wait_timeout_s=30.0)
    sky.park("drone2", (1.0, 0.0, 1.0))
    abort = threading.Event()
    abort.set()
    res = SkyDrone(InstantDrone("drone1", (0, 0, 1)), sky, abort=abort).fly_path(line([2, 0, 1]), timeout_s=5.0)
    assert res.status is FlightStatus.ABORTED


def test_take_off_waits_for_the_climb_and_land_frees_the_sky():
    sky = Sky(0.75, wait_timeout_s=0.05)
    inner = InstantDrone("drone1", (0, 0, 0), airborne=False)
    d = SkyDrone(inner, sky)
    sky.park("drone2", (0.3, 0.0, 1.2))  # hovering over drone1's pad
    reply = d.command("takeoff", arg=1.5)
    assert not reply.accepted and "drone2" in reply.reason
    assert inner.commands == []  # the node was never asked
    sky.park("drone2", (3.0, 0.0, 1.0))
    assert d.command("takeoff", arg=1.5).accepted
    assert inner.commands == [("takeoff", 1.5)]
    assert sky.reservation("drone1").points.tolist() == [[0.0, 0.0, 1.5]]
    assert d.command("land").accepted
    assert sky.reservation("drone1").kind == "landing"  # the way down is held until it reports 'landed'...
    assert sky.snapshot()["drone1"]["kind"] == "none"     # ...as it does at once here: then it holds nothing
    assert d.command("hold").accepted and inner.commands[-1] == ("hold", None)  # the rest pass through


def test_the_newer_side_of_a_deadlock_gives_way_by_landing_and_then_flies():
    """Each drone's path passes through the other's hovering point: the older claim waits, the newer is refused
    as a deadlock; its SkyDrone lands where it is (it holds no airspace then), waits for the older claim to be
    granted, then flies its path from the floor after the older drone has passed."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    d1 = SkyDrone(InstantDrone("drone1", (0.0, 0.0, 1.0)), sky)
    inner2 = InstantDrone("drone2", (2.0, 0.0, 1.0))
    d2 = SkyDrone(inner2, sky, may_land_at=lambda xy: True)
    older = Waiter(sky, "drone1", line([0, 0, 1], [2, 0, 1]))  # through drone2's point
    assert older.waiting.wait(GRANT_S)
    done: list[FlightResult] = []
    flying = threading.Thread(target=lambda: done.append(d2.fly_path(line([2, 0, 1], [0, 0, 1]), timeout_s=5)))
    flying.start()
    assert older.granted.wait(GRANT_S), "the older claim was not granted once the newer drone landed"
    assert ("land", None) in inner2.commands
    sky.park("drone1", (2.0, 2.0, 1.0))  # the older drone has flown on, out of the way
    flying.join(GRANT_S)
    assert done and done[0].status == FlightStatus.REACHED, done and done[0].reason
    assert np.allclose(inner2.position, (0.0, 0.0, 1.0))
    assert sky.blocked == 1 and d1.drone_id == "drone1"


def test_nobody_waits_for_a_drone_whose_link_is_gone():
    """A drone lost in the air will never move out of the way: a claim through its last point goes (the onboard
    nodes keep clear of it), and the snapshot says it is lost."""

    class LostDrone(InstantDrone):
        onboard_gone = False

    sky = Sky(0.75, wait_timeout_s=0.3)
    lost = LostDrone("drone1", (1.0, 0.0, 1.0))
    SkyDrone(lost, sky)
    with pytest.raises(SkyBlocked):  # alive and hovering there: waited for, here until the short timeout
        sky.claim("drone2", line([0, 0, 1], [2, 0, 1]))
    lost.onboard_gone = True
    with sky.claim("drone2", line([0, 0, 1], [2, 0, 1])) as c:
        assert c.waited_s < 0.3
    assert sky.snapshot()["drone1"]["kind"] == "lost"


def test_no_giving_way_over_furniture():
    """Where the floor under the drone is not clear (beside a table) it does not land to give way: its flight is
    refused as before, and it stays in the air."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    SkyDrone(InstantDrone("drone1", (0.0, 0.0, 1.0)), sky)
    inner2 = InstantDrone("drone2", (2.0, 0.0, 1.0))
    d2 = SkyDrone(inner2, sky, may_land_at=lambda xy: False)
    older = Waiter(sky, "drone1", line([0, 0, 1], [2, 0, 1]))
    assert older.waiting.wait(GRANT_S)
    res = d2.fly_path(line([2, 0, 1], [0, 0, 1]), timeout_s=5)
    assert res.status == FlightStatus.FAILED and "wait for each other" in res.reason
    assert ("land", None) not in inner2.commands and inner2.airborne
    sky.park("drone2", None)
    older.join()


def test_the_older_side_gives_way_when_the_newer_cannot_land():
    """The newer drone of a deadlock hovers beside furniture, the older over clear floor: the older is refused (on
    its next look) and lands to give way, the newer's claim is granted, and neither flight fails."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    inner1 = InstantDrone("drone1", (0.0, 0.0, 1.0))
    d1 = SkyDrone(inner1, sky, may_land_at=lambda xy: True)
    SkyDrone(InstantDrone("drone2", (2.0, 0.0, 1.0)), sky, may_land_at=lambda xy: False)
    older: list[FlightResult] = []
    flying = threading.Thread(target=lambda: older.append(d1.fly_path(line([0, 0, 1], [2, 0, 1]), timeout_s=5)))
    flying.start()
    deadline = time.monotonic() + GRANT_S
    while not sky.snapshot().get("drone1", {}).get("waiting_for") and time.monotonic() < deadline:
        time.sleep(0.01)
    with sky.claim("drone2", line([2, 0, 1], [0, 0, 1])) as c:  # the newer: granted once drone1 is down
        assert ("land", None) in inner1.commands and c.path[-1].tolist() == [0, 0, 1]
    sky.park("drone2", (2.0, 3.0, 1.0))  # the newer has flown on, out of the way
    flying.join(GRANT_S)
    assert older and older[0].status == FlightStatus.REACHED, older and older[0].reason
    assert np.allclose(inner1.position, (2.0, 0.0, 1.0)) and sky.blocked == 1


def test_a_deadlock_nobody_can_give_way_in_refuses_the_newer():
    sky = Sky(0.75, wait_timeout_s=30.0)
    SkyDrone(InstantDrone("drone1", (0.0, 0.0, 1.0)), sky, may_land_at=lambda xy: False)
    SkyDrone(InstantDrone("drone2", (2.0, 0.0, 1.0)), sky, may_land_at=lambda xy: False)
    older = Waiter(sky, "drone1", line([0, 0, 1], [2, 0, 1]))
    assert older.waiting.wait(GRANT_S)
    with pytest.raises(SkyBlocked) as e:
        sky.claim("drone2", line([2, 0, 1], [0, 0, 1]))
    assert e.value.cause == "deadlock" and not older.granted.is_set()
    sky.park("drone2", None)
    older.join()


def test_a_landing_holds_the_way_down_until_the_drone_reports_landed():
    sky = Sky(0.75, wait_timeout_s=0.05)
    sky.landing("drone1", (1.0, 0.0, 1.0))
    assert sky.reservation("drone1").points.tolist() == [[1.0, 0.0, 1.0], [1.0, 0.0, 0.0]]
    with pytest.raises(SkyBlocked) as e:  # 0.5 m above the floor beside it: too close to the way down
        sky.claim("drone2", line([0.5, -2, 0.5], [0.5, 2, 0.5]))
    assert "landing at (1.00, 0.00)" in e.value.message
    down = threading.Event()
    sky.watch_floor("drone1", down.is_set)
    down.set()  # its telemetry says 'landed'
    with sky.claim("drone2", line([0.5, -2, 0.5], [0.5, 2, 0.5])):
        pass


def test_a_hovering_drone_that_a_failsafe_landed_holds_nothing():
    """Nobody told the sky (the onboard watchdog landed it): its telemetry does, and a waiting claim goes."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    inner = InstantDrone("drone1", (1.0, 0.0, 1.0))
    SkyDrone(inner, sky)
    waiter = Waiter(sky, "drone2", line([0, 0, 1], [2, 0, 1]))
    assert waiter.waiting.wait(GRANT_S)
    inner.position, inner.airborne = np.array([1.0, 0.0, 0.0]), False  # down, by itself
    assert waiter.granted.wait(GRANT_S) and waiter.error is None
    assert sky.reservation("drone1").kind == "parked" and sky.snapshot()["drone1"]["kind"] == "none"


def test_a_yield_request_lapses_with_the_claim_that_made_it():
    """An older claim asked to give way is not refused later, once the claim that asked has gone."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    inner1 = InstantDrone("drone1", (0.0, 0.0, 1.0))
    SkyDrone(inner1, sky, may_land_at=lambda xy: True)
    SkyDrone(InstantDrone("drone2", (2.0, 0.0, 1.0)), sky, may_land_at=lambda xy: False)
    gate = threading.Event()
    older = Waiter(sky, "drone1", line([0, 0, 1], [2, 0, 1]), hold=gate,  # busy outside the lock after 1st look
                   may_yield=True)
    assert older.waiting.wait(GRANT_S)
    abort = threading.Event()
    newer = Waiter(sky, "drone2", line([2, 0, 1], [0, 0, 1]), abort=abort)  # asks drone1 to give way, waits
    deadline = time.monotonic() + GRANT_S
    while not sky.snapshot()["drone2"]["waiting_for"] and time.monotonic() < deadline:
        time.sleep(0.01)
    abort.set()  # the asking claim gives up before drone1 looks again
    assert newer.granted.wait(GRANT_S) and newer.error.cause == "aborted"
    gate.set()  # drone1 looks again: drone2 still hovers in its way, but nobody waits for drone1 now
    time.sleep(0.3)
    assert not older.granted.is_set() and ("land", None) not in inner1.commands  # it waits, it does not yield
    sky.park("drone2", (2.0, 3.0, 1.0))  # out of the way: drone1's claim is granted
    assert older.granted.wait(GRANT_S) and older.error is None


def test_a_flight_that_waits_tells_whom_it_waits_for():
    """``waits_told`` (the executor wraps each leg's flight in it): each blocker once, as a progress message."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    sky.park("drone2", (1.0, 0.0, 1.0))
    d = SkyDrone(InstantDrone("drone1", (0.0, 0.0, 1.0)), sky)
    told: list[str] = []

    def say(message: str) -> None:
        told.append(message)
        sky.park("drone2", (1.0, 3.0, 1.0))  # it moves on once we are told

    with waits_told(d, say):
        res = d.fly_path(line([2, 0, 1]), timeout_s=5.0)
    assert res.status is FlightStatus.REACHED
    assert told == ["waiting for drone2 hovering at (1.00, 0.00, 1.00): ours comes within 0.00 m of it (min 0.75 m)"]
    assert d.on_wait is None


def test_a_flying_drone_holds_only_what_is_left_of_its_path():
    """As the drone passes its path's points, its reservation shrinks to the rest, from where it is: a claim that
    crossed the part already flown is granted then, not when the whole flight ends."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    path = np.array([[0, 0, 1], [1, 0, 1], [2, 0, 1], [3, 0, 1], [4, 0, 1]], float)
    flight = sky.claim("drone1", path)
    crossing = Waiter(sky, "drone2", line([0.5, -2, 1], [0.5, 2, 1]))  # across its first segment
    assert crossing.waiting.wait(GRANT_S)
    flight.flown_to((0.6, 0.02, 1.0))  # still on the first segment: nothing changes
    assert sky.reservation("drone1").points.shape == (5, 3) and not crossing.granted.is_set()
    flight.flown_to((2.3, 0.05, 1.0))  # on the third: the first two are behind it
    assert sky.reservation("drone1").points.tolist() == [[2.3, 0.05, 1.0], [3, 0, 1], [4, 0, 1]]
    assert crossing.granted.wait(GRANT_S) and crossing.error is None
    flight.done()
    assert sky.reservation("drone1").points.tolist() == [[4, 0, 1]]


def test_a_newer_claim_does_not_cut_in_front_of_an_older_waiting_one():
    """First come, first flown: drone1 waits for drone3 hovering at its goal; drone2's newer path crosses
    drone1's, so drone2 waits for drone1's turn instead of slipping past (and holding drone1 up again)."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    sky.park("drone3", (3.0, 0.0, 1.0))
    older = Waiter(sky, "drone1", line([0, 0, 1], [3, 0, 1]))  # to where drone3 hovers
    assert older.wait_notice("drone3")
    newer = Waiter(sky, "drone2", line([1.5, -2, 1], [1.5, 2, 1]))  # across drone1's path, clear of drone3
    assert newer.wait_notice("drone1")
    assert any("drone1's turn" in n for n in newer.notices) and not newer.granted.is_set()
    sky.park("drone3", None)  # drone3 lands: drone1 goes first
    assert older.granted.wait(GRANT_S) and older.error is None and not newer.granted.is_set()
    older.claim.done((3.0, 0.0, 1.0))  # drone1 has flown to its goal: its path no longer crosses drone2's
    assert newer.granted.wait(GRANT_S) and newer.error is None


def test_an_older_claim_that_waits_for_the_newer_drone_lets_it_go_first():
    """drone1 (older) waits for drone2's hovering point; drone2's own path crosses drone1's waiting path. drone2
    flying away is what drone1 waits for: it is not held for drone1's turn."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    sky.park("drone2", (2.0, 0.0, 1.0))
    older = Waiter(sky, "drone1", line([0, 0, 1], [2, 0, 1]))
    assert older.wait_notice("drone2")
    with sky.claim("drone2", line([2, 0, 1], [2, 3, 1])) as c:  # granted at once, crossing drone1's path's end
        assert c.waited_s < 0.3
        c.done((2.0, 3.0, 1.0))
    assert older.granted.wait(GRANT_S) and older.error is None


def test_beside_furniture_the_newer_side_climbs_out_of_the_way():
    """Where it may not land, a drone that may climb gives way straight up, out of the flight band: the older
    claim passes under it, then it flies its path from up there."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    SkyDrone(InstantDrone("drone1", (0.0, 0.0, 1.0)), sky)
    inner2 = InstantDrone("drone2", (2.0, 0.0, 1.0))
    d2 = SkyDrone(inner2, sky, may_land_at=lambda xy: False, climb_to_z=2.15)
    older = Waiter(sky, "drone1", line([0, 0, 1], [2, 0, 1]))  # through drone2's point
    assert older.waiting.wait(GRANT_S)
    done: list[FlightResult] = []
    flying = threading.Thread(target=lambda: done.append(d2.fly_path(line([2, 0, 1], [0, 0, 1]), timeout_s=5)))
    flying.start()
    assert older.granted.wait(GRANT_S) and older.error is None, "the older claim did not pass under the climb"
    assert inner2.flown[0].tolist() == [[2.0, 0.0, 2.15]] and ("land", None) not in inner2.commands
    older.claim.done((2.0, 3.0, 1.0))  # the older drone has flown on, out of the way
    flying.join(GRANT_S)
    assert done and done[0].status == FlightStatus.REACHED, done and done[0].reason
    assert np.allclose(inner2.position, (0.0, 0.0, 1.0))


def test_a_take_off_is_never_asked_to_give_way():
    """A take-off cannot give way (it stands on the floor): in a cycle with it the flight that can is asked."""
    sky = Sky(0.75, wait_timeout_s=30.0)
    sky.park("drone1", (0.0, 0.0, 1.0))
    low = InstantDrone("drone2", (2.0, 0.0, 0.3))  # lifting off, still low: airborne, so it could land
    d2 = SkyDrone(low, sky, may_land_at=lambda xy: True)
    older = Waiter(sky, "drone2", line([2, 0, 0.3], [0, 0, 1]))  # a plain claim (a take-off's): may not yield
    assert older.waiting.wait(GRANT_S)
    with pytest.raises(SkyBlocked):  # the newer, through drone2's point, with nobody able to give way
        sky.claim("drone1", line([0, 0, 1], [2, 0, 0.3]))
    assert not older.granted.is_set() and d2.drone_id == "drone2"
    sky.park("drone1", None)
    assert older.granted.wait(GRANT_S) and older.error is None


def test_nobody_lands_on_or_beside_another_drones_pad():
    sky = Sky(1.1)  # the drones' separation 0.75 m, plus the tracking margin
    sky.watch_spots("drone1", lambda: [(0.0, -1.1, 0.0), None])  # its pad; where it is: unknown
    sky.watch_spots("drone2", lambda: [(0.95, -0.5, 0.0), np.array([0.5, 0.5, 1.0])])
    assert sky.floor_free("drone1", (0.0, -1.1))           # its own pad
    assert not sky.floor_free("drone1", (0.77, -0.42))     # 0.2 m from drone2's pad
    assert not sky.floor_free("drone1", (0.5, 0.2))        # under drone2
    assert sky.floor_free("drone1", (-0.9, 0.5))
    assert not sky.floor_free("drone2", (0.3, -1.0))       # 0.32 m from drone1's pad
