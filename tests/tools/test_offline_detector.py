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
    from training.detector_dataset import build

    # 12 scenes (~40 top, ~30 FPV queries): with 4 (11 FPV queries) one miss moved the rate by 9 points
    return build(12, 777000, fpv_per_scene=2, with_visibility=True, desc="held-out")


def test_grounds_visible_paper_objects_in_both_views(detector, held_out):
    from bench.judging import grounding_queries
    from world.catalogue import PAPER_TARGETS

    d = held_out
    cats = [str(c) for c in d["categories"]]
    for view in ("top", "fpv"):
        hits = []
        for i, cat, boxes in grounding_queries(d, view, cats):  # the benchmark's queries
            if cat not in PAPER_TARGETS:
                continue
            depth = d["fpv_depth"][i] if view == "fpv" else None  # as the tools pass it
            dets = detector.detect(d[f"{view}_images"][i], [detector.matcher.display_name(cat)], depth=depth)
            hits.append(any(box_iou(x.box, b) >= 0.5 for x in dets for b in boxes))
        assert len(hits) >= 8, view
        assert np.mean(hits) >= 0.8, (view, np.mean(hits))  # the benchmark measures the real rate


def test_detections_read_pixels_only(detector):
    """A blank image holds nothing: no box for any phrase."""
    blank = np.full((128, 128, 3), 128, np.uint8)
    assert detector.detect(blank, ["blue box", "drawer", "landing pad"]) == []


def test_ground_gives_the_detector_the_fpv_depth(views_scene, detector):
    """FPV grounding hands the detector the observation's depth image (depth weights read it); top view: none."""
    class Recording:
        name = detector.name

        def __init__(self):
            self.depths = []

        def understand(self, phrase):
            return detector.understand(phrase)

        def detect(self, image, phrases, *, threshold=0.3, depth=None):
            self.depths.append(depth)
            return detector.detect(image, phrases, threshold=threshold, depth=depth)

    rec = Recording()
    ctx = context(views_scene, rec)
    ground(ctx, GroundInput(target="blue box", view="fpv"))
    ground(ctx, GroundInput(target="blue box", view="top"))
    assert rec.depths[0] is ctx.observation.fpv_depth and rec.depths[1] is None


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


def test_colour_words_must_agree_with_the_category(detector):
    """A colour in the phrase rules out categories of another colour; colour synonyms read as basic colours."""
    assert detector.understand("the blue carton").category == "blue_box"        # not the brown cardboard box
    assert detector.understand("the black carton").category == "black_box"
    assert detector.understand("navy box").category == "blue_box"
    assert detector.understand("brown box").category == "cardboard_box"
    assert detector.understand("carton").category == "cardboard_box"          # no colour: no constraint
    assert detector.understand("red fire extinguisher").category == "fire_extinguisher"
