"""Hover points beside obstacles: standoffs and the onboard NMPC's safety cylinders."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.tools.scenes import arena, context, obj
from tools.navigation.visibility import in_top_view


def test_the_targets_own_cylinder_does_not_push_its_goal(detector):
    from tools.navigation.hover import outside_nmpc_cylinders

    scene = arena([obj("drawer", 1.11, 0.11, yaw=math.pi / 2, size=(0.8, 0.45, 0.9))])
    c = context(scene, detector)
    standoff = np.array([0.5, 0.1])  # 0.4 m beside the drawer's footprint, inside its own bounding cylinder
    assert np.allclose(outside_nmpc_cylinders(c, standoff, 1.0, target_xy=(1.11, 0.11)), standoff)
    assert not np.allclose(outside_nmpc_cylinders(c, standoff, 1.0), standoff)  # as a neighbour it would


def test_standoff_is_never_nearer_another_object_than_its_target(detector):
    """A low bin (under the flight altitude, so not in the flight grid) lies between the drone and a tall target:
    the nearest standoff towards the drone would hover over the bin, which anyone watching (and the scenario
    judge) would call the bin. The standoff goes beside the target instead, still clear of every obstacle."""
    import tools.navigation.hover as M
    from tools.navigation.hover import standoff_point
    from world.occupancy import footprint_distance

    scene = arena([obj("vacuum_cleaner", 0.0, 0.0, size=(0.3, 0.3, 1.0)),
                   obj("bin", 0.0, -0.62, size=(0.35, 0.35, 0.45))])
    c = context(scene, detector)
    grid = c.obstacle_map.grid(1.0, c.config.obstacle_inflation_m, c.config.grid_resolution_m)
    p = standoff_point(c, grid, (0.0, 0.0), 1.0, np.array([0.0, -1.1]))
    vac, bin_ = scene.object("vacuum_cleaner_0"), scene.object("bin_0")
    d_vac, d_bin = footprint_distance(vac, p[None])[0], footprint_distance(bin_, p[None])[0]
    assert d_vac <= d_bin - M.STANDOFF_SLACK_M, (p, d_vac, d_bin)
    assert c.config.obstacle_inflation_m + c.config.standoff_m - 0.05 <= d_vac <= 0.6
    assert grid.is_free_xy(p[None])[0]


def test_standoff_prefers_a_point_the_top_view_shows(detector):
    """A tall drawer at the edge of the top camera's 2 x 2 m view, an extinguisher in front of its face: the
    standoff at the drawer's end outside the view is a little nearer, but one inside the view is taken (the
    top-view planner can plan to it; the FPV planner only if it happens to see the point)."""
    import tools.navigation.hover as M

    scene = arena([obj("drawer", 1.15, 0.05, size=(0.8, 0.45, 1.1), yaw=math.pi / 2),
                   obj("fire_extinguisher", 0.45, 0.1, size=(0.18, 0.18, 0.6))])
    c = context(scene, detector)
    c.observe(refresh=True)
    grid = c.obstacle_map.grid(1.0, c.config.obstacle_inflation_m, c.config.grid_resolution_m)
    drone = np.array([1.2, -1.1])  # below the drawer's end
    p = M.standoff_point(c, grid, (1.15, 0.05), 1.0, drone)
    assert in_top_view(c.observation.top_camera, p[None])[0], p
    assert grid.is_free_xy(p[None])[0] and math.hypot(p[0] - 1.15, p[1] - 0.05) <= 1.0
    # without the preference the nearer point outside the view wins: the preference is what decides here
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(M, "OFF_TOP_VIEW_PENALTY_M", 0.0)
        mp.setattr(M, "OFF_TOP_VIEW_PER_M", 0.0)
        assert not in_top_view(c.observation.top_camera, M.standoff_point(c, grid, (1.15, 0.05), 1.0, drone)[None])[0]


def test_of_standoffs_outside_the_top_view_the_one_nearest_it_is_taken():
    """Scenario 3's vacuum cleaner (trial 0) stands near the top view's edge between the shelf and the bin:
    every standoff beside it is outside the view or ambiguous. The corner behind it is a little nearer, but the
    top-view planner can reach it only by a straight relay link past the target itself (so the leg would fly the A*
    fallback); a point just outside the view, a short link away, is taken."""
    import tools.navigation.hover as M
    from sim.scenario import load_scenario
    from tools.navigation.visibility import top_view_gap_m
    from tools.simulated import simulated_context

    trial = load_scenario("scenario3").trial(0)
    vac = next(o for o in trial.scene.objects if o.category == "vacuum_cleaner")
    with simulated_context(trial.scene, drone_start=tuple(trial.drone_start), drone_yaw=trial.drone_yaw,
                               fly=False) as c:
        c.observe()
        grid = c.obstacle_map.grid(1.0, c.config.obstacle_inflation_m, c.config.grid_resolution_m)
        cam = c.observation.top_camera

        def gap():
            return top_view_gap_m(cam, M.standoff_point(c, grid, (vac.x, vac.y), 1.0, trial.drone_start[:2])[None])[0]
        assert gap() <= 0.2  # the unambiguous points nearest the view lie ~0.16 m outside it
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(M, "OFF_TOP_VIEW_PER_M", 0.0)
            assert gap() > 0.3  # without the per-metre cost, the corner


def test_a_cramped_target_gets_the_clearest_hover_point_nearer_it_than_anything_else(detector):
    """A tall target ringed by low boxes 1.05 m away: no free point beside it is 0.16 m nearer it than every box,
    so the clearest one that is nearer it at all is taken (hover_goal warns); with the ring 0.75 m away there is
    none, and no point is returned (plan_mission refuses and says why) rather than one beside a box."""
    import tools.navigation.hover as M

    def ring(r):
        objs = [obj("vacuum_cleaner", 0.0, 0.0, size=(0.3, 0.3, 1.0))] + [
            obj("red_box", x, y, idx=i, size=(0.35, 0.35, 0.35))
            for i, (x, y) in enumerate(((r, 0.0), (-r, 0.0), (0.0, r), (0.0, -r)))]
        c = context(arena(objs), detector)
        grid = c.obstacle_map.grid(1.0, c.config.obstacle_inflation_m, c.config.grid_resolution_m)
        return c, M.standoff_point(c, grid, (0.0, 0.0), 1.0, np.array([0.0, -1.1]))

    c, p = ring(1.05)
    margin = M.hover_margin(c, p, (0.0, 0.0))[0]
    assert 0.0 < margin < M.STANDOFF_SLACK_M and not M.unambiguous(c, p, (0.0, 0.0))[0]
    assert ring(0.75)[1] is None


def test_a_hover_point_is_one_the_legs_own_planner_can_plan_to(detector):
    """The drawer at the top view's edge again, without the soft preference for the view: a top-view leg still
    gets a hover point inside the top view, an FPV leg one the FPV camera sees from where the drone is (not
    behind the drawer), and with no view the nearer point outside the view wins (what decided before)."""
    import tools.navigation.hover as M
    from tools.navigation.visibility import fpv_sees_goal

    scene = arena([obj("drawer", 1.15, 0.05, size=(0.8, 0.45, 1.1), yaw=math.pi / 2),
                   obj("fire_extinguisher", 0.45, 0.1, size=(0.18, 0.18, 0.6))])
    drone = np.array([0.2, -1.1])  # south-west of the drawer, facing it
    c = context(scene, detector, drone_start=(0.2, -1.1, 1.0), yaw=math.atan2(1.15, 0.95))
    c.observe(refresh=True)
    grid = c.obstacle_map.grid(1.0, c.config.obstacle_inflation_m, c.config.grid_resolution_m)
    cam = c.observation.top_camera
    assert not fpv_sees_goal(c, M.standoff_point(c, grid, (1.15, 0.05), 1.0, drone))  # in the camera's blind zone
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(M, "OFF_TOP_VIEW_PENALTY_M", 0.0)
        mp.setattr(M, "OFF_TOP_VIEW_PER_M", 0.0)
        assert not in_top_view(cam, M.standoff_point(c, grid, (1.15, 0.05), 1.0, drone)[None])[0]
        top = M.standoff_point(c, grid, (1.15, 0.05), 1.0, drone, view="top")
        assert in_top_view(cam, top[None])[0] and M.unambiguous(c, top, (1.15, 0.05))[0]
        fpv = M.standoff_point(c, grid, (1.15, 0.05), 1.0, drone, view="fpv")
        assert fpv_sees_goal(c, fpv) and M.unambiguous(c, fpv, (1.15, 0.05))[0]
