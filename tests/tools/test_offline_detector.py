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

    # 12 scenes (~40 top, ~30 FPV queries): with 4 (11 FPV queries) one miss moved the rate by 9 points
    return build(12, 777000, fpv_per_scene=2, with_visibility=True, desc="held-out")


def test_grounds_visible_paper_objects_in_both_views(detector, held_out):
    from tools.detection.dataset import grounding_queries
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


def test_training_data_files_concatenate_and_focus_sampling(tmp_path):
    from tools.detection.train import ViewData, _load_many

    def part(n_top, cats):
        return {"categories": np.asarray(["a", "b"]), "top_images": np.zeros((n_top, 8, 8, 3), np.uint8),
                "fpv_images": np.zeros((1, 8, 8, 3), np.uint8), "top_img": np.arange(n_top, dtype=np.int32),
                "top_box": np.zeros((n_top, 4), np.float32), "top_cat": np.asarray(cats, np.int16),
                "fpv_img": np.zeros(0, np.int32), "fpv_box": np.zeros((0, 4), np.float32),
                "fpv_cat": np.zeros(0, np.int16)}

    np.savez(tmp_path / "a.npz", **part(2, [0, 0]))
    np.savez(tmp_path / "b.npz", **part(3, [1, 0, 0]))
    d = _load_many([str(tmp_path / "a.npz"), str(tmp_path / "b.npz")])
    assert len(d["top_images"]) == 5 and d["top_img"].tolist() == [0, 1, 2, 3, 4]
    vd = ViewData(d["top_images"], d["top_img"], d["top_box"], d["top_cat"], True)
    p = vd.sampling([1], 3.0)  # image 2 holds category "b"
    assert p[2] == pytest.approx(3 * p[0]) and p.sum() == pytest.approx(1.0)
    bad = part(1, [0])
    bad["categories"] = np.asarray(["a", "c"])
    np.savez(tmp_path / "c.npz", **bad)
    with pytest.raises(ValueError, match="different categories"):
        _load_many([str(tmp_path / "a.npz"), str(tmp_path / "c.npz")])


def test_visibility_counts_the_image_border_as_an_occluder():
    """An object half outside the frame is about half visible (the benchmark's ">= 50 % visible" rule)."""
    from sim.render import render_ids
    from tools.detection.dataset import _visible_fraction
    from world.camera import top_view_camera
    from world.scene import Scene, SceneObject

    cam = top_view_camera((0.0, 0.0), coverage_m=2.0)  # the frame spans x, y in [-1, 1] m on the floor
    for x, expected in ((0.0, 1.0), (1.0, 0.5), (1.15, 0.125)):
        scene = Scene(objects=(SceneObject(id="b", category="blue_box", x=x, y=0.0, size=(0.4, 0.4, 0.02)),),
                      wall_boundary=False)
        px = int((render_ids(scene, cam) == 0).sum())
        vis, inframe = _visible_fraction(scene, 0, cam, px)
        assert vis == pytest.approx(expected, abs=0.04) and inframe == pytest.approx(expected, abs=0.04), x


def test_grounding_queries_count_the_border_unless_asked_not_to_and_refuse_old_renders():
    from tools.detection.dataset import grounding_queries

    d = {"top_img": np.array([0, 0, 1]), "top_box": np.zeros((3, 4), np.float32), "top_cat": np.array([0, 1, 0]),
         "top_px": np.array([500, 500, 10]), "top_vis": np.array([0.3, 0.9, 1.0], np.float32),
         "top_inframe": np.array([0.4, 1.0, 1.0], np.float32)}
    # instance 0 is 30 % visible (75 % of the part inside the frame); instance 2 is too small
    assert [(i, c) for i, c, _ in grounding_queries(d, "top", ["a", "b"])] == [(0, "b")]
    assert [(i, c) for i, c, _ in grounding_queries(d, "top", ["a", "b"], border_hides=False)] == [(0, "a"), (0, "b")]
    old = {k: v for k, v in d.items() if k != "top_inframe"}
    with pytest.raises(ValueError, match="rebuild"):
        grounding_queries(old, "top", ["a", "b"])
