"""One synchronised observation of the arena, and the interface of whatever delivers it.

``ObservationSource`` is what the tools read the world through: the simulated arena (``sim.world.SimWorld``) in
the embedded default, a site's camera and motion-capture drivers on a real deployment.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from world.camera import PinholeCamera
from world.tracking import MocapSample, TrackedObject


@dataclass(frozen=True)
class Observation:
    """One synchronised observation. Images: top_rgb (Ht, Wt, 3) uint8, fpv_rgb (Hf, Wf, 3) uint8, fpv_depth
    (Hf, Wf) float32 metres along the optical axis (0 = no reading). The drone pose fields are the true pose
    (what the renderer used); ``mocap`` is what motion capture delivered (None during a dropout)."""

    t: float
    top_rgb: np.ndarray
    fpv_rgb: np.ndarray
    fpv_depth: np.ndarray
    top_camera: PinholeCamera
    fpv_camera: PinholeCamera
    drone_position: np.ndarray
    drone_quaternion: np.ndarray
    drone_yaw: float
    mocap: MocapSample | None = None


class ObservationSource(Protocol):
    """Cameras + motion capture: synchronised frames for a drone state, and the tracked objects' poses."""

    top_camera: PinholeCamera

    def observe(self, drone_state: np.ndarray, t: float) -> Observation: ...

    def tracked_objects(self, t: float) -> list[TrackedObject]: ...
