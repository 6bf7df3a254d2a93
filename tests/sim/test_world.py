"""SimWorld: the sensor interface (both cameras + mocap) and the scene show command."""

import math

import cv2
import numpy as np

from sim import show
from sim.generators import generate_arena
from sim.mocap import MotionCapture
from sim.render import DomainRandomization, render_ids
from sim.world import SimWorld, drone_marker


def test_observe_shapes_units_and_pose():
    w = SimWorld(generate_arena(0), seed=1, randomization=DomainRandomization(), top_size_px=96)
    yaw = math.pi / 2
    state = np.array([0.0, -1.1, 1.0, 0, 0, 0, math.cos(yaw / 2), 0, 0, math.sin(yaw / 2), 0, 0, 0])
    ob = w.observe(state, 0.2)
    assert ob.top_rgb.shape == (96, 96, 3) and ob.top_rgb.dtype == np.uint8
    assert ob.fpv_rgb.shape == (85, 128, 3) and ob.fpv_depth.shape == (85, 128)
    assert ob.fpv_depth.dtype == np.float32 and 0 < np.median(ob.fpv_depth[ob.fpv_depth > 0]) < 6
    assert math.isclose(ob.drone_yaw, yaw, abs_tol=1e-9) and ob.mocap is not None
    assert np.allclose(ob.fpv_camera.t_wc, [0.0, -1.1 + 0.06, 1.0])
    # frames differ only by sensor noise from one time to the next (same lighting within an episode)
    ob2 = w.observe(state, 0.4)
    diff = np.abs(ob.fpv_rgb.astype(int) - ob2.fpv_rgb).mean()
    assert 0 < diff < 12


def test_drone_is_visible_in_the_top_view():
    w = SimWorld(generate_arena(0), top_size_px=128)
    p = np.array([0.3, -0.2, 1.0])
    ids = render_ids(w.scene, w.top_camera, extra_objects=(drone_marker(p, 0.0),))
    (rc,), _ = w.top_camera.project(p[None])
    assert ids[int(round(rc[0])), int(round(rc[1]))] == len(w.scene.objects)


def test_dropout_propagates_to_observation_and_objects_stay_tracked():
    w = SimWorld(generate_arena(0), mocap=MotionCapture(0, dropouts=[(1.0, 2.0)]))
    assert w.observe(np.array([0, -1.1, 1.0, 0.0]), 1.5).mocap is None
    assert len(w.tracked_objects(1.5)) >= 4


def test_scene_show_writes_pngs(tmp_path):
    import argparse

    parser = argparse.ArgumentParser()
    show.add_arguments(parser)
    for kind in ("arena", "house"):
        args = parser.parse_args(["--seed", "2", "--out", str(tmp_path / kind), "--kind", kind, "--top-px", "96",
                                  "--fpv-size", "96x64", "--supersample", "1"])
        assert show.run(args) == 0
        for name, shape in (("top.png", (96, 96, 3)), ("fpv.png", (64, 96, 3)), ("fpv_depth.png", (64, 96, 3)),
                            ("occupancy.png", (96, 96, 3)), ("ids.png", (96, 96, 3))):
            img = cv2.imread(str(tmp_path / kind / name))
            assert img is not None and img.shape == shape and img.std() > 5
        assert (tmp_path / kind / "scene.json").stat().st_size > 100
