"""The one training loop: lowers the loss on a tiny dataset, checkpoints, resumes, exports loadable weights."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from planners.checkpoint import load_model
from planners.config import TOPVIEW, TrainConfig
from planners.diffusion.schedule import NoiseSchedule
from planners.diffusion.unet import ConditionalUNet, UNetConfig
from planners.masks import ImageNormalizer
from planners.planner import DiffusionPlanner
from training.planner_dataset import load_split, save_split
from training.planner_train import export_weights, train, validation_loss

TINY = TOPVIEW.replace(image_hw=(16, 16), unet=UNetConfig(patch=2, widths=(8, 16), enc_widths=(8, 16), time_dim=16),
                       occupancy_channel=False,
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
    from training.planner_train import lr_factor

    tc = TrainConfig(epochs=30, anneal_epochs=10, anneal_floor=0.05)
    assert lr_factor(0, 0.0, 100, tc) == 0.01  # warm-up
    assert lr_factor(500, 5.0, 100, tc) == 1.0 and lr_factor(5000, 19.99, 100, tc) == 1.0  # constant
    assert abs(lr_factor(5000, 25.0, 100, tc) - (0.05 + 0.95 * 0.5)) < 1e-9  # half way down the cosine
    assert abs(lr_factor(9000, 30.0, 100, tc) - 0.05) < 1e-9  # ends at the floor
    f = [lr_factor(9000, e, 100, tc) for e in np.linspace(20, 30, 21)]
    assert all(a >= b for a, b in zip(f, f[1:]))  # monotone down
    # extending the run moves the anneal to the new end; the dataset size does not enter
    assert lr_factor(9000, 25.0, 100, replace(tc, epochs=40)) == 1.0


def test_withheld_obstacles_go_wholly_or_one_connected_obstacle_at_a_time():
    from training.planner_train import withhold_obstacles

    occ = np.zeros((40, 6, 6), bool)
    occ[:, 0, 0:2] = True  # two separate obstacles per map
    occ[:, 4:6, 4] = True
    rng = np.random.default_rng(0)
    kept = withhold_obstacles(occ, TrainConfig(occupancy_blank=0.0, obstacle_drop=0.0), rng)
    assert np.array_equal(kept, occ)
    assert not withhold_obstacles(occ, TrainConfig(occupancy_blank=1.0, obstacle_drop=0.0), rng).any()
    part = withhold_obstacles(occ, TrainConfig(occupancy_blank=0.0, obstacle_drop=1.0), rng)
    assert np.array_equal(occ, occ | part)  # only removes
    a, b = part[:, 0, 0:2], part[:, 4:6, 4]
    assert (a.all(1) | ~a.any(1)).all() and (b.all(1) | ~b.any(1)).all()  # an obstacle goes whole or stays
    assert 5 < a.all(1).sum() < 35 and 5 < b.all(1).sum() < 35  # each dropped about half the time


def test_a_run_started_from_a_checkpoint_with_a_new_occupancy_channel_begins_as_the_old_network(tiny_data, tmp_path):
    """``--init-from``: the encoder's new input channel starts at zero, so the network computes what the old
    one did whatever the map says; training then lowers the loss with the map in view."""
    from training.planner_train import condition_input, init_from_checkpoint

    tr, va = tiny_data
    train(TINY.replace(train=replace(TINY.train, epochs=1)), tr, va, tmp_path / "old", progress=False,
          log=lambda *_: None)
    old_model, _, old_norm, _ = load_model(tmp_path / "old" / "best.pt")
    occ_cfg = TINY.replace(unet=replace(TINY.unet, image_channels=4), occupancy_channel=True)
    new_model = ConditionalUNet(occ_cfg.unet).eval()
    norm = init_from_checkpoint(new_model, ImageNormalizer.fit(condition_input(tr, np.arange(len(tr)), occ_cfg)),
                                tmp_path / "old" / "best.pt")
    assert norm.state_dict()["mean"][:3] == old_norm.state_dict()["mean"] and len(norm.state_dict()["mean"]) == 4
    idx = np.arange(4)
    x_t, t = torch.randn(4, 3, 16, 16), torch.tensor([0, 30, 60, 99])
    with torch.no_grad():
        want = old_model(x_t, t, old_norm(tr.image_input(idx)))
        got = new_model(x_t, t, norm(condition_input(tr, idx, occ_cfg)))
    assert torch.allclose(want, got, atol=1e-5)
    hist = train(occ_cfg, tr, va, tmp_path / "new", init_from=tmp_path / "old" / "best.pt", progress=False,
                 log=lambda *_: None)
    assert hist["init_from"].endswith("best.pt") and hist["epochs"][-1]["val"]["loss"] < hist["epochs"][0]["val"]["loss"]
    with pytest.raises(ValueError, match="cannot start from"):  # a different network does not fit
        init_from_checkpoint(ConditionalUNet(replace(occ_cfg.unet, widths=(8, 24))), norm, tmp_path / "old" / "best.pt")


def test_an_occupancy_conditioned_planner_sees_the_map_except_when_blind():
    # no inpainting of the map: what differs below differs through the network's input alone
    occ_cfg = TINY.replace(unet=replace(TINY.unet, image_channels=4), occupancy_channel=True,
                           sampling=replace(TINY.sampling, inpaint_occupancy=False))
    torch.manual_seed(0)
    model = ConditionalUNet(occ_cfg.unet).eval()
    planner = DiffusionPlanner(model, occ_cfg, ImageNormalizer([128.0] * 3 + [0.0], [50.0] * 3 + [1.0]))
    img = np.full((16, 16, 3), 200, np.uint8)
    occ = np.zeros((16, 16), bool)
    occ[8, 2:14] = True
    kw = dict(candidates=2, seed=3)
    no_map = planner.plan(img, (2, 2), (13, 13), **kw).masks
    with_map = planner.plan(img, (2, 2), (13, 13), occupancy=occ, **kw).masks
    blind = planner.plan(img, (2, 2), (13, 13), occupancy=occ, decode_around_obstacles=False, **kw).masks
    assert not np.allclose(no_map, with_map) and np.allclose(no_map, blind)
    with pytest.raises(ValueError, match="image_channels"):
        TINY.replace(occupancy_channel=True)  # 3 channels cannot hold RGB and the map
