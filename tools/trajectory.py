"""plan_trajectory: preview one leg's path from the current observation, without flying.

The leg is planned as ``execute_mission`` would plan it (``tools.navigation.legs``: the view's diffusion
planner, or the other view's when the leg's camera cannot show its goal; relay points; the A* fallback, never
counted as a planner success), but without the turns a flight would make.
"""

from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.errors import InvalidRequest
from tools.navigation.legs import plan_leg, planner_view
from tools.schemas import PlanTrajectoryInput, TrajectoryOutput


def _leg_to_preview(ctx: ToolContext, inp: PlanTrajectoryInput):
    """(view, goal, start) of the leg the input names: a plan's leg (starting at the previous leg's goal unless a
    start is given), or a view and a goal."""
    if inp.plan_id is None:
        if inp.view is None or inp.goal_world is None:
            raise InvalidRequest("without a plan_id, give view and goal_world", "or pass plan_id and leg_index")
        return inp.view, inp.goal_world, inp.start_world
    legs = ctx.missions.get(inp.plan_id).plan.legs
    if inp.leg_index is None or not 0 <= inp.leg_index < len(legs):
        raise InvalidRequest(f"leg_index must be 0..{len(legs) - 1} for plan {inp.plan_id}",
                             "pass the index of the leg to preview")
    leg = legs[inp.leg_index]
    start = inp.start_world
    if start is None and inp.leg_index > 0:
        start = legs[inp.leg_index - 1].goal_world
    return leg.view, leg.goal_world, start


def plan_trajectory(ctx: ToolContext, inp: PlanTrajectoryInput, progress: ProgressFn | None = None
                    ) -> TrajectoryOutput:
    view, goal, start = _leg_to_preview(ctx, inp)
    ctx.observe(refresh=False)
    switch = None
    if inp.plan_id is not None:  # as execute_mission will plan it (without its turn: a preview does not fly)
        view, switch = planner_view(ctx, view, goal[:2], start_xy=None if start is None else start[:2])
    out = plan_leg(ctx, view, goal, start_world=start, seed=inp.seed, allow_fallback=True,
                   alternate=inp.plan_id is not None)
    return out.model_copy(update={"message": f"{switch}; {out.message}"}) if switch else out
