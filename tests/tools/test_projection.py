"""Projection accuracy against the known objects: top view via the known camera height, FPV via depth + pose,
and association with motion capture. Boxes come from the renderer's ids here (to test the geometry alone) and
from the detector (to test the chain)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.tools.scenes import arena, context, obj
from tools.grounding import ground
from tools.projection import associate, project_fpv, project_top
from tools.schemas import GroundInput, TrackedObjectInfo


@pytest.fixture(scope="module")
def scene():
    return arena([obj("blue_box", -0.3, 0.0, yaw=0.4, size=(0.4, 0.4, 0.4)),
                  obj("fire_extinguisher", 0.45, 0.2, size=(0.18, 0.18, 0.6)),
                  obj("heater", 0.2, 0.75, yaw=0.2, size=(0.6, 0.22, 0.6)),
                  obj("landing_site", -0.6, -0.55)])


@pytest.fixture(scope="module")
def obs(scene):
    from sim.world import SimWorld

    return SimWorld(scene, seed=1).observe(np.array([0.0, -1.1, 1.0, math.pi / 2]), 0.0)


def _gt_box(scene, camera, object_id):
    from sim.render import render_ids
    from training.detector_dataset import boxes_from_ids

    ids = render_ids(scene, camera)
    k = [o.id for o in scene.objects].index(object_id)
    return next(b for i, b, _ in boxes_from_ids(ids, len(scene.objects)) if i == k)


@pytest.mark.parametrize("object_id", ["blue_box_0", "fire_extinguisher_0"])
def test_fpv_depth_assisted_within_5cm(scene, obs, object_id):
    o = scene.object(object_id)
    p = project_fpv(obs.fpv_camera, obs.fpv_depth, _gt_box(scene, obs.fpv_camera, object_id))
    assert math.hypot(p[0] - o.x, p[1] - o.y) <= 0.05


@pytest.mark.parametrize("object_id", ["blue_box_0", "fire_extinguisher_0", "heater_0", "landing_site_0"])
def test_top_known_height_within_paper_range(scene, obs, object_id):
    o = scene.object(object_id)
    box = _gt_box(scene, obs.top_camera, object_id)
    p = project_top(obs.top_camera, (0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])), o.category)
    assert math.hypot(p[0] - o.x, p[1] - o.y) <= 0.2  # the paper: 0.2-0.4 m from the VICON objects


def test_top_floor_plane_alone_is_worse_for_tall_objects(scene, obs):
    """Why the category height prior: the floor plane alone misplaces a tall object leaning in the image."""
    o = scene.object("heater_0")
    box = _gt_box(scene, obs.top_camera, "heater_0")
    c = (0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]))
    with_prior = project_top(obs.top_camera, c, "heater")
    floor = project_top(obs.top_camera, c, None)
    assert math.hypot(with_prior[0] - o.x, with_prior[1] - o.y) < math.hypot(floor[0] - o.x, floor[1] - o.y)


def test_association_nearest_within_radius():
    tracked = [TrackedObjectInfo(id="a", category="blue_box", position=(0.0, 0.0, 0.2)),
               TrackedObjectInfo(id="b", category="black_box", position=(0.3, 0.0, 0.2)),
               TrackedObjectInfo(id="c", category="blue_box", position=(2.0, 0.0, 0.2))]
    o, d = associate(np.array([0.25, 0.0, 0.0]), tracked, 0.5)
    assert o.id == "b" and d == pytest.approx(0.05)
    o, d = associate(np.array([0.25, 0.0, 0.0]), tracked, 0.5, category="blue_box")
    assert o.id == "a"  # in range and of the grounded category wins
    o, d = associate(np.array([1.2, 0.0, 0.0]), tracked, 0.5)
    assert o is None and d == pytest.approx(0.8)


def test_ground_tool_projects_and_associates(scene, detector):
    ctx = context(scene, detector)
    out = {}
    for target, view, oid in [("blue box", "fpv", "blue_box_0"), ("extinguisher", "fpv", "fire_extinguisher_0"),
                              ("blue box", "top", "blue_box_0"), ("heater", "top", "heater_0"),
                              ("landing pad", "top", "landing_site_0")]:
        g = ground(ctx, GroundInput(target=target, view=view))
        c = g.candidates[0]
        o = scene.object(oid)
        err = math.hypot(c.world[0] - o.x, c.world[1] - o.y)
        out[(target, view)] = err
        assert c.tracked_object_id == oid, (target, view, c)
        assert err <= (0.08 if view == "fpv" else 0.3), (target, view, err)
    assert max(out[k] for k in out if k[1] == "fpv") <= 0.08
