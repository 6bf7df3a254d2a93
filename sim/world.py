"""The simulated world behind the system's sensor interface: two cameras and motion capture over one scene.

``SimWorld`` is the embedded stand-in for the real arena. A real deployment provides the same members from its
hardware: ``top_camera`` (calibrated intrinsics + pose of the fixed camera), ``fpv_camera_at(position, yaw)``
(the RealSense's intrinsics + mount), ``observe(drone_state, t) -> Observation`` (synchronised frames) and
``tracked_objects(t)`` (VICON).

Lighting and colour conditions are drawn once per world from ``randomization`` (an episode has one lighting),
sensor noise is redrawn per frame from (seed, t). The drone itself appears in the top view (it is in the real
camera's field of view too).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from control.quadrotor import quat_to_rotmat, yaw_of
from sim.mocap import MotionCapture
from sim.render import DomainRandomization, RenderParams, render_fpv, render_top, resolve_params
from world.camera import PinholeCamera, fpv_camera, top_camera_for
from world.observation import Observation
from world.scene import Scene, SceneObject
from world.tracking import TrackedObject, pose_from_state

DRONE_SIZE_M = (0.25, 0.25, 0.06)


def quat_to_R(q: np.ndarray) -> np.ndarray:
    """(w, x, y, z) quaternion, normalised first (states from a noisy integrator drift off unit length) ->
    (3, 3) body-to-world rotation, the controller's R(q)."""
    return quat_to_rotmat(np.asarray(q, float) / np.linalg.norm(q))


def drone_marker(position: np.ndarray, yaw: float) -> SceneObject:
    """The drone as a drawable (non-obstacle) object for the top view."""
    L, W, H = DRONE_SIZE_M
    return SceneObject(id="drone", category="drone", x=float(position[0]), y=float(position[1]), yaw=float(yaw),
                       size=DRONE_SIZE_M, z0=max(0.0, float(position[2]) - H / 2), color=(35, 35, 38),
                       texture="drone", obstacle=False)


class SimWorld:
    """Scene + top camera + FPV camera model + motion capture.

    seed: lighting draw and sensor noise; randomization: DomainRandomization (sampled once), fixed RenderParams,
    or None (nominal); top_size_px: top image side; fpv_size: (width, height) of the FPV image;
    mocap: a MotionCapture (default: the nominal VICON model with this seed).
    """

    def __init__(self, scene: Scene, *, seed: int = 0, randomization: DomainRandomization | RenderParams | None = None,
                 top_size_px: int = 128, fpv_size: tuple[int, int] = (128, 85), mocap: MotionCapture | None = None,
                 show_drone_in_top: bool = True):
        if top_size_px < 8 or min(fpv_size) < 8:
            raise ValueError(f"image sizes must be >= 8 px (got top {top_size_px}, fpv {fpv_size})")
        self.scene = scene
        self.seed = int(seed)
        self.params: RenderParams = resolve_params(randomization, self.seed)
        self.top_camera: PinholeCamera = top_camera_for(scene, top_size_px)
        self.fpv_size = (int(fpv_size[0]), int(fpv_size[1]))
        self.mocap = mocap if mocap is not None else MotionCapture(self.seed)
        self.show_drone_in_top = show_drone_in_top

    def fpv_camera_at(self, drone_position: np.ndarray, yaw: float, body_R: np.ndarray | None = None) -> PinholeCamera:
        """The FPV camera for a drone at ``drone_position`` with heading ``yaw`` (or full attitude ``body_R``)."""
        return fpv_camera(np.asarray(drone_position, float), float(yaw), width=self.fpv_size[0],
                          height=self.fpv_size[1], body_R=body_R)

    def _frame_params(self, t: float) -> RenderParams:
        return replace(self.params, seed=int(np.random.default_rng([self.seed, int(round(t * 1e3)) & 0x7FFFFFFF])
                                             .integers(2**31)))

    def render_top(self, t: float = 0.0, drone_pose: np.ndarray | None = None) -> np.ndarray:
        """Top-view RGB at time t (the drone drawn where ``drone_pose`` puts it, if given)."""
        extra = ()
        if drone_pose is not None and self.show_drone_in_top:
            p, q = pose_from_state(drone_pose)
            extra = (drone_marker(p, yaw_of(q)),)
        return render_top(self.scene, self.top_camera, randomization=self._frame_params(t), extra_objects=extra)

    def observe(self, drone_state: np.ndarray, t: float) -> Observation:
        """Render both cameras for the drone at ``drone_state`` (13-state, 7-pose or (x, y, z, yaw)) at time t,
        and take a motion-capture sample."""
        p, q = pose_from_state(drone_state)
        yaw = yaw_of(q)
        params = self._frame_params(t)
        fcam = self.fpv_camera_at(p, yaw, body_R=quat_to_R(q))
        extra = (drone_marker(p, yaw),) if self.show_drone_in_top else ()
        top = render_top(self.scene, self.top_camera, randomization=params, extra_objects=extra)
        rgb, depth = render_fpv(self.scene, fcam, randomization=replace(params, seed=params.seed + 1))
        sample = self.mocap.measure(t, drone_state)
        return Observation(t=float(t), top_rgb=top, fpv_rgb=rgb, fpv_depth=depth, top_camera=self.top_camera,
                           fpv_camera=fcam, drone_position=p, drone_quaternion=q, drone_yaw=yaw, mocap=sample)

    def tracked_objects(self, t: float) -> list[TrackedObject]:
        """Motion-capture poses of the scene's tracked objects at time t."""
        return self.mocap.tracked_objects(self.scene, t)
