"""plan_mission: ordered, validated navigation legs (``tools.navigation.planning`` has the steps).

Only an accepted plan is stored and gets a ``plan_id`` (``execute_mission`` flies nothing else); a refused plan
says why and what to try.
"""

from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.navigation.planning import plan
from tools.schemas import PlanMissionInput, PlanMissionOutput


def plan_mission(ctx: ToolContext, inp: PlanMissionInput, progress: ProgressFn | None = None) -> PlanMissionOutput:
    out = plan(ctx, inp)
    if not out.accepted:
        return out
    return out.model_copy(update={"plan_id": ctx.missions.add(out)})
