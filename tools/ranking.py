"""rank_candidates: choose among several detections of one phrase (the paper's candidate-aware grounding).

least_cluttered: for each candidate (e.g. each detected landing pad), the fraction of a disc of ``radius_m``
around its world point that is covered by obstacle footprints of any height (the arena's obstacle map: the
same list the NMPC avoids), plus a small term for the distance to the nearest obstacle; lower is better.
nearest_to: the horizontal distance from each candidate to the best detection of the reference phrase, in the
candidates' view or, where that view does not show the reference, in the other one (world metres either way).
"""

from __future__ import annotations

import math

import numpy as np

from tools.context import ProgressFn, ToolContext
from tools.errors import InvalidRequest, TargetNotFound
from tools.navigation.perception import ground_view, not_found_error, other_view, plausible_candidates
from tools.schemas import RankCandidatesInput, RankCandidatesOutput, RankedCandidate
from world.occupancy import footprint_distance


def clutter(ctx: ToolContext, xy: tuple[float, float], radius_m: float, n: int = 41) -> tuple[float, float]:
    """(covered fraction of the disc, distance to the nearest obstacle footprint [m]) around ``xy``."""
    g = np.linspace(-radius_m, radius_m, n)
    X, Y = np.meshgrid(g, g)
    disc = X ** 2 + Y ** 2 <= radius_m ** 2
    pts = np.stack([X[disc] + xy[0], Y[disc] + xy[1]], 1)
    obstacles = ctx.obstacle_map.obstacle_footprints()
    covered = np.zeros(len(pts), bool)
    nearest = math.inf
    for o in obstacles:
        d = footprint_distance(o, pts)
        covered |= d <= 0
        nearest = min(nearest, float(footprint_distance(o, np.array([xy]))[0]))
    return float(covered.mean()), nearest


def rank_candidates(ctx: ToolContext, inp: RankCandidatesInput, progress: ProgressFn | None = None
                    ) -> RankCandidatesOutput:
    if inp.criterion == "nearest_to" and not inp.reference:
        raise InvalidRequest("criterion 'nearest_to' needs a reference phrase", "pass reference='person'")
    g = ground_view(ctx, inp.target, inp.view, inp.threshold)
    if not g.candidates:
        raise not_found_error(g, other_view(inp.view))
    cands, dropped = plausible_candidates(ctx, g.candidates, g.category)
    if not cands:
        raise TargetNotFound(f"every detection of '{inp.target}' in the {inp.view} view was rejected: "
                             + "; ".join(dropped), "rephrase the target or ground it in the other view")
    ranked = []
    if inp.criterion == "least_cluttered":
        for c in cands:
            frac, nearest = clutter(ctx, c.world[:2], inp.radius_m)
            metric = frac + 0.02 * math.exp(-max(nearest, 0.0) / 0.3)  # ties broken by the nearest obstacle
            ranked.append((metric, c, f"{frac:.0%} of the {inp.radius_m:.1f} m disc is obstacle; nearest obstacle "
                                      f"{nearest:.2f} m away"))
        reason_fmt = "least cluttered: {detail}"
    else:
        ref = ground_view(ctx, inp.reference, inp.view, inp.threshold)
        where = ""
        if not ref.candidates:  # hidden in this view: distances are world metres, so the other view's will do
            alt = ground_view(ctx, inp.reference, other_view(inp.view), inp.threshold)
            if not alt.candidates:
                raise not_found_error(ref, other_view(inp.view))
            ref, where = alt, f", seen in the {other_view(inp.view)} view"
        r = ref.candidates[0]
        for c in cands:
            d = math.hypot(c.world[0] - r.world[0], c.world[1] - r.world[1])
            ranked.append((d, c, f"{d:.2f} m from the {inp.reference} ({r.grounding_id}{where})"))
        reason_fmt = "nearest to the " + inp.reference + ": {detail}"
    ranked.sort(key=lambda t: t[0])
    out = [RankedCandidate(rank=i + 1, candidate=c, metric=round(m, 4), detail=d) for i, (m, c, d) in enumerate(ranked)]
    return RankCandidatesOutput(criterion=inp.criterion, ranked=out, best_grounding_id=out[0].candidate.grounding_id,
                                reason=reason_fmt.format(detail=out[0].detail) + (
                                    f" (of {len(out)} candidates)" if len(out) > 1 else " (the only candidate)")
                                + ("; not considered: " + "; ".join(dropped) if dropped else ""))
