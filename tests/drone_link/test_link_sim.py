"""Ground API against an in-process onboard node on the simulated clock (real zenoh on loopback)."""

import threading

import numpy as np
import pytest

from drone_link.drone import PathRefused
from drone_link.simulated.drones import start_sim_drone
from drone_link.wire.messages import Mode
from world.scene import Scene


@pytest.fixture(scope="module")
def drone():
    h = start_sim_drone(Scene(), (-0.8, 0.0, 0.8), drone_id="simtest", clock="sim", seed=3)
    yield h
    h.stop()


def test_fly_a_leg_on_the_sim_clock(drone):
    got = []
    res = drone.client.fly_path(np.array([[-0.8, 0.0, 0.8], [0.2, 0.3, 0.8], [0.8, 0.0, 0.9]]), timeout_s=20,
                                on_state=got.append)
    assert res.status == "reached", (res.reason, res.events)
    assert np.linalg.norm(res.states[-1, :3] - [0.8, 0.0, 0.9]) < 0.15
    assert not res.collided and not drone.collided
    # states carry the sim-time stamps, 100 per simulated second
    dt = np.diff(res.t)
    assert np.all(dt > 0) and np.median(dt) == pytest.approx(0.01, abs=1e-9)
    assert len(got) == len(res.t)
    print(f"leg: {res.sim_s:.2f} s simulated in {res.wall_s:.2f} s wall ({res.sim_s / res.wall_s:.1f}x)")
    # the node saw every reference as fresh: nothing rejected, never coasted
    info = drone.client.onboard_info()
    assert info["counters"]["ref"].get("accepted", 0) > 100 and len(info["counters"]["ref"]) == 1
    assert not any(e.to_mode in ("coast", "hold") for e in res.events if e.kind == "transition")
    # every step's stages were timed; the NMPC steps report their reference and solve split
    rows = drone.node.step_times.rows()
    nmpc = rows[np.isfinite(rows[:, -1])]
    assert len(rows) >= len(res.t) and len(nmpc) > 100
    assert np.all(nmpc >= 0) and np.all(nmpc[:, 5] + nmpc[:, 6] <= nmpc[:, 3] + 1e-6)  # inside the control stage


def test_path_outside_the_geofence_is_refused_with_the_reason(drone):
    with pytest.raises(PathRefused, match="geofence"):
        drone.client.send_path(np.array([[0.0, 0.0, 1.0], [5.0, 0.0, 1.0]]), leg_id=99)
    with pytest.raises(PathRefused, match="shape"):
        drone.client.send_path(np.zeros((4, 2)))
    res = drone.client.fly_path(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 9.0]]), timeout_s=5)
    assert res.status == "failed" and "geofence" in res.reason
    assert drone.client.onboard_info()["counters"]["path"]["outside_geofence"] >= 2


def test_commands_answer_accepted_or_refused_with_why(drone):
    c = drone.client
    r = c.command("takeoff")
    assert not r.accepted and "airborne" in r.reason
    r = c.command("hold")
    assert r.accepted and r.mode is Mode.HOLD
    assert c.wait_for(lambda s: s.mode is Mode.HOLD, 5)
    r = c.command("resume")
    assert r.accepted, r.reason
    assert c.wait_for(lambda s: s.mode is Mode.HOVER, 5)
    assert not c.command("warp").accepted
    r = c.command("land")
    assert r.accepted
    st = c.wait_for(lambda s: s.mode is Mode.LANDED, 20, sim_timeout_s=10)
    assert st is not None and st.p[2] < 0.05
    r = c.command("land")
    assert not r.accepted and "landed" in r.reason
    # fly_path takes off by itself from the floor; the leg heads toward the arena's middle, because where the
    # drone landed depends on the earlier tests (the first ends 0.5 m inside the geofence)
    step_in = -0.5 * np.sign(st.p[0]) if abs(st.p[0]) > 1e-3 else 0.5
    res = c.fly_path(np.array([st.p + [0, 0, 1.0], st.p + [step_in, 0, 1.0]]), timeout_s=20)
    assert res.status == "reached", res.reason
    assert any(e.kind == "transition" and e.to_mode == "takeoff" for e in res.events)


def test_abort_mid_leg_lands(drone):
    c = drone.client
    box = {}
    th = threading.Thread(target=lambda: box.update(r=c.fly_path(np.array([[0.0, 0.5, 1.0], [-0.8, -0.5, 1.0]]),
                                                                  timeout_s=20)))
    th.start()
    assert c.wait_for(lambda s: s.mode is Mode.TRACK and s.progress > 0.2, 20)
    assert c.command("abort").accepted
    th.join(20)
    assert box["r"].status == "aborted"
    assert c.wait_for(lambda s: s.mode is Mode.LANDED, 20, sim_timeout_s=10) is not None


def _yaw(x):
    w, _, _, z = x[6:10]
    return float(np.arctan2(2 * w * z, 1 - 2 * z * z))  # level attitude: yaw from (w, z)


def test_sim_drone_starts_at_the_given_heading():
    h = start_sim_drone(Scene(), (0.3, -0.2, 0.0), drone_id="simyaw", clock="sim", start_yaw=1.2)
    try:
        st = h.client.state()
        assert st.mode is Mode.LANDED and _yaw(st.x) == pytest.approx(1.2, abs=0.02)
    finally:
        h.stop()


def test_sim_drone_as_a_subprocess():
    h = start_sim_drone(Scene(), (0.0, 0.0, 0.0), drone_id="simproc", clock="sim", in_process=False,
                        start_yaw=-0.7)
    try:
        assert h.client.state().mode is Mode.LANDED
        assert _yaw(h.client.state().x) == pytest.approx(-0.7, abs=0.02)
        res = h.client.fly_path(np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]]), timeout_s=20)
        assert res.status == "reached", res.reason
        assert [e.to_mode for e in res.events if e.kind == "transition"][:3] == ["takeoff", "hover", "track"]
    finally:
        h.stop()
    assert h.process.returncode == 0  # SIGTERM: the node closed its session and exited cleanly
