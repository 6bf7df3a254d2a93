"""Candidate ranking: the least cluttered landing pad, the medical bag nearest the person."""

from __future__ import annotations

import math

import pytest

from tests.tools.scenes import arena, context, obj
from tools.errors import InvalidRequest
from tools.ranking import rank_candidates
from tools.schemas import RankCandidatesInput


@pytest.fixture(scope="module")
def landing_ctx(detector):
    scene = arena([obj("landing_site", -0.5, 0.35, idx=0, size=(0.7, 0.7, 0.01)),
                   obj("landing_site", 0.5, 0.35, idx=1, size=(0.7, 0.7, 0.01)),
                   obj("red_box", -0.5, -0.25, size=(0.35, 0.35, 0.35)),
                   obj("bin", -0.02, 0.72, size=(0.3, 0.3, 0.5)),
                   obj("chair", -0.95, -0.1, size=(0.45, 0.45, 0.9))])
    return scene, context(scene, detector)


def test_least_cluttered_landing_site(landing_ctx):
    scene, ctx = landing_ctx
    out = rank_candidates(ctx, RankCandidatesInput(target="landing pad", criterion="least_cluttered"))
    assert len(out.ranked) == 2
    best = out.ranked[0].candidate
    assert best.grounding_id == out.best_grounding_id
    assert best.tracked_object_id == "landing_site_1"
    assert out.ranked[0].metric < out.ranked[1].metric
    assert "least cluttered" in out.reason


def test_nearest_medical_bag_to_person(detector):
    scene = arena([obj("person", 0.45, 0.2, size=(0.45, 0.45, 1.7)),
                   obj("medical_bag", 0.05, 0.0, idx=0, size=(0.4, 0.25, 0.25)),
                   obj("medical_bag", -0.6, 0.6, idx=1, size=(0.4, 0.25, 0.25))])
    ctx = context(scene, detector)
    out = rank_candidates(ctx, RankCandidatesInput(target="first aid kit", criterion="nearest_to", reference="human"))
    assert [r.candidate.tracked_object_id for r in out.ranked] == ["medical_bag_0", "medical_bag_1"]
    assert out.ranked[0].metric == pytest.approx(math.hypot(0.4, 0.2), abs=0.25)


def test_nearest_to_needs_a_reference(landing_ctx):
    with pytest.raises(InvalidRequest):
        rank_candidates(landing_ctx[1], RankCandidatesInput(target="landing pad", criterion="nearest_to"))


def test_detection_under_the_drone_is_not_a_landing_candidate(detector):
    """The top camera sees the spot the drone stands on as a pad; ranking must never offer it (it would send
    the 'landing site' leg to the drone's own start)."""
    scene = arena([obj("landing_site", 0.5, 0.35, idx=1, size=(0.7, 0.7, 0.01))])
    ctx = context(scene, detector, drone_start=(0.0, -1.0, 0.0))
    out = rank_candidates(ctx, RankCandidatesInput(target="landing pad", criterion="least_cluttered"))
    assert out.ranked, out
    for r in out.ranked:
        assert math.hypot(r.candidate.world[0] - 0.0, r.candidate.world[1] + 1.0) > 0.35, r
    assert out.ranked[0].candidate.tracked_object_id == "landing_site_1"
    assert out.ranked[0].candidate.tracked_category == "landing_site"


def test_plausible_candidates_drops_wrong_category_and_untracked(landing_ctx):
    from tools.navigation.perception import plausible_candidates
    from tools.schemas import GroundedCandidate, PixelBox

    scene, ctx = landing_ctx
    box = PixelBox(row_min=0, col_min=0, row_max=4, col_max=4)

    def cand(gid, xy, tid, tcat):
        return GroundedCandidate(grounding_id=gid, phrase="landing pad", category="landing_site", score=0.9, box=box,
                                 goal_px=(2, 2), world=(xy[0], xy[1], 0.0), tracked_object_id=tid,
                                 tracked_category=tcat, association_distance_m=0.1 if tid else None)
    keep, dropped = plausible_candidates(ctx, [cand("a", (0.5, 0.35), "landing_site_1", "landing_site"),
                                               cand("b", (-0.5, -0.25), "red_box_0", "red_box"),
                                               cand("c", (0.9, -0.6), None, None),
                                               cand("d", (0.0, -1.05), None, None)], "landing_site")
    assert [c.grounding_id for c in keep] == ["a"]
    assert len(dropped) == 3 and any("red_box" in d for d in dropped) and any("under the drone" in d for d in dropped)
