"""Motion-capture model (the paper's VICON): noisy, delayed drone poses with dropouts, and tracked-object poses.

The paper's failed trials came from communication loss between VICON and the UAV, so dropouts are first-class:
scripted windows (``dropouts=[(t0, t1), ...]``) and/or random ones (a Poisson process of rate ``dropout_rate``
per second, each lasting ``dropout_duration_s``). ``measure`` returns None inside a dropout.

Latency: a sample delivered at time t describes the pose at ``t - latency_s`` (interpolated from the poses the
caller has fed in so far). Noise is a pure function of (seed, time), so the same seed gives the same samples
whatever order or rate the caller polls at.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from control.quadrotor import normalized_generic, quat_multiply_generic, yaw_of
from world.scene import Scene
from world.tracking import MocapSample, TrackedObject, pose_from_state

_MASK64 = (1 << 64) - 1


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


def hashed_normals(seed: int, stream: int, tick: int) -> tuple[float, float, float, float]:
    """Four standard normal numbers that are a pure function of (seed, stream, tick): counter-based noise, so a
    sample at a given time is the same however the caller polls, without building a generator per call
    (Box-Muller on SplitMix64 hashes)."""
    h = _splitmix64((seed & 0xFFFFFFFF) << 32 ^ (stream & 0xFFFF) << 48 ^ (tick & 0x7FFFFFFFFFFF))
    out = []
    for _ in range(2):
        h1 = _splitmix64(h)
        h = _splitmix64(h1)
        u1 = ((h1 >> 11) + 1) * 2.0**-53  # (0, 1]: log is finite
        u2 = (h >> 11) * 2.0**-53
        r = math.sqrt(-2.0 * math.log(u1))
        out += (r * math.cos(2 * math.pi * u2), r * math.sin(2 * math.pi * u2))
    return out[0], out[1], out[2], out[3]


def _slerp(q0, q1, a):
    """Spherical interpolation of unit quaternions given as 4-tuples of floats (runs every control step: plain
    Python is cheaper than numpy at this size)."""
    d = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    if d < 0:
        q1, d = tuple(-c for c in q1), -d
    if d > 0.9995:
        return normalized_generic([c0 + a * (c1 - c0) for c0, c1 in zip(q0, q1)])
    th = math.acos(d)
    w0, w1, st = math.sin((1 - a) * th), math.sin(a * th), math.sin(th)
    return tuple((w0 * c0 + w1 * c1) / st for c0, c1 in zip(q0, q1))


class MotionCapture:
    """Simulated motion capture.

    pos_noise_m: position noise sigma per axis (m); yaw_noise_rad: heading noise sigma (applied as a rotation
    about world z); latency_s: delivery delay; dropout_rate: random dropouts per second; dropout_duration_s:
    length of each random dropout; dropouts: scripted (t_start, t_end) windows; object_noise_m: sigma on tracked
    objects' positions; horizon_s: how far ahead random dropouts are pre-drawn.
    """

    def __init__(self, seed: int = 0, pos_noise_m: float = 0.001, yaw_noise_rad: float = 0.003,
                 latency_s: float = 0.01, dropout_rate: float = 0.0, dropout_duration_s: float = 0.5,
                 dropouts: list[tuple[float, float]] | None = None, object_noise_m: float = 0.002,
                 horizon_s: float = 3600.0, history_s: float = 2.0):
        if pos_noise_m < 0 or yaw_noise_rad < 0 or latency_s < 0 or dropout_rate < 0 or object_noise_m < 0:
            raise ValueError("noise, latency and dropout_rate must be >= 0")
        for a, b in dropouts or []:
            if b < a:
                raise ValueError(f"dropout window ({a}, {b}) ends before it starts")
        self.seed = int(seed)
        self.pos_noise_m, self.yaw_noise_rad, self.latency_s = pos_noise_m, yaw_noise_rad, latency_s
        self.object_noise_m = object_noise_m
        self.history_s = history_s
        windows = [tuple(map(float, w)) for w in (dropouts or [])]
        if dropout_rate > 0:
            rng = np.random.default_rng([self.seed, 99])
            t = 0.0
            while True:
                t += float(rng.exponential(1.0 / dropout_rate))
                if t > horizon_s:
                    break
                windows.append((t, t + dropout_duration_s))
        self.dropouts: list[tuple[float, float]] = sorted(windows)
        self._ts: list[float] = []
        self._poses: list[tuple[tuple[float, ...], tuple[float, ...]]] = []  # (p, q) as floats

    # ---- drone -------------------------------------------------------------------------------------------
    def in_dropout(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.dropouts)

    def record(self, t: float, true_pose_or_state: np.ndarray) -> None:
        """Feed the true pose at time t (called by ``measure``; call it directly to log without sampling)."""
        p, q = pose_from_state(true_pose_or_state)
        p, q = tuple(p.tolist()), tuple(q.tolist())
        if self._ts and t < self._ts[-1]:
            raise ValueError(f"time went backwards: {t} after {self._ts[-1]}")
        if self._ts and t == self._ts[-1]:
            self._poses[-1] = (p, q)
        else:
            self._ts.append(float(t))
            self._poses.append((p, q))
        while len(self._ts) > 2 and self._ts[1] < t - self.history_s:
            self._ts.pop(0)
            self._poses.pop(0)

    def measure(self, t: float, true_pose_or_state: np.ndarray) -> MocapSample | None:
        """Record the true pose at time t and return the sample delivered at t (None during a dropout)."""
        self.record(t, true_pose_or_state)
        if self.in_dropout(t):
            return None
        tc = t - self.latency_s
        p, q = self._pose_at(tc)
        nx, ny, nz, nyaw = hashed_normals(self.seed, 1, int(round(tc * 1e6)))
        sigma = self.pos_noise_m
        position = (p[0] + sigma * nx, p[1] + sigma * ny, p[2] + sigma * nz)
        dyaw = self.yaw_noise_rad * nyaw
        # the heading noise as a rotation about world z, on Python floats (this runs every control step)
        quaternion = normalized_generic(quat_multiply_generic([math.cos(dyaw / 2), 0.0, 0.0, math.sin(dyaw / 2)], q))
        # built from our own finite floats at 100 Hz: construct without re-validating them
        return MocapSample.model_construct(t=tc, t_received=float(t), position=position, quaternion=quaternion,
                                           yaw=yaw_of(quaternion))

    def _pose_at(self, tc: float):
        ts = self._ts
        if tc <= ts[0]:
            return self._poses[0]
        if tc >= ts[-1]:
            return self._poses[-1]
        i = bisect.bisect_right(ts, tc)
        t0, t1 = ts[i - 1], ts[i]
        a = (tc - t0) / (t1 - t0)
        (p0, q0), (p1, q1) = self._poses[i - 1], self._poses[i]
        return tuple(c0 + a * (c1 - c0) for c0, c1 in zip(p0, p1)), _slerp(q0, q1, a)

    # ---- objects ------------------------------------------------------------------------------------------
    def tracked_objects(self, scene: Scene, t: float) -> list[TrackedObject]:
        """Noisy poses of the scene's ``tracked=True`` objects at time t.

        Objects keep being reported during drone dropouts: the paper's losses were on the VICON -> UAV link,
        while the ground station (mission monitoring) kept its view.
        """
        rng = np.random.default_rng([self.seed, 2, int(round(t * 1e6)) & 0x7FFFFFFFFFFF])
        out = []
        for o in scene.objects:
            if not o.tracked:
                continue
            n = self.object_noise_m * rng.standard_normal(3)
            out.append(TrackedObject(id=o.id, category=o.category, x=o.x + float(n[0]), y=o.y + float(n[1]),
                                     z=o.z0 + o.height / 2 + float(n[2]), yaw=o.yaw))
        return out
