"""The vehicle-adapter interface of the onboard node, and its simulator implementation.

The node talks to the vehicle only through :class:`VehicleAdapter`. Two things come back each period:

- a full-state estimate x (13,) = [p, v, q (w,x,y,z), ω] from motion capture (+ gyro), with the time of the
  measurement it rests on, or ``None`` while no estimate exists — the watchdog uses its age;
- the flight controller's own IMU: attitude q, body rates ω and world linear acceleration, which stay
  available when motion capture is lost (that is what the blind-descent failsafe flies on).

and one thing goes out: four motor thrusts [N]. A flight-controller adapter (e.g. MAVLink/MSP to a SpeedyBee
board plus a VICON/OptiTrack client) implements the same four methods; see docs/link.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from control.quadrotor import P, Q, QuadrotorParams, V, W, normalized_generic, quat_multiply_generic, yaw_of


@dataclass(frozen=True)
class VehicleReading:
    """What the vehicle reports at node time ``t`` [s].

    state: (13,) estimate or None; state_stamp: node time [s] of the measurement behind ``state``
    (-inf if none yet); imu_q (4,) attitude (w,x,y,z); imu_w (3,) body rates [rad/s]; imu_acc (3,) world
    linear acceleration [m/s²] (gravity removed); on_ground: the vehicle's own landing detector.
    """

    t: float
    state: np.ndarray | None
    state_stamp: float
    imu_q: np.ndarray
    imu_w: np.ndarray
    imu_acc: np.ndarray
    on_ground: bool


@runtime_checkable
class VehicleAdapter(Protocol):
    """Interface between the onboard node and a vehicle (simulated or real).

    ``read(t)`` returns the latest :class:`VehicleReading`; ``write(u, t, dt)`` applies motor thrusts u (4,) [N]
    until the next write (a real adapter forwards them to the flight controller and returns at once; the sim
    adapter integrates the plant over ``dt``); ``params`` are the nominal vehicle parameters the NMPC uses;
    ``close()`` disarms and releases the hardware.
    """

    params: QuadrotorParams

    def read(self, t: float) -> VehicleReading: ...

    def write(self, u: np.ndarray, t: float, dt: float) -> None: ...

    def close(self) -> None: ...


# ---- simulator adapter -------------------------------------------------------------------------------------------

def _pose_of(sample) -> tuple[np.ndarray, np.ndarray, float | None, np.ndarray | None]:
    """(p (3,), q (4,), stamp or None, v (3,) or None) from a motion-capture sample: ``sim.mocap.MocapSample``
    (position, quaternion, t = capture time), a dict with such keys, or a 13-state array."""
    if isinstance(sample, np.ndarray):
        a = sample.reshape(-1)
        return a[P].copy(), a[Q].copy() if a.size >= Q.stop else np.array([1.0, 0, 0, 0]), None, (
            a[V].copy() if a.size >= V.stop else None)
    d = sample if isinstance(sample, dict) else getattr(sample, "__dict__", {})
    p, q = d.get("position"), d.get("quaternion")
    if p is None or q is None:
        raise TypeError(f"motion-capture sample {type(sample).__name__} has no position/quaternion")
    t, v = d.get("t"), d.get("velocity")
    return (np.array(p, float), np.array(q, float), None if t is None else float(t),
            None if v is None else np.array(v, float))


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

    def update(self, sample, t: float, gyro: np.ndarray) -> None:
        p, q, stamp, v_meas = _pose_of(sample)
        stamp = t if stamp is None else stamp
        if self._last is not None and stamp > self._last[0]:
            v_fd = (p - self._last[1]) / (stamp - self._last[0])
            self.v = v_meas if v_meas is not None else self.alpha * v_fd + (1 - self.alpha) * self.v
        self._last = (stamp, p)
        self.stamp = stamp
        q = q / max(math.sqrt(float(q @ q)), 1e-9)
        self.x = np.concatenate([p, self.v, q, gyro])


class SimVehicleAdapter:
    """The simulated plant behind motion capture and an IMU model.

    Args:
        plant: ``sim.vehicle.SimulatedQuadrotor`` (reset to the start state by the caller).
        mocap: object with ``measure(t, state) -> sample | None`` (``sim.mocap.MotionCapture``); None = a
            perfect, always-present pose (tests of the link only).
        seed: seeds the IMU noise.
    The adapter reads the plant's true state only where a real vehicle's sensors would measure it: the mocap
    model turns it into (noisy, delayed, sometimes missing) poses, the IMU model into noisy rates/attitude.
    """

    GYRO_STD = 0.003     # [rad/s]
    ACC_STD = 0.05       # [m/s²]
    ATT_STD = 0.002      # [rad] attitude estimate noise of the flight controller

    def __init__(self, plant, mocap=None, *, seed: int = 0) -> None:
        self.plant = plant
        self.params: QuadrotorParams = plant.params
        self.mocap = mocap
        self._rng = np.random.default_rng(seed + 7919)
        self.estimator = MocapStateEstimator()
        self._acc = np.zeros(3)
        self._t_plant: float | None = None  # node time the plant's state belongs to
        self._u_last: np.ndarray | None = None
        x = plant.state
        self.estimator.reset(x, 0.0)

    @property
    def collided(self) -> bool:
        return bool(getattr(self.plant, "collided", False))

    def true_state(self) -> np.ndarray:
        """Ground truth, for logs and benchmarks only (the node never flies on it)."""
        return self.plant.state

    def _imu(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self._rng.standard_normal(9)  # one draw per step: attitude, gyro, accelerometer noise
        h = 0.5 * self.ATT_STD
        a, b, c = n[:3].tolist()
        # the attitude noise on Python floats: numpy's per-call overhead is most of the cost at this size
        q = np.array(normalized_generic(quat_multiply_generic(x[Q].tolist(), (1.0, h * a, h * b, h * c))))
        return q, x[W] + self.GYRO_STD * n[3:6], self._acc + self.ACC_STD * n[6:9]

    def read(self, t: float) -> VehicleReading:
        # on the wall clock a late step skips periods: the real vehicle would have flown on meanwhile with the
        # last command, so the plant does too (never on the sim clock, where t follows the plant exactly)
        if self._t_plant is not None and self._u_last is not None and t - self._t_plant > 1e-6:
            self.plant.step(self._u_last, t - self._t_plant)
        self._t_plant = t if self._t_plant is None else max(self._t_plant, t)
        x = self.plant.state
        q_imu, w_imu, acc = self._imu(x)
        if self.mocap is None:
            self.estimator.update(x.copy(), t, w_imu)
        else:
            sample = self.mocap.measure(t, x)
            if sample is not None:
                self.estimator.update(sample, t, w_imu)
        est = self.estimator
        state = None if est.x is None else est.x.copy()
        if state is not None:
            state[W] = w_imu
        on_ground = bool(x[2] <= 0.02 and abs(x[5]) < 0.05)  # contact switch / landing detector of the FC
        return VehicleReading(t=t, state=state, state_stamp=est.stamp, imu_q=q_imu, imu_w=w_imu,
                              imu_acc=acc, on_ground=on_ground)

    def write(self, u: np.ndarray, t: float, dt: float) -> None:
        v0 = self.plant.state[V]
        self._u_last = np.asarray(u, float).copy()
        x1 = self.plant.step(self._u_last, dt)
        self._acc = (x1[V] - v0) / dt
        self._t_plant = t + dt

    def close(self) -> None:
        pass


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
