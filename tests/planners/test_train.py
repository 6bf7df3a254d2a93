"""The one training loop: lowers the loss on a tiny dataset, checkpoints, resumes, exports loadable weights."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from planners.config import TOPVIEW, TrainConfig
from planners.dataset import load_split, save_split
from planners.diffusion.schedule import NoiseSchedule
from planners.diffusion.train import export_weights, load_model, train, validation_loss
from planners.diffusion.unet import ConditionalUNet, UNetConfig
from planners.masks import ImageNormalizer
from planners.planner import DiffusionPlanner

TINY = TOPVIEW.replace(image_hw=(16, 16), unet=UNetConfig(patch=2, widths=(8, 16), enc_widths=(8, 16), time_dim=16),
                       train=TrainConfig(epochs=3, batch_size=8, lr=3e-3, ema_decay=0.9, augment="dihedral"))


def test_short_training_lowers_the_loss_and_resumes(tiny_data, tmp_path):
    torch.set_num_threads(1)
    tr, va = tiny_data
    torch.manual_seed(0)
    before = validation_loss(ConditionalUNet(TINY.unet), NoiseSchedule(100), va, ImageNormalizer.fit(tr.images), TINY)
    hist = train(TINY, tr, va, tmp_path, progress=False, log=lambda *_: None)
    assert len(hist["epochs"]) == 3
    after = hist["epochs"][-1]["val"]["loss"]
    assert after < 0.5 * before["loss"], (before, after)
    assert (tmp_path / "last.pt").exists() and (tmp_path / "best.pt").exists()
    assert json.loads((tmp_path / "history.json").read_text())["best_val"] == hist["best_val"]
    # resume: a longer run continues from epoch 3 instead of starting over, also when inference-only settings
    # (the sampling defaults) changed since the checkpoint; a different network does not resume
    longer = TINY.replace(train=replace(TINY.train, epochs=4), sampling=replace(TINY.sampling, first_batch=2))
    logs = []
    hist2 = train(longer, tr, va, tmp_path, progress=False, log=logs.append)
    assert any("resumed" in m for m in logs) and [e["epoch"] for e in hist2["epochs"]] == [1, 2, 3, 4]
    wider = longer.replace(unet=replace(TINY.unet, widths=(8, 24)))
    with pytest.raises(ValueError, match="different model"):
        train(wider, tr, va, tmp_path, progress=False, log=lambda *_: None)


def test_exported_weights_rebuild_the_planner(tiny_data, tmp_path):
    tr, va = tiny_data
    cfg = TINY.replace(train=replace(TINY.train, epochs=1))
    train(cfg, tr, va, tmp_path, progress=False, log=lambda *_: None)
    dst = export_weights(tmp_path / "best.pt", tmp_path / "w.pt")
    assert dst.stat().st_size < (tmp_path / "best.pt").stat().st_size  # float16, no optimiser state
    model, cfg2, norm, info = load_model(dst)
    assert cfg2 == cfg and info["epoch"] == 1
    planner = DiffusionPlanner(model, cfg2, norm, info)
    res = planner.plan(va.images[0], va.start[0], va.goal[0], candidates=3, occupancy=va.occupancy[0])
    assert res.masks.shape == (3, 16, 16) and len(res.candidates) == 3 and res.sampler == "ddim-5"
    assert set(res.timing) == {"encode_ms", "sample_ms", "decode_ms", "total_ms"}


def test_dataset_round_trip(tiny_data, tmp_path):
    tr, _ = tiny_data
    samples = [{"image": tr.images[i], "start": tr.start[i], "goal": tr.goal[i], "traj": tr.traj[i],
                "occupancy": tr.occupancy[i], "path": tr.path(i), "scene_seed": 7} for i in range(5)]
    save_split(tmp_path / "topview" / "val.npz", samples, {"note": "test"})
    back = load_split(tmp_path, "topview", "val")
    assert len(back) == 5 and back.meta == {"note": "test"}
    assert np.array_equal(back.traj, tr.traj[:5]) and np.array_equal(back.path(3), tr.path(3))
    x0 = back.x0(np.arange(5), TOPVIEW)
    assert x0.shape == (5, 3, 16, 16) and x0.min() == -1 and x0.max() == 1
    assert (tmp_path / ".gitignore").read_text().strip().endswith("*")


def test_learning_rate_warms_up_holds_then_anneals_over_the_last_epochs():
    from planners.diffusion.train import lr_factor

    tc = TrainConfig(epochs=30, anneal_epochs=10, anneal_floor=0.05)
    assert lr_factor(0, 0.0, 100, tc) == 0.01  # warm-up
    assert lr_factor(500, 5.0, 100, tc) == 1.0 and lr_factor(5000, 19.99, 100, tc) == 1.0  # constant
    assert abs(lr_factor(5000, 25.0, 100, tc) - (0.05 + 0.95 * 0.5)) < 1e-9  # half way down the cosine
    assert abs(lr_factor(9000, 30.0, 100, tc) - 0.05) < 1e-9  # ends at the floor
    f = [lr_factor(9000, e, 100, tc) for e in np.linspace(20, 30, 21)]
    assert all(a >= b for a, b in zip(f, f[1:]))  # monotone down
    # extending the run moves the anneal to the new end; the dataset size does not enter
    assert lr_factor(9000, 25.0, 100, replace(tc, epochs=40)) == 1.0
