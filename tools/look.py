"""look_towards: turn the drone in place so its FPV camera faces a point or a heading, then observe again.

Active perception for targets that neither view shows whole: the fixed top camera covers only the middle
2 x 2 m of the arena, and the FPV camera sees what the drone happens to face. Turning is flown through the same
link as any leg: a 5 cm path in the new direction (the NMPC's yaw reference is the path tangent, so it turns
the drone while it creeps forward), watched until the heading is within ``YAW_TOLERANCE_DEG`` and the drone is
still. A drone on the floor takes off first. ``execute_mission`` uses ``face_point`` before an FPV leg whose goal
the camera does not see. With ``approach_m`` the drone first flies to a vantage point of the target (a free
point about that far from it with a clear line of sight past the known obstacles), for a target something
hides from where the drone is.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from tools.context import ProgressFn, StandingDrone, ToolContext
from tools.errors import Busy, DependencyUnavailable, InvalidRequest, ToolError
from tools.schemas import LookTowardsInput, LookTowardsOutput

NUDGE_M = 0.05          # length of the path that carries the new heading
YAW_TOLERANCE_DEG = 8.0  # turned when the heading is this close to the wanted one
STILL_MPS = 0.15         # ... and the drone is this slow
ALREADY_FACING_DEG = YAW_TOLERANCE_DEG  # a turn ends within its tolerance: asking again does nothing


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class _TurnMonitor:
    def __init__(self, yaw: float, end_xy, abort) -> None:
        self.yaw, self.end_xy, self.abort = yaw, np.asarray(end_xy, float), abort

    def __call__(self, st) -> str | None:
        from control.quadrotor import yaw_of

        if self.abort.is_set():
            return "failed:aborted by the operator"
        x = np.asarray(st.x, float)
        err = abs(_wrap(float(yaw_of(x[6:10])) - self.yaw))
        near = math.hypot(x[0] - self.end_xy[0], x[1] - self.end_xy[1]) <= 0.1
        if math.degrees(err) <= YAW_TOLERANCE_DEG and near and float(np.linalg.norm(x[3:6])) <= STILL_MPS:
            return "reached"
        return None


def _airborne(ctx: ToolContext, action: str) -> float:
    """Take off if on the floor; the altitude to fly at (the drone's, or the configured one if it reads low).
    ToolError (``action``: what could not be done) when the drone cannot fly."""
    from tools.execute import take_off_if_landed

    if isinstance(ctx.drone, StandingDrone):
        raise DependencyUnavailable(f"this context has no flying drone, so it cannot {action}",
                                    "run with a simulated or real drone link")
    why = take_off_if_landed(ctx)
    if why:
        raise ToolError(f"cannot {action}: {why}", "check the drone's state with get_drone_state")
    z = ctx.drone_state().position[2]
    return z if z > 0.3 else ctx.config.altitude_m


def face_heading(ctx: ToolContext, yaw: float, *, timeout_s: float = 15.0) -> tuple[bool, str]:
    """Turn the drone to heading ``yaw`` [rad]; (turned, message). Raises ToolError when it cannot fly."""
    alt = _airborne(ctx, "turn")
    st = ctx.drone_state()
    err = _wrap(yaw - st.yaw)
    if math.degrees(abs(err)) <= ALREADY_FACING_DEG:
        return False, f"already facing {math.degrees(st.yaw):.0f} deg"
    p = np.asarray(st.position, float)
    end = p[:2] + NUDGE_M * np.array([math.cos(yaw), math.sin(yaw)])
    path = np.array([[p[0], p[1], alt], [end[0], end[1], alt]])
    res = ctx.drone.fly_path(path, timeout_s=timeout_s, monitor=_TurnMonitor(yaw, end, ctx.abort_event))
    if res.status != "reached":
        return False, f"the turn did not finish: {res.status} ({res.reason})"
    return True, f"turned from {math.degrees(st.yaw):.0f} to {math.degrees(yaw):.0f} deg"


def heading_to(ctx: ToolContext, target_xy) -> float:
    p = ctx.drone_state().position
    return math.atan2(float(target_xy[1]) - p[1], float(target_xy[0]) - p[0])


def face_point(ctx: ToolContext, target_xy, *, timeout_s: float = 15.0) -> tuple[bool, str]:
    return face_heading(ctx, heading_to(ctx, target_xy), timeout_s=timeout_s)


def fpv_sees_floor_point(ctx: ToolContext, xy, *, margin_px: float = 2.0, after_facing: bool = False) -> bool:
    """Whether the floor point ``xy`` projects inside the current FPV image (``margin_px`` from its border).

    after_facing: whether it would once the drone turned in place to face it (``face_point``): the camera
    turned about the vertical through the drone. False for a point in the blind zone under the camera (nearer
    than the image's lowest floor row, ~0.7 m at flight altitude), which no turn brings into view."""
    cam = ctx.observation.fpv_camera
    if after_facing:
        p = np.asarray(ctx.drone_state().position, float)
        turn = _wrap(heading_to(ctx, xy) - ctx.drone_state().yaw)
        c, s = math.cos(turn), math.sin(turn)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        pivot = np.array([p[0], p[1], 0.0])
        cam = replace(cam, R_wc=Rz @ cam.R_wc, t_wc=pivot + Rz @ (np.asarray(cam.t_wc, float) - pivot))
    px, depth = cam.project(np.array([[float(xy[0]), float(xy[1]), 0.0]]))
    r, c = px[0]
    return bool(depth[0] > 0 and margin_px <= r <= cam.height - 1 - margin_px
                and margin_px <= c <= cam.width - 1 - margin_px)


APPROACH_SLACK_M = 0.3      # an approach ends within approach_m +- this of the point
APPROACH_SIGHT_Z_M = 0.3    # ... and sees it at this height (low objects' bodies)
APPROACH_SPARE_M = 0.45     # the point is inside the object: its own body does not block the view


def approach(ctx: ToolContext, target_xy, distance_m: float, *, timeout_s: float, say) -> str:
    """Fly to a free point ``distance_m`` (± ``APPROACH_SLACK_M``) from ``target_xy`` from which a camera at
    flight altitude sees it past the known obstacles (``tools.trajectory.vantage_point``); what was flown.
    Raises ToolError when there is no such point or the flight fails."""
    from tools.execute import fly_to_point
    from tools.trajectory import vantage_point

    altitude = _airborne(ctx, "approach")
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
    if res.status not in ("reached", "stalled"):
        raise ToolError(f"the approach did not finish: {res.status} ({res.reason})", "check get_drone_state")
    return f"moved {traj.length_m:.2f} m to ({p[0]:.2f}, {p[1]:.2f})"


def look_towards(ctx: ToolContext, inp: LookTowardsInput, progress: ProgressFn | None = None) -> LookTowardsOutput:
    given = [v is not None for v in (inp.target_world, inp.yaw_deg, inp.turn_deg)]
    if sum(given) != 1:
        raise InvalidRequest("give exactly one of target_world, yaw_deg or turn_deg",
                             "e.g. {'target_world': [1.1, 0.0]} to face a point, {'turn_deg': 90} to scan")
    if inp.approach_m is not None and inp.target_world is None:
        raise InvalidRequest("approach_m needs target_world: the point to approach and face",
                             "e.g. {'target_world': [-0.7, 0.8], 'approach_m': 1.2}")
    if not ctx.execution_lock.acquire(blocking=False):
        raise Busy("a mission is executing on this drone", "wait for it to finish or call abort_mission")
    try:
        ctx.abort_event.clear()
        before = ctx.drone_state().yaw
        moved = ""
        if inp.approach_m is not None:
            if progress:
                progress(0.05, f"approaching ({inp.target_world[0]:.2f}, {inp.target_world[1]:.2f})")
            moved = approach(ctx, inp.target_world, inp.approach_m, timeout_s=max(inp.timeout_s, 30.0),
                             say=lambda m: progress(0.1, m) if progress else None) + ", then "
        if inp.target_world is not None:
            p = ctx.drone_state().position
            if math.hypot(inp.target_world[0] - p[0], inp.target_world[1] - p[1]) < 0.05:
                raise InvalidRequest("the drone is at that point already", "give a point away from the drone")
            yaw = heading_to(ctx, inp.target_world)
        elif inp.yaw_deg is not None:
            yaw = math.radians(inp.yaw_deg)
        else:
            yaw = before + math.radians(float(inp.turn_deg))
        if progress:
            progress(0.1, f"turning to {math.degrees(_wrap(yaw)):.0f} deg")
        turned, msg = face_heading(ctx, _wrap(yaw), timeout_s=inp.timeout_s)
        ctx.observe(refresh=True)
        st = ctx.drone_state()
        if progress:
            progress(1.0, msg)
        return LookTowardsOutput(turned=turned, yaw_before_deg=round(math.degrees(before), 1),
                                 yaw_after_deg=round(math.degrees(st.yaw), 1),
                                 position=tuple(round(float(v), 3) for v in st.position),
                                 observation_id=ctx.observation_id, message=moved + msg)
    finally:
        ctx.execution_lock.release()
