"""Flight primitives: take off, land, turn in place, face a point, fly to a hover point, approach a point.

Everything flies through the same link as a mission leg (``Drone.fly_path`` / ``Drone.command``). A turn is a
``NUDGE_M`` path in the new heading: the NMPC's yaw reference is the path tangent, so it turns the drone while it
creeps forward, watched until the heading is within ``YAW_TOLERANCE_DEG`` and the drone is still.
"""

from __future__ import annotations

import math

import numpy as np

from control.quadrotor import yaw_of
from drone_link.drone import FlightResult, FlightStatus
from drone_link.ground.leg_flight import TAKEOFF_REPLY_S
from drone_link.wire.messages import Mode
from tools.context import StandingDrone, ToolContext
from tools.errors import DependencyUnavailable, ToolError
from tools.navigation.legs import plan_leg
from tools.navigation.monitor import LegMonitor
from tools.navigation.visibility import heading_to, vantage_point, wrap_angle
from tools.schemas import TrajectoryOutput

LAND_TIMEOUT_S = 20.0     # sim seconds a commanded landing may take (1 m at the node's 0.4 m/s, plus margin)
TAKEOFF_TIMEOUT_S = 15.0  # sim seconds a take-off may take
AIRBORNE_Z_M = 0.5        # below this the drone is on (or near) the floor: the FPV camera sees no flight scene
LOW_ALTITUDE_M = 0.3      # a drone reading lower than this flies at the configured altitude, not its own

NUDGE_M = 0.05           # length of the path that carries the new heading
YAW_TOLERANCE_DEG = 8.0  # turned when the heading is this close to the wanted one
STILL_MPS = 0.15         # ... and the drone is this slow
ALREADY_FACING_DEG = YAW_TOLERANCE_DEG  # a turn ends within its tolerance: asking again does nothing
TURN_END_M = 0.1         # ... and within this of the nudge path's end

APPROACH_SLACK_M = 0.3      # an approach ends within approach_m +- this of the point
APPROACH_SIGHT_Z_M = 0.3    # ... and sees it at this height (low objects' bodies)
APPROACH_SPARE_M = 0.45     # the point is inside the object: its own body does not block the view


def wait_mode(ctx: ToolContext, modes: tuple[Mode, ...], sim_timeout_s: float, *, still: bool = False) -> bool:
    """Block until the drone reports one of ``modes`` (stepping a sim-clock node), and with ``still`` until it has
    also come to rest (slower than ``STILL_MPS``: a camera image taken right after a climb is taken mid-motion);
    False on timeout."""
    def done(st) -> bool:
        return st.mode in modes and (not still or float(np.linalg.norm(st.v)) <= STILL_MPS)

    return ctx.drone.wait_for(done, sim_timeout_s + 30.0, sim_timeout_s=sim_timeout_s) is not None


LAND_CLEARANCE_M = 0.05  # a landing in place only this far outside every obstacle the NMPC avoids, or more [m]


def floor_clear(ctx: ToolContext, xy) -> bool:
    """Whether the floor under ``xy`` is clear of the obstacles as the onboard NMPC models them (their cylinders,
    grown by the drone's inflation and ``LAND_CLEARANCE_M``): a landing there goes straight down. Beside
    furniture a landing in place can hang over it, or the NMPC pushes the drone sideways all the way down. In a
    fleet it is also clear of the other drones' pads and of where they are (``Sky.floor_free``): a drone landing
    on or beside another's pad would meet it there."""
    grow = ctx.config.obstacle_inflation_m + LAND_CLEARANCE_M
    if not all(math.hypot(float(xy[0]) - cx, float(xy[1]) - cy) >= r + grow
               for group in ctx.obstacle_map.cylinder_groups() for cx, cy, r, _h in group):
        return False
    return ctx.sky is None or ctx.sky.floor_free(ctx.drone.drone_id, xy)


def land_in_place(ctx: ToolContext) -> tuple[bool, str]:
    """:func:`land` where the drone is, if the floor under it is clear (:func:`floor_clear`); otherwise it keeps
    hovering and (False, why)."""
    here = ctx.drone_state().position
    if not floor_clear(ctx, here[:2]):
        return False, (f"the floor under ({here[0]:.2f}, {here[1]:.2f}) is not clear (an obstacle, or another "
                       "drone's pad, beside it): the drone holds there; fly it over free floor first")
    return land(ctx)


def land(ctx: ToolContext) -> tuple[bool, str]:
    """Command a landing in place through the drone link and wait for mode 'landed'; (landed, why not)."""
    reply = ctx.drone.command("land")
    if not reply.accepted:
        return False, f"land command refused: {reply.reason}"
    if not wait_mode(ctx, (Mode.LANDED,), LAND_TIMEOUT_S):
        return False, f"the drone did not report 'landed' within {LAND_TIMEOUT_S:.0f} s"
    return True, ""


