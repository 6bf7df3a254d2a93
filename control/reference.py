"""Horizon reference from a waypoint path, parameterised by arc length (Appendix Eqs. path … input_ref).

    s_{k+i} = min(s_k + i Δs, L),   i = 0 … N
    p_ref,i = p_path(s_{k+i}),  ψ_ref,i = atan2(dy/ds, dx/ds),  q_ref,i = quat(0, 0, ψ_ref,i),  u_ref = m g / 4

s_k is the vehicle's progress: the projection of its position onto the path, searched only in a window
around the previous progress (a lemniscate crosses itself; a global projection would jump across) and never
allowed to decrease. v_ref is the finite difference of consecutive reference points over the step dt, so it
tapers to zero where the horizon is clamped at the goal.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

_PYTHON_SEGMENTS = 20  # ArcLengthPath.project: windows of at most this many segments are searched in plain Python
_NODE_OFFSETS: dict[tuple[float, int], np.ndarray] = {}  # horizon_reference_into: i Δs for i = 0 … N, per (Δs, N+1)


class PathError(ValueError):
    """A waypoint array that cannot be turned into a path (wrong shape, NaN)."""


class ArcLengthPath:
    """Piecewise-linear path through waypoints (M, 3) [m], parameterised by arc length s ∈ [0, L]."""

    def __init__(self, waypoints: np.ndarray, *, tangent_window: float = 0.15) -> None:
        w = np.asarray(waypoints, dtype=float)
        if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 1:
            raise PathError(f"waypoints must have shape (M, 3) with M >= 1, got {w.shape}; pass world xyz rows")
        if not np.all(np.isfinite(w)):
            raise PathError("waypoints contain NaN/inf; check the planner output before sending it")
        keep = np.ones(len(w), bool)
        keep[1:] = np.linalg.norm(np.diff(w, axis=0), axis=1) > 1e-9  # drop repeated points
        self.points = w[keep]
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.s_knots = np.concatenate([[0.0], np.cumsum(seg)])
        self._seg_len = seg
        self.length = float(self.s_knots[-1])
        self.tangent_window = tangent_window
        # the same geometry as Python floats, for project() over a few segments: numpy's per-call overhead
        # (~1 µs an operation) outweighs its arithmetic there, and project runs twice per 100 Hz step
        self._knots = self.s_knots.tolist()
        self.columns = tuple(np.ascontiguousarray(self.points[:, k]) for k in range(3))  # x, y, z for np.interp
        starts, steps = self.points[:-1].tolist(), np.diff(self.points, axis=0).tolist()
        self._segments = list(zip(map(tuple, starts), map(tuple, steps), seg.tolist()))  # (start, to end, length)

    def position(self, s: np.ndarray | float) -> np.ndarray:
        """p_ref(s): (3,) for scalar s, (K, 3) for an array; s is clipped to [0, L]."""
        s_arr = np.clip(np.atleast_1d(np.asarray(s, float)), 0.0, self.length)
        if len(self.points) == 1:
            out = np.repeat(self.points, len(s_arr), axis=0)
        else:
            out = np.stack([np.interp(s_arr, self.s_knots, self.points[:, k]) for k in range(3)], axis=1)
        return out[0] if np.ndim(s) == 0 else out

    def yaw(self, s: np.ndarray | float, fallback: float = 0.0) -> np.ndarray:
        """ψ_ref(s) = atan2(dy/ds, dx/ds) [rad], the derivative taken as a central difference over
        ±tangent_window (smooths the jumps at corners). Where the path is vertical, ``fallback`` is used."""
        s_arr = np.atleast_1d(np.asarray(s, float))
        d = self.position(s_arr + self.tangent_window) - self.position(s_arr - self.tangent_window)
        d = d.reshape(-1, 3)
        horizontal = np.hypot(d[:, 0], d[:, 1])
        psi = np.where(horizontal > 1e-6, np.arctan2(d[:, 1], d[:, 0]), fallback)
        return psi[0] if np.ndim(s) == 0 else psi

    def project(self, p: np.ndarray, s_lo: float = 0.0, s_hi: float | None = None) -> tuple[float, float]:
        """Closest point of the path to p (3,), restricted to s ∈ [s_lo, s_hi]; returns (s, distance [m])."""
        s_hi = self.length if s_hi is None else min(s_hi, self.length)
        s_lo = max(0.0, min(s_lo, s_hi))
        if len(self.points) == 1 or self.length == 0.0:
            return 0.0, float(np.linalg.norm(p - self.points[0]))
        # only the segments that overlap the window (paths from planners have hundreds of points)
        i0 = max(bisect.bisect_right(self._knots, s_lo) - 1, 0)
        i1 = min(bisect.bisect_left(self._knots, s_hi), len(self.points) - 1)
        i1 = max(i1, i0 + 1)
        if i1 - i0 <= _PYTHON_SEGMENTS:
            return self._project_few(p, i0, i1, s_lo, s_hi)
        # per segment: the closest point's arc length, clipped to the window, and its distance (the point
        # written out from the segment, not interpolated again over all knots)
        a = self.points[i0:i1]
        ab = self.points[i0 + 1:i1 + 1] - a
        seg_len = self._seg_len[i0:i1]
        s0 = self.s_knots[i0:i1]
        s_cand = np.clip(s0 + np.clip(((p - a) * ab).sum(axis=1) / seg_len, 0.0, seg_len), s_lo, s_hi)
        off = a + ab * ((s_cand - s0) / seg_len)[:, None] - p
        d2 = (off * off).sum(axis=1)
        j = int(d2.argmin())
        return float(s_cand[j]), math.sqrt(d2[j])

    def _project_few(self, p, i0: int, i1: int, s_lo: float, s_hi: float) -> tuple[float, float]:
        """``project`` over segments i0 … i1-1 in plain Python (the same arithmetic, first minimum on ties)."""
        px, py, pz = float(p[0]), float(p[1]), float(p[2])
        best_s, best_d2 = 0.0, math.inf
        for j in range(i0, i1):
            (ax, ay, az), (bx, by, bz), n = self._segments[j]
            s0 = self._knots[j]
            t = min(max(((px - ax) * bx + (py - ay) * by + (pz - az) * bz) / n, 0.0), n)
            s = min(max(s0 + t, s_lo), s_hi)
            f = (s - s0) / n
            ox, oy, oz = ax + bx * f - px, ay + by * f - py, az + bz * f - pz
            d2 = ox * ox + oy * oy + oz * oz
            if d2 < best_d2:
                best_s, best_d2 = s, d2
        return best_s, math.sqrt(best_d2)

    def distance_to(self, p: np.ndarray) -> float:
        """Euclidean distance [m] from p (3,) to the whole path (the tracking / contour error)."""
        return self.project(np.asarray(p, float))[1]


class ProgressTracker:
    """Monotone progress s_k along a path from measured positions.

    Args:
        path: the path.
        window_back, window_ahead: search window around the previous progress [m]; ahead should exceed the
            distance travelled between two updates plus the horizon lag.
    """

    def __init__(self, path: ArcLengthPath, *, window_back: float = 0.3, window_ahead: float = 1.0) -> None:
        self.path = path
        self.window_back = window_back
        self.window_ahead = window_ahead
        self.s = 0.0

    def reset(self, p: np.ndarray | None = None) -> float:
        """Start at the projection of p over the first window_ahead metres (0 if p is None)."""
        self.s = 0.0 if p is None else self.path.project(np.asarray(p, float), 0.0, self.window_ahead)[0]
        return self.s

    def update(self, p: np.ndarray) -> float:
        s_new, _ = self.path.project(np.asarray(p, float), self.s - self.window_back, self.s + self.window_ahead)
        self.s = max(self.s, s_new)
        return self.s


@dataclass
class HorizonReference:
    """Reference over the horizon, N+1 nodes.

    p: (N+1, 3) [m]; v: (N+1, 3) [m/s]; q: (N+1, 4) (w,x,y,z); w: (N+1, 3) [rad/s] (zero);
    u: (4,) [N] hover thrust per motor; s: (N+1,) arc length [m].
    """

    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    w: np.ndarray
    u: np.ndarray
    s: np.ndarray


def horizon_reference(path: ArcLengthPath, s_k: float, ds: float, n: int, dt: float, hover_thrust: float,
                      *, yaw_fallback: float = 0.0) -> HorizonReference:
    """Build the reference for nodes i = 0 … n with s_{k+i} = min(s_k + i Δs, L).

    Args:
        path: the path; s_k: current progress [m]; ds: Δs [m] per node; n: horizon N; dt: node spacing [s]
        (for v_ref); hover_thrust: m g / 4 [N]; yaw_fallback: yaw [rad] where the path has no horizontal
        tangent (vertical segment, single point), usually the vehicle's current yaw.
    """
    p, v, q = np.empty((n + 1, 3)), np.empty((n + 1, 3)), np.empty((n + 1, 4))
    s = horizon_reference_into(path, s_k, ds, n, dt, p, v, q, yaw_fallback=yaw_fallback)
    return HorizonReference(p=p, v=v, q=q, w=np.zeros((n + 1, 3)), u=np.full(4, hover_thrust), s=s)


def horizon_reference_into(path: ArcLengthPath, s_k: float, ds: float, n: int, dt: float, p: np.ndarray,
                           v: np.ndarray, q: np.ndarray, *, yaw_fallback: float = 0.0) -> np.ndarray:
    """:func:`horizon_reference` written into caller-owned arrays p, v (n+1, 3) and q (n+1, 4) (views into the
    NMPC's packed parameters: no allocation of the outputs at 100 Hz); returns s (n+1,)."""
    m = n + 1
    offsets = _NODE_OFFSETS.get((ds, m))
    if offsets is None:
        offsets = _NODE_OFFSETS.setdefault((ds, m), ds * np.arange(m))
    s = offsets + s_k
    np.minimum(s, path.length, out=s)
    # the nodes and the ±window points of the tangent in one interpolation per axis (np.interp holds the end
    # values beyond [0, L], the clamp the tangent needs at the path's ends); height only at the nodes
    w = path.tangent_window
    s_all = np.concatenate([s, s + w, s - w])
    knots, (cx, cy, cz) = path.s_knots, path.columns
    xs, ys = np.interp(s_all, knots, cx), np.interp(s_all, knots, cy)
    p[:, 0], p[:, 1], p[:, 2] = xs[:m], ys[:m], np.interp(s, knots, cz)
    np.subtract(p[1:], p[:-1], out=v[:-1])
    v[:-1] /= dt
    v[-1] = v[-2] if s[-1] < path.length else 0.0
    dx, dy = xs[m:2 * m] - xs[2 * m:], ys[m:2 * m] - ys[2 * m:]
    psi = np.arctan2(dy, dx)
    psi[np.hypot(dx, dy) <= 1e-6] = yaw_fallback
    psi *= 0.5
    q[:, 1:3] = 0.0
    np.cos(psi, out=q[:, 0])
    np.sin(psi, out=q[:, 3])
    return s
