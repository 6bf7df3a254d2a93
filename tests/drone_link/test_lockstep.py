"""Lock-step simulated time: while a ground is connected, a sim-clock node steps only when the ground has answered
its state, so the same seed flies the same trajectory however loaded the machine is, and time stands still while
nobody waits on the drone. (The tests that let time pass without the ground on purpose set ``lockstep_timeout``:
tests/drone_link/test_faults.py.)"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np

from drone_link.simulated.drones import start_sim_drone
from drone_link.wire.messages import Mode
from world.scene import Scene

LEG = np.array([[-0.6, -0.4, 1.0], [0.7, 0.5, 1.0]])


@contextmanager
def cpu_hog():
    """A busy loop on every core, in processes of their own, while the block runs."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        time.sleep(0.2)
        yield
    finally:
        for p in hogs:
            p.kill()
            p.wait()


def fly_once(seed: int) -> tuple[np.ndarray, np.ndarray, str]:
    """Take off from the floor and fly one leg; (node times, states, status)."""
    with start_sim_drone(Scene(), (-0.6, -0.4, 0.0), drone_id=f"lock{os.getpid()}", seed=seed) as h:
        res = h.client.fly_path(LEG, timeout_s=30)
    return res.t, res.states, res.status


def test_the_same_seed_flies_the_same_trajectory_beside_a_cpu_hog():
    t_quiet, x_quiet, status_quiet = fly_once(seed=5)
    with cpu_hog():
        t_busy, x_busy, status_busy = fly_once(seed=5)
    assert status_quiet == status_busy == "reached"
    assert len(t_quiet) > 300  # a take-off and a 1.6 m leg: seconds of 100 Hz states
    np.testing.assert_array_equal(t_quiet, t_busy)
    np.testing.assert_array_equal(x_quiet, x_busy)


def test_another_seed_flies_another_trajectory():
    _, x_a, _ = fly_once(seed=5)
    _, x_b, _ = fly_once(seed=6)
    assert x_a.shape != x_b.shape or not np.array_equal(x_a, x_b)  # the check above could not pass by accident


def test_time_stands_still_while_nobody_waits_on_the_drone():
    with start_sim_drone(Scene(), (0.0, 0.0, 1.0), drone_id=f"still{os.getpid()}", seed=1) as h:
        st = h.client.wait_for(lambda s: s.t >= 0.5, 30)
        assert st is not None and st.mode in (Mode.HOVER, Mode.HOLD, Mode.TRACK)
        time.sleep(0.5)  # ten heartbeats of wall time
        later = h.client.state()
        assert later.t == st.t and later.seq > st.seq and later.repeat  # repeats of the same state, no step
        assert h.node.steps == round(st.t / h.node.cfg.period) + 1
        nxt = h.client.wait_for(lambda s: s.t > st.t, 5)
        assert nxt is not None and abs(nxt.t - st.t - h.node.cfg.period) < 1e-9 and not nxt.repeat
