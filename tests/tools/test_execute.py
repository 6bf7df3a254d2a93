"""execute_mission through the real drone link (zenoh on loopback, onboard NMPC node, simulated vehicle and
clock), plan_trajectory, get_drone_state and abort_mission."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.tools.scenes import arena, obj
from tools.execute import abort_mission, execute_mission
from tools.mission import plan_mission
from tools.observe import get_drone_state, observe
from tools.schemas import (
    AbortMissionInput,
    ExecuteMissionInput,
    GetDroneStateInput,
    LegRequest,
    ObserveInput,
    PlanMissionInput,
    PlanTrajectoryInput,
)
from tools.simulated import simulated_context
from tools.trajectory import plan_trajectory

pytest.importorskip("drone_link.ground", reason="drone_link.ground (the [link] package) is not available")


@pytest.fixture(scope="module")
def flying(detector):
    scene = arena([obj("blue_box", 0.3, -0.2, size=(0.4, 0.4, 0.4)),
                   obj("fire_extinguisher", -0.5, 0.4, size=(0.18, 0.18, 0.6))])
    ctx = simulated_context(scene, seed=0, drone_start=(0.0, -1.1, 0.0), detector=detector)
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
    assert (leg.planner_message is not None) == (not leg.planner_success)  # why the diffusion path was not flown
    fr = [f for f, _ in seen]
    assert fr == sorted(fr) and fr[-1] == pytest.approx(1.0) and len(seen) >= 3


def test_abort_without_mission(flying):
    out = abort_mission(flying[1], AbortMissionInput(reason="test"))
    assert out.aborted is False and out.command_sent == "hold" and "no mission" in out.message


def test_land_leg_lands_through_the_link(flying):
    """A leg whose instruction asks to land ends with the link's 'land' command and mode 'landed'."""
    scene, ctx = flying
    plan = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="fire extinguisher", view="top")],
                                              instruction="fly to the fire extinguisher and land"))
    assert plan.accepted and plan.legs[0].action == "land", plan
    res = execute_mission(ctx, ExecuteMissionInput(plan_id=plan.plan_id, leg_timeout_s=40.0))
    leg = res.legs[0]
    assert res.success and leg.status == "reached" and leg.landed is True, (leg.status, leg.cause)
    st = get_drone_state(ctx, GetDroneStateInput())
    assert st.mode == "landed" and st.position[2] < 0.1
    assert math.hypot(st.position[0] - plan.legs[0].goal_world[0], st.position[1] - plan.legs[0].goal_world[1]) < 0.3
    assert "landed" in res.message and not res.collided
    ext = scene.object("fire_extinguisher_0")  # it stands there: the drone lands beside it, not on it
    assert plan.legs[0].standoff_applied and math.hypot(st.position[0] - ext.x, st.position[1] - ext.y) > 0.2


def test_simulated_context_starts_at_the_given_heading(detector):
    """simulated_context passes drone_yaw to the simulated drone: the link reports that heading (and the FPV
    camera looks that way)."""
    scene = arena([obj("blue_box", 0.3, -0.2, size=(0.4, 0.4, 0.4))])
    with simulated_context(scene, seed=1, drone_start=(0.0, -1.1, 0.0), drone_yaw=math.pi / 2,
                               detector=detector) as c:
        assert c.drone.wait_for(lambda s: True, 10.0) is not None
        st = get_drone_state(c, GetDroneStateInput())
        assert st.yaw == pytest.approx(math.pi / 2, abs=0.05)
        _, obs = c.observe()
        fwd = obs.fpv_camera.R_wc[:, 2]  # optical axis in the world
        assert fwd[1] > 0.5 and abs(fwd[0]) < 0.3  # towards +y


