"""Pinhole cameras with a camera-to-world pose, and projection both ways.

Conventions (docs/architecture.md): OpenCV camera frame (x right, y down, z forward); pixels are (row, col) with the centre
of pixel (0, 0) at image coordinate (0, 0); ``R_wc, t_wc`` map camera to world: ``X_w = R_wc @ X_c + t_wc``.
The same class serves the fixed top-view camera and the drone's FPV camera; a real deployment builds it from
its calibration (intrinsics + extrinsics) instead of from the helpers below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from world.scene import Scene


@dataclass(frozen=True)
class PinholeCamera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    R_wc: np.ndarray  # (3, 3) camera-to-world rotation
    t_wc: np.ndarray  # (3,) camera centre in the world

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    def resized(self, width: int, height: int) -> "PinholeCamera":
        """The same camera sampled at ``width`` x ``height`` pixels (same pose and field of view; the pixel-centre
        convention keeps the centre of pixel (0, 0) at image coordinate 0)."""
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(int(width), int(height), self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                             (self.cy + 0.5) * sy - 0.5, self.R_wc, self.t_wc)

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, vfov_deg: float,
                 R_wc: np.ndarray, t_wc: np.ndarray) -> "PinholeCamera":
        fx = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        fy = (height / 2) / math.tan(math.radians(vfov_deg) / 2)
        return cls(width, height, fx, fy, (width - 1) / 2, (height - 1) / 2,
                   np.asarray(R_wc, float), np.asarray(t_wc, float))

    # ---- world -> image -------------------------------------------------------------------------------
    def world_to_camera(self, points_w: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) camera-frame points."""
        return (np.atleast_2d(points_w) - self.t_wc) @ self.R_wc

    def project(self, points_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> ((N, 2) pixels (row, col), (N,) depth along the optical axis).

        Points behind the camera get depth <= 0 and meaningless pixels: callers check ``depth > 0``.
        """
        pc = self.world_to_camera(points_w)
        z = pc[:, 2]
        safe = np.where(np.abs(z) < 1e-9, 1e-9, z)
        col = self.fx * pc[:, 0] / safe + self.cx
        row = self.fy * pc[:, 1] / safe + self.cy
        return np.stack([row, col], 1), z

    def in_image(self, pixels: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
        px = np.atleast_2d(pixels)
        ok = (px[:, 0] >= -0.5) & (px[:, 0] <= self.height - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= self.width - 0.5)
        return ok if depth is None else ok & (np.asarray(depth) > 0)

    # ---- image -> world -------------------------------------------------------------------------------
    def pixel_rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) pixels (row, col) -> (N, 3) world-frame ray directions with unit depth (camera z = 1)."""
        px = np.atleast_2d(np.asarray(pixels, float))
        rc = np.stack([(px[:, 1] - self.cx) / self.fx, (px[:, 0] - self.cy) / self.fy, np.ones(len(px))], 1)
        return rc @ self.R_wc.T

    def backproject(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels + metric depth along the optical axis (as a depth camera reports it) -> (N, 3) world points."""
        return self.t_wc + self.pixel_rays(pixels) * np.asarray(depth, float).reshape(-1, 1)

    def pixel_to_plane(self, pixels: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Intersect pixel rays with the horizontal plane at height ``z`` -> (N, 3) world points (NaN if parallel
        or behind). For the fixed top camera this is the paper's 'known camera height' projection."""
        rays = self.pixel_rays(pixels)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z - self.t_wc[2]) / rays[:, 2]
        s = np.where(s > 0, s, np.nan)
        return self.t_wc + rays * s[:, None]


# ---- rotations -----------------------------------------------------------------------------------------
def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


# Body frame FLU (x forward, y left, z up) -> OpenCV camera looking along body x.
R_BODY_CAM = np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])


