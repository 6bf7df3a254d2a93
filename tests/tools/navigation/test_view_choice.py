"""What each view shows of a target and the view-selection rule."""

from __future__ import annotations

import pytest

from tests.tools.scenes import context
from tools.navigation.view_choice import fpv_occlusion, recommend
from tools.schemas import ViewEvidence


@pytest.fixture(scope="module")
def ctx(views_scene, detector):
    return context(views_scene, detector)


def test_occlusion_measure_from_depth(views_scene, ctx):
    """The occlusion of the yellow box's (renderer) box is high; the blue box's is low."""
    from sim.render import render_ids
    from tools.schemas import PixelBox
    from training.detector_dataset import boxes_from_ids

    obs = ctx.observation
    ids = render_ids(views_scene, obs.fpv_camera)
    boxes = {views_scene.objects[i].id: b for i, b, _ in boxes_from_ids(ids, len(views_scene.objects))}
    pb = lambda b: PixelBox(row_min=b[0], col_min=b[1], row_max=b[2], col_max=b[3])  # noqa: E731
    assert fpv_occlusion(obs.fpv_camera, obs.fpv_depth, pb(boxes["blue_box_0"])) < 0.1
    assert fpv_occlusion(obs.fpv_camera, obs.fpv_depth, pb(boxes["yellow_box_0"])) > 0.2


def test_recommend_rules():
    top = ViewEvidence(view="top", detected=True, score=0.9)
    far = ViewEvidence(view="fpv", detected=True, score=0.9, distance_m=4.0, within_fpv_range=False)
    assert recommend(top, far, 3.0)[0] == "top" and "range" in recommend(top, far, 3.0)[1]
    cut_top = ViewEvidence(view="top", detected=True, score=0.9, truncated=True)
    near = ViewEvidence(view="fpv", detected=True, score=0.6, distance_m=1.0, within_fpv_range=True)
    assert recommend(cut_top, near, 3.0)[0] == "fpv"
    none = ViewEvidence(view="fpv", detected=False, score=0.0)
    assert recommend(ViewEvidence(view="top", detected=False, score=0.1), none, 3.0)[0] is None


def test_fpv_truncation_ignores_the_top_border():
    """The pitched-down FPV camera cuts tall objects at the top while their base is in view: not truncated
    there; the left, right and bottom borders (and every border of the top view) still count."""
    from tools.navigation.view_choice import truncated
    from tools.schemas import PixelBox

    shape = (120, 160, 3)
    cut_at_top = PixelBox(row_min=0.0, col_min=40.0, row_max=80.0, col_max=70.0)
    assert truncated(cut_at_top, shape) and not truncated(cut_at_top, shape, top_counts=False)
    for box in (PixelBox(row_min=10.0, col_min=0.0, row_max=80.0, col_max=30.0),
                PixelBox(row_min=10.0, col_min=40.0, row_max=120.0, col_max=70.0),
                PixelBox(row_min=10.0, col_min=130.0, row_max=80.0, col_max=160.0)):
        assert truncated(box, shape, top_counts=False)
    assert not truncated(PixelBox(row_min=10.0, col_min=40.0, row_max=80.0, col_max=70.0), shape, top_counts=False)
