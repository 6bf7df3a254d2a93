"""The vehicle-adapter interface of the onboard node, and its simulator implementation.

The node talks to the vehicle only through :class:`VehicleAdapter`. Two things come back each period:

- a full-state estimate x (13,) = [p, v, q (w,x,y,z), ω] from motion capture (+ gyro), with the time of the
  measurement it rests on, or ``None`` while no estimate exists — the watchdog uses its age;
- the flight controller's own IMU: attitude q, body rates ω and world linear acceleration, which stay
  available when motion capture is lost (that is what the blind-descent failsafe flies on).

and one thing goes out: four motor thrusts [N]. A flight-controller adapter (e.g. MAVLink/MSP to a SpeedyBee
board plus a VICON/OptiTrack client) implements the same four methods; see docs/link.md.

What a vehicle can do beyond that is declared by the capability protocols it implements, which the node checks
once with ``isinstance``: :class:`Arming` (a flight controller that arms before a take-off and disarms on the
floor), :class:`FaultReporting` (a vehicle that can be lost mid-flight: the flight controller's link) and
:class:`ContactSensing` (a simulated vehicle that knows when it touched an obstacle).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from control.quadrotor import QuadrotorParams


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


@runtime_checkable
class Arming(Protocol):
    """A vehicle that must be armed before it flies. ``arm()`` blocks until armed or refused (seconds on a flight
    controller) and says why not; ``disarm()`` returns at once."""

    def arm(self) -> tuple[bool, str]: ...

    def disarm(self) -> None: ...


@runtime_checkable
class FaultReporting(Protocol):
    """A vehicle that can be lost: ``fault`` is None while it is there, else why it is gone (the node stops)."""

    @property
    def fault(self) -> str | None: ...


@runtime_checkable
class ContactSensing(Protocol):
    """A vehicle that reports contact with an obstacle (the simulator's plant)."""

    @property
    def collided(self) -> bool: ...
