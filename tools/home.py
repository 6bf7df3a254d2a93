"""return_home: fly back to the start pad and land there.

In a fleet a drone whose share of a mission is done leaves the flight band, so that it stands in nobody's way
(``tools.navigation.sky``: a landed drone holds no airspace); its start pad is floor kept free of furniture. A
drone with no pad on record (a lab site's drone whose file names none), or with no way home now, lands where it
is.
"""

from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.errors import ToolError
from tools.navigation.flight import land
from tools.navigation.flight import return_home as fly_home
from tools.schemas import ReturnHomeInput, ReturnHomeOutput


def return_home(ctx: ToolContext, inp: ReturnHomeInput, progress: ProgressFn | None = None) -> ReturnHomeOutput:
    if progress is not None:
        progress(0.0, "returning to the start pad" if ctx.home is not None else "landing in place (no pad)")
    landed, why = fly_home(ctx, ctx.home) if ctx.home is not None else land(ctx)
    if not landed:
        raise ToolError(f"the drone did not get down: {why}", "call get_drone_state; abort_mission holds it in place")
    at_home = ctx.home is not None and not why
    return ReturnHomeOutput(landed=True, at_home=at_home, drone=ctx.drone_state(),
                            message="landed on its start pad" if at_home else why or "landed in place (no pad)")
