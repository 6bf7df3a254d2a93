"""ground: open-vocabulary grounding of one phrase in one view, projected to the world and associated with the
nearest motion-capture object (``tools.navigation.perception.ground_view``, which the other tools share)."""

from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.navigation.perception import candidate_doubts, ground_view, not_found_error, other_view
from tools.schemas import GroundInput, GroundOutput


def ground(ctx: ToolContext, inp: GroundInput, progress: ProgressFn | None = None) -> GroundOutput:
    g = ground_view(ctx, inp.target, inp.view, inp.threshold, inp.max_candidates)
    if not g.candidates:
        raise not_found_error(g, other_view(inp.view))
    return GroundOutput(observation_id=ctx.observation_id, view=inp.view, target=inp.target,
                        matched_category=g.category,
                        candidates=[c.model_copy(update={"doubt": d})
                                    for c, d in zip(g.candidates, candidate_doubts(ctx, g.candidates, g.category))])