def test_diffusion_path_ends_on_the_goal(flying):
    """The flown path ends exactly on the leg goal (the NMPC stops at the path's end; a planner path that ends
    up to 0.3 m short would leave the drone outside the 0.25 m reach tolerance)."""
    from tools.navigation.legs import plan_leg

    scene, ctx = flying
    ctx.observe(refresh=True)
    goal = (0.6, 0.5, 1.0)
    out = plan_leg(ctx, "top", goal, seed=3)
    assert out.path_world, out.message
    assert math.hypot(out.path_world[-1][0] - goal[0], out.path_world[-1][1] - goal[1]) < 1e-6


def test_look_towards_turns_the_drone_and_the_fpv_camera(flying):
    """look_towards flies the turn through the link (taking off first if landed) and observes again: the FPV
    camera then sees the point it was asked to face."""
    from tools.look import look_towards
    from tools.navigation.visibility import fpv_sees_floor_point
    from tools.schemas import LookTowardsInput

    scene, ctx = flying
    p = get_drone_state(ctx, GetDroneStateInput()).position
    point = (p[0] - 1.0, p[1] + 0.2)  # behind-left of whatever way it faces now
    out = look_towards(ctx, LookTowardsInput(target_world=point))
    st = get_drone_state(ctx, GetDroneStateInput())
    want = math.atan2(point[1] - p[1], point[0] - p[0])
    assert abs(math.remainder(st.yaw - want, 2 * math.pi)) < math.radians(10), (st.yaw, want, out.message)
    assert out.observation_id == ctx.observation_id and fpv_sees_floor_point(ctx, point)
    assert math.hypot(st.position[0] - p[0], st.position[1] - p[1]) < 0.15  # a turn, not a flight
    again = look_towards(ctx, LookTowardsInput(target_world=point))
    assert again.turned is False and "already facing" in again.message
    scan = look_towards(ctx, LookTowardsInput(turn_deg=90))
    assert scan.turned and abs(math.remainder(math.radians(scan.yaw_after_deg - scan.yaw_before_deg) - math.pi / 2,
                                              2 * math.pi)) < math.radians(10)


def test_facing_a_point_again_tolerates_where_the_last_turn_ended(flying):
    """A turn ends within YAW_TOLERANCE_DEG and up to NUDGE_M + TURN_END_M from where it began, so the bearing to
    a point 1 m away can be off by more than the tolerance when asked again: that is still facing it."""
    from tools.navigation.flight import ALREADY_FACING_DEG, bearing_slack_deg, face_point

    scene, ctx = flying
    st = get_drone_state(ctx, GetDroneStateInput())
    off = math.radians(ALREADY_FACING_DEG + 0.8 * bearing_slack_deg(1.0))  # beyond the bare tolerance
    point = (st.position[0] + math.cos(st.yaw + off), st.position[1] + math.sin(st.yaw + off))
    turned, message = face_point(ctx, point)
    assert turned is False and "already facing" in message


def test_look_towards_needs_exactly_one_direction(flying):
    from tools.errors import InvalidRequest
    from tools.look import look_towards
    from tools.schemas import LookTowardsInput

    with pytest.raises(InvalidRequest, match="exactly one"):
        look_towards(flying[1], LookTowardsInput(yaw_deg=10, turn_deg=10))
    with pytest.raises(InvalidRequest, match="exactly one"):
        look_towards(flying[1], LookTowardsInput())


def _as_fpv_leg(ctx, goal_xy):
    """A one-leg FPV plan to the free floor point ``goal_xy`` (a planned top-view leg, re-aimed)."""
    plan = plan_mission(ctx, PlanMissionInput(targets=[LegRequest(target="blue box", view="top")]))
    assert plan.accepted, plan.refusal
    leg = plan.legs[0]
    leg = leg.model_copy(update={"view": "fpv", "planner": "fpv", "standoff_applied": True,
                                 "goal_world": (float(goal_xy[0]), float(goal_xy[1]), leg.goal_world[2])})
    plan = plan.model_copy(update={"legs": [leg]})
    ctx.missions.get(plan.plan_id).plan = plan
    return plan


