"""One simulated clock for a fleet: two simulated drones on one zenoh session and one ``FleetClock`` step together,
so crossing legs flown at once from two threads give the same trajectories however loaded the machine is, the
drones' simulated times never drift apart, and each node keeps clear of the other's state of the same step."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from drone_link.simulated.drones import start_sim_fleet
from tests.drone_link.test_lockstep import cpu_hog
from world.scene import Scene

STARTS = {"fa": (-1.0, 0.0, 0.0), "fb": (0.0, -1.0, 0.0)}
GOALS = {"fa": (1.0, 0.0, 1.0), "fb": (0.0, 1.0, 1.0)}
MIN_SEP = 0.75


def fly_crossing_legs(seed: int) -> dict:
    """Both drones take off and cross the arena's middle at once; per drone (node times, states, status), and the
    two nodes' clocks at the end."""
    with start_sim_fleet(Scene(), STARTS, seed=seed, min_separation_m=MIN_SEP) as fleet:
        results = {}

        def fly(d: str) -> None:
            start = np.array([STARTS[d][0], STARTS[d][1], 1.0])
            results[d] = fleet.drones[d].client.fly_path(np.array([start, GOALS[d]]), timeout_s=25,
                                                         hold_timeout_s=3.0)

        threads = [threading.Thread(target=fly, args=(d,)) for d in STARTS]
        with fleet.clock.hold():  # both flights begin at the same simulated time
            for th in threads:
                th.start()
            deadline = time.monotonic() + 30
            while not all(h.client.waiting for h in fleet.drones.values()) and time.monotonic() < deadline:
                time.sleep(0.01)
        for th in threads:
            th.join(120)
        time.sleep(0.3)  # the last step answered may still be in flight on the nodes' threads
        clocks = {d: h.node.clock.now() for d, h in fleet.drones.items()}
    return {"results": results, "clocks": clocks}


def closest_approach(results) -> float:
    """The smallest distance between the two drones at the same node time."""
    a, b = results["fa"], results["fb"]
    common, ia, ib = np.intersect1d(np.round(a.t, 6), np.round(b.t, 6), return_indices=True)
    assert len(common) > 300  # they flew side by side for seconds of 100 Hz states
    return float(np.min(np.linalg.norm(a.states[ia, :3] - b.states[ib, :3], axis=1)))


def test_a_fleet_on_one_clock_flies_the_same_trial_beside_a_cpu_hog():
    quiet = fly_crossing_legs(seed=3)
    with cpu_hog():
        busy = fly_crossing_legs(seed=3)
    for d in STARTS:
        assert quiet["results"][d].status == busy["results"][d].status
        np.testing.assert_array_equal(quiet["results"][d].t, busy["results"][d].t)
        np.testing.assert_array_equal(quiet["results"][d].states, busy["results"][d].states)
    # one clock: the two nodes stand at the same simulated time, whoever finished first
    assert quiet["clocks"]["fa"] == quiet["clocks"]["fb"]
    assert any(r.status == "reached" for r in quiet["results"].values())
    assert closest_approach(quiet["results"]) >= MIN_SEP - 0.05  # kept clear of each other's same-step state


def test_one_drone_flies_while_another_has_stood_idle_from_the_start():
    """The idle drone's first state came before its client listened, so only its repeats ever reached the clock:
    they count as ready, or the flying drone's time could never advance (its take-off stood at t = 0)."""
    with start_sim_fleet(Scene(), STARTS, seed=1, min_separation_m=MIN_SEP) as fleet:
        flying, idle = (fleet.drones[d].client for d in STARTS)
        time.sleep(1.0)  # as when a server builds the drones' cameras after their links: both nodes only repeat now
        assert flying.command("takeoff").accepted
        climbed = flying.wait_for(lambda st: st.p[2] > 0.8, timeout_s=20, sim_timeout_s=10)
        assert climbed is not None, "the flying drone's clock stood still behind the idle one"
        time.sleep(0.2)
        assert idle.state().t == pytest.approx(climbed.t, abs=0.011)  # one clock: the idle drone's time went too
        assert idle.state().p[2] < 0.05
