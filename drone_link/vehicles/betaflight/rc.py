"""NMPC output -> what a pilot's sticks would say in ACRO: collective thrust on the throttle, body rates on
roll / pitch / yaw, arming and mode on AUX1 / AUX2. Constants match ``ad-quad.cli`` (tests check both).

Rates: ACTUAL rates with centre sensitivity = max rate = ``MAX_RATE_DPS`` and no expo are linear, so a stick
offset of d µs from 1500 asks for d * MAX_RATE_DPS / 500 deg/s. Betaflight's rate axes with our packet frames
(sitl_packets) are roll = +x (ours), pitch stick forward = nose down = +y (ours, FLU), yaw stick right = turn
right = -z (ours).

Throttle: Betaflight's mixer gives motor m = idle + (1 - idle) * t with t = (rc - min_check) / (2000 - min_check)
(plus the PID mix); the motor model gives T = T_max m². The collective of the NMPC's four thrusts is sent as the
mean of their commands sqrt(u_i / T_max), which the mixer reproduces as the mean motor value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.motor import MotorEscConfig
from control.quadrotor import QuadrotorParams, rk4_step

MAX_RATE_DPS = 500.0
MIN_CHECK_US = 1050
MOTOR_IDLE = 0.055
AUX_LOW, AUX_HIGH = 1000, 2000
RC_MID = 1500
# largest body rate the adapter asks for [rad/s] (~170 deg/s): tracking at <= 1 m/s needs well under 1 rad/s, and
# Betaflight holds the last sticks until it declares RX loss (150 ms, RXLOSS_TRIGGER_INTERVAL in rx.c) when the
# node dies, so this bounds the attitude change before its failsafe levels the vehicle to 3 * 0.15 s = 26 deg
MAX_CMD_RATE = 3.0
N_CHANNELS = 8          # roll, pitch, throttle, yaw, AUX1 (arm), AUX2 (angle), AUX3, AUX4


@dataclass(frozen=True)
class Sticks:
    """One RC frame in µs."""

    roll: float = RC_MID
    pitch: float = RC_MID
    throttle: float = 1000
    yaw: float = RC_MID
    arm: bool = False
    angle: bool = False

    def channels(self) -> list[int]:
        ch = [self.roll, self.pitch, self.throttle, self.yaw, AUX_HIGH if self.arm else AUX_LOW,
              AUX_HIGH if self.angle else AUX_LOW, AUX_LOW, AUX_LOW]
        return [int(round(min(max(c, 1000), 2000))) for c in ch]


def rate_to_stick(rate_rad_s: float, sign: float) -> float:
    return RC_MID + sign * math.degrees(rate_rad_s) * 500.0 / MAX_RATE_DPS


def throttle_for_commands(m: np.ndarray) -> float:
    """Throttle stick [µs] whose mixer output is the mean of motor commands m (4,)."""
    t = (float(np.mean(m)) - MOTOR_IDLE) / (1.0 - MOTOR_IDLE)
    return MIN_CHECK_US + min(max(t, 0.0), 1.0) * (2000 - MIN_CHECK_US)


def thrust_for_throttle(rc_us: float, motor: MotorEscConfig) -> float:
    """Steady per-rotor thrust [N] at throttle ``rc_us`` with no PID mix (for the failsafe setting)."""
    t = min(max((rc_us - MIN_CHECK_US) / (2000 - MIN_CHECK_US), 0.0), 1.0)
    return motor.thrust_max * (MOTOR_IDLE + (1.0 - MOTOR_IDLE) * t) ** 2


class AcroMapper:
    """Motor thrusts u (4,) [N] at state x -> (collective thrust, body rates) -> :class:`Sticks`.

    The rates are the NMPC's first predicted step: the rigid-body model integrated from x under u for
    ``lead`` seconds (the NMPC's node spacing dt), i.e. the ω of x_1 in its horizon.
    """

    def __init__(self, params: QuadrotorParams, motor: MotorEscConfig | None = None, lead: float = 0.05) -> None:
        from control.quadrotor import dynamics

        self.params = params
        self.motor = motor or MotorEscConfig.for_params(params)
        self.lead = lead
        self._f = lambda x, u: dynamics(x, u, params)
        self.last_rates = np.zeros(3)

    def rates(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return rk4_step(self._f, np.asarray(x, float), np.asarray(u, float), self.lead)[10:13]

    def sticks(self, x: np.ndarray | None, u: np.ndarray, *, arm: bool) -> Sticks:
        u = np.clip(np.asarray(u, float), 0.0, self.motor.thrust_max)
        throttle = throttle_for_commands(np.sqrt(u / self.motor.thrust_max))
        if x is None:
            return Sticks(throttle=throttle, arm=arm)
        w = np.clip(self.rates(x, u), -MAX_CMD_RATE, MAX_CMD_RATE)
        self.last_rates = w
        return Sticks(roll=rate_to_stick(w[0], +1), pitch=rate_to_stick(w[1], +1), throttle=throttle,
                      yaw=rate_to_stick(w[2], -1), arm=arm)