def _go_to(ctx, xy) -> None:
    """Fly the drone to ``xy`` at 1 m, so a test does not depend on where the earlier ones left it."""
    from tools.navigation.flight import take_off_if_landed
    from tools.navigation.monitor import LegMonitor

    assert take_off_if_landed(ctx) is None
    p = get_drone_state(ctx, GetDroneStateInput()).position
    res = ctx.drone.fly_path(np.array([[p[0], p[1], 1.0], [xy[0], xy[1], 1.0]]), timeout_s=30.0,
                             monitor=LegMonitor(np.asarray(xy, float), ctx.config, abort=ctx.abort_event))
    assert res.status == "reached", res.reason


def _free_point_at(ctx, scene, distance_m: float) -> np.ndarray:
    """A free floor point ``distance_m`` from the drone, well inside the top camera's 2 x 2 m view, with no object
    (low ones included: they hide the floor behind them from the FPV camera) near the line to it. The drone
    first goes to a spot of the test arena from which such points exist."""
    _go_to(ctx, (-0.15, -1.0))
    p = np.asarray(get_drone_state(ctx, GetDroneStateInput()).position[:2])
    grid = ctx.obstacle_map.grid(1.0, ctx.config.obstacle_inflation_m, ctx.config.grid_resolution_m)
    for a in np.linspace(0, 2 * math.pi, 72, endpoint=False):
        q = p + distance_m * np.array([math.cos(a), math.sin(a)])
        line = p + np.linspace(0.2, 1.2, 12)[:, None] * (q - p)
        if np.abs(q).max() < 0.8 and grid.is_free_xy(line).all() and \
                not any(o.contains_xy(line, 0.2).any() for o in scene.objects):
            return q
    pytest.fail(f"no free point {distance_m} m from the drone at {p}")


def test_fpv_leg_turns_to_a_goal_behind_the_drone(flying):
    """An FPV leg whose goal the camera does not see (the drone faces away) turns first, then plans on the FPV
    image: the leg is planned and flown instead of being refused as 'goal not in view'."""
    from tools.navigation.flight import face_heading
    from tools.navigation.visibility import fpv_sees_floor_point

    scene, ctx = flying
    goal = _free_point_at(ctx, scene, 1.2)
    p = get_drone_state(ctx, GetDroneStateInput()).position
    face_heading(ctx, math.atan2(p[1] - goal[1], p[0] - goal[0]))  # back to the goal
    plan = _as_fpv_leg(ctx, goal)
    ctx.observe(refresh=True)
    assert not fpv_sees_floor_point(ctx, goal) and fpv_sees_floor_point(ctx, goal, after_facing=True)
    seen = []
    res = execute_mission(ctx, ExecuteMissionInput(plan_id=plan.plan_id, leg_timeout_s=40.0),
                          progress=lambda f, m: seen.append(m))
    assert any("turning towards" in m for m in seen), seen
    assert res.legs[0].status == "reached", res.legs[0].cause
    # a 180 deg turn, after which the FPV planner sees the goal
    assert res.legs[0].planner == "fpv", seen
    assert "not in the FPV camera's view" not in (res.legs[0].planner_message or "")


def test_fpv_leg_in_the_blind_zone_goes_to_the_top_view_planner(flying):
    """A goal nearer than the FPV camera's lowest floor row (~0.7 m) never shows in its image, whatever the
    heading: the leg is planned by the top-view planner (its camera covers the goal), not refused to A*."""
    from tools.navigation.visibility import fpv_sees_floor_point

    scene, ctx = flying
    ctx.observe(refresh=True)
    goal = _free_point_at(ctx, scene, 0.4)
    assert not fpv_sees_floor_point(ctx, goal, after_facing=True)
    plan = _as_fpv_leg(ctx, goal)
    seen = []
    res = execute_mission(ctx, ExecuteMissionInput(plan_id=plan.plan_id, leg_timeout_s=40.0),
                          progress=lambda f, m: seen.append(m))
    leg = res.legs[0]
    assert any("blind zone" in m for m in seen), seen
    assert leg.view == "fpv" and leg.planner == "topview"
    assert leg.status == "reached", leg.cause
    assert leg.planner_success or "blind zone" in (leg.planner_message or "")


