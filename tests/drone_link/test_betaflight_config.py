"""The Betaflight configuration file, the stick mapping, the motor model and the SITL packets agree (no SITL)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.quadrotor import QuadrotorParams, hover_state, quat_from_yaw
from drone_link.vehicles.betaflight import rc
from drone_link.vehicles.betaflight.sitl import CONFIG_FILE, config_lines
from drone_link.vehicles.betaflight.sitl_packets import STATE, pack_state, quat_to_ned_frd, unpack_motors
from sim.motor import MotorEscConfig, MotorEscModel


def _settings() -> dict[str, str]:
    out = {}
    for line in config_lines(CONFIG_FILE):
        if line.startswith("set "):
            k, v = line[4:].split("=", 1)
            out[k.strip()] = v.strip()
    return out


def test_rates_and_throttle_constants_match_the_cli_file():
    s = _settings()
    assert s["rates_type"] == "ACTUAL"
    for axis in ("roll", "pitch", "yaw"):
        assert int(s[f"{axis}_rc_rate"]) * 10 == int(s[f"{axis}_srate"]) * 10 == rc.MAX_RATE_DPS
        assert int(s[f"{axis}_expo"]) == 0
    assert int(s["min_check"]) == rc.MIN_CHECK_US
    assert int(s["motor_idle"]) / 10000 == pytest.approx(rc.MOTOR_IDLE)
    assert s["yaw_motors_reversed"] == "ON"  # props out, as control.quadrotor's mixing matrix


def test_failsafe_throttle_sinks_slowly_below_hover():
    params = QuadrotorParams()
    thrust = 4 * rc.thrust_for_throttle(int(_settings()["failsafe_throttle"]), MotorEscConfig.for_params(params))
    ratio = thrust / (params.mass * params.gravity)
    # below the nominal weight (a vehicle lighter than the model still comes down), not a drop for the sim plant
    from sim.vehicle import PlantConfig

    plant_ratio = ratio / PlantConfig().mass_scale
    assert ratio < 0.99 and plant_ratio > 0.88, f"failsafe thrust {ratio:.1%} / {plant_ratio:.1%} of the weight"
    assert _settings()["failsafe_procedure"] == "AUTO-LAND"


def test_hover_maps_to_the_throttle_the_motor_model_needs():
    params = QuadrotorParams()
    mapper = rc.AcroMapper(params)
    sticks = mapper.sticks(hover_state((0, 0, 1)), np.full(4, params.hover_thrust), arm=True)
    m = math.sqrt(params.hover_thrust / params.u_max)
    assert sticks.throttle == pytest.approx(rc.MIN_CHECK_US + (m - rc.MOTOR_IDLE) / (1 - rc.MOTOR_IDLE) * 950)
    assert (sticks.roll, sticks.pitch, sticks.yaw) == pytest.approx((1500, 1500, 1500), abs=1e-6)
    assert sticks.channels()[4] == rc.AUX_HIGH and sticks.channels()[5] == rc.AUX_LOW


def test_torque_signs_become_stick_directions():
    params = QuadrotorParams()
    mapper = rc.AcroMapper(params)
    h = params.hover_thrust
    x = hover_state((0, 0, 1))
    roll_right = mapper.sticks(x, np.array([h - 0.2, h + 0.2, h + 0.2, h - 0.2]), arm=True)  # +x torque
    assert roll_right.roll > 1510
    nose_down = mapper.sticks(x, np.array([h - 0.2, h - 0.2, h + 0.2, h + 0.2]), arm=True)  # +y torque (FLU)
    assert nose_down.pitch > 1510  # stick forward
    turn_left = mapper.sticks(x, np.array([h + 0.2, h - 0.2, h + 0.2, h - 0.2]), arm=True)  # +z torque
    assert turn_left.yaw < 1499  # yaw torque is k_t (16 mm) per newton: a small stick


def test_motor_model_lag_and_inverse():
    model = MotorEscModel(MotorEscConfig(tau=0.025, thrust_max=6.5))
    model.reset(0.0)
    for _ in range(25):
        model.step(np.full(4, 0.6), 0.001)
    assert model.speed[0] == pytest.approx(0.6 * (1 - math.exp(-1.0)), rel=1e-6)
    assert model.command_for_thrust(6.5 * 0.36)[()] == pytest.approx(0.6)


def test_state_packet_frames_and_motor_order():
    x = hover_state((1.0, 2.0, 3.0), yaw=0.3)
    x[10:13] = (0.1, 0.2, 0.3)
    vals = STATE.unpack(pack_state(1.5, x, np.zeros(3)))
    t, gyro, acc, q = vals[0], vals[1:4], vals[4:7], vals[7:11]
    assert t == 1.5 and gyro == pytest.approx((0.1, -0.2, -0.3))
    assert acc == pytest.approx((0.0, 0.0, -9.81))  # negated specific force on our axes at rest
    assert q == pytest.approx(tuple(quat_to_ned_frd(quat_from_yaw(0.3))))
    assert q[3] == pytest.approx(-math.sin(0.15))  # heading left in ours is heading right in NED
    import struct

    assert list(unpack_motors(struct.pack("<4f", 0.1, 0.2, 0.3, 0.4))) == pytest.approx([0.1, 0.3, 0.2, 0.4])


def test_failsafe_levels_at_once_and_commanded_rates_are_bounded():
    """Betaflight holds the last sticks until it declares RX loss (150 ms); the failsafe must start stage 2 then
    (delay at the 0.1 s minimum, stage 1 centred) and the held rate can never be large (docs/fc.md)."""
    s = _settings()
    assert int(s["failsafe_delay"]) == 1
    rxfail = [ln.split() for ln in config_lines(CONFIG_FILE) if ln.startswith("rxfail ")]
    assert {(r[1], r[2]) for r in rxfail} == {("0", "a"), ("1", "a"), ("2", "h"), ("3", "a")}
    params = QuadrotorParams()
    mapper = rc.AcroMapper(params)
    u = np.array([params.u_max, 0.0, params.u_max, 0.0])  # the largest torque the NMPC could ask for
    st = mapper.sticks(hover_state((0.0, 0.0, 1.0)), u, arm=True)
    for stick in (st.roll, st.pitch, st.yaw):
        assert abs(stick - rc.RC_MID) <= math.degrees(rc.MAX_CMD_RATE) * 500 / rc.MAX_RATE_DPS + 1e-6
    assert np.all(np.abs(mapper.last_rates) <= rc.MAX_CMD_RATE)
    assert 3.0 * 0.15 < math.radians(30)  # worst tilt change before the failsafe levels, < the test's 30 deg