def take_off_if_landed(ctx: ToolContext) -> str | None:
    """Take off (to the node's take-off altitude, the flight altitude) when the drone stands on the floor, before
    an observation: the FPV planner and the detector work on images from flight altitude (a camera on the floor
    sees no flight band). None when airborne (or a drone that cannot fly), else why the take-off failed."""
    if isinstance(ctx.drone, StandingDrone):
        return None
    st = ctx.drone_state()
    if st.position[2] >= AIRBORNE_Z_M and st.mode != Mode.LANDED.label:
        return None
    if st.mode == Mode.LAND.label:  # on its way down: take off from the floor once it is there
        wait_mode(ctx, (Mode.LANDED,), LAND_TIMEOUT_S)
        st = ctx.drone_state()
    if st.mode == Mode.TAKEOFF.label:  # climbing already (another tool's take-off): let it end first
        wait_mode(ctx, (Mode.HOVER, Mode.TRACK, Mode.HOLD), TAKEOFF_TIMEOUT_S, still=True)
        st = ctx.drone_state()
        if st.position[2] >= AIRBORNE_Z_M:
            return None
    if st.mode != Mode.LANDED.label:
        # in the air but low: a take-off that an onboard hold stopped mid-climb (a neighbour came close). The
        # node refuses a second take-off; a leg straight up finishes the climb (the link resumes the hold)
        p = st.position
        res = ctx.drone.fly_path(np.array([[p[0], p[1], ctx.config.altitude_m]]), timeout_s=TAKEOFF_TIMEOUT_S)
        return None if res.status == FlightStatus.REACHED else \
            f"the climb to {ctx.config.altitude_m:.1f} m did not finish: {res.status} ({res.reason})"
    reply = ctx.drone.command("takeoff", timeout_s=TAKEOFF_REPLY_S)
    if not reply.accepted:
        return f"take-off refused: {reply.reason}"
    if not wait_mode(ctx, (Mode.HOVER, Mode.TRACK, Mode.HOLD), TAKEOFF_TIMEOUT_S, still=True):
        return f"take-off did not finish within {TAKEOFF_TIMEOUT_S:.0f} s"
    return None


def airborne_altitude(ctx: ToolContext, action: str) -> float:
    """Take off if on the floor; the altitude to fly at (the drone's, or the configured one if it reads low).
    ToolError (``action``: what could not be done) when the drone cannot fly."""
    if isinstance(ctx.drone, StandingDrone):
        raise DependencyUnavailable(f"this context has no flying drone, so it cannot {action}",
                                    "run with a simulated or real drone link")
    why = take_off_if_landed(ctx)
    if why:
        raise ToolError(f"cannot {action}: {why}", "check the drone's state with get_drone_state")
    z = ctx.drone_state().position[2]
    return z if z > LOW_ALTITUDE_M else ctx.config.altitude_m


class TurnMonitor:
    """The ``fly_path`` monitor of a turn: reached when the heading is within ``YAW_TOLERANCE_DEG`` of ``yaw``,
    the drone is within ``TURN_END_M`` of the nudge's end and still."""

    def __init__(self, yaw: float, end_xy, abort) -> None:
        self.yaw, self.end_xy, self.abort = yaw, np.asarray(end_xy, float), abort

    def __call__(self, st) -> str | None:
        if self.abort.is_set():
            return "failed:aborted by the operator"
        x = np.asarray(st.x, float)
        err = abs(wrap_angle(float(yaw_of(x[6:10])) - self.yaw))
        near = math.hypot(x[0] - self.end_xy[0], x[1] - self.end_xy[1]) <= TURN_END_M
        if math.degrees(err) <= YAW_TOLERANCE_DEG and near and float(np.linalg.norm(x[3:6])) <= STILL_MPS:
            return "reached"
        return None


def bearing_slack_deg(distance_m: float) -> float:
    """How far the bearing to a point ``distance_m`` away can swing between two turns towards it: a turn may end
    up to ``NUDGE_M + TURN_END_M`` from where it started, so asking again from there must not turn again."""
    return math.degrees(math.asin(min(1.0, (NUDGE_M + TURN_END_M) / max(distance_m, 1e-6))))


def face_heading(ctx: ToolContext, yaw: float, *, timeout_s: float = 15.0, slack_deg: float = 0.0) -> tuple[bool, str]:
    """Turn the drone to heading ``yaw`` [rad]; (turned, message). A heading within ``ALREADY_FACING_DEG +
    slack_deg`` is already faced. Raises ToolError when it cannot fly."""
    alt = airborne_altitude(ctx, "turn")
    st = ctx.drone_state()
    err = wrap_angle(yaw - st.yaw)
    if math.degrees(abs(err)) <= ALREADY_FACING_DEG + slack_deg:
        return False, f"already facing {math.degrees(st.yaw):.0f} deg"
    p = np.asarray(st.position, float)
    end = p[:2] + NUDGE_M * np.array([math.cos(yaw), math.sin(yaw)])
    path = np.array([[p[0], p[1], alt], [end[0], end[1], alt]])
    res = ctx.drone.fly_path(path, timeout_s=timeout_s, monitor=TurnMonitor(yaw, end, ctx.abort_event))
    if res.status != FlightStatus.REACHED:
        return False, f"the turn did not finish: {res.status} ({res.reason})"
    return True, f"turned from {math.degrees(st.yaw):.0f} to {math.degrees(yaw):.0f} deg"


