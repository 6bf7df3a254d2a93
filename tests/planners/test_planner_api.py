"""plan(...) input checking and result shape, on an untrained tiny network (behaviour, not quality)."""

import numpy as np
import pytest

from planners import load_planner
from planners.config import TOPVIEW
from planners.diffusion.unet import ConditionalUNet, UNetConfig
from planners.masks import ImageNormalizer
from planners.planner import DiffusionPlanner, PlannerInputError

CFG = TOPVIEW.replace(image_hw=(16, 16), unet=UNetConfig(patch=2, widths=(8, 16), enc_widths=(8, 16), time_dim=16),
                       occupancy_channel=False)


@pytest.fixture
def planner():
    return DiffusionPlanner(ConditionalUNet(CFG.unet), CFG, ImageNormalizer([128.0] * 3, [50.0] * 3))


def test_bad_inputs_raise_typed_errors(planner):
    img = np.zeros((16, 16, 3), np.uint8)
    with pytest.raises(PlannerInputError, match="16x16"):
        planner.plan(np.zeros((32, 32, 3), np.uint8), (1, 1), (5, 5))
    with pytest.raises(PlannerInputError, match="outside"):
        planner.plan(img, (1, 1), (5, 40))
    with pytest.raises(PlannerInputError, match="RGB"):
        planner.plan(np.zeros((16, 16)), (1, 1), (5, 5))
    with pytest.raises(PlannerInputError, match="occupancy"):
        planner.plan(img, (1, 1), (5, 5), occupancy=np.zeros((8, 8), bool))
    with pytest.raises(PlannerInputError, match="steps"):
        planner.plan(img, (1, 1), (5, 5), steps=0)


def test_result_of_a_plan(planner):
    img = np.full((16, 16, 3), 200, np.uint8)
    res = planner.plan(img, (1, 1), (14, 14), candidates=3, seed=1)
    assert len(res.candidates) == 3 and res.masks.shape == (3, 16, 16)
    assert res.path_px.shape[1] == 2 and res.success == (res.chosen >= 0) == bool(len(res.path_px))
    assert res.to_dict()["sampler"] == "ddim-5"
    ddpm = planner.plan(img, (1, 1), (14, 14), candidates=2, steps=100)
    assert ddpm.sampler == "ddpm-100"


def test_unknown_planner_and_missing_weights(tmp_path):
    with pytest.raises(ValueError, match="topview"):
        load_planner("sideways")
    with pytest.raises(FileNotFoundError, match="train"):
        load_planner("topview", tmp_path / "nothing.pt")


def test_candidates_come_in_a_first_batch_then_the_rest(planner, monkeypatch):
    """K candidates: ``first_batch`` of them first; the rest are sampled only when none of those passes."""
    import planners.planner as P
    from planners.diffusion.decode import DecodeResult

    straight = np.linspace([1.0, 1.0], [14.0, 14.0], 14)
    monkeypatch.setattr(P, "decode_mask", lambda *a, **k: DecodeResult(straight.copy(), True, 0))
    img = np.full((16, 16, 3), 200, np.uint8)
    easy = planner.plan(img, (1, 1), (14, 14), candidates=6, first_batch=2)
    assert easy.success and len(easy.candidates) == 2 and easy.masks.shape[0] == 2
    hard = planner.plan(img, (1, 1), (14, 14), candidates=6, first_batch=2, check=lambda p: "rejected")
    assert not hard.success and [c.index for c in hard.candidates] == list(range(6))
    one_pass = planner.plan(img, (1, 1), (14, 14), candidates=6, first_batch=0)
    assert len(one_pass.candidates) == 6


def test_occupancy_on_the_endpoints_is_ignored_and_the_rest_is_kept_off(planner, monkeypatch):
    """The start and goal are where the caller asked to be, so occupancy there does not fail every candidate;
    occupancy elsewhere on the path does; the caller's array is not modified."""
    import planners.planner as P
    from planners.diffusion.decode import DecodeResult

    straight = np.linspace([1.0, 1.0], [14.0, 14.0], 14)
    monkeypatch.setattr(P, "decode_mask", lambda *a, **k: DecodeResult(straight.copy(), True, 0))
    img = np.full((16, 16, 3), 200, np.uint8)
    occ = np.zeros((16, 16), bool)
    occ[1, 1] = occ[14, 14] = True
    before = occ.copy()
    assert planner.plan(img, (1, 1), (14, 14), candidates=2, occupancy=occ).success
    assert np.array_equal(occ, before)
    occ[7, 7] = True
    res = planner.plan(img, (1, 1), (14, 14), candidates=2, occupancy=occ)
    assert not res.success and all("collides" in c.reason for c in res.candidates)
