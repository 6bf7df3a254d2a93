"""look_towards: turn the drone in place so its FPV camera faces a point or a heading, then observe again.

Active perception for targets that neither view shows whole: the fixed top camera covers only the middle
2 x 2 m of the arena, and the FPV camera sees what the drone happens to face. The turn is the navigation core's
(``tools.navigation.flight.face_heading``, or ``face_point`` for a point: a short path in the new heading, watched
until the drone faces it);
a drone on the floor takes off first. With ``approach_m`` the drone first flies to a vantage point of the target
(``flight.approach``: a free point about that far from it with a clear line of sight past the known obstacles),
for a target something hides from where the drone is.
"""

from __future__ import annotations

import math

from tools.context import ProgressFn, ToolContext
from tools.errors import Busy, InvalidRequest
from tools.navigation.flight import approach, face_heading, face_point
from tools.navigation.visibility import heading_to, wrap_angle
from tools.schemas import LookTowardsInput, LookTowardsOutput

AT_POINT_M = 0.05  # a point this close to the drone has no heading to face


def _validate(inp: LookTowardsInput) -> None:
    given = [v is not None for v in (inp.target_world, inp.yaw_deg, inp.turn_deg)]
    if sum(given) != 1:
        raise InvalidRequest("give exactly one of target_world, yaw_deg or turn_deg",
                             "e.g. {'target_world': [1.1, 0.0]} to face a point, {'turn_deg': 90} to scan")
    if inp.approach_m is not None and inp.target_world is None:
        raise InvalidRequest("approach_m needs target_world: the point to approach and face",
                             "e.g. {'target_world': [-0.7, 0.8], 'approach_m': 1.2}")


def _wanted_yaw(ctx: ToolContext, inp: LookTowardsInput, before: float) -> float:
    """The heading [rad] the input asks for."""
    if inp.target_world is not None:
        p = ctx.drone_state().position
        if math.hypot(inp.target_world[0] - p[0], inp.target_world[1] - p[1]) < AT_POINT_M:
            raise InvalidRequest("the drone is at that point already", "give a point away from the drone")
        return heading_to(ctx, inp.target_world)
    if inp.yaw_deg is not None:
        return math.radians(inp.yaw_deg)
    return before + math.radians(float(inp.turn_deg))


def look_towards(ctx: ToolContext, inp: LookTowardsInput, progress: ProgressFn | None = None) -> LookTowardsOutput:
    _validate(inp)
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
        yaw = wrap_angle(_wanted_yaw(ctx, inp, before))
        if progress:
            progress(0.1, f"turning to {math.degrees(yaw):.0f} deg")
        if inp.target_world is not None:  # a point: its bearing swings with where the last turn ended
            turned, msg = face_point(ctx, inp.target_world, timeout_s=inp.timeout_s)
        else:
            turned, msg = face_heading(ctx, yaw, timeout_s=inp.timeout_s)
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
