"""Motor + ESC model between a flight controller's motor outputs and the plant's rotor thrusts.

    command m in [0, 1]  (Betaflight's motor value: (pwm_us - 1000) / 1000, armed idle = motor_idle = 0.055)
      -> normalised rotor speed w follows m with a first-order lag:  dw/dt = (m - w) / tau
      -> thrust T = T_max * w**2                                     [N] per rotor

T_max is the controller's ``QuadrotorParams.u_max`` (6.5 N at full command), so the NMPC's thrust limits are the
rotors' range; the plant clips the result to [u_min, u_max] as before. tau = 25 ms (a 5" prop on a 2306 motor
spins up in 15-30 ms), the same time constant the direct-motor plant gives its force lag (PlantConfig.motor_tau),
so the two paths differ only in where the lag sits and in the quadratic thrust curve. The inverse
(:meth:`MotorEscModel.command_for_thrust`) is what the onboard adapter uses to turn a collective thrust into a
throttle stick.
"""

from __future__ import annotations

import math

import numpy as np

from control.motor import MotorEscConfig


class MotorEscModel:
    """Four rotors. ``step(m, dt)`` advances the rotor speeds under commands m (4,) and returns thrusts [N]."""

    def __init__(self, config: MotorEscConfig | None = None) -> None:
        self.config = config or MotorEscConfig()
        self.speed = np.zeros(4)

    def reset(self, thrust: np.ndarray | float = 0.0) -> None:
        """Rotors spinning steadily at ``thrust`` [N] each (0 = stopped)."""
        self.speed = np.broadcast_to(self.command_for_thrust(thrust), (4,)).astype(float).copy()

    def step(self, command: np.ndarray, dt: float) -> np.ndarray:
        m = np.clip(np.nan_to_num(np.asarray(command, float), nan=0.0), 0.0, 1.0)
        tau = self.config.tau
        alpha = 1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau)  # exact for a command held over dt
        self.speed = self.speed + alpha * (m - self.speed)
        return self.thrust

    @property
    def thrust(self) -> np.ndarray:
        return self.config.thrust_max * self.speed ** 2

    def command_for_thrust(self, thrust) -> np.ndarray:
        """Steady-state command giving ``thrust`` [N] per rotor (the inverse of T = T_max m²)."""
        t = np.clip(np.asarray(thrust, float), 0.0, self.config.thrust_max)
        return np.sqrt(t / self.config.thrust_max)
