"""Leg monitor verdicts on synthetic tracked-state streams (the link's Telemetry)."""

from __future__ import annotations

import threading

import numpy as np

from drone_link.drone import Telemetry
from drone_link.wire.messages import Mode, StateFlags
from tools.context import ToolConfig
from tools.navigation.monitor import LegMonitor


def state(t, p, v=(0, 0, 0), *, collided: bool = False) -> Telemetry:
    flags = StateFlags.AIRBORNE | (StateFlags.COLLIDED if collided else 0)
    return Telemetry(t=t, x=np.array([*p, *v, 1, 0, 0, 0, 0, 0, 0], float), mode=Mode.TRACK, seq=0,
                      flags=int(flags))


def run(mon, states):
    for s in states:
        v = mon(s)
        if v is not None:
            return v, s.t
    return None, None


def test_reached_needs_near_and_slow():
    mon = LegMonitor((1.0, 0.0), ToolConfig())
    # passes through the goal fast (not reached), then settles 0.2 m away slowly (reached)
    fly = [state(0.1 * k, (0.1 * k, 0, 1), (1.0, 0, 0)) for k in range(12)]
    settle = [state(1.2 + 0.1 * k, (1.2, 0, 1), (0.05, 0, 0)) for k in range(5)]
    verdict, t = run(mon, fly + settle)
    assert verdict == "reached" and t >= 1.2


def test_not_reached_when_too_far():
    mon = LegMonitor((1.0, 0.0), ToolConfig())
    verdict, _ = run(mon, [state(0.1 * k, (0.7, 0, 1)) for k in range(1, 30)])  # 0.3 m away, hovering, < window
    assert verdict is None


def test_stalled_without_progress():
    cfg = ToolConfig(stall_window_s=2.0)
    mon = LegMonitor((2.0, 0.0), cfg)
    approach = [state(0.1 * k, (0.05 * k, 0, 1), (0.5, 0, 0)) for k in range(10)]   # makes progress
    stuck = [state(1.0 + 0.1 * k, (0.5, 0.001 * (k % 2), 1)) for k in range(40)]  # then sits still
    verdict, t = run(mon, approach + stuck)
    assert verdict == "stalled" and 3.0 <= t <= 3.3


def test_failed_on_collision_and_abort():
    mon = LegMonitor((1.0, 0.0), ToolConfig())
    assert mon(state(0.0, (0, 0, 1), collided=True)).startswith("failed:collision")
    ev = threading.Event()
    mon = LegMonitor((1.0, 0.0), ToolConfig(), abort=ev)
    assert mon(state(0.0, (0, 0, 1))) is None
    ev.set()
    assert mon(state(0.1, (0, 0, 1))).startswith("failed:aborted")


def test_goal_follows_tracked_target():
    target = [(1.0, 0.0)]
    mon = LegMonitor((1.0, 0.0), ToolConfig(), target_fn=lambda: target[0])
    target[0] = (0.0, 0.0)  # the tracked object is reported elsewhere: the goal moves with it
    assert mon(state(0.0, (0.05, 0, 1))) == "reached"


def test_a_leg_starting_inside_the_tolerance_is_still_flown():
    """Two targets' hover points 0.22 m apart (generated scenario 110): the second leg starts inside the 0.25 m
    tolerance, and must close half that distance before it counts as reached, so the drone moves to it."""
    mon = LegMonitor((0.22, 0.0), ToolConfig())
    assert mon(state(0.0, (0.0, 0, 1))) is None                  # 0.22 m to go: not reached yet
    assert mon(state(0.1, (0.08, 0, 1))) is None                 # 0.14 m to go
    assert mon(state(0.2, (0.12, 0, 1))) == "reached"            # 0.10 m: half the start distance closed
    at_goal = LegMonitor((0.03, 0.0), ToolConfig())
    assert at_goal(state(0.0, (0.0, 0, 1))) == "reached"         # 3 cm away: nothing to fly
