"""execute_mission and abort_mission.

execute_mission flies an accepted plan leg by leg. For each leg: take a fresh observation (an FPV leg thus
plans on the FPV image at the drone's current pose, after turning the drone to face its goal when the camera
does not see it), plan it with the leg's planner, or the other view's when the leg's camera cannot show its
goal (``tools.trajectory.planner_view``; A* fallback when allowed, recorded as a planner failure), fly it with
``DroneClient.fly_path`` under a :class:`tools.monitor.LegMonitor`, and on a stall replan from where the drone
is (up to ``max_replans``). A leg that is not reached ends the mission; the remaining legs are 'skipped'.
Progress goes to the ``progress`` callback as (fraction, message). One mission per drone at a time
(``ctx.execution_lock``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from tools.context import ProgressFn, StandingDrone, ToolContext
from tools.errors import Busy, ToolError
from tools.look import face_point, fpv_sees_floor_point
from tools.monitor import LegMonitor
from tools.schemas import (
    AbortMissionInput,
    AbortMissionOutput,
    ExecuteMissionInput,
    FlownSummary,
    LegResult,
    MissionResult,
)
from tools.trajectory import DIFFUSION_PATH, handover_point, plan_leg, planner_view


def _summary(states: np.ndarray, t: np.ndarray, goal_xy) -> FlownSummary | None:
    if len(states) == 0:
        return None
    p = states[:, :3]
    length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0
    return FlownSummary(n_states=int(len(states)), duration_s=float(t[-1] - t[0]) if len(t) > 1 else 0.0,
                        path_length_m=round(length, 3), final_position=tuple(float(v) for v in p[-1]),
                        final_distance_m=round(float(math.hypot(p[-1, 0] - goal_xy[0], p[-1, 1] - goal_xy[1])), 3),
                        max_speed_mps=round(float(np.linalg.norm(states[:, 3:6], axis=1).max()), 3))


def _target_fn(ctx: ToolContext, leg):
    if leg.standoff_applied or leg.tracked_object_id is None:
        return None

    def fn():
        for o in ctx.tracked_objects():
            if o.id == leg.tracked_object_id:
                return o.position[:2]
        return None
    return fn


LAND_TIMEOUT_S = 20.0     # sim seconds a commanded landing may take (1 m at the node's 0.4 m/s, plus margin)
TAKEOFF_TIMEOUT_S = 15.0  # sim seconds a take-off may take
AIRBORNE_Z_M = 0.5        # below this the drone is on (or near) the floor: the FPV camera sees no flight scene


def _wait_mode(ctx: ToolContext, modes: tuple[str, ...], sim_timeout_s: float) -> bool:
    """Block until the drone reports one of ``modes`` (stepping a sim-clock node), False on timeout."""
    wait_for = getattr(ctx.drone, "wait_for", None)
    if wait_for is None:  # a drone without the link's wait: poll its state
        deadline = time.monotonic() + sim_timeout_s
        while time.monotonic() < deadline:
            if ctx.drone_state().mode in modes:
                return True
            time.sleep(0.05)
        return False
    return wait_for(lambda st: str(getattr(st, "mode", "")) in modes, sim_timeout_s + 30.0,
                    sim_timeout_s=sim_timeout_s) is not None


def land(ctx: ToolContext) -> tuple[bool, str]:
    """Command a landing in place through the drone link and wait for mode 'landed'; (landed, why not)."""
    reply = ctx.drone.command("land")
    if reply is not None and not getattr(reply, "accepted", True):
        return False, f"land command refused: {getattr(reply, 'reason', '')}"
    if not _wait_mode(ctx, ("landed",), LAND_TIMEOUT_S):
        return False, f"the drone did not report 'landed' within {LAND_TIMEOUT_S:.0f} s"
    return True, ""


def take_off_if_landed(ctx: ToolContext) -> str | None:
    """Take off (to the node's take-off altitude, the flight altitude) when the drone stands on the floor, before
    an observation: the FPV planner and the detector work on images from flight altitude (a camera on the floor
    sees no flight band). None when airborne (or a drone that cannot fly), else why the take-off failed."""
    if isinstance(ctx.drone, StandingDrone):
        return None
    st = ctx.drone_state()
    if st.position[2] >= AIRBORNE_Z_M and st.mode != "landed":
        return None
    reply = ctx.drone.command("takeoff")
    if reply is not None and not getattr(reply, "accepted", True):
        return f"take-off refused: {getattr(reply, 'reason', '')}"
    if not _wait_mode(ctx, ("hover", "track", "hold"), TAKEOFF_TIMEOUT_S):
        return f"take-off did not finish within {TAKEOFF_TIMEOUT_S:.0f} s"
    return None


def _turn_to_goal(ctx: ToolContext, leg, say) -> bool:
    """Face the leg's goal and observe again; False (and why, to ``say``) when the drone did not turn."""
    say(f"turning towards '{leg.target}'")
    try:
        turned, how = face_point(ctx, leg.goal_world[:2])
    except ToolError as e:
        say(f"could not turn ({e.message})")
        return False
    ctx.observe(refresh=True)
    if not turned:
        say(how)
    return turned or fpv_sees_floor_point(ctx, leg.goal_world[:2])


def fly_to_point(ctx: ToolContext, xy, altitude: float, *, timeout_s: float, allow_fallback: bool, purpose: str,
                 say, seed: int = 0):
    """Fly a top-view plan to the hover point ``xy`` (the A* fallback too with ``allow_fallback``), watched until
    it is reached; ``say`` hears where it flies and ``purpose`` (why there). (the plan, the flight's result), the
    result None when there was no path."""
    traj = plan_leg(ctx, "top", (float(xy[0]), float(xy[1]), altitude), seed=seed, allow_fallback=allow_fallback)
    if not traj.path_world:
        return traj, None
    say(f"flying {traj.length_m:.2f} m to ({xy[0]:.2f}, {xy[1]:.2f}), {purpose}"
        + (" (A* fallback)" if traj.fallback else ""))
    return traj, ctx.drone.fly_path(np.asarray(traj.path_world, float), timeout_s=timeout_s,
                                    monitor=LegMonitor(xy, ctx.config, abort=ctx.abort_event))


def _fly_to_handover(ctx: ToolContext, leg, seed: int, timeout_s: float, say):
    """When neither diffusion planner can plan a leg whole, fly a top-view diffusion path to its handover point
    (``handover_point``), from where the FPV planner sees the goal: (the path, the flight's result), or None
    when there is no such point or no diffusion path to it (the A* fallback flies the leg then)."""
    altitude = float(leg.goal_world[2])
    p = handover_point(ctx, ctx.drone_state().position[:2], leg.goal_world[:2], altitude)
    if p is None:
        return None
    hop, res = fly_to_point(ctx, p, altitude, timeout_s=timeout_s, allow_fallback=False, seed=seed, say=say,
                            purpose="from where the FPV camera sees the goal")
    return None if res is None else (hop.path_world, res)


def execute_mission(ctx: ToolContext, inp: ExecuteMissionInput, progress: ProgressFn | None = None) -> MissionResult:
    stored = ctx.missions.get(inp.plan_id)  # UnknownId for anything plan_mission did not validate
    plan = stored.plan
    if not ctx.execution_lock.acquire(blocking=False):
        raise Busy("another mission is executing on this drone", "wait for it to finish or call abort_mission")
    t_wall = time.monotonic()
    try:
        ctx.abort_event.clear()
        stored.executed = True
        n = len(plan.legs)
        results: list[LegResult] = []
        collided = False
        t_first = None
        t_last = None
        stop_cause = None
        for leg in plan.legs:
            if stop_cause is not None:
                results.append(LegResult(index=leg.index, target=leg.target, view=leg.view, planner=leg.planner,
                                         status="skipped", planner_success=False, planned_path_world=[], replans=0,
                                         cause=stop_cause))
                continue

            def report(frac: float, msg: str, _i=leg.index) -> None:
                if progress is not None:
                    progress(min(1.0, (_i + frac) / n), msg)

            report(0.0, f"leg {leg.index + 1}/{n}: planning to '{leg.target}' with the {leg.planner} planner")
            replans, planner_ok_all, fallback, status, cause = 0, True, None, "failed", None
            planner_message = None
            planner_used = None  # the planner of the leg's first attempt (reported)
            first_plan = None
            handed_over = False  # tried a handover for this leg already (once per leg)
            hop_path: list = []  # the path flown to the handover point, if any
            all_states, all_t = [], []

            def record(res) -> None:
                nonlocal collided, t_first, t_last
                collided |= bool(res.collided)
                if len(res.t):
                    all_states.append(res.states); all_t.append(res.t)
                    t_first = res.t[0] if t_first is None else t_first
                    t_last = res.t[-1]

            while True:
                why = take_off_if_landed(ctx)  # the FPV planner and the detector need flight altitude
                if why:
                    status, cause = "failed", why
                    break
                ctx.observe(refresh=True)
                view, switch = planner_view(ctx, leg.view, leg.goal_world[:2], can_turn=True)
                if switch:
                    report(0.04, f"leg {leg.index + 1}/{n}: {switch}")
                if view == "fpv" and not fpv_sees_floor_point(ctx, leg.goal_world[:2]):
                    # the previous leg left the drone facing elsewhere: turn to the goal, then plan on what the
                    # FPV camera sees (the FPV planner plans only towards goals in its image)
                    _turn_to_goal(ctx, leg, lambda m: report(0.05, f"leg {leg.index + 1}/{n}: {m}"))
                # a top-view leg the top-view planner cannot plan turns so that the FPV planner can try
                traj = plan_leg(ctx, view, leg.goal_world, seed=inp.seed + replans,
                                allow_fallback=inp.allow_astar_fallback, alternate=True,
                                face_goal=lambda _leg=leg: _turn_to_goal(
                                    ctx, _leg, lambda m: report(0.06, f"leg {_leg.index + 1}/{n}: {m}")))
                if traj.fallback and not handed_over:
                    handed_over = True
                    handover = _fly_to_handover(ctx, leg, inp.seed + replans, inp.leg_timeout_s,
                                                lambda m: report(0.08, f"leg {leg.index + 1}/{n}: {m}"))
                    if handover is not None:
                        hop_path, hop = handover
                        record(hop)
                        if hop.status in ("reached", "stalled") and not ctx.abort_event.is_set():
                            continue  # plan the rest of the leg from here
                        status, cause = ("aborted", "aborted by the operator") if ctx.abort_event.is_set() else \
                            ("failed", f"{hop.status} on the way to the handover point: {hop.reason}")
                        break
                planner_used = planner_used or traj.planner
                if switch and planner_message is None and not traj.planner_success:
                    planner_message = f"{switch}; {traj.message}"
                planner_ok_all &= traj.planner_success
                fallback = fallback or traj.fallback
                if not traj.planner_success and planner_message is None:
                    planner_message = traj.message
                first_plan = first_plan or traj
                if not traj.path_world:
                    status, cause = "failed", f"no path: {traj.message}"
                    break
                monitor = LegMonitor(leg.goal_world[:2], ctx.config, abort=ctx.abort_event,
                                     target_fn=_target_fn(ctx, leg))

                def on_state(st, _leg=leg, _m=monitor):
                    d = _m.last_distance
                    if math.isfinite(d) and _m.samples % 25 == 0:
                        report(0.5, f"leg {_leg.index + 1}/{n} '{_leg.target}': {d:.2f} m to go")
                report(0.1, f"leg {leg.index + 1}/{n}: flying {traj.length_m:.2f} m"
                            + (" (A* fallback)" if traj.fallback else "")
                            # a note: planned by the other view's planner, or through a relay point
                            + (f" ({traj.message})" if traj.planner_success and traj.message != DIFFUSION_PATH
                               else ""))
                res = ctx.drone.fly_path(np.asarray(traj.path_world, float), timeout_s=inp.leg_timeout_s,
                                         monitor=monitor, on_state=on_state)
                record(res)
                if res.status == "reached":
                    status, cause = "reached", None
                    break
                if res.status == "stalled" and replans < ctx.config.max_replans and not ctx.abort_event.is_set():
                    replans += 1
                    report(0.3, f"leg {leg.index + 1}/{n}: stalled, replanning from the current position "
                                f"({replans}/{ctx.config.max_replans})")
                    continue
                if ctx.abort_event.is_set() or res.status == "aborted":
                    status, cause = "aborted", "aborted by the operator"
                elif res.status == "stalled":
                    status, cause = "stalled", f"stalled after {replans} replans: {res.reason}"
                else:
                    status, cause = "failed", f"{res.status}: {res.reason}"
                break
            landed = None
            if leg.action == "land" and status == "reached" and not ctx.abort_event.is_set():
                report(0.9, f"leg {leg.index + 1}/{n}: landing at '{leg.target}'")
                landed, why = land(ctx)
                if not landed:
                    status, cause = "failed", f"landing failed: {why}"
            states = np.concatenate(all_states) if all_states else np.zeros((0, 13))
            ts = np.concatenate(all_t) if all_t else np.zeros(0)
            results.append(LegResult(index=leg.index, target=leg.target, view=leg.view,
                                     planner=planner_used or leg.planner,
                                     status=status, planner_success=bool(planner_ok_all), fallback=fallback,
                                     planner_message=planner_message,
                                     planned_path_world=hop_path + (first_plan.path_world if first_plan else []),
                                     flown=_summary(states, ts, leg.goal_world[:2]), replans=replans, cause=cause,
                                     action=leg.action, landed=landed))
            report(1.0, f"leg {leg.index + 1}/{n} '{leg.target}': {status}" + (" and landed" if landed else ""))
            if status != "reached":
                stop_cause = f"mission stopped at leg {leg.index}: {cause}"
        success = all(r.status == "reached" for r in results)
        duration = float(t_last - t_first) if t_first is not None else time.monotonic() - t_wall
        n_land = sum(bool(r.landed) for r in results)
        msg = (f"all {n} legs reached" + (" and landed" if n_land else "") if success else
               f"{sum(r.status == 'reached' for r in results)}/{n} legs reached; {stop_cause}")
        return MissionResult(plan_id=inp.plan_id, success=success, legs=results, duration_s=round(duration, 3),
                             collided=collided, message=msg)
    finally:
        ctx.execution_lock.release()


def abort_mission(ctx: ToolContext, inp: AbortMissionInput, progress: ProgressFn | None = None) -> AbortMissionOutput:
    running = ctx.execution_lock.locked()
    ctx.abort_event.set()
    reply = ctx.drone.command("hold")
    accepted = getattr(reply, "accepted", True) if reply is not None else True
    why = getattr(reply, "reason", "") if reply is not None else ""
    msg = ("the running mission stops after this state; " if running else "no mission was running; ") + \
        (f"hover commanded ({why})" if accepted else f"hover command not accepted: {why}")
    return AbortMissionOutput(aborted=running, command_sent="hold", message=msg + f" — reason: {inp.reason}")
