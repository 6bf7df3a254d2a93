"""View selection: FPV for a near, whole, unoccluded target; top for one the FPV view sees occluded."""

from __future__ import annotations

import pytest

from tests.tools.scenes import context
from tools.schemas import SelectViewsInput
from tools.views import select_views


@pytest.fixture(scope="module")
def ctx(views_scene, detector):
    return context(views_scene, detector)


def test_near_clear_target_goes_to_fpv_and_occluded_to_top(ctx):
    out = select_views(ctx, SelectViewsInput(targets=["blue box", "yellow box"]))
    blue, yellow = out.targets
    ev = {e.view: e for e in blue.evidence}
    assert ev["top"].detected and ev["fpv"].detected  # both views see it ...
    assert ev["fpv"].within_fpv_range and ev["fpv"].occlusion < 0.2 and not ev["fpv"].truncated
    assert blue.recommended_view == "fpv"            # ... and FPV wins on local context
    assert "FPV" in blue.reason
    evy = {e.view: e for e in yellow.evidence}
    assert evy["top"].detected
    assert yellow.recommended_view == "top"
    if evy["fpv"].detected:  # a sliver beside the plant: the occlusion evidence must say so
        assert evy["fpv"].occlusion >= 0.2 or evy["fpv"].truncated
