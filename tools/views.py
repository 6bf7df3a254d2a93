"""select_views: per target and view, the evidence, and a recommended view with a one-line reason.

The evidence and the rule are the navigation core's (``tools.navigation.view_choice``): the FPV view when it sees
the target near, whole and clear; else the top view when it sees it whole; else the better partial sighting.
The agent may override.
"""

from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.navigation.view_choice import recommend, view_evidence
from tools.schemas import SelectViewsInput, SelectViewsOutput, TargetViews


def select_views(ctx: ToolContext, inp: SelectViewsInput, progress: ProgressFn | None = None) -> SelectViewsOutput:
    out = []
    for i, phrase in enumerate(inp.targets):
        gt, top = view_evidence(ctx, phrase, "top", inp.threshold)
        gf, fpv = view_evidence(ctx, phrase, "fpv", inp.threshold)
        if not gt.known:
            view, reason = None, gt.note + ": rephrase the target"
        else:
            view, reason = recommend(top, fpv, ctx.config.fpv_range_m)
        out.append(TargetViews(target=phrase, matched_category=gt.category, evidence=[top, fpv],
                               recommended_view=view, reason=reason))
        if progress:
            progress((i + 1) / len(inp.targets), f"views for '{phrase}': {view}")
    return SelectViewsOutput(observation_id=ctx.observation_id, targets=out)
