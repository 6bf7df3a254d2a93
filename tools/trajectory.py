"""plan_trajectory."""
from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.schemas import PlanTrajectoryInput, TrajectoryOutput


def plan_trajectory(ctx: ToolContext, inp: PlanTrajectoryInput, progress: ProgressFn | None = None) -> TrajectoryOutput:
    raise NotImplementedError
