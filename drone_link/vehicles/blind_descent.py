"""The failsafe without a state estimate: attitude hold on the IMU, vertical speed from integrated acceleration."""

from __future__ import annotations

import math

import numpy as np

from control.quadrotor import QuadrotorParams, quat_multiply_generic, yaw_of
from drone_link.vehicles.base import VehicleReading

# ---- blind descent: attitude hold on the IMU, vertical speed from integrated acceleration ------------------------

class BlindDescentController:
    """Level attitude (yaw held) and a slow descent without position feedback.

    Vertical speed is dead-reckoned from the IMU's world acceleration, starting at the last good estimate;
    the thrust loop drives it to ``-descent_rate``. Horizontal drift is not corrected (nothing measures it).
    """

    def __init__(self, params: QuadrotorParams, *, descent_rate: float = 0.3, kv: float = 2.0,
                 kp_att: float = 60.0, kd_att: float = 10.0) -> None:
        self.params = params
        self.descent_rate = descent_rate
        self.kv, self.kp, self.kd = kv, kp_att, kd_att
        self._mix_inv = np.linalg.inv(np.vstack([np.ones(4), params.mixing]))
        self.vz = 0.0
        self.yaw = 0.0
        self.z_start = 1.0
        self.elapsed = 0.0

    def start(self, last_state: np.ndarray | None, imu_q: np.ndarray) -> None:
        self.vz = float(last_state[5]) if last_state is not None else 0.0
        self.z_start = float(last_state[2]) if last_state is not None else 2.5
        self.yaw = yaw_of(imu_q)
        self.elapsed = 0.0

    def expected_touchdown(self) -> float:
        """Time [s] after start by which the vehicle must be down (altitude / rate + margin)."""
        return self.z_start / self.descent_rate + 2.0

    def command(self, reading: VehicleReading, dt: float) -> np.ndarray:
        p = self.params
        self.vz += float(reading.imu_acc[2]) * dt
        self.elapsed += dt
        q = reading.imu_q
        q_des = [math.cos(self.yaw / 2), 0.0, 0.0, math.sin(self.yaw / 2)]
        qe = np.array(quat_multiply_generic([q_des[0], 0.0, 0.0, -q_des[3]], list(q)))
        if qe[0] < 0:
            qe = -qe
        J = np.asarray(p.J)
        tau = -J * (self.kp * 2.0 * qe[1:] + self.kd * reading.imu_w)
        tilt_cos = max(1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2), 0.6)
        a_z = self.kv * (-self.descent_rate - self.vz)
        thrust = p.mass * (p.gravity + a_z) / tilt_cos
        u = self._mix_inv @ np.concatenate([[thrust], tau])
        return np.clip(u, p.u_min, p.u_max)
