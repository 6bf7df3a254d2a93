"""Mission planning: order (explicit words vs FPV-first + shortest), validation and refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.tools.scenes import arena, context, obj
from tools.errors import UnknownId
from tools.execute import execute_mission
from tools.mission import explicit_order, has_order_words, plan_mission
from tools.schemas import ExecuteMissionInput, LegRequest, PlanMissionInput
from tools.trajectory import in_top_view


@pytest.fixture(scope="module")
def ctx(views_scene, detector):
    return context(views_scene, detector)


def legs(*names):
    return [LegRequest(target=n) for n in names]


def test_order_words():
    assert has_order_words("go to the drawer first, then the blue box")
    assert not has_order_words("find the drawer and the blue box")
    assert explicit_order(["blue box", "drawer"], "find the blue box, but first the drawer") == [1, 0]
    assert explicit_order(["drawer", "blue box"], "the drawer, then the blue box") == [0, 1]


def test_auto_order_puts_fpv_legs_first(ctx):
    out = plan_mission(ctx, PlanMissionInput(targets=legs("yellow box", "blue box"),
                                             instruction="find the yellow box and the blue box"))
    assert out.accepted and out.plan_id
    assert [leg.target for leg in out.legs] == ["blue box", "yellow box"]
    assert [leg.view for leg in out.legs] == ["fpv", "top"]
    assert [leg.planner for leg in out.legs] == ["fpv", "topview"]
    assert "FPV legs first" in out.order_reason
    for leg in out.legs:
        assert leg.tracked_object_id is not None and leg.goal_world[2] == pytest.approx(1.0)


def test_explicit_order_is_kept(ctx):
    out = plan_mission(ctx, PlanMissionInput(targets=legs("yellow box", "blue box"),
                                             instruction="first the yellow box, then the blue box"))
    assert out.accepted and [leg.target for leg in out.legs] == ["yellow box", "blue box"]
    assert "order words" in out.order_reason


def test_goal_inside_obstacle_gets_a_standoff(ctx, views_scene):
    out = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="drawer", view="top")]))
    assert out.accepted
    leg = out.legs[0]
    assert leg.standoff_applied
    grid = ctx.obstacle_map.grid(1.0, ctx.config.obstacle_inflation_m)
    assert grid.is_free_xy(np.array([leg.goal_world[:2]]))[0]
    d = views_scene.object("drawer_0")
    assert math.hypot(leg.goal_world[0] - d.x, leg.goal_world[1] - d.y) < 1.2


def test_refusals(ctx):
    out = plan_mission(ctx, PlanMissionInput(targets=legs("spaceship")))
    assert not out.accepted and out.plan_id is None and "rephrase" in out.refusal
    out = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="blue box", grounding_id="g999999")]))
    assert not out.accepted and "ground" in out.refusal
    out = plan_mission(ctx, PlanMissionInput(targets=legs("heater")))  # not in the scene
    assert not out.accepted and "threshold" in out.refusal
    with pytest.raises(UnknownId):
        execute_mission(ctx, ExecuteMissionInput(plan_id="plan-forged"))


def test_refuses_goal_outside_geofence(detector):
    scene = arena([obj("blue_box", 1.42, 0.0, size=(0.35, 0.35, 0.35))])
    c = context(scene, detector, drone_start=(0.3, 0.0, 1.0), yaw=0.0)
    out = plan_mission(c, PlanMissionInput(targets=[LegRequest(target="blue box", view="fpv")]))
    assert not out.accepted and "geofence" in out.refusal


def test_refuses_unreachable_goal(detector):
    from world.scene import Wall

    scene = arena([obj("blue_box", 0.0, 0.7, size=(0.4, 0.4, 0.4))],
                  walls=[Wall(x0=-1.6, y0=0.2, x1=1.6, y1=0.2, thickness=0.1, height=1.3)])
    c = context(scene, detector)
    out = plan_mission(c, PlanMissionInput(targets=[LegRequest(target="blue box", view="top")]))
    assert not out.accepted and "no collision-free route" in out.refusal


def test_landing_site_leg_carries_land_and_goes_last(detector):
    scene = arena([obj("landing_site", 0.5, 0.35, idx=1, size=(0.7, 0.7, 0.01)),
                   obj("blue_box", -0.4, 0.2, size=(0.4, 0.4, 0.4))])
    c = context(scene, detector)
    out = plan_mission(c, PlanMissionInput(targets=legs("landing pad", "blue box"),
                                           instruction="find the landing pad and the blue box"))
    assert out.accepted, out.refusal
    assert [leg.target for leg in out.legs] == ["blue box", "landing pad"]
    assert [leg.action for leg in out.legs] == ["none", "land"]
    assert out.legs[1].tracked_object_id == "landing_site_1"
    out = plan_mission(c, PlanMissionInput(targets=[LegRequest(target="landing pad", action="none")]))
    assert out.accepted and out.legs[0].action == "none"
    # an instruction that asks to land lands at its last target
    out = plan_mission(c, PlanMissionInput(targets=legs("blue box"), instruction="fly to the blue box and land"))
    assert out.accepted and out.legs[0].action == "land"
    out = plan_mission(c, PlanMissionInput(targets=legs("blue box"), instruction="fly to the blue box"))
    assert out.accepted and out.legs[0].action == "none"


def _fake_grounding(c, phrase: str, category: str, on_obj):
    """A grounding whose box landed on ``on_obj`` (another object), as a confused detector would give."""
    from tools.context import GroundingRecord
    from tools.schemas import GroundedCandidate, PixelBox

    gid = c.new_grounding_id()
    cand = GroundedCandidate(grounding_id=gid, phrase=phrase, category=category, score=0.5,
                             box=PixelBox(row_min=10, col_min=10, row_max=20, col_max=20), goal_px=(15, 15),
                             world=(on_obj.x, on_obj.y, 0.0), tracked_object_id=on_obj.id,
                             tracked_category=on_obj.category, association_distance_m=0.02)
    c.groundings[gid] = GroundingRecord(cand, "top", c.observation_id, tuple(c.drone_state().position))
    return gid


def test_grounding_on_the_wrong_tracked_object_is_corrected(ctx, views_scene):
    """'drawer' grounded on the blue box: the plan uses the detection that is the tracked drawer instead."""
    gid = _fake_grounding(ctx, "drawer", "drawer", views_scene.object("blue_box_0"))
    out = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="drawer", view="top", grounding_id=gid)]))
    assert out.accepted, out.refusal
    assert out.legs[0].tracked_object_id == "drawer_0"
    assert out.legs[0].grounding_id != gid
    assert any("blue_box" in w and "rejected" in w for w in out.warnings), out.warnings


def test_grounding_on_the_wrong_tracked_object_is_refused_without_a_match(detector):
    scene = arena([obj("blue_box", -0.2, 0.1, size=(0.4, 0.4, 0.4))])
    c = context(scene, detector)
    gid = _fake_grounding(c, "drawer", "drawer", scene.object("blue_box_0"))
    out = plan_mission(c, PlanMissionInput(targets=[LegRequest(target="drawer", view="top", grounding_id=gid)]))
    assert not out.accepted and out.plan_id is None
    assert "blue_box" in out.refusal and "rephrase" in out.refusal


def test_goal_is_moved_out_of_the_controllers_obstacle_cylinders(detector):
    """The NMPC's obstacle cylinders cover a little free floor beside a shelf: a goal there would stall the leg,
    so plan_mission moves it just outside the NMPC's safe radius. The cylinders hug the shelf (a row of four),
    so a briefcase standing half a metre in front of it keeps its own goal (one bounding cylinder of r = 0.63 m
    swallowed it and pushed its goal off towards the neighbours)."""
    from control.obstacles import ObstacleCostConfig
    from tools.mission import outside_nmpc_cylinders

    scene = arena([obj("shelf", -0.07, 0.23, size=(1.2, 0.35, 1.1)),
                   obj("briefcase", -0.46, -0.49, size=(0.46, 0.14, 0.34))])
    c = context(scene, detector)
    shelf = [g for g in c.obstacle_map.cylinder_groups() if g[0][3] > 1.0][0]
    assert len(shelf) == 4
    need = shelf[0][2] + ObstacleCostConfig().inflation

    def inside(p):
        return min(math.hypot(p[0] - cx, p[1] - cy) for cx, cy, _, _ in shelf) < need

    front = np.array([-0.07, -0.15])  # 0.2 m in front of the shelf's face
    assert inside(front)
    p = outside_nmpc_cylinders(c, front, 1.0)
    assert not inside(p) and np.hypot(*(p - front)) < 0.3
    assert np.allclose(outside_nmpc_cylinders(c, np.array([0.9, -0.9]), 1.0), [0.9, -0.9])  # far: unchanged
    out = plan_mission(c, PlanMissionInput(targets=[LegRequest(target="briefcase", view="top")]))
    assert out.accepted, out.refusal
    leg = out.legs[0]
    assert not inside(leg.goal_world)
    assert math.hypot(leg.goal_world[0] - leg.target_world[0], leg.goal_world[1] - leg.target_world[1]) < 0.35


def test_the_targets_own_cylinder_does_not_push_its_goal(detector):
    from tools.mission import outside_nmpc_cylinders

    scene = arena([obj("drawer", 1.11, 0.11, yaw=math.pi / 2, size=(0.8, 0.45, 0.9))])
    c = context(scene, detector)
    standoff = np.array([0.5, 0.1])  # 0.4 m beside the drawer's footprint, inside its own bounding cylinder
    assert np.allclose(outside_nmpc_cylinders(c, standoff, 1.0, target_xy=(1.11, 0.11)), standoff)
    assert not np.allclose(outside_nmpc_cylinders(c, standoff, 1.0), standoff)  # as a neighbour it would


def test_standoff_is_never_nearer_another_object_than_its_target(detector):
    """A low bin (under the flight altitude, so not in the flight grid) lies between the drone and a tall target:
    the nearest standoff towards the drone would hover over the bin, which anyone watching (and the scenario
    judge) would call the bin. The standoff goes beside the target instead, still clear of every obstacle."""
    from tools.mission import standoff_point
    from world.occupancy import footprint_distance

    scene = arena([obj("vacuum_cleaner", 0.0, 0.0, size=(0.3, 0.3, 1.0)),
                   obj("bin", 0.0, -0.62, size=(0.35, 0.35, 0.45))])
    c = context(scene, detector)
    grid = c.obstacle_map.grid(1.0, c.config.obstacle_inflation_m, c.config.grid_resolution_m)
    p = standoff_point(c, grid, (0.0, 0.0), 1.0, np.array([0.0, -1.1]))
    vac, bin_ = scene.object("vacuum_cleaner_0"), scene.object("bin_0")
    d_vac, d_bin = footprint_distance(vac, p[None])[0], footprint_distance(bin_, p[None])[0]
    assert d_vac < d_bin - 0.05, (p, d_vac, d_bin)
    assert c.config.obstacle_inflation_m + c.config.standoff_m - 0.05 <= d_vac <= 0.6
    assert grid.is_free_xy(p[None])[0]


def test_standoff_prefers_a_point_the_top_view_shows(detector):
    """A tall drawer at the edge of the top camera's 2 x 2 m view, an extinguisher in front of its face: the
    standoff at the drawer's end outside the view is a little nearer, but one inside the view is taken (the
    top-view planner can plan to it; the FPV planner only if it happens to see the point)."""
    import tools.mission as M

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
    top-view planner can reach it only by a straight relay link past the target itself (that leg flew the A*
    fallback); a point just outside the view, a short link away, is taken."""
    import tools.mission as M
    from sim.scenario import load_scenario
    from tools.context import ToolContext
    from tools.trajectory import top_view_gap_m

    trial = load_scenario("scenario3").trial(0)
    vac = next(o for o in trial.scene.objects if o.category == "vacuum_cleaner")
    with ToolContext.simulated(trial.scene, drone_start=tuple(trial.drone_start), drone_yaw=trial.drone_yaw,
                               fly=False) as c:
        c.observe()
        grid = c.obstacle_map.grid(1.0, c.config.obstacle_inflation_m, c.config.grid_resolution_m)
        cam = c.observation.top_camera

        def gap():
            return top_view_gap_m(cam, M.standoff_point(c, grid, (vac.x, vac.y), 1.0, trial.drone_start[:2])[None])[0]
        assert gap() <= 0.1
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(M, "OFF_TOP_VIEW_PER_M", 0.0)
            assert gap() > 0.3  # without the per-metre cost, the corner


def test_top_view_gap_is_zero_inside_and_the_distance_to_the_view_outside(ctx):
    from tools.trajectory import TOP_ENTRY_MARGIN_PX, top_view_gap_m

    cam = ctx.observation.top_camera
    inner = cam.pixel_to_plane(np.array([[TOP_ENTRY_MARGIN_PX * cam.width / 64.0] * 2]), 0.0)[0, :2]
    corner = np.sign(inner)  # the inner view's corner, on the side of the image's first pixel
    pts = np.array([[0.0, 0.0], inner, inner + 0.3 * corner * [1, 0], inner + 0.3 * corner])
    gap = top_view_gap_m(cam, pts)
    assert gap[0] == 0 and gap[1] == 0 and in_top_view(cam, pts[:2]).all() and not in_top_view(cam, pts[2:]).any()
    assert abs(gap[2] - 0.3) < 0.02 and abs(gap[3] - 0.3 * math.sqrt(2)) < 0.03
