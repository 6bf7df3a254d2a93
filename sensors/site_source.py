"""A real site's ``ObservationSource``: the top camera, the drone's FPV camera and motion capture, synchronised.

``SiteObservationSource`` is what the tools read on a real site, as ``sim.world.SimWorld`` is in the embedded
default: frames from two ``FrameSource`` drivers and rigid bodies from a ``PoseSource``. The top camera's frames
are undistorted with its calibration so the tools' pinhole model holds; the FPV camera's pose is the drone's
motion-capture pose times the camera's mount; the tracked objects are the rigid bodies the site file names, each
with its catalogue category. A body that motion capture lost, or that is older than the site's stale timeout, is
not reported (the same rule the onboard watchdog applies to the drone's own pose).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import cv2
import numpy as np

from control.quadrotor import quat_to_rotmat, yaw_of
from sensors.base import FrameSource, PoseSource, RigidBodyPose, SensorError
from sensors.calibration import TopViewCalibration
from world.camera import PinholeCamera, fpv_mount_rotation
from world.observation import Observation
from world.site import Mount, PinholeIntrinsics
from world.tracking import MocapSample, TrackedObject, pose_from_state, unit_quaternion


def fpv_camera_on(body_position: np.ndarray, R_wb: np.ndarray, intrinsics: PinholeIntrinsics,
                  mount: Mount) -> PinholeCamera:
    """The FPV camera of a drone whose body is at ``body_position`` with attitude ``R_wb`` (body to world)."""
    R_wb = np.asarray(R_wb, float)
    R_wc = R_wb @ fpv_mount_rotation(mount.pitch_down_deg)
    t_wc = np.asarray(body_position, float) + R_wb @ np.asarray(mount.offset_m, float)
    return PinholeCamera(intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx,
                         intrinsics.cy, R_wc, t_wc)


class SiteObservationSource:
    """Cameras + motion capture of a real site (``world.observation.ObservationSource``).

    top, fpv: the two cameras' ``FrameSource``; top_calibration: the top camera's ``calibrate top-view`` result;
    fpv_intrinsics, fpv_mount: the FPV camera's intrinsics and where it sits on the body; poses: motion capture;
    drone_body: the drone's rigid-body name; objects: rigid-body name -> catalogue category; stale_timeout_s: a
    body older than this is not used; clock: the clock the drivers stamp with (``time.monotonic``).
    """

    def __init__(self, *, top: FrameSource, top_calibration: TopViewCalibration, fpv: FrameSource,
                 fpv_intrinsics: PinholeIntrinsics, fpv_mount: Mount, poses: PoseSource, drone_body: str,
                 objects: dict[str, str], stale_timeout_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.top, self.fpv, self.poses = top, fpv, poses
        self.calibration = top_calibration
        self.top_camera: PinholeCamera = top_calibration.camera()
        self._undistort = top_calibration.undistort_maps()
        self.fpv_intrinsics, self.fpv_mount = fpv_intrinsics, fpv_mount
        self.drone_body, self.objects = drone_body, dict(objects)
        self.stale_timeout_s, self._clock = float(stale_timeout_s), clock

    # ---- motion capture ---------------------------------------------------------------------------------------
    def _fresh(self, bodies: dict[str, RigidBodyPose], name: str, now: float) -> RigidBodyPose | None:
        pose = bodies.get(name)
        if pose is None or not pose.tracked or now - pose.stamp_s > self.stale_timeout_s:
            return None
        return pose

    def tracked_objects(self, t: float) -> list[TrackedObject]:
        bodies, now = self.poses.latest(), self._clock()
        found = []
        for name, category in self.objects.items():
            pose = self._fresh(bodies, name, now)
            if pose is None:
                continue
            x, y, z = (float(v) for v in pose.position)
            found.append(TrackedObject(id=name, category=category, x=x, y=y, z=z, yaw=yaw_of(pose.quaternion)))
        return found

    # ---- cameras ------------------------------------------------------------------------------------------------
    def _top_image(self) -> np.ndarray:
        frame = self.top.read()
        h, w = frame.rgb.shape[:2]
        if (w, h) != (self.top_camera.width, self.top_camera.height):
            raise SensorError(f"top camera frame is {w}x{h} px, its calibration is for {self.top_camera.width}x"
                              f"{self.top_camera.height}; set the camera's resolution or recalibrate")
        return cv2.remap(frame.rgb, *self._undistort, cv2.INTER_LINEAR)

    def observe(self, drone_state: np.ndarray, t: float) -> Observation:
        """Both cameras now; the drone's pose from motion capture when it is fresh, else from ``drone_state`` (the
        onboard estimate the link reported)."""
        bodies, now = self.poses.latest(), self._clock()
        body = self._fresh(bodies, self.drone_body, now)
        if body is not None:
            position = np.asarray(body.position, float)
            quaternion = unit_quaternion(body.quaternion)
            mocap = MocapSample(t=float(t) - (now - body.stamp_s), t_received=float(t),
                                position=tuple(map(float, position)), quaternion=tuple(map(float, quaternion)),
                                yaw=yaw_of(quaternion))
        else:
            position, quaternion = pose_from_state(drone_state)
            mocap = None
        top = self._top_image()
        frame = self.fpv.read()
        h, w = frame.rgb.shape[:2]
        if (w, h) != (self.fpv_intrinsics.width, self.fpv_intrinsics.height):
            raise SensorError(f"FPV frame is {w}x{h} px, the site file's fpv.intrinsics are for "
                              f"{self.fpv_intrinsics.width}x{self.fpv_intrinsics.height}; fix one of them")
        depth = frame.depth if frame.depth is not None else np.zeros((h, w), np.float32)  # 0 = no reading
        camera = fpv_camera_on(position, quat_to_rotmat(quaternion), self.fpv_intrinsics, self.fpv_mount)
        return Observation(t=float(t), top_rgb=top, fpv_rgb=frame.rgb, fpv_depth=depth.astype(np.float32, copy=False),
                           top_camera=self.top_camera, fpv_camera=camera, drone_position=position,
                           drone_quaternion=quaternion, drone_yaw=yaw_of(quaternion), mocap=mocap)

    def close(self) -> None:
        for part in (self.top, self.fpv, self.poses):
            part.close()

