"""The executor's leg state machine on a scripted drone (no link, no planner): replans after stalls, the
replan limit, a failed leg skipping the rest, a land leg."""

from __future__ import annotations

import numpy as np
import pytest

import tools.navigation.executor as X
from drone_link.drone import CommandReply, FlightResult, FlightStatus, Telemetry
from drone_link.wire.messages import Mode, StateFlags
from tests.tools.scenes import context
from tools.execute import execute_mission
from tools.schemas import ExecuteMissionInput, MissionLeg, PlanMissionOutput, TrajectoryOutput


class ScriptedDrone:
    """Ends each flight with the next status of ``script``; lands when told to."""

    drone_id = "scripted"

    def __init__(self, script: list[FlightStatus]) -> None:
        self.script, self.mode, self.commands, self.t = list(script), Mode.HOVER, [], 0.0

    def state(self) -> Telemetry:
        x = np.zeros(13)
        x[:3], x[6] = (0.0, -1.1, 1.0), 1.0  # hovering at the start, facing +x
        return Telemetry(t=self.t, x=x, mode=self.mode, seq=0, flags=int(StateFlags.AIRBORNE))

    def wait_for(self, pred, timeout_s: float, *, sim_timeout_s=None) -> Telemetry | None:
        st = self.state()
        return st if pred(st) else None

    def fly_path(self, waypoints, *, timeout_s, monitor=None, on_state=None) -> FlightResult:
        status = self.script.pop(0)
        t = np.array([self.t, self.t + 1.0])
        self.t += 1.0
        states = np.zeros((2, 13))
        states[:, :3] = waypoints[-1]
        return FlightResult(status=status, t=t, states=states, events=[], collided=False, replans=0,
                            reason=f"scripted {status}")

    def command(self, name: str, timeout_s: float = 2.0, *, arg=None) -> CommandReply:
        self.commands.append(name)
        if name == "land":
            self.mode = Mode.LANDED
        return CommandReply(accepted=True, reason="", mode=self.mode)

    def subscribe_events(self, cb):
        return lambda: None

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def ctx(views_scene):
    c = context(views_scene)
    mp = pytest.MonkeyPatch()
    seeds = []

    def plan_leg(ctx, view, goal, *, seed, **kw):
        seeds.append(seed)
        return TrajectoryOutput(view=view, planner="topview", planner_success=True, path_px=[],
                                path_world=[(0.0, -1.1, 1.0), tuple(goal)], length_m=1.0, planning_time_s=0.0,
                                message="diffusion planner path")
    mp.setattr(X, "plan_leg", plan_leg)
    mp.setattr(X, "planner_view", lambda ctx, view, goal, can_turn: (view, None))
    mp.setattr(X, "fpv_sees_floor_point", lambda ctx, xy: True)
    c.seeds = seeds
    yield c
    mp.undo()


def leg(i: int, action: str = "none") -> MissionLeg:
    return MissionLeg(index=i, target=f"target {i}", view="top", planner="topview", goal_world=(0.2 * i, 0.0, 1.0),
                      target_world=(0.2 * i, 0.0, 0.0), goal_px=(0.0, 0.0), tracked_object_id=None,
                      grounding_id=f"g{i}", action=action)


def run(ctx, legs, script, **inp):
    t = ctx.drone.t if isinstance(ctx.drone, ScriptedDrone) else 0.0  # motion capture's clock only runs forward
    ctx.drone = ScriptedDrone(script)
    ctx.drone.t = t
    ctx.seeds.clear()
    plan_id = ctx.missions.add(PlanMissionOutput(accepted=True, plan_id=None, legs=legs, order_reason="test"))
    seen = []
    res = execute_mission(ctx, ExecuteMissionInput(plan_id=plan_id, **inp), progress=lambda f, m: seen.append(m))
    return res, seen


def test_stalls_replan_until_reached_and_a_failed_leg_skips_the_rest(ctx):
    S = FlightStatus
    res, seen = run(ctx, [leg(0), leg(1), leg(2)], [S.STALLED, S.STALLED, S.REACHED, S.FAILSAFE], seed=5)
    first, second, third = res.legs
    assert (first.status, first.replans, first.cause) == ("reached", 2, None)
    assert ctx.seeds == [5, 6, 7, 5]  # each replan samples with the next seed
    assert sum("replanning from the current position" in m for m in seen) == 2
    assert first.flown.n_states == 6 and first.planned_path_world[-1] == (0.0, 0.0, 1.0)
    assert (second.status, second.cause) == ("failed", "failsafe: scripted failsafe")
    assert third.status == "skipped" and third.cause == "mission stopped at leg 1: failsafe: scripted failsafe"
    assert not res.success and res.message.startswith("1/3 legs reached")
    assert res.duration_s == pytest.approx(4.0)  # sim seconds from the first flown state to the last


def test_a_leg_that_keeps_stalling_ends_stalled_after_the_replan_limit(ctx):
    res, _ = run(ctx, [leg(0)], [FlightStatus.STALLED] * 3)
    out = res.legs[0]
    assert out.status == "stalled" and out.replans == ctx.config.max_replans
    assert out.cause == f"stalled after {ctx.config.max_replans} replans: scripted stalled"


def test_a_land_leg_lands_once_reached(ctx):
    res, seen = run(ctx, [leg(0, action="land")], [FlightStatus.REACHED])
    out = res.legs[0]
    assert res.success and out.status == "reached" and out.landed is True and out.action == "land"
    assert ctx.drone.commands == ["land"] and "and landed" in res.message
    assert any("landing at 'target 0'" in m for m in seen)
