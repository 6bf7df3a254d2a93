"""Mission planning: order (explicit words vs FPV-first + shortest), validation and refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.tools.scenes import arena, context, obj
from tools.errors import UnknownId
from tools.execute import execute_mission
from tools.mission import explicit_order, has_order_words
from tools.mission import plan_mission
from tools.schemas import ExecuteMissionInput, LegRequest, PlanMissionInput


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
    from sim.scene import Wall

    scene = arena([obj("blue_box", 0.0, 0.7, size=(0.4, 0.4, 0.4))],
                  walls=[Wall(x0=-1.6, y0=0.2, x1=1.6, y1=0.2, thickness=0.1, height=1.3)])
    c = context(scene, detector)
    out = plan_mission(c, PlanMissionInput(targets=[LegRequest(target="blue box", view="top")]))
    assert not out.accepted and "no collision-free route" in out.refusal
