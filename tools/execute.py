"""execute_mission and abort_mission.

execute_mission flies an accepted plan leg by leg (``tools.navigation.executor``: plan each leg from a fresh
observation, fly it under the leg monitor, replan on stalls, hand over from the top view to the FPV, land) and
reports per-leg results. A leg that is not reached ends the mission; the remaining legs are 'skipped'. Progress
goes to the ``progress`` callback as (fraction, message). One mission per drone at a time
(``ctx.execution_lock``).
"""

from __future__ import annotations

import math

import numpy as np

from tools.context import ProgressFn, ToolContext
from tools.errors import Busy
from tools.navigation.executor import ExecutionSettings, LegPhase, LegRun, MissionRun, fly_mission
from tools.schemas import (
    AbortMissionInput,
    AbortMissionOutput,
    ExecuteMissionInput,
    FlownSummary,
    LegResult,
    MissionResult,
)
from world.geometry import path_length


def execute_mission(ctx: ToolContext, inp: ExecuteMissionInput, progress: ProgressFn | None = None) -> MissionResult:
    stored = ctx.missions.get(inp.plan_id)  # UnknownId for anything plan_mission did not validate
    if not ctx.execution_lock.acquire(blocking=False):
        raise Busy("another mission is executing on this drone", "wait for it to finish or call abort_mission")
    try:
        ctx.abort_event.clear()
        stored.executed = True
        settings = ExecutionSettings(leg_timeout_s=inp.leg_timeout_s, allow_astar_fallback=inp.allow_astar_fallback,
                                     seed=inp.seed)
        mission = fly_mission(ctx, stored.plan, settings, progress)
    finally:
        ctx.execution_lock.release()
    return _mission_result(inp.plan_id, mission)


def _mission_result(plan_id: str, mission: MissionRun) -> MissionResult:
    legs = [_leg_result(run) for run in mission.legs]
    n = len(legs)
    success = all(r.status == "reached" for r in legs)
    n_land = sum(bool(r.landed) for r in legs)
    msg = (f"all {n} legs reached" + (" and landed" if n_land else "") if success else
           f"{sum(r.status == 'reached' for r in legs)}/{n} legs reached; {mission.stop_cause}")
    return MissionResult(plan_id=plan_id, success=success, legs=legs, duration_s=round(mission.duration_s, 3),
                         collided=any(bool(f.collided) for f in mission.flights), message=msg)


def _leg_result(run: LegRun) -> LegResult:
    leg = run.leg
    if run.phase == LegPhase.SKIPPED:
        return LegResult(index=leg.index, target=leg.target, view=leg.view, planner=leg.planner, status="skipped",
                         planner_success=False, planned_path_world=[], replans=0, cause=run.cause)
    flown = [f for f in run.flights if len(f.t)]
    states = np.concatenate([f.states for f in flown]) if flown else np.zeros((0, 13))
    ts = np.concatenate([f.t for f in flown]) if flown else np.zeros(0)
    return LegResult(index=leg.index, target=leg.target, view=leg.view, planner=run.planner_used or leg.planner,
                     status=str(run.phase), planner_success=bool(run.planner_ok), fallback=run.fallback,
                     planner_message=run.planner_message, planned_path_world=run.planned_path_world,
                     flown=_summary(states, ts, leg.goal_world[:2]), replans=run.replans, cause=run.cause,
                     action=leg.action, landed=run.landed)


def _summary(states: np.ndarray, t: np.ndarray, goal_xy) -> FlownSummary | None:
    if len(states) == 0:
        return None
    p = states[:, :3]
    return FlownSummary(n_states=int(len(states)), duration_s=float(t[-1] - t[0]) if len(t) > 1 else 0.0,
                        path_length_m=round(path_length(p), 3), final_position=tuple(float(v) for v in p[-1]),
                        final_distance_m=round(float(math.hypot(p[-1, 0] - goal_xy[0], p[-1, 1] - goal_xy[1])), 3),
                        max_speed_mps=round(float(np.linalg.norm(states[:, 3:6], axis=1).max()), 3))


def abort_mission(ctx: ToolContext, inp: AbortMissionInput, progress: ProgressFn | None = None) -> AbortMissionOutput:
    running = ctx.execution_lock.locked()
    ctx.abort_event.set()
    reply = ctx.drone.command("hold")
    msg = ("the running mission stops after this state; " if running else "no mission was running; ") + \
        (f"hover commanded ({reply.reason})" if reply.accepted else f"hover command not accepted: {reply.reason}")
    return AbortMissionOutput(aborted=running, command_sent="hold", message=msg + f" — reason: {inp.reason}")