def fpv_mount_rotation(pitch_down_deg: float) -> np.ndarray:
    """Camera-to-body rotation for a forward camera pitched down by ``pitch_down_deg``."""
    p = math.radians(pitch_down_deg)
    # rotate the camera about its own x axis (right): positive angle tilts the optical axis down.
    # (camera z -> (0, sin p, cos p): the optical axis gains a +y (image-down) component, i.e. points down.)
    R_pitch = np.array([[1, 0, 0], [0, math.cos(p), math.sin(p)], [0, -math.sin(p), math.cos(p)]])
    return R_BODY_CAM @ R_pitch


# ---- the two cameras of the system -----------------------------------------------------------------------
TOP_CAMERA_HEIGHT_M = 3.0
FPV_HFOV_DEG, FPV_VFOV_DEG = 87.0, 58.0  # Intel RealSense D435i depth/RGB aligned
FPV_PITCH_DOWN_DEG = 25.0
FPV_RATE_HZ = 15.0


def top_view_camera(center_xy: tuple[float, float] = (0.0, 0.0), coverage_m: float = 2.0,
                    height_m: float = TOP_CAMERA_HEIGHT_M, size_px: int = 128) -> PinholeCamera:
    """A camera looking straight down from ``height_m``, whose image covers a ``coverage_m`` square of floor.

    Image up (row 0) is world +y and image right is world +x, so the image reads like a map.
    """
    f = (size_px / 2) / ((coverage_m / 2) / height_m)
    # camera x = world x, camera y (down in image) = world -y, camera z (forward) = world -z.
    R_wc = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    t_wc = np.array([center_xy[0], center_xy[1], height_m])
    return PinholeCamera(size_px, size_px, f, f, (size_px - 1) / 2, (size_px - 1) / 2, R_wc, t_wc)


def fpv_camera(position: np.ndarray, yaw: float, *, pitch_down_deg: float = FPV_PITCH_DOWN_DEG,
               width: int = 128, height: int = 85, body_R: np.ndarray | None = None,
               mount_offset: tuple[float, float, float] = (0.06, 0.0, 0.0)) -> PinholeCamera:
    """The drone's forward RGB-D camera. ``body_R`` (body-to-world) overrides yaw-only attitude when given."""
    R_wb = rot_z(yaw) if body_R is None else np.asarray(body_R, float)
    R_wc = R_wb @ fpv_mount_rotation(pitch_down_deg)
    t_wc = np.asarray(position, float) + R_wb @ np.asarray(mount_offset, float)
    return PinholeCamera.from_fov(width, height, FPV_HFOV_DEG, FPV_VFOV_DEG, R_wc, t_wc)


# ---- the fixed top camera over a scene ----------------------------------------------------------------------
ARENA_TOP_COVERAGE_M = 2.0   # paper: "effective top-view coverage is approximately 2 x 2 m^2"
HOUSE_TOP_HEIGHT_PER_M = 2.0  # house top camera height = 2 x coverage (a ~28 deg lens; walls lean little)


def top_camera_for(scene: Scene, size_px: int = 64, *, coverage_m: float | None = None,
                   height_m: float | None = None) -> PinholeCamera:
    """The fixed straight-down camera over ``scene``.

    Arena: the paper's camera, ``TOP_CAMERA_HEIGHT_M`` (3 m) above the floor, covering
    ``ARENA_TOP_COVERAGE_M`` (2 x 2 m) of floor around the arena centre. House (or anything else): centred on
    the floor rectangle, covering its larger side plus 0.2 m, from ``HOUSE_TOP_HEIGHT_PER_M`` x coverage.
    """
    a = scene.arena
    if scene.kind == "arena":
        cov = ARENA_TOP_COVERAGE_M if coverage_m is None else coverage_m
        h = TOP_CAMERA_HEIGHT_M if height_m is None else height_m
        return top_view_camera((0.0, 0.0), cov, h, size_px)
    cov = (max(a.width, a.depth) + 0.2) if coverage_m is None else coverage_m
    h = HOUSE_TOP_HEIGHT_PER_M * cov if height_m is None else height_m
    return top_view_camera(((a.xmin + a.xmax) / 2, (a.ymin + a.ymax) / 2), cov, h, size_px)
