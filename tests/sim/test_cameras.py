"""Pixel <-> world round trips for both cameras, and depth-assisted projection of a known object."""

import math

import numpy as np
import pytest

from sim.generators import generate_arena
from sim.render import render_fpv, render_ids
from world.camera import FPV_PITCH_DOWN_DEG, fpv_camera, top_camera_for
from world.scene import Scene, SceneObject, Shape


def _all_pixels(cam, step=1):
    rr, cc = np.mgrid[0:cam.height:step, 0:cam.width:step]
    return np.stack([rr.ravel(), cc.ravel()], 1).astype(float)


@pytest.mark.parametrize("z", [0.0, 0.5, 1.0])
def test_top_pixel_to_world_to_pixel(z):
    cam = top_camera_for(generate_arena(0), 128)
    px = _all_pixels(cam) + np.random.default_rng(0).uniform(-0.5, 0.5, (128 * 128, 2))
    world = cam.pixel_to_plane(px, z)
    assert np.allclose(world[:, 2], z)
    back, depth = cam.project(world)
    assert (depth > 0).all()
    assert np.abs(back - px).max() <= 0.5 and np.abs(back - px).max() < 1e-6


def test_top_camera_covers_the_papers_two_metre_square():
    cam = top_camera_for(generate_arena(0), 64)
    corners = cam.pixel_to_plane(np.array([[-0.5, -0.5], [63.5, 63.5]]), 0.0)
    assert np.allclose(corners[0, :2], [-1.0, 1.0]) and np.allclose(corners[1, :2], [1.0, -1.0])


def test_fpv_pixel_depth_world_pixel_round_trip():
    scene = generate_arena(2)
    cam = fpv_camera(np.array([0.0, -1.1, 1.0]), math.pi / 2, width=128, height=85)
    _, depth = render_fpv(scene, cam)
    px = _all_pixels(cam)
    d = depth.ravel()
    ok = d > 0
    assert ok.mean() > 0.95  # the lab room closes the view: almost every pixel has a reading
    world = cam.backproject(px[ok], d[ok])
    back, z = cam.project(world)
    assert np.allclose(z, d[ok], atol=1e-6)
    assert np.abs(back - px[ok]).max() <= 0.5


def test_fpv_camera_is_pitched_down():
    cam = fpv_camera(np.zeros(3), 0.3)
    axis = cam.R_wc @ np.array([0, 0, 1.0])
    assert math.isclose(math.degrees(math.asin(-axis[2])), FPV_PITCH_DOWN_DEG, abs_tol=1e-9)
    assert math.isclose(math.atan2(axis[1], axis[0]), 0.3, abs_tol=1e-9)


def test_depth_assisted_projection_of_a_known_object_within_1cm():
    box = SceneObject(id="blue_box_0", category="blue_box", x=0.35, y=0.6, yaw=0.4, size=(0.4, 0.4, 0.4),
                      color=(30, 70, 200))
    can = SceneObject(id="water_can_0", category="water_can", shape=Shape.CYLINDER, x=-0.45, y=0.9,
                      size=(0.28, 0.28, 0.4), color=(60, 140, 210))
    scene = Scene(objects=(box, can))
    cam = fpv_camera(np.array([0.0, -0.8, 1.0]), math.pi / 2, width=128, height=85)
    _, depth = render_fpv(scene, cam)
    ids = render_ids(scene, cam)
    for k, obj in enumerate((box, can)):
        mask = ids == k
        assert mask.sum() > 30
        rc = np.argwhere(mask).astype(float)
        pts = cam.backproject(rc, depth[mask])
        # every back-projected pixel lies on the object's surface within 1 cm
        d_xy = obj.contains_xy(pts[:, :2], margin=0.01)
        assert d_xy.all()
        on_top = np.abs(pts[:, 2] - obj.top) < 0.01
        from world.occupancy import footprint_distance
        on_side = np.abs(footprint_distance(obj, pts[:, :2])) < 0.01
        assert (on_top | on_side).all()
        assert (pts[:, 2] > -0.01).all() and (pts[:, 2] < obj.top + 0.01).all()
        # the grounded point (mask centroid pixel + its depth) is the object within 1 cm of its surface
        c = np.round(rc.mean(0)).astype(int)
        assert mask[c[0], c[1]]
        p = cam.backproject(c[None].astype(float), depth[c[0], c[1]])[0]
        assert abs(footprint_distance(obj, p[None, :2])[0]) < 0.01 or abs(p[2] - obj.top) < 0.01
        assert math.hypot(p[0] - obj.x, p[1] - obj.y) < obj.radius + 0.01
