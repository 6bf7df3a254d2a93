"""The two interfaces every sensor driver implements: a camera gives frames, motion capture gives poses."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Frame:
    """One camera frame. ``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float32 metres along the optical axis
    (0 = no reading) or None for a colour-only camera; ``stamp_s`` when it was captured (the source's clock)."""

    rgb: np.ndarray
    stamp_s: float
    depth: np.ndarray | None = None


@runtime_checkable
class FrameSource(Protocol):
    """A camera: the latest frame on each call. Raises ``SensorError`` when the camera is absent or silent."""

    def read(self) -> Frame: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class RigidBodyPose:
    """One motion-capture rigid body in the site's world frame (ENU, metres): position (3,), quaternion
    (w, x, y, z) body to world; ``tracked`` False when the system reports the body as lost this frame."""

    name: str
    position: np.ndarray
    quaternion: np.ndarray
    stamp_s: float
    tracked: bool = True


@runtime_checkable
class PoseSource(Protocol):
    """Motion capture: the latest pose of every rigid body it has seen, by name (a body it has never seen is
    absent; a stale one keeps its old ``stamp_s`` and the reader decides what stale means)."""

    def latest(self) -> dict[str, RigidBodyPose]: ...

    def close(self) -> None: ...


class SensorError(RuntimeError):
    """A sensor that is absent, silent or misconfigured; the message says which and what to check."""
