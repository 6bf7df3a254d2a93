"""Leg monitor: decides, from each tracked drone state, whether a leg is reached, stalled or failed.

    reached: horizontal distance to the leg goal <= reach_tolerance_m (``tools.context.REACH_TOLERANCE_M``, 0.25 m) and speed
             <= reach_speed_mps; a leg that starts inside that tolerance (two targets' hover points close together)
             must first close half its start distance (at least to ``AT_GOAL_M``), so it is flown, not skipped
    stalled: the distance to the goal has not improved by stall_progress_m within stall_window_s (or the
             onboard node flags a stall) -> the executor replans from the current position (counted)
    failed:  a collision, the abort flag, or a lost state stream; the verdict carries the cause

It is the ``monitor(state) -> None | 'reached' | 'stalled' | 'failed:<why>'`` callable that
``drone_link.ground.client.DroneClient.fly_path`` expects. The states it sees are the link's tracked states (motion
capture), never the simulator's truth. The goal is the leg's goal point; when the leg's target is a tracked
object and no standoff was applied, ``target_fn`` refreshes the goal from its tracked pose.
"""

from __future__ import annotations

import math
import threading
from typing import Any, Callable

import numpy as np

from tools.context import ToolConfig, to_drone_state

AT_GOAL_M = 0.05  # a leg starting this close to its goal has nothing to fly


class LegMonitor:
    """Watches one flight towards ``goal_xy``; ``verdict`` keeps its last answer, ``last_distance`` the distance."""

    def __init__(self, goal_xy, config: ToolConfig, *, abort: threading.Event | None = None,
                 target_fn: Callable[[], tuple[float, float] | None] | None = None) -> None:
        self.goal = np.asarray(goal_xy, float)[:2].copy()
        self.cfg = config
        self.abort = abort
        self.target_fn = target_fn
        self.best = math.inf
        self.best_t: float | None = None
        self.verdict: str | None = None
        self.last_distance = math.inf
        self.samples = 0
        self.tolerance = config.reach_tolerance_m  # tightened on the first sample for a leg that starts inside it

    def distance(self, position) -> float:
        return float(math.hypot(position[0] - self.goal[0], position[1] - self.goal[1]))

    def __call__(self, state: Any) -> str | None:
        s = to_drone_state(state)
        self.samples += 1
        if self.abort is not None and self.abort.is_set():
            self.verdict = "failed:aborted by the operator"
            return self.verdict
        if getattr(state, "collided", False):
            self.verdict = "failed:collision reported by the vehicle"
            return self.verdict
        if self.target_fn is not None:
            g = self.target_fn()
            if g is not None:
                self.goal = np.asarray(g, float)[:2]
        d = self.distance(s.position)
        if self.samples == 1:
            self.tolerance = min(self.cfg.reach_tolerance_m, max(0.5 * d, AT_GOAL_M))
        self.last_distance = d
        if d <= self.tolerance and s.speed <= self.cfg.reach_speed_mps:
            self.verdict = "reached"
            return self.verdict
        if self.best_t is None or d < self.best - self.cfg.stall_progress_m:
            self.best, self.best_t = d, s.t
        elif s.t - self.best_t > self.cfg.stall_window_s:
            self.verdict = "stalled"
            return self.verdict
        if getattr(state, "stalled", False) and s.t - (self.best_t or s.t) > 1.0:
            self.verdict = "stalled"
            return self.verdict
        return None