def test_a_goal_hidden_from_the_fpv_camera_is_planned_with_the_top_view(flying):
    """The floor just behind a low box (under the flight band, so free to fly over) is hidden from the FPV camera:
    the FPV planner refuses such a goal (it only draws paths to floor it sees), and ``plan_leg(alternate=True)``
    hands it to the top-view planner, whose camera shows it."""
    from tools.navigation.flight import face_point
    from tools.navigation.legs import plan_leg

    scene, ctx = flying
    box = scene.object("blue_box_0")
    p = np.asarray(get_drone_state(ctx, GetDroneStateInput()).position[:2])
    u = (np.array([box.x, box.y]) - p) / np.hypot(box.x - p[0], box.y - p[1])
    goal = np.array([box.x, box.y]) + 0.45 * u  # straight behind the box as the drone sees it
    grid = ctx.obstacle_map.grid(1.0, ctx.config.obstacle_inflation_m, ctx.config.grid_resolution_m)
    assert grid.is_free_xy(goal[None])[0] and np.abs(goal).max() < 0.8 and np.hypot(*(goal - p)) > 0.8
    face_point(ctx, goal)
    ctx.observe(refresh=True)
    fpv_only = plan_leg(ctx, "fpv", (goal[0], goal[1], 1.0), allow_fallback=False)
    assert not fpv_only.planner_success and "hidden behind" in fpv_only.message
    out = plan_leg(ctx, "fpv", (goal[0], goal[1], 1.0), allow_fallback=False, alternate=True)
    assert "hidden behind" in out.message  # the refusal is kept in the message ...
    # ... and the top-view planner tried: it planned the leg, or says why it could not
    assert (out.planner_success and out.planner == "topview" and "instead" in out.message) or \
        (not out.planner_success and "the topview planner then" in out.message), out.message


def test_a_top_view_leg_the_top_planner_cannot_plan_turns_for_the_fpv_planner(flying, monkeypatch):
    """When the top-view planner finds no path (forced here) and the goal is in the FPV planner's range, the drone
    turns to face it and the FPV planner tries before the A* fallback flies the leg."""
    import tools.navigation.legs as T
    from tools.navigation.flight import face_heading

    scene, ctx = flying
    goal = _free_point_at(ctx, scene, 1.2)
    p = get_drone_state(ctx, GetDroneStateInput()).position
    face_heading(ctx, math.atan2(p[1] - goal[1], p[0] - goal[0]))  # facing away: no FPV plan without a turn
    plan = _as_fpv_leg(ctx, goal)
    leg = plan.legs[0].model_copy(update={"view": "top", "planner": "topview"})
    ctx.missions.get(plan.plan_id).plan = plan.model_copy(update={"legs": [leg]})
    monkeypatch.setattr(T, "_plan_top", lambda *a, **k: (None, "diffusion planner found no valid candidate (test)",
                                                          None))
    seen = []
    res = execute_mission(ctx, ExecuteMissionInput(plan_id=plan.plan_id, leg_timeout_s=40.0),
                          progress=lambda f, m: seen.append(m))
    out = res.legs[0]
    assert any("turning towards" in m for m in seen), seen
    assert out.status == "reached", out.cause
    assert out.planner_success == (out.planner == "fpv"), (out.planner, out.planner_message)
    assert out.planner_success or "found no valid candidate (test)" in (out.planner_message or "")


