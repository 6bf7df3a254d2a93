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
