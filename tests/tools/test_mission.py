"""Mission planning: order (explicit words vs FPV-first + shortest), validation and refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.tools.scenes import arena, context, obj
from tools.errors import UnknownId
from tools.execute import execute_mission
from tools.mission import plan_mission
from tools.schemas import ExecuteMissionInput, LegRequest, PlanMissionInput


@pytest.fixture(scope="module")
def ctx(views_scene, detector):
    return context(views_scene, detector)


def legs(*names):
    return [LegRequest(target=n) for n in names]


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
    so a briefcase standing half a metre in front of it keeps its own goal (a single bounding cylinder would swallow
    it and push its goal off towards the neighbours)."""
    from control.obstacles import ObstacleCostConfig
    from tools.navigation.hover import outside_nmpc_cylinders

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


def test_an_altitude_above_the_geofence_ceiling_is_refused_before_the_onboard_check(ctx):
    """The onboard geofence ends 0.3 m under the arena's ceiling; a plan at an altitude above that would be
    refused leg by leg by the node, so plan_mission refuses it and says why."""
    from drone_link.onboard.geofence import Geofence

    ceiling = Geofence.from_arena(ctx.arena).zmax
    high = round(ceiling + 0.1, 2)  # the input schema allows it (up to 2.5 m)
    out = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="blue box", view="top")], altitude_m=high))
    assert not out.accepted and out.plan_id is None
    assert "ceiling" in out.refusal and f"{ceiling:.2f}" in out.refusal, out.refusal
    ok = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="blue box", view="top")], altitude_m=ceiling))
    assert ok.accepted, ok.refusal


def test_a_leg_citing_another_targets_grounding_is_refused(ctx):
    """A leg for 'blue box' that cites the drawer's grounding id would fly to the drawer: refused, with why."""
    from tools.grounding import ground
    from tools.schemas import GroundInput

    drawer = ground(ctx, GroundInput(target="drawer", view="top")).candidates[0]
    out = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="blue box", view="top",
                                                                 grounding_id=drawer.grounding_id)]))
    assert not out.accepted and out.plan_id is None
    assert drawer.grounding_id in out.refusal and "drawer" in out.refusal and "blue box" in out.refusal, out.refusal
    # the same grounding under its own target's name (another phrasing of it) is accepted
    out = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="the drawer", view="top",
                                                                 grounding_id=drawer.grounding_id)]))
    assert out.accepted, out.refusal