def face_point(ctx: ToolContext, target_xy, *, timeout_s: float = 15.0) -> tuple[bool, str]:
    """Turn the drone in place to face the floor point ``target_xy``; (turned, message)."""
    p = ctx.drone_state().position
    slack = bearing_slack_deg(math.hypot(target_xy[0] - p[0], target_xy[1] - p[1]))
    return face_heading(ctx, heading_to(ctx, target_xy), timeout_s=timeout_s, slack_deg=slack)


def fly_to_point(ctx: ToolContext, xy, altitude: float, *, timeout_s: float, allow_fallback: bool, purpose: str,
                 say, seed: int = 0) -> tuple[TrajectoryOutput, FlightResult | None]:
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


def approach(ctx: ToolContext, target_xy, distance_m: float, *, timeout_s: float, say) -> str:
    """Fly to a free point ``distance_m`` (± ``APPROACH_SLACK_M``) from ``target_xy`` from which a camera at
    flight altitude sees it past the known obstacles (``visibility.vantage_point``); what was flown.
    Raises ToolError when there is no such point or the flight fails."""
    altitude = airborne_altitude(ctx, "approach")
    ctx.observe(refresh=True)  # the vantage point and the path to it come from a fresh observation
    st = ctx.drone_state()
    target = (float(target_xy[0]), float(target_xy[1]), APPROACH_SIGHT_Z_M)
    p = vantage_point(ctx, st.position[:2], target, altitude, spare_m=APPROACH_SPARE_M,
                      range_m=(distance_m - APPROACH_SLACK_M, distance_m + APPROACH_SLACK_M))
    if p is None:
        raise ToolError(f"no free point {distance_m:.1f} m from ({target[0]:.2f}, {target[1]:.2f}) sees it past "
                        "the known obstacles", "try another approach_m, or look from where the drone is")
    traj, res = fly_to_point(ctx, p, altitude, timeout_s=timeout_s, allow_fallback=True, say=say,
                             purpose="which sees the point")
    if res is None:
        raise ToolError(f"no path to the vantage point ({p[0]:.2f}, {p[1]:.2f}): {traj.message}",
                        "try another approach_m")
    if res.status not in (FlightStatus.REACHED, FlightStatus.STALLED):
        raise ToolError(f"the approach did not finish: {res.status} ({res.reason})", "check get_drone_state")
    return f"moved {traj.length_m:.2f} m to ({p[0]:.2f}, {p[1]:.2f})"


HOME_TIMEOUT_S = 60.0  # sim seconds the flight back to the pad may take
HOME_ATTEMPTS = 3      # flights home tried (each planned from where the last stopped) before landing in place


def return_home(ctx: ToolContext, home_xy, *, timeout_s: float = HOME_TIMEOUT_S) -> tuple[bool, str]:
    """Fly an airborne drone back to its start pad ``home_xy`` and land there: a fleet's drone whose mission is
    over leaves the flight band, and its pad is floor kept free of furniture (landing beside a target may put it
    on or against one). (landed, why not); a drone already on the floor stays there."""
    st = ctx.drone_state()
    if st.mode == Mode.LANDED.label:
        return True, ""
    if st.mode in (Mode.LAND.label, Mode.DESCEND.label):  # already on its way down (a failsafe, a land command)
        return (True, "") if wait_mode(ctx, (Mode.LANDED,), LAND_TIMEOUT_S) else \
            (False, f"the drone did not report 'landed' within {LAND_TIMEOUT_S:.0f} s")
    altitude = max(float(st.position[2]), ctx.config.altitude_m if st.position[2] < LOW_ALTITUDE_M else 0.0)
    for attempt in range(HOME_ATTEMPTS):
        here = ctx.drone_state().position
        if math.dist(here[:2], home_xy[:2]) <= ctx.config.reach_tolerance_m:
            break
        # planned again from where it stopped: a neighbour it held for has usually moved on by then
        traj, res = fly_to_point(ctx, home_xy[:2], altitude, timeout_s=timeout_s, allow_fallback=True,
                                 purpose="its start pad", say=lambda _m: None, seed=attempt)
        if res is not None and res.status == FlightStatus.REACHED:
            break
        if ctx.abort_event.is_set():
            return False, "aborted: the drone holds where it is"  # as abort_mission says; no landing of our own
        if attempt == HOME_ATTEMPTS - 1:
            # no way home now (another drone's airspace, no route): down where it is, out of the flight band all
            # the same; hovering on would hold airspace the others may be waiting for
            why = traj.message if res is None else res.reason
            landed, not_landed = land_in_place(ctx)
            return landed, (f"landed in place: the flight back to the pad failed ({why})" if landed else
                            f"the flight back to the pad failed ({why}), and {not_landed}")
    return land(ctx)
