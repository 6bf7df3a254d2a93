"""The simulated plant behind motion-capture and IMU models, as a vehicle adapter (it imports no ``sim``: the
plant and the motion-capture model are handed in by the composition root, ``drone_link.simulated``)."""

from __future__ import annotations

import numpy as np

from control.quadrotor import P, Q, QuadrotorParams, V, W, normalized_generic, quat_multiply_generic
from drone_link.vehicles.base import VehicleReading
from drone_link.vehicles.estimator import MocapStateEstimator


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
        return bool(self.plant.collided)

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
            self.estimator.update(x[P], x[Q], t, w_imu, velocity=x[V])
        else:
            sample = self.mocap.measure(t, x)
            if sample is not None:
                self.estimator.update(sample.position, sample.quaternion, sample.t, w_imu)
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


