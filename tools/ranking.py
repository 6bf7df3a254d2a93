"""rank_candidates."""
from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.schemas import RankCandidatesInput, RankCandidatesOutput


def rank_candidates(ctx: ToolContext, inp: RankCandidatesInput, progress: ProgressFn | None = None) -> RankCandidatesOutput:
    raise NotImplementedError
