"""FPV image <-> floor geometry: projection round trip, mask of a known floor path, depth-sensed obstacles."""

import math

import numpy as np

from planners.fpv import (
    FPV_HW,
    START_PX,
    candidate_tests,
    depth_check,
    depth_occupancy,
    floor_to_image,
    image_to_floor,
    planner_camera,
)
from planners.masks import trajectory_mask


def test_image_floor_round_trip():
    cam = planner_camera((0.3, -0.2, 1.0), math.radians(40))
    rr, cc = np.mgrid[FPV_HW[0] // 2:FPV_HW[0]:3, 0:FPV_HW[1]:5]  # below the horizon
    px = np.stack([rr.ravel(), cc.ravel()], 1).astype(float)
    floor = image_to_floor(cam, px)
    assert np.isfinite(floor).all()
    back, inside = floor_to_image(cam, floor)
    assert inside.all() and np.abs(back - px).max() < 1e-6


def test_start_pixel_is_the_ground_track_ahead_of_the_drone():
    cam = planner_camera((1.0, 2.0, 1.0), 0.0)  # looking along +x
    e = image_to_floor(cam, np.array([START_PX], float))[0]
    assert 0.5 < e[0] - 1.0 < 1.0 and abs(e[1] - 2.0) < 0.05  # ~0.7 m straight ahead, on the centre line


def test_mask_projection_of_a_known_straight_path():
    # a floor line straight ahead of a yaw-0 drone projects onto the image's centre column, far points higher up
    cam = planner_camera((0.0, 0.0, 1.0), 0.0)
    xs = np.linspace(0.8, 3.0, 30)
    path = np.stack([xs, np.zeros_like(xs)], 1)
    px, inside = floor_to_image(cam, path)
    assert inside.all()
    assert np.allclose(px[:, 1], (FPV_HW[1] - 1) / 2, atol=1e-6)
    assert np.all(np.diff(px[:, 0]) < 0)  # rows decrease as the path recedes
    m = trajectory_mask(FPV_HW, px, 1)
    cols = np.flatnonzero(m.any(0))
    assert set(cols) <= {30, 31, 32, 33} and m[int(round(px[-1, 0])):int(round(px[0, 0])) + 1].any(1).all()
    # a line to the left of the drone (+y) lands in the left half of the image
    pl, ok = floor_to_image(cam, np.stack([xs, np.full_like(xs, 0.5)], 1))
    assert ok.all() and np.all(pl[:, 1] < (FPV_HW[1] - 1) / 2)


def test_resized_camera_sees_the_same_floor():
    big = planner_camera((0.0, 0.0, 1.0), 0.7)
    from world.camera import fpv_camera
    full = fpv_camera(np.array([0.0, 0.0, 1.0]), 0.7)  # 128 x 85
    small = full.resized(FPV_HW[1], FPV_HW[0])
    p = np.array([[1.5, 0.8], [2.5, 1.9]])
    a, _ = floor_to_image(small, p)
    b, _ = floor_to_image(big, p)
    assert np.abs(a - b).max() < 0.6  # 85 -> 48 rows is not an integer factor; under a pixel apart


def test_depth_obstacles_block_paths_through_a_wall():
    cam = planner_camera((0.0, 0.0, 1.0), 0.0)
    h, w = FPV_HW
    # synthetic depth: a wall 2 m ahead (x = 2) fills the image above the floor it stands on
    rr, cc = np.mgrid[0:h, 0:w]
    px = np.stack([rr.ravel(), cc.ravel()], 1).astype(float)
    rays = cam.pixel_rays(px)
    t_wall = (2.0 - cam.t_wc[0]) / rays[:, 0]
    t_floor = np.where(rays[:, 2] < 0, -cam.t_wc[2] / rays[:, 2], np.inf)
    depth = np.minimum(t_wall, t_floor).reshape(h, w).astype(np.float32)  # camera z of pixel rays is 1
    occ = depth_occupancy(depth, cam)
    floor = image_to_floor(cam, px).reshape(h, w, 2)
    near_wall = np.isfinite(floor[..., 0]) & (np.abs(floor[..., 0] - 2.0) < 0.2) & (np.abs(floor[..., 1]) < 1.0)
    assert occ[near_wall].all()
    open_floor = np.isfinite(floor[..., 0]) & (floor[..., 0] < 1.5)
    assert not occ[open_floor].any()
    check = depth_check(depth, cam, (0.0, 0.0, 1.0))
    ok_path, _ = floor_to_image(cam, np.array([[0.8, 0.0], [1.4, 0.2]]))
    bad_path, _ = floor_to_image(cam, np.array([[0.8, 0.0], [1.95, 0.0]]))
    assert check(ok_path) == "" and "obstacle" in check(bad_path)


def test_known_obstacles_join_the_depth_obstacle_map():
    """What the system knows besides the depth image (``known_blocked``: tracked obstacles, the geofence) marks
    the pixels whose floor point it rules out; the depth image's own obstacles stay marked."""
    cam = planner_camera((0.0, 0.0, 1.0), 0.0)
    h, w = FPV_HW
    depth = np.zeros((h, w), np.float32)  # no returns: the depth image knows nothing
    px = np.stack(np.mgrid[0:h, 0:w], -1).reshape(-1, 2).astype(float)
    floor = image_to_floor(cam, px).reshape(h, w, 2)
    plain = candidate_tests(depth, cam, (0.0, 0.0, 1.0))["occupancy"]
    assert np.array_equal(plain, depth_occupancy(depth, cam))
    occ = candidate_tests(depth, cam, (0.0, 0.0, 1.0), known_blocked=lambda xy: xy[:, 1] > 0.5)["occupancy"]
    on_floor = np.isfinite(floor[..., 0])
    assert np.array_equal(occ[on_floor], floor[on_floor][:, 1] > 0.5) and occ[~on_floor].all()
