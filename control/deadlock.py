"""Deadlock detection and escape for the soft-obstacle NMPC.

Why: with obstacles only in the cost, a reference that runs through a cylinder pulls the vehicle into it
while the obstacle residual pushes it out; in front of the obstacle the two balance and the NMPC hovers (the
paper's 30 % failures in clutter). The local minimum is a property of the cost, so no solver fixes it.

What: :class:`StallMonitor` flags a stall when the path progress s_k grew by less than ``min_progress`` over
the last ``window`` seconds (while the goal is still far). :func:`plan_detour` then re-routes the reference:
it finds where the path ahead of the vehicle enters the safe disks (r + inflation) of cylinders the vehicle
cannot fly over, picks the first path point after that blocked stretch as the rejoin point, and plans a
detour from the vehicle to it on a 5 cm grid of the arena (A*, 8-connected, obstacles inflated by the safe
radius plus ``detour_margin``; cells inside are allowed but expensive so a vehicle already touching a safe
disk can leave it), shortcut by line of sight. Touching obstacles, gaps too narrow to pass and the geofence
are handled by the grid for free. The NMPC then tracks the new path; its formulation is unchanged.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from typing import Protocol

import numpy as np

from control.obstacles import ObstacleCostConfig
from control.quadrotor import P
from control.reference import ArcLengthPath


class DetourConfig(Protocol):
    """What :func:`plan_detour` reads of the controller's configuration (``control.nmpc.NMPCConfig`` is one).

    A protocol rather than the NMPC's config class so that this module sits below control.nmpc, which
    calls it, instead of both importing each other."""

    @property
    def obstacle(self) -> ObstacleCostConfig: ...   # inflation and m_z of the obstacle cost

    @property
    def detour_margin(self) -> float: ...            # extra radius of a detour around r_safe [m]

    @property
    def detour_fence_inset(self) -> float: ...      # a detour keeps this far inside geofence_min/max [m]

    @property
    def geofence_min(self) -> tuple[float, float, float]: ...

    @property
    def geofence_max(self) -> tuple[float, float, float]: ...


class StallMonitor:
    """Flags stalled progress: s(t) − s(t − window) < min_progress. Resets after each flag so a new stall
    needs a full window of evidence."""

    def __init__(self, window: float, min_progress: float) -> None:
        self.window = window
        self.min_progress = min_progress
        self._hist: deque[tuple[float, float]] = deque()

    def reset(self) -> None:
        self._hist.clear()

    def update(self, t: float, s: float) -> bool:
        self._hist.append((t, s))
        while len(self._hist) > 1 and t - self._hist[1][0] >= self.window:
            self._hist.popleft()
        t_old, s_old = self._hist[0]
        if t - t_old >= self.window and s - s_old < self.min_progress:
            self.reset()
            return True
        return False


def _relevant(obstacles: np.ndarray, z: float, m_z: float) -> np.ndarray:
    """Cylinders the vehicle at height z cannot pass over."""
    return obstacles[obstacles[:, 3] + m_z >= z] if len(obstacles) else obstacles


def _clearance_grid(obs: np.ndarray, lo: np.ndarray, hi: np.ndarray, res: float):
    xs = np.arange(lo[0], hi[0] + 1e-9, res)
    ys = np.arange(lo[1], hi[1] + 1e-9, res)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    clear = np.full(X.shape, np.inf)
    for cx, cy, r, _h in obs:
        clear = np.minimum(clear, np.hypot(X - cx, Y - cy) - r)
    return xs, ys, clear


def _astar(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
    """8-connected A* on a cell-cost grid (cost ≥ 1 per unit step); returns the cell list or None."""
    n, m = cost.shape
    moves = [(1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
             (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2)), (-1, 1, math.sqrt(2)), (-1, -1, math.sqrt(2))]
    g = np.full(cost.shape, np.inf)
    parent = {}
    g[start] = 0.0
    h = lambda c: math.hypot(c[0] - goal[0], c[1] - goal[1])  # noqa: E731
    heap = [(h(start), start)]
    closed = np.zeros(cost.shape, bool)
    while heap:
        _, cur = heapq.heappop(heap)
        if closed[cur]:
            continue
        if cur == goal:
            out = [cur]
            while cur in parent:
                cur = parent[cur]
                out.append(cur)
            return out[::-1]
        closed[cur] = True
        gc = g[cur]
        for di, dj, step in moves:
            a, b = cur[0] + di, cur[1] + dj
            if 0 <= a < n and 0 <= b < m and not closed[a, b]:
                ng = gc + step * 0.5 * (cost[cur] + cost[a, b])
                if ng < g[a, b]:
                    g[a, b] = ng
                    parent[(a, b)] = cur
                    heapq.heappush(heap, (ng + h((a, b)), (a, b)))
    return None


def _line_clear(p: np.ndarray, q: np.ndarray, obs: np.ndarray, radius_extra: float) -> bool:
    n = max(2, int(np.linalg.norm(q[:2] - p[:2]) / 0.03) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = p[None, :2] * (1 - t) + q[None, :2] * t
    if not len(obs):
        return True
    d = np.hypot(pts[:, None, 0] - obs[None, :, 0], pts[:, None, 1] - obs[None, :, 1]) - obs[None, :, 2]
    return bool(np.all(d > radius_extra))


def _shortcut(points: np.ndarray, obs: np.ndarray, radius_extra: float) -> np.ndarray:
    """Greedy line-of-sight simplification of a polyline (K, 3)."""
    out = [points[0]]
    i = 0
    while i < len(points) - 1:
        j = len(points) - 1
        while j > i + 1 and not _line_clear(points[i], points[j], obs, radius_extra):
            j -= 1
        out.append(points[j])
        i = j
    return np.asarray(out)


def plan_detour(path: ArcLengthPath, s_k: float, x: np.ndarray, obstacles: np.ndarray, cfg: DetourConfig,
                *, lookahead: float = 2.5, res: float = 0.05) -> np.ndarray | None:
    """Waypoints (M, 3) of a re-routed path from the vehicle around the obstacles blocking ``path`` ahead of
    progress s_k, rejoining it behind them; None when nothing blocks (the stall has another cause) or no
    detour exists.

    Args:
        path: active path; s_k: progress [m]; x: vehicle state (13,); obstacles: cylinders (n, 4);
        cfg: NMPC config (inflation, margins, geofence); lookahead: how far along the path to look [m];
        res: grid resolution [m].
    """
    p = np.asarray(x[P], float)
    infl = cfg.obstacle.inflation
    obs = _relevant(np.asarray(obstacles, float).reshape(-1, 4), p[2], cfg.obstacle.m_z)
    if len(obs) == 0:
        return None
    s_ahead = np.arange(s_k, path.length + 1e-9, res)
    pts = path.position(s_ahead).reshape(-1, 3)
    d = np.min(np.hypot(pts[:, None, 0] - obs[None, :, 0], pts[:, None, 1] - obs[None, :, 1]) - obs[None, :, 2],
               axis=1) - infl
    blocked = d < 0.0
    window = s_ahead <= s_k + lookahead
    near_vehicle = float(np.min(np.hypot(p[0] - obs[:, 0], p[1] - obs[:, 1]) - obs[:, 2])) - infl
    if not blocked[window].any() and near_vehicle > 0.1:
        return None
    # rejoin at the first free path point after the last blocked sample inside the look-ahead window
    last_blocked = int(np.flatnonzero(blocked & window)[-1]) if (blocked & window).any() else 0
    free_after = np.flatnonzero(~blocked[last_blocked:]) + last_blocked
    if len(free_after) == 0:
        return None  # the goal lies in an obstacle's safe disk: no detour can end there
    j = min(int(free_after[0]) + int(0.15 / res), len(s_ahead) - 1)
    s_join = float(s_ahead[j])
    p_join = path.position(s_join)

    lo = np.asarray(cfg.geofence_min[:2]) + cfg.detour_fence_inset
    hi = np.asarray(cfg.geofence_max[:2]) - cfg.detour_fence_inset
    xs, ys, clear = _clearance_grid(obs, lo, hi, res)
    margin = infl + cfg.detour_margin
    # 1 in free space, rising towards obstacles, expensive inside the inflated disks
    cost = 1.0 + 2.0 * np.exp(-np.maximum(clear - margin, 0.0) / 0.15) + 40.0 * (clear < margin)
    cell = lambda q: (int(np.clip(round((q[0] - lo[0]) / res), 0, len(xs) - 1)),  # noqa: E731
                      int(np.clip(round((q[1] - lo[1]) / res), 0, len(ys) - 1)))
    cells = _astar(cost, cell(p), cell(p_join))
    if cells is None:
        return None
    grid_pts = np.array([[xs[i], ys[k]] for i, k in cells])
    zs = np.linspace(p[2], p_join[2], len(grid_pts))
    poly = np.column_stack([grid_pts, zs])
    poly[0], poly[-1] = p, p_join
    poly = _shortcut(poly, obs, infl + 0.5 * cfg.detour_margin)
    rest = path.points[path.s_knots > s_join + 1e-6]
    return np.vstack([poly, rest])
