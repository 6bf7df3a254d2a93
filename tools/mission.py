"""plan_mission."""
from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.schemas import PlanMissionInput, PlanMissionOutput


def plan_mission(ctx: ToolContext, inp: PlanMissionInput, progress: ProgressFn | None = None) -> PlanMissionOutput:
    raise NotImplementedError
