"""The SITL's UDP packets, and the frame change between our plant and Betaflight.

Ours (control.quadrotor): world ENU-like (x forward, y left, z up), body FLU, q = (w, x, y, z) body -> world,
motors [front-right, front-left, rear-left, rear-right]. The SITL's (``platform/SIMULATOR/sitl.c``):

| port | packet | content |
|---|---|---|
| state | ``<d3d3d4d3d3dd`` 144 B | timestamp [s], gyro, accelerometer, q (w,x,y,z), velocity, position, pressure [Pa] |
| rc    | ``<d16H`` 40 B          | timestamp [s], 16 channels [µs] in AETR order then AUX1.. |
| motors| ``<4f`` 16 B            | Betaflight motors M2, M3, M4, M1 = front-right, rear-left, front-left, rear-right, 0..1 |

The firmware negates the gyro's y and z and the whole accelerometer vector on arrival, and uses q as the
attitude directly (``USE_IMU_CALC`` is off). So the packet carries the gyro in body FRD (Betaflight's internal
axes are then ours: roll +x, pitch +y = nose down, yaw +z = left), q body FRD -> world NED, and the accelerometer
as the negated specific force on our FLU axes (internally +1 g on z at rest). With NED = (x, -y, -z) of our world
and FRD = (x, -y, -z) of our body, the change is a rotation by pi about x: vectors flip y and z, and q keeps w, x
and flips y, z.
"""

from __future__ import annotations

import struct

import numpy as np

from control.quadrotor import GRAVITY, quat_to_rotmat

STATE = struct.Struct("<d3d3d4d3d3dd")
RC = struct.Struct("<d16H")
MOTORS = struct.Struct("<4f")
SEA_LEVEL_PA = 101325.0

_FLIP = np.array([1.0, -1.0, -1.0])
# ours[i] = packet[_MOTOR_ORDER[i]]: FR is packet 0, FL packet 2, RL packet 1, RR packet 3
MOTOR_ORDER = (0, 2, 1, 3)


def to_frd(v: np.ndarray) -> np.ndarray:
    """A vector from our FLU body (or ENU world) into FRD body (or NED world)."""
    return np.asarray(v, float) * _FLIP


def quat_to_ned_frd(q: np.ndarray) -> np.ndarray:
    """Our q (body FLU -> world) as Betaflight's (body FRD -> world NED): conjugation by the pi-about-x flip."""
    w, x, y, z = np.asarray(q, float)
    return np.array([w, x, -y, -z])


def specific_force_body(q: np.ndarray, acc_world: np.ndarray) -> np.ndarray:
    """What an accelerometer measures, in our body frame: R(q)^T (a - g) [m/s²] (+9.81 up when at rest)."""
    f_world = np.asarray(acc_world, float) + np.array([0.0, 0.0, GRAVITY])
    return quat_to_rotmat(q).T @ f_world


def pack_state(t: float, x: np.ndarray, acc_world: np.ndarray) -> bytes:
    """State packet for plant time t [s], state x (13,) and world acceleration (3,) [m/s²]."""
    q = x[6:10]
    gyro = to_frd(x[10:13])
    acc = -specific_force_body(q, acc_world)
    pos, vel = to_frd(x[0:3]), to_frd(x[3:6])
    return STATE.pack(t, *gyro, *acc, *quat_to_ned_frd(q), *vel, *pos, SEA_LEVEL_PA)


def pack_rc(t: float, channels_us) -> bytes:
    ch = [int(round(c)) for c in channels_us][:16]
    ch += [1500] * (16 - len(ch))
    return RC.pack(t, *ch)


def unpack_motors(data: bytes) -> np.ndarray:
    """Motor values 0..1 in our motor order (4,)."""
    m = MOTORS.unpack(data[: MOTORS.size])
    return np.array([m[i] for i in MOTOR_ORDER])


# our motion-capture sample (flight sim -> adapter): capture time (time.monotonic) [s], position [m], q (w, x, y, z)
MOCAP = struct.Struct("<d3d4d")


def mocap_pack(t: float, position, quaternion) -> bytes:
    """A motion-capture sample for :class:`~drone_link.vehicles.betaflight.links.PoseReceiver`: capture time on the
    receiving machine's ``time.monotonic`` [s], position [m], q (w, x, y, z)."""
    return MOCAP.pack(float(t), *(float(v) for v in position), *(float(v) for v in quaternion))


def mocap_unpack(data: bytes) -> tuple[float, np.ndarray, np.ndarray]:
    v = MOCAP.unpack(data[: MOCAP.size])
    return v[0], np.array(v[1:4]), np.array(v[4:8])
