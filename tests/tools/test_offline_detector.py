"""The offline detector on held-out renders (seeds never used in training), paraphrases and not-found errors."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tools.scenes import context
from tools.detection.base import box_iou
from tools.errors import TargetNotFound, UnknownTarget
from tools.grounding import ground
from tools.schemas import GroundInput


@pytest.fixture(scope="module")
def held_out():
    from tools.detection.dataset import build

    return build(4, 777000, fpv_per_scene=2, with_visibility=True, desc="held-out")


def test_grounds_visible_paper_objects_in_both_views(detector, held_out):
    from sim.catalogue import PAPER_TARGETS

    d = held_out
    cats = [str(c) for c in d["categories"]]
    for view in ("top", "fpv"):
        imgs = d[f"{view}_images"]
        hits = []
        for i, box, c, px, vis in zip(d[f"{view}_img"], d[f"{view}_box"], d[f"{view}_cat"], d[f"{view}_px"],
                                      d[f"{view}_vis"]):
            cat = cats[int(c)]
            if cat not in PAPER_TARGETS or px < 20 or vis < 0.5:
                continue
            dets = detector.detect(imgs[int(i)], [detector.matcher.display_name(cat)])
            hits.append(any(box_iou(x.box, tuple(box)) >= 0.5 for x in dets))
        assert len(hits) >= 8, view
        assert np.mean(hits) >= 0.8, (view, np.mean(hits))  # the benchmark measures the real rate


def test_detections_read_pixels_only(detector):
    """A blank image holds nothing: no box for any phrase."""
    blank = np.full((128, 128, 3), 128, np.uint8)
    assert detector.detect(blank, ["blue box", "drawer", "landing pad"]) == []


def test_paraphrase_grounding(views_scene, detector):
    ctx = context(views_scene, detector)
    a = ground(ctx, GroundInput(target="the extinguisher", view="top")).candidates[0]
    b = ground(ctx, GroundInput(target="fire extinguisher", view="top")).candidates[0]
    assert a.category == b.category == "fire_extinguisher"
    assert box_iou((a.box.row_min, a.box.col_min, a.box.row_max, a.box.col_max),
                   (b.box.row_min, b.box.col_min, b.box.row_max, b.box.col_max)) > 0.99
    c = ground(ctx, GroundInput(target="set of drawers", view="top")).candidates[0]
    assert c.tracked_object_id == "drawer_0"


def test_not_found_says_what_to_try(views_scene, detector):
    ctx = context(views_scene, detector)
    with pytest.raises(TargetNotFound) as e:
        ground(ctx, GroundInput(target="heater", view="top"))
    assert "threshold" in e.value.hint and "fpv" in e.value.hint and "rephrase" in e.value.hint
    with pytest.raises(UnknownTarget) as e:
        ground(ctx, GroundInput(target="spaceship", view="fpv"))
    assert "rephrase" in e.value.hint and "known:" in e.value.message
