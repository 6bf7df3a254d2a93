"""Full state from motion-capture poses and the gyro."""

from __future__ import annotations

import math

import numpy as np

from control.quadrotor import P, V


class MocapStateEstimator:
    """Full state from pose measurements: p, q from motion capture; v by a filtered finite difference (or the
    sample's own velocity when it has one); ω from the gyro."""

    def __init__(self, alpha: float = 0.5) -> None:
        self.alpha = alpha
        self._last: tuple[float, np.ndarray] | None = None
        self.v = np.zeros(3)
        self.stamp = -math.inf
        self.x: np.ndarray | None = None

    def reset(self, x0: np.ndarray, stamp: float) -> None:
        self._last = (stamp, x0[P].copy())
        self.v = x0[V].copy()
        self.stamp = stamp
        self.x = x0.copy()

    def update(self, position, quaternion, stamp: float, gyro: np.ndarray, velocity=None) -> None:
        """A pose measured at node time ``stamp`` [s]: position (3,), quaternion (w, x, y, z); the body rates
        from the gyro; ``velocity`` (3,) when the source measures it (else a filtered finite difference)."""
        p, q = np.array(position, float), np.array(quaternion, float)
        v_meas = None if velocity is None else np.array(velocity, float)
        if self._last is not None and stamp > self._last[0]:
            v_fd = (p - self._last[1]) / (stamp - self._last[0])
            self.v = v_meas if v_meas is not None else self.alpha * v_fd + (1 - self.alpha) * self.v
        self._last = (stamp, p)
        self.stamp = stamp
        q = q / max(math.sqrt(float(q @ q)), 1e-9)
        self.x = np.concatenate([p, self.v, q, gyro])