def test_a_goal_just_outside_the_top_view_is_linked_to_a_relay_point_inside(flying):
    """The top camera covers the middle 2 x 2 m. A goal a little outside it is planned by the top-view planner to
    the free point inside nearest the goal, then linked by a short straight segment that is collision-checked
    (as a start outside the view is); a goal farther out is refused."""
    from tools.navigation.legs import plan_leg
    from tools.navigation.visibility import RELAY_MAX_M, top_view_entry

    scene, ctx = flying
    _go_to(ctx, (-0.15, -1.0))
    ctx.observe(refresh=True)
    start = np.asarray(get_drone_state(ctx, GetDroneStateInput()).position[:2])
    goal = np.array([1.15, 0.3])
    px, outside, why = top_view_entry(ctx.observation, start, goal, 64)
    assert why is None and outside == (False, True)
    assert "goal is outside" in top_view_entry(ctx.observation, start, (1.15 + RELAY_MAX_M, 0.3), 64)[2]
    out = plan_leg(ctx, "top", (goal[0], goal[1], 1.0), seed=0, allow_fallback=False)
    assert out.planner_success and out.planner == "topview", out.message
    assert "straight link" in out.message
    path = np.asarray(out.path_world)
    assert np.allclose(path[-1, :2], goal)
    link = float(np.hypot(*(path[-1, :2] - path[-2, :2])))
    assert 0.0 < link <= RELAY_MAX_M and np.abs(path[-2, :2]).max() < 1.0  # the relay is inside the view


def test_paths_leaving_the_onboard_geofence_are_rejected_before_flying(flying):
    """The onboard node refuses a whole leg with one waypoint outside its geofence (a diffusion path may bulge
    towards the wall), so check_path rejects such paths and the planner chain moves on; the tools' margin is the
    onboard geofence's."""
    from drone_link.onboard.geofence import Geofence
    from tools.navigation.paths import check_path

    scene, ctx = flying
    fence = Geofence.from_arena(scene.arena)
    assert ctx.arena.contains_xy(fence.xmax, fence.ymax, ctx.config.geofence_margin_m)
    y_out = fence.ymax + 0.02
    bulge = np.array([[0.0, 0.8, 1.0], [0.0, y_out, 1.0], [0.3, 0.8, 1.0]])
    assert "leaves the geofence" in check_path(ctx, bulge, (0.3, 0.8), 1.0)
    assert fence.first_violation(bulge) is not None  # ... as the onboard node would have said
    assert check_path(ctx, bulge * [1, 0.9, 1], (0.3, 0.72), 1.0) is None


def test_the_fpv_planner_is_kept_off_what_check_path_rejects(flying):
    """``known_blocked`` (which the FPV planner's samples are steered off) marks exactly the points where
    ``check_path`` would reject a path: outside the geofence, or too near a known obstacle."""
    from tools.navigation.paths import check_path, known_blocked

    scene, ctx = flying
    blocked = known_blocked(ctx, 1.0)
    a = scene.arena
    xs, ys = np.meshgrid(np.linspace(a.xmin + 0.05, a.xmax - 0.05, 25), np.linspace(a.ymin + 0.05, a.ymax - 0.05, 25))
    pts = np.stack([xs.ravel(), ys.ravel()], 1)
    marks = blocked(pts)
    assert 0 < marks.sum() < len(pts)
    for p, m in zip(pts[::7], marks[::7]):  # a hover at p passes check_path iff p is not marked
        assert (check_path(ctx, np.array([[*p, 1.0]] * 5), p, 1.0) is not None) == bool(m)


def test_handover_point_sees_a_goal_hidden_from_the_start(flying):
    """The floor straight behind the extinguisher (0.6 m tall) is hidden from the drone at 1 m; the handover
    point is in the FPV planner's range of it, shown by the top view, and has a clear line of sight to it."""
    from tools.navigation.legs import HANDOVER_RANGE_M, handover_point
    from tools.navigation.visibility import in_top_view

    scene, ctx = flying
    _go_to(ctx, (-0.15, -1.0))
    ctx.observe(refresh=True)
    start = np.asarray(get_drone_state(ctx, GetDroneStateInput()).position[:2])
    ext = scene.object("fire_extinguisher_0")
    u = (np.array([ext.x, ext.y]) - start) / np.hypot(ext.x - start[0], ext.y - start[1])
    goal = np.array([ext.x, ext.y]) + 0.45 * u
    assert ctx.obstacle_map.blocks_sight((*start, 1.0), (*goal, 0.0))
    p = handover_point(ctx, start, goal, 1.0)
    assert p is not None
    assert HANDOVER_RANGE_M[0] <= np.hypot(*(p - goal)) <= HANDOVER_RANGE_M[1]
    assert in_top_view(ctx.observation.top_camera, p[None])[0]
    assert not ctx.obstacle_map.blocks_sight((*p, 1.0), (*goal, 0.0))


