"""bench/judging.py: the detector benchmark's query set and the FPV judge on a known grid."""

from __future__ import annotations

import numpy as np
import pytest

from bench.judging import grounding_queries


def test_grounding_queries_count_the_border_unless_asked_not_to_and_refuse_old_renders():
    d = {"top_img": np.array([0, 0, 1]), "top_box": np.zeros((3, 4), np.float32), "top_cat": np.array([0, 1, 0]),
         "top_px": np.array([500, 500, 10]), "top_vis": np.array([0.3, 0.9, 1.0], np.float32),
         "top_inframe": np.array([0.4, 1.0, 1.0], np.float32)}
    # instance 0 is 30 % visible (75 % of the part inside the frame); instance 2 is too small
    assert [(i, c) for i, c, _ in grounding_queries(d, "top", ["a", "b"])] == [(0, "b")]
    assert [(i, c) for i, c, _ in grounding_queries(d, "top", ["a", "b"], border_hides=False)] == [(0, "a"), (0, "b")]
    old = {k: v for k, v in d.items() if k != "top_inframe"}
    with pytest.raises(ValueError, match="rebuild"):
        grounding_queries(old, "top", ["a", "b"])


def test_the_fpv_judge_reads_the_metric_grid_and_the_goal_distance():
    from bench.judging import FPVWorld, judge_world
    from planners.fpv import floor_to_image, planner_camera
    from training.fpv_samples import label_grid
    from world.scene import Arena, Scene, SceneObject

    box = SceneObject(id="box_0", category="cabinet", x=1.2, y=0.0, size=(0.4, 0.4, 1.5))
    scene = Scene(kind="house", arena=Arena(xmin=-3, xmax=3, ymin=-3, ymax=3), objects=(box,))
    pos = np.array([-0.5, 0.0, 1.0])
    world = FPVWorld(camera=planner_camera(pos, 0.0), grid=label_grid(scene), goal_xy=np.array([2.2, 0.0]),
                     position=pos, astar_world_m=3.0)

    def judged(*floor_xy):
        px, inside = floor_to_image(world.camera, np.array(floor_xy, float))
        assert inside.all()
        return judge_world(px, world)

    around = judged((0.3, 0.0), (1.2, 0.8), (2.2, 0.0))
    assert around.ok and around.why == "" and around.ratio > 1.0 and around.clear > 0
    assert judged((0.3, 0.0), (2.2, 0.0)).why == "collides"  # straight through the box
    assert judged((0.3, 0.0), (1.2, 0.8), (2.2, 0.6)).why.startswith("ends 0.60 m")
    assert not judge_world(None, world).ok
