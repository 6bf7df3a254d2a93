"""The committed weights load and plan simple scenes validly (skipped, with the reason, only if absent)."""


import numpy as np
import pytest

from planners import load_planner, weights_path
from world.scene import Arena, Scene, SceneObject, Wall


def _need(name):
    if not weights_path(name).exists():
        pytest.skip(f"no committed {name} weights at {weights_path(name)}; train with "
                    f"`agentic-diffusion train --planner {name} --export`")
    return load_planner(name)


def _two_rooms() -> Scene:
    """6 x 6 m, split by a wall at x = 0 with a 1.2 m doorway at y in [-0.6, 0.6]."""
    outer = tuple(Wall(x0=a, y0=b, x1=c, y1=d) for a, b, c, d in
                  ((-3, -3, 3, -3), (3, -3, 3, 3), (3, 3, -3, 3), (-3, 3, -3, -3)))  # closed, as generated houses
    walls = outer + (Wall(x0=0, y0=-3, x1=0, y1=-0.65), Wall(x0=0, y0=0.65, x1=0, y1=3))
    box = SceneObject(id="cabinet_0", category="cabinet", x=-1.6, y=1.6, size=(0.8, 0.6, 1.4), color=(120, 90, 60))
    return Scene(kind="house", arena=Arena(xmin=-3, xmax=3, ymin=-3, ymax=3), walls=walls, objects=(box,),
                 floor_material="wood", floor_color=(170, 130, 90))


def test_topview_weights_plan_through_a_doorway():
    from sim.render import render_top
    from world.camera import top_camera_for
    from world.occupancy import image_occupancy

    planner = _need("topview")
    scene = _two_rooms()
    cam = top_camera_for(scene, size_px=planner.size)
    image = render_top(scene, cam)
    occ = image_occupancy(scene, cam)
    res, wp = planner.plan_world(image, cam, (-1.8, -1.5), (1.8, 1.5), occupancy=occ)
    assert res.success, [c.reason for c in res.candidates]
    p = res.path_px
    rc = np.rint(p).astype(int)
    assert not occ[rc[:, 0], rc[:, 1]].any()
    door_cols = np.abs(cam.pixel_to_plane(p, 0.0)[:, 0]) < 0.1
    assert door_cols.any()
    crossing = cam.pixel_to_plane(p[door_cols], 0.0)
    assert np.all(np.abs(crossing[:, 1]) < 0.6)  # it crosses the wall line through the doorway
    assert np.hypot(*(wp[0, :2] - (-1.8, -1.5))) < 0.2 and np.hypot(*(wp[-1, :2] - (1.8, 1.5))) < 0.2
    assert np.allclose(wp[:, 2], 1.0)
    # the network is given the map but still reads the walls from the pixels: with an empty map (blind) it finds
    # the doorway too (the map then only checks the result)
    blind, _ = planner.plan_world(image, cam, (-1.8, -1.5), (1.8, 1.5), occupancy=occ, decode_around_obstacles=False)
    assert blind.success, [c.reason for c in blind.candidates]


def test_fpv_weights_plan_to_a_visible_goal():
    from planners.fpv import planner_camera
    from sim.render import render_fpv
    from world.occupancy import occupancy_grid

    planner = _need("fpv")
    outer = tuple(Wall(x0=a, y0=b, x1=c, y1=d) for a, b, c, d in
                  ((-3, -3, 3, -3), (3, -3, 3, 3), (3, 3, -3, 3), (-3, 3, -3, -3)))
    scene = Scene(kind="house", arena=Arena(xmin=-3, xmax=3, ymin=-3, ymax=3), walls=outer,
                  objects=(SceneObject(id="box_0", category="cabinet", x=1.4, y=0.0, size=(0.5, 0.5, 1.5),
                                       color=(40, 60, 160)),), floor_material="wood", floor_color=(170, 130, 90))
    pos = np.array([-0.5, 0.0, 1.0])
    cam = planner_camera(pos, 0.0)
    rgb, depth = render_fpv(scene, cam)
    goal = np.array([2.2, 0.6])  # behind-left of the box, in view
    res, wp = planner.plan_world(rgb, depth, cam, goal, position=pos)
    assert res.success, [c.reason for c in res.candidates]
    assert np.allclose(wp[0], pos) and np.hypot(*(wp[-1, :2] - goal)) < 0.2
    grid = occupancy_grid(scene, z_flight=1.0, resolution_m=0.05, inflate_m=0.25)
    from planners.fpv import DENSIFY_STEP_M
    from world.geometry import densify
    dense = densify(wp[:, :2], DENSIFY_STEP_M)
    cells = grid.world_to_cell(dense)
    assert grid.free[cells[:, 0], cells[:, 1]].all()


