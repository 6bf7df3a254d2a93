"""What motion capture reports: drone pose samples and tracked-object poses (VICON/OptiTrack or the simulator).

These value types are the contract between any motion-capture source (``sim.mocap.MotionCapture`` here, a NatNet
or VICON client on a real site) and the tools and the onboard node.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class MocapSample(BaseModel):
    """One drone pose sample. ``t`` is when the pose was true (capture), ``t_received`` when it arrived."""

    model_config = ConfigDict(frozen=True)

    t: float
    t_received: float
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = Field(description="(w, x, y, z), body to world")
    yaw: float


class TrackedObject(BaseModel):
    """A tracked object's pose: footprint centre (x, y) and the height of its centre z (m), yaw (rad)."""

    model_config = ConfigDict(frozen=True)

    id: str
    category: str
    x: float
    y: float
    z: float
    yaw: float = 0.0


def pose_from_state(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and quaternion (w, x, y, z) from a 13-state (p, v, q, w), a 7-pose (p, q) or a 4-pose
    (x, y, z, yaw)."""
    s = np.asarray(state, float).ravel()
    if s.size == 13:
        return s[:3].copy(), unit_quaternion(s[6:10])
    if s.size == 7:
        return s[:3].copy(), unit_quaternion(s[3:7])
    if s.size == 4:
        h = s[3] / 2
        return s[:3].copy(), np.array([math.cos(h), 0.0, 0.0, math.sin(h)])
    raise ValueError(f"expected a 13-state (p, v, q, w), a 7-pose (p, q) or (x, y, z, yaw); got {s.size} values")


def unit_quaternion(q) -> np.ndarray:
    """q / |q|; a zero quaternion is an error, not a silent NaN."""
    q = np.asarray(q, float)
    n = math.sqrt(float(q @ q))  # = np.linalg.norm for a vector, without its dispatch (called at 100 Hz)
    if n < 1e-12:
        raise ValueError("quaternion has zero norm")
    return q / n