def test_a_leg_no_planner_can_plan_whole_hands_over_from_the_top_view_to_the_fpv(flying, monkeypatch):
    """When the first plan of a leg is the A* fallback, the drone flies a top-view diffusion path to a handover
    point and plans the rest from there (the FPV camera then sees the goal); the discarded A* plan is not
    counted against the leg."""
    import tools.navigation.executor as E
    import tools.navigation.legs as T

    scene, ctx = flying
    goal = _free_point_at(ctx, scene, 1.3)
    plan = _as_fpv_leg(ctx, goal)
    real_diffusion, calls = T._diffusion, []

    def diffusion_failing_first(*a, **k):  # the leg's first attempt: neither planner finds a path
        calls.append(a[1])
        return (None, "forced failure (test)", None) if len(calls) <= 2 else real_diffusion(*a, **k)
    monkeypatch.setattr(T, "_diffusion", diffusion_failing_first)
    hops = []
    real_handover = E.handover_point
    monkeypatch.setattr(E, "handover_point", lambda *a: hops.append(real_handover(*a)) or hops[-1])
    seen = []
    res = execute_mission(ctx, ExecuteMissionInput(plan_id=plan.plan_id, leg_timeout_s=40.0),
                          progress=lambda f, m: seen.append(m))
    leg = res.legs[0]
    assert hops and hops[0] is not None, seen
    assert any("from where the FPV camera sees the goal" in m for m in seen), seen
    assert leg.status == "reached", leg.cause
    assert leg.planner_success == (leg.fallback is None), (leg.planner_message, seen)
    assert "forced failure" not in (leg.planner_message or "")
    # the planned path shown for the leg starts with the hop to the handover point
    assert np.hypot(*(np.asarray(leg.planned_path_world[0][:2]) - np.asarray(hops[0]))) > 0.3
    assert any(np.hypot(*(np.asarray(p[:2]) - hops[0])) < 0.3 for p in leg.planned_path_world)


def test_look_towards_can_approach_a_point_before_facing_it(flying):
    """approach_m: the drone flies to a free point about that far from the target with a clear line of sight to
    it, then faces it; without target_world it is refused."""
    from tools.errors import InvalidRequest
    from tools.look import look_towards
    from tools.navigation.flight import APPROACH_SIGHT_Z_M, APPROACH_SLACK_M, APPROACH_SPARE_M
    from tools.schemas import LookTowardsInput

    scene, ctx = flying
    _go_to(ctx, (-0.15, -1.0))
    ext = scene.object("fire_extinguisher_0")
    with pytest.raises(InvalidRequest, match="target_world"):
        look_towards(ctx, LookTowardsInput(turn_deg=90, approach_m=1.2))
    out = look_towards(ctx, LookTowardsInput(target_world=(ext.x, ext.y), approach_m=1.2, timeout_s=20.0))
    p = np.asarray(out.position[:2])
    assert "moved" in out.message
    assert abs(np.hypot(p[0] - ext.x, p[1] - ext.y) - 1.2) <= APPROACH_SLACK_M + ctx.config.reach_tolerance_m
    heading = math.degrees(math.atan2(ext.y - p[1], ext.x - p[0]))
    assert abs((out.yaw_after_deg - heading + 180) % 360 - 180) < 10
    assert not ctx.obstacle_map.blocks_sight((*p, out.position[2]), (ext.x, ext.y, APPROACH_SIGHT_Z_M),
                                             spare_m=APPROACH_SPARE_M)