def test_fpv_refuses_a_goal_hidden_behind_an_obstacle():
    """The FPV planner draws paths to floor it sees (its training goals are all visible): a goal whose floor
    point the depth image shows covered by a cabinet is refused with the reason, not planned blind."""
    from planners.fpv import planner_camera
    from planners.planner import PlannerInputError
    from sim.render import render_fpv

    planner = _need("fpv")
    scene = Scene(kind="house", arena=Arena(xmin=-3, xmax=3, ymin=-3, ymax=3),
                  objects=(SceneObject(id="box_0", category="cabinet", x=1.2, y=0.0, size=(0.5, 0.8, 1.5),
                                       color=(40, 60, 160)),), floor_material="wood", floor_color=(170, 130, 90))
    pos = np.array([-0.5, 0.0, 1.0])
    cam = planner_camera(pos, 0.0)
    rgb, depth = render_fpv(scene, cam)
    with pytest.raises(PlannerInputError, match="hidden behind"):
        planner.plan_world(rgb, depth, cam, (1.8, 0.0), position=pos)  # right behind the cabinet
    res, _ = planner.plan_world(rgb, depth, cam, (0.7, 0.0), position=pos)  # in front of it: planned
    assert res.candidates


def test_fpv_plans_to_a_goal_over_a_low_target():
    """A hover goal over a low target (a water can the drone flies over) has its floor point covered by the target
    itself: that is no reason to refuse (GOAL_OWN_OCCLUDER_M); the same can 0.6 m in front of the goal is."""
    from planners.fpv import planner_camera
    from planners.planner import PlannerInputError
    from sim.render import render_fpv

    planner = _need("fpv")
    pos = np.array([-0.5, 0.0, 1.0])
    cam = planner_camera(pos, 0.0)

    def can_at(x):
        return Scene(kind="house", arena=Arena(xmin=-3, xmax=3, ymin=-3, ymax=3), floor_material="wood",
                     floor_color=(170, 130, 90), objects=(SceneObject(
                         id="can_0", category="water_can", x=x, y=0.0, size=(0.5, 0.5, 0.4), color=(40, 160, 60)),))
    rgb, depth = render_fpv(can_at(1.2), cam)
    res, _ = planner.plan_world(rgb, depth, cam, (1.2, 0.0), position=pos)  # over the can: planned
    assert res.candidates
    rgb, depth = render_fpv(can_at(0.6), cam)
    with pytest.raises(PlannerInputError, match="hidden behind"):
        planner.plan_world(rgb, depth, cam, (1.2, 0.0), position=pos)  # behind a can that stands elsewhere


def test_fpv_candidates_must_pass_the_known_obstacle_check():
    """``known_check`` (the obstacles the system knows besides the depth image) sees each candidate's world path
    from the drone and can reject it, as the top view's occupancy does."""
    from planners.fpv import planner_camera
    from sim.render import render_fpv

    planner = _need("fpv")
    scene = Scene(kind="house", arena=Arena(xmin=-3, xmax=3, ymin=-3, ymax=3), objects=(),
                  floor_material="wood", floor_color=(170, 130, 90))
    pos = np.array([-0.5, 0.0, 1.0])
    cam = planner_camera(pos, 0.0)
    rgb, depth = render_fpv(scene, cam)
    seen = []

    def refuse(world):
        seen.append(world)
        return "crosses a tracked obstacle"

    res, wp = planner.plan_world(rgb, depth, cam, (1.5, 0.3), position=pos, known_check=refuse)
    assert not res.success and len(wp) == 0 and seen
    assert all(np.allclose(w[0], pos) for w in seen)  # world paths start at the drone
    assert {c.reason for c in res.candidates if c.path_px is not None} == {"crosses a tracked obstacle"}


def test_loaded_planners_sample_with_the_code_policy_and_the_trained_schedule():
    """Sampling (candidates, steps, ...) is inference policy from planners.config; T stays the checkpoint's."""
    import torch

    from planners.config import FPV, TOPVIEW

    for name, cfg in (("topview", TOPVIEW), ("fpv", FPV)):
        planner = _need(name)
        stored = torch.load(weights_path(name), map_location="cpu", weights_only=False)["config"]["sampling"]
        assert planner.cfg.sampling.candidates == cfg.sampling.candidates
        assert planner.cfg.sampling.T == stored["T"] == planner.schedule.T
