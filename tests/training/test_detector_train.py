"""The offline detector's training: widening that keeps the function, batches, several data files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tools.detection.network import CenterDetector
from training.detector_train import ViewData, _load_many, widen_from


def test_widening_preserves_the_function():
    torch.manual_seed(0)
    old = CenterDetector(6, (16, 32, 48))
    with torch.no_grad():  # non-trivial BN statistics so the copy of every tensor kind matters
        for mod in old.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_mean.uniform_(-0.5, 0.5); mod.running_var.uniform_(0.5, 2.0)
                mod.weight.uniform_(0.5, 1.5); mod.bias.uniform_(-0.2, 0.2)
    old.eval()
    new = CenterDetector(6, (32, 64, 96))
    widen_from(new, old.state_dict(), (16, 32, 48))
    new.eval()
    x = torch.randn(2, 3, 85, 128)
    with torch.no_grad():
        (h0, l0), (h1, l1) = old(x), new(x)
    assert torch.allclose(h0, h1, atol=1e-5) and torch.allclose(l0, l1, atol=1e-5)


@pytest.mark.parametrize("top", [True, False])
def test_training_batches_augment_rgb_and_depth_alike(top):
    images = np.zeros((1, 16, 16, 3), np.uint8)
    images[0, 1:7, 2:10] = 255                      # a bright object off every symmetry axis...
    depth = np.zeros((1, 16, 16), np.float16)
    depth[0, 1:7, 2:10] = 0.5                      # ...and near (channel 1) where it is
    vd = ViewData(images, np.zeros(0, np.int32), np.zeros((0, 4), np.float32), np.zeros(0, np.int16), top, depth)
    mean, std = torch.full((3,), 0.5), torch.full((3,), 0.5)
    rr, cc = torch.meshgrid(torch.arange(16.0), torch.arange(16.0), indexing="ij")

    def centroid(w):
        w = w - w.min()
        return torch.stack([(w * rr).sum() / w.sum(), (w * cc).sum() / w.sum()])

    rng = np.random.default_rng(3)
    for _ in range(16):  # flips / turns drawn at random (top: also a blur of the RGB): depth stays in register
        x = vd.batch([0], rng, 2, mean, std, with_depth=True)[0]
        assert x.shape == (1, 4, 16, 16)
        assert torch.allclose(centroid(x[0, 0]), centroid(x[0, 3]), atol=0.6)
    x = vd.batch([0], rng, 2, mean, std, with_depth=True, depth_dropout=1.0)[0]
    assert (x[:, 3] == 0).all()
    assert vd.batch([0], rng, 2, mean, std)[0].shape == (1, 3, 16, 16)


def test_training_data_files_concatenate_and_focus_sampling(tmp_path):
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
