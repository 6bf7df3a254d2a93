"""execute_mission and abort_mission."""
from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.schemas import AbortMissionInput, AbortMissionOutput, ExecuteMissionInput, MissionResult


def execute_mission(ctx: ToolContext, inp: ExecuteMissionInput, progress: ProgressFn | None = None) -> MissionResult:
    raise NotImplementedError


def abort_mission(ctx: ToolContext, inp: AbortMissionInput, progress: ProgressFn | None = None) -> AbortMissionOutput:
    raise NotImplementedError
