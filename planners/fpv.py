"""FPV diffusion planner: the drone's forward RGB-D image -> image-plane path -> floor -> world waypoints.

Same network, schedule, samplers, decoder and training loop as the top view; only the modality differs
(4-channel RGB-D input at 48 x 64, the FPV camera's 87 x 58 deg field of view).

Masks live in the FPV image plane:
  start  ``START_PX``: where the drone's ground track enters the image (bottom row, centre). The floor point
         under it, E, lies ~0.8 m ahead of the drone; the world path is drone -> E (straight) -> ... -> goal.
  goal   the target's floor-contact pixel.
  traj   the projection onto the image of the A* floor path from E to the goal (drawn through occluders, since
         it is a function of floor geometry and the camera pose; back-projection onto the floor inverts it).
Decoding back-projects the image polyline onto the floor (z = 0) with the camera pose and lifts it to flight
altitude, starting from the drone's position.

The planner's own candidate tests (``candidate_tests``) use what the drone senses — an obstacle map from its
depth image (``depth_occupancy``: inpainted as not-trajectory while sampling, kept off by the decoder, checked)
and a clearance test on the depth points — plus the obstacles the system knows (``known_check``). Training
samples come from ``training.fpv_samples``; the benchmark judges paths against the simulator's metric occupancy
grid (``bench.judging``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from planners.config import FPV
from planners.planner import DiffusionPlanner, PlannerInputError, PlanResult
from world.camera import PinholeCamera, fpv_camera
from world.geometry import densify
from world.occupancy import DEFAULT_INFLATE_M

FPV_HW = FPV.image_hw  # (rows, cols)
START_PX = (FPV_HW[0] - 2, FPV_HW[1] // 2)
HIDDEN_GOAL_FRACTION = 0.1  # a goal pixel whose depth is this much nearer than its floor point is hidden
GOAL_OWN_OCCLUDER_M = 0.35  # ... unless what hides it stands this near the goal (the target under a hover goal)
Z_FLIGHT_M = 1.0
BAND_M = 0.3
DENSIFY_STEP_M = 0.02  # collision checks: a tenth of the inflation, so no obstacle corner slips between points


def planner_camera(position, yaw: float, **kw) -> PinholeCamera:
    """The FPV camera at the planner's input size (same field of view as the drone's camera)."""
    return fpv_camera(np.asarray(position, float), yaw, width=FPV_HW[1], height=FPV_HW[0], **kw)


def floor_to_image(camera: PinholeCamera, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) floor points -> ((N, 2) pixels, (N,) bool inside the image and in front of the camera)."""
    xy = np.atleast_2d(np.asarray(xy, float))
    px, depth = camera.project(np.concatenate([xy, np.zeros((len(xy), 1))], 1))
    return px, camera.in_image(px, depth)


