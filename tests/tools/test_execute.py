"""execute_mission through the real drone link (zenoh on loopback, onboard NMPC node, simulated vehicle and
clock), plan_trajectory, get_drone_state and abort_mission."""

from __future__ import annotations

import math

import pytest

from tests.tools.scenes import arena, obj
from tools.context import ToolContext
from tools.execute import abort_mission, execute_mission
from tools.mission import plan_mission
from tools.observe import get_drone_state, observe
from tools.schemas import (AbortMissionInput, ExecuteMissionInput, GetDroneStateInput, LegRequest, ObserveInput,
                           PlanMissionInput, PlanTrajectoryInput)
from tools.trajectory import plan_trajectory

pytest.importorskip("drone_link.ground", reason="drone_link.ground (the [link] package) is not available")


@pytest.fixture(scope="module")
def flying(detector):
    scene = arena([obj("blue_box", 0.3, -0.2, size=(0.4, 0.4, 0.4)),
                   obj("fire_extinguisher", -0.5, 0.4, size=(0.18, 0.18, 0.6))])
    ctx = ToolContext.simulated(scene, seed=0, drone_start=(0.0, -1.1, 0.0), detector=detector)
    yield scene, ctx
    ctx.close()


def test_state_and_observe(flying):
    scene, ctx = flying
    st = get_drone_state(ctx, GetDroneStateInput())
    assert math.hypot(st.position[0] - 0.0, st.position[1] + 1.1) < 0.05 and st.mode == "landed"
    out = observe(ctx, ObserveInput())
    assert [v.view for v in out.views] == ["top", "fpv"]
    assert {o.id for o in out.tracked_objects} == {"blue_box_0", "fire_extinguisher_0"}
    assert ctx.view_png("top")[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_preview_and_execute(flying):
    scene, ctx = flying
    plan = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="blue box", view="top")]))
    assert plan.accepted, plan.refusal
    preview = plan_trajectory(ctx, PlanTrajectoryInput(plan_id=plan.plan_id, leg_index=0))
    assert preview.path_world and (preview.planner_success or preview.fallback == "astar")
    seen = []
    res = execute_mission(ctx, ExecuteMissionInput(plan_id=plan.plan_id, leg_timeout_s=40.0),
                          progress=lambda f, m: seen.append((f, m)))
    leg = res.legs[0]
    assert res.success and leg.status == "reached", (leg.status, leg.cause)
    assert leg.flown.final_distance_m <= 0.25
    box = scene.object("blue_box_0")
    assert math.hypot(leg.flown.final_position[0] - box.x, leg.flown.final_position[1] - box.y) <= 0.35
    assert not res.collided
    # a fallback flight is never reported as a planner success
    assert leg.planner_success != (leg.fallback == "astar")
    fr = [f for f, _ in seen]
    assert fr == sorted(fr) and fr[-1] == pytest.approx(1.0) and len(seen) >= 3


def test_abort_without_mission(flying):
    out = abort_mission(flying[1], AbortMissionInput(reason="test"))
    assert out.aborted is False and out.command_sent == "hold" and "no mission" in out.message
