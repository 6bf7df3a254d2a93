"""The offline detector's network: configurable width/depth, widening that keeps the function, checkpoint round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tools.detection.network import CenterDetector
from tools.detection.train import widen_from


@pytest.mark.parametrize("width,extra", [((16, 32, 48), 0), ((24, 48, 96), 0), ((16, 32, 48), 2)])
def test_output_shapes_for_both_views(width, extra):
    m = CenterDetector(5, width, extra).eval()
    with torch.no_grad():
        for h, w in ((128, 128), (85, 128)):
            heat, ltrb = m(torch.randn(1, 3, h, w))
            assert heat.shape == (1, 5, (h + 1) // 2, (w + 1) // 2) and ltrb.shape == (1, 4, (h + 1) // 2, (w + 1) // 2)
            assert (ltrb >= 0).all()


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


def test_checkpoint_width_and_depth_round_trip(tmp_path):
    from tools.detection.offline import OfflineDetector

    m = CenterDetector(2, (8, 16, 24), 1)
    ckpt = {"state_dict": m.state_dict(), "categories": ["blue_box", "drawer"], "width": [8, 16, 24], "extra": 1,
            "mean": np.full(3, 0.5, np.float32), "std": np.full(3, 0.25, np.float32),
            "vocabulary": {"blue_box": ["blue box"], "drawer": ["drawer"]}}
    torch.save(ckpt, tmp_path / "w.pt")
    det = OfflineDetector.load(tmp_path / "w.pt")
    assert det.model.width == (8, 16, 24) and det.model.extra == 1
    peaks, ltrb = det.heatmaps(np.zeros((85, 128, 3), np.uint8))
    assert peaks.shape == (2, 43, 64) and ltrb.shape == (4, 43, 64)