def image_to_floor(camera: PinholeCamera, px: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 2) floor (x, y) (NaN for pixels above the horizon)."""
    return camera.pixel_to_plane(np.atleast_2d(np.asarray(px, float)), 0.0)[:, :2]


def depth_obstacles(depth: np.ndarray, camera: PinholeCamera, *, z_flight: float = Z_FLIGHT_M,
                    band: float = BAND_M) -> np.ndarray:
    """(M, 2) floor (x, y) of every depth pixel whose 3-D point lies in the flight band: the obstacles the drone
    senses (walls, tall furniture; not the floor, not low things it flies over)."""
    h, w = depth.shape
    rr, cc = np.mgrid[0:h, 0:w]
    px = np.stack([rr.ravel(), cc.ravel()], 1).astype(float)
    d = np.asarray(depth, float).ravel()
    ok = d > 0
    pts = camera.backproject(px[ok], d[ok])
    return pts[(pts[:, 2] >= z_flight - band) & (pts[:, 2] <= z_flight + band), :2]


def depth_occupancy(depth: np.ndarray, camera: PinholeCamera, *, z_flight: float = Z_FLIGHT_M,
                    band: float = BAND_M, inflate_m: float = DEFAULT_INFLATE_M) -> np.ndarray:
    """(H, W) bool: pixels whose floor point lies within ``inflate_m`` of a depth-sensed obstacle in the flight
    band, or that see no floor (above the horizon). From the depth image only: what the drone knows."""
    h, w = depth.shape
    rr, cc = np.mgrid[0:h, 0:w]
    px = np.stack([rr.ravel(), cc.ravel()], 1).astype(float)
    obst = depth_obstacles(depth, camera, z_flight=z_flight, band=band)
    floor = image_to_floor(camera, px)
    occ = ~np.isfinite(floor[:, 0])
    if len(obst):
        tree = cKDTree(obst)
        dist, _ = tree.query(np.nan_to_num(floor, nan=1e6), distance_upper_bound=inflate_m)
        occ |= np.isfinite(dist)
    return occ.reshape(h, w)


SENSING_MARGIN_M = 0.05  # depth sees only front faces and pixels are ~0.1 m wide at 3 m: prefer a little more


def depth_check(depth: np.ndarray, camera: PinholeCamera, position, *, inflate_m: float = DEFAULT_INFLATE_M,
                margin_m: float | None = None):
    """A candidate test for ``DiffusionPlanner.plan(check=...)``: the world path (drone -> back-projected
    image path) must keep ``inflate_m`` from every depth-sensed obstacle point. With ``margin_m``, returns the
    pair (check, prefer) where prefer(path) says the path keeps ``inflate_m + margin_m``."""
    obst = depth_obstacles(depth, camera)
    tree = cKDTree(obst) if len(obst) else None

    def clearance(path_px: np.ndarray) -> float:
        """Distance [m] from the world path to the nearest sensed obstacle point; NaN above the horizon."""
        floor = image_to_floor(camera, path_px)
        if not np.isfinite(floor).all():
            return float("nan")
        if tree is None:
            return float("inf")
        dense = densify(np.concatenate([np.asarray(position, float)[None, :2], floor]), DENSIFY_STEP_M)
        return float(tree.query(dense)[0].min())

    def prefer(path_px: np.ndarray) -> bool:
        return clearance(path_px) >= inflate_m + (margin_m or 0.0)

    def check(path_px: np.ndarray) -> str:
        c = clearance(path_px)
        if np.isnan(c):
            return "path runs above the horizon"
        return "passes within the inflation radius of a sensed obstacle" if c <= inflate_m else ""

    return check if margin_m is None else (check, prefer)


def candidate_tests(depth: np.ndarray, camera: PinholeCamera, position, *,
                    known_check: Callable[[np.ndarray], str] | None = None,
                    known_blocked: Callable[[np.ndarray], np.ndarray] | None = None,
                    z_flight: float = Z_FLIGHT_M) -> dict:
    """The keyword arguments of ``DiffusionPlanner.plan`` that hold an FPV plan to what the drone knows (the same
    for ``plan_world`` and the benchmark): ``occupancy`` = ``depth_occupancy``, plus the pixels whose floor point
    ``known_blocked`` (floor (N, 2) -> (N,) bool: known obstacles, the geofence) rules out (the network sees it,
    the sampler inpaints it as not-trajectory, the decoder keeps off it, the result is checked against it),
    ``check`` = the depth clearance test plus ``known_check`` on the candidate's world path (tracked obstacles /
    map), ``prefer`` = a little more clearance from the depth."""
    occupancy = depth_occupancy(depth, camera, z_flight=z_flight)
    if known_blocked is not None:
        h, w = depth.shape
        rr, cc = np.mgrid[0:h, 0:w]
        floor = image_to_floor(camera, np.stack([rr.ravel(), cc.ravel()], 1).astype(float))
        seen = np.isfinite(floor[:, 0])  # pixels above the horizon are occupied already
        known = np.zeros(h * w, bool)
        known[seen] = np.asarray(known_blocked(floor[seen]), bool)
        occupancy |= known.reshape(h, w)
    sensed, prefer = depth_check(depth, camera, position, margin_m=SENSING_MARGIN_M)
    check = sensed
    if known_check is not None:
        def check(path_px: np.ndarray) -> str:
            return sensed(path_px) or known_check(FPVPlanner.to_world(path_px, camera, position=position,
                                                                      z_flight=z_flight))
    return {"occupancy": occupancy, "check": check, "prefer": prefer}


# ---- the planner -----------------------------------------------------------------------------------------------
class FPVPlanner(DiffusionPlanner):
    """``plan(rgb, START_PX, goal_px, depth=...)`` in the FPV image; ``plan_world`` does the whole round trip."""

    start_px = START_PX

    def plan_world(self, rgb, depth, camera: PinholeCamera, goal_xy, *, position=None, z_flight: float = Z_FLIGHT_M,
                   known_check: Callable[[np.ndarray], str] | None = None,
                   known_blocked: Callable[[np.ndarray], np.ndarray] | None = None,
                   **kw) -> tuple[PlanResult, np.ndarray]:
        """Plan from the drone to a floor goal (x, y) it sees.

        rgb (h, w, 3) uint8 and depth (h, w) metres from ``camera`` (any size; resized to the planner's);
        position: the drone's (x, y, z), default the camera centre. known_check: the obstacles the system knows
        besides what the depth image shows (tracked obstacles / map), as the top-view planner gets them:
        (K, 3) world waypoints -> '' or why the candidate is rejected; candidates pass it and the depth check.
        known_blocked: the same knowledge as floor points (N, 2) -> (N,) bool, which joins the depth image's
        obstacle map (``candidate_tests``), so samples are steered off it rather than only rejected.
        Returns (result, (K, 3) waypoints at ``z_flight`` starting at the drone, empty when planning failed).
        """
        import cv2

        rgb, depth = np.asarray(rgb), np.asarray(depth, np.float32)
        if (rgb.shape[0], rgb.shape[1]) != self.image_hw:
            rgb = cv2.resize(rgb, self.image_hw[::-1], interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, self.image_hw[::-1], interpolation=cv2.INTER_NEAREST)
            camera = camera.resized(self.image_hw[1], self.image_hw[0])
        gpx, inside = floor_to_image(camera, np.asarray(goal_xy, float)[None, :2])
        if not inside[0]:
            gx, gy = (float(v) for v in np.asarray(goal_xy, float)[:2])
            raise PlannerInputError(f"goal ({gx:.2f}, {gy:.2f}) is not in the FPV camera's view; turn towards it or "
                                    "use the top-view planner")
        gr, gc = (int(v) for v in np.clip(np.rint(gpx[0]), 0, np.array(self.image_hw) - 1))
        floor_depth = float(camera.world_to_camera(np.array([[*np.asarray(goal_xy, float)[:2], 0.0]]))[0, 2])
        hidden = bool(np.isfinite(depth[gr, gc]) and depth[gr, gc] < (1 - HIDDEN_GOAL_FRACTION) * floor_depth)
        if hidden:  # by what? What stands at the goal itself (a low target the drone hovers over) is no reason
            seen = camera.backproject(np.array([[gr, gc]], float), depth[gr, gc:gc + 1])[0]
            hidden = np.hypot(*(seen[:2] - np.asarray(goal_xy, float)[:2])) > GOAL_OWN_OCCLUDER_M
        if hidden:
            # the training data has no hidden goals (``training.fpv_samples`` skips them): the planner draws paths
            # to floor it sees
            raise PlannerInputError(f"the goal's floor point is hidden behind something {depth[gr, gc]:.2f} m "
                                    f"away in the FPV image (the floor there is {floor_depth:.2f} m away); use the "
                                    "top-view planner or fly where the FPV camera sees it")
        pos = camera.t_wc if position is None else np.asarray(position, float)
        tests = candidate_tests(depth, camera, pos, known_check=known_check, known_blocked=known_blocked,
                                z_flight=z_flight)
        res = self.plan(rgb, self.start_px, gpx[0], depth=depth, **tests, **kw)
        if not res.success:
            return res, np.zeros((0, 3))
        return res, self.to_world(res.path_px, camera, position=pos, z_flight=z_flight)

    @staticmethod
    def to_world(path_px: np.ndarray, camera: PinholeCamera, *, position, z_flight: float = Z_FLIGHT_M) -> np.ndarray:
        """(K, 2) image path -> (K + 1, 3) waypoints: the drone's position, then the path on the floor lifted
        to ``z_flight``."""
        floor = image_to_floor(camera, path_px)
        floor = floor[np.isfinite(floor[:, 0])]
        pts = np.concatenate([np.asarray(position, float)[None, :2], floor])
        return np.concatenate([pts, np.full((len(pts), 1), z_flight)], 1)
