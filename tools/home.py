"""return_home: fly back to the start pad and land there.

In a fleet a drone whose share of a mission is done leaves the flight band, so that it stands in nobody's way
(``tools.navigation.sky``: a landed drone holds no airspace); its start pad is floor kept free of furniture. A
simulated drone's pad is its start; a lab site's drone's is where it stood when the server connected to it. A drone
with no pad on record (it was in the air then), or with no way home now, lands where it is, if the floor there is
clear of obstacles (``tools.navigation.flight.floor_clear``); otherwise it holds there and the tool says why. A drone
on the floor already stays there.
"""

from __future__ import annotations

import math

from drone_link.wire.messages import Mode
from tools.context import ProgressFn, ToolContext
from tools.errors import Busy, ToolError
from tools.navigation.flight import land_in_place
from tools.navigation.flight import return_home as fly_home
from tools.schemas import ReturnHomeInput, ReturnHomeOutput

PAD_RADIUS_M = 0.3  # a drone this near its pad's centre stands on it (the flight home's reach, plus landing drift)


def return_home(ctx: ToolContext, inp: ReturnHomeInput, progress: ProgressFn | None = None) -> ReturnHomeOutput:
    if not ctx.execution_lock.acquire(blocking=False):
        raise Busy("a mission is executing on this drone", "wait for it to finish or call abort_mission")
    try:
        ctx.abort_event.clear()  # a new command: an earlier abort_mission stopped the flight it was meant for
        if ctx.drone_state().mode == Mode.LANDED.label:
            why = "already on the floor"
        else:
            if progress is not None:
                progress(0.0, "returning to the start pad" if ctx.home is not None else "landing in place (no pad)")
            landed, why = fly_home(ctx, ctx.home) if ctx.home is not None else land_in_place(ctx)
            if not landed:
                raise ToolError(f"the drone did not get down: {why}",
                                "call get_drone_state; abort_mission holds it in place")
    finally:
        ctx.execution_lock.release()
    st = ctx.drone_state()
    at_home = ctx.home is not None and math.dist(st.position[:2], ctx.home[:2]) <= PAD_RADIUS_M
    return ReturnHomeOutput(landed=True, at_home=at_home, drone=st,
                            message=("on its start pad" + (f" ({why})" if why else "")) if at_home else
                            why or "landed in place (no pad)")
