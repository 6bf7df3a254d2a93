"""The offline detector's network: configurable width/depth, depth input, checkpoint round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tools.detection.network import CenterDetector


@pytest.mark.parametrize("width,extra", [((16, 32, 48), 0), ((24, 48, 96), 0), ((16, 32, 48), 2)])
def test_output_shapes_for_both_views(width, extra):
    m = CenterDetector(5, width, extra).eval()
    with torch.no_grad():
        for h, w in ((128, 128), (85, 128)):
            heat, ltrb = m(torch.randn(1, 3, h, w))
            assert heat.shape == (1, 5, (h + 1) // 2, (w + 1) // 2) and ltrb.shape == (1, 4, (h + 1) // 2, (w + 1) // 2)
            assert (ltrb >= 0).all()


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


def _random_bn(model: CenterDetector) -> CenterDetector:
    """Non-trivial BN statistics, so a function-preserving copy has to copy every tensor kind right."""
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_mean.uniform_(-0.5, 0.5); mod.running_var.uniform_(0.5, 2.0)
                mod.weight.uniform_(0.5, 1.5); mod.bias.uniform_(-0.2, 0.2)
    return model.eval()


def _ckpt(model: CenterDetector, path, **extra_keys):
    ckpt = {"state_dict": model.state_dict(), "categories": ["blue_box", "drawer"], "width": list(model.width),
            "extra": model.extra, "mean": np.full(3, 0.5, np.float32), "std": np.full(3, 0.25, np.float32),
            "vocabulary": {"blue_box": ["blue box"], "drawer": ["drawer"]}, **extra_keys}
    torch.save(ckpt, path)
    return path


def test_encode_depth_is_clipped_inverse_depth_and_no_return_reads_as_no_depth():
    from tools.detection.network import NO_DEPTH, encode_depth

    d = np.array([[0.0, 0.25, 0.5], [1.0, 5.0, 0.0]], np.float32)
    assert np.allclose(encode_depth(d, (2, 3)), [[0.0, 1.0, 1.0], [0.5, 0.1, 0.0]])
    assert (encode_depth(None, (2, 3)) == NO_DEPTH).all()
    with pytest.raises(ValueError, match="does not match"):
        encode_depth(d, (3, 2))


def test_depth_input_from_rgb_weights_preserves_the_function():
    from tools.detection.network import with_depth_input

    torch.manual_seed(0)
    rgb = _random_bn(CenterDetector(6, (8, 16, 24)))
    dep = CenterDetector(6, (8, 16, 24), in_depth=True)
    dep.load_state_dict(with_depth_input(rgb.state_dict()))
    dep.eval()
    x = torch.randn(2, 3, 85, 128)
    with torch.no_grad():
        (h0, l0) = rgb(x)
        for depth in (torch.zeros(2, 1, 85, 128), torch.rand(2, 1, 85, 128)):  # any depth: the filters are zero
            h1, l1 = dep(torch.cat([x, depth], 1))
            assert torch.equal(h0, h1) and torch.equal(l0, l1)
    with pytest.raises(ValueError, match="RGB input"):
        with_depth_input(dep.state_dict())


def test_rgb_checkpoint_loads_as_rgb_and_ignores_depth(tmp_path):
    from tools.detection.offline import OfflineDetector

    torch.manual_seed(1)
    m = _random_bn(CenterDetector(2, (8, 16, 24)))
    det = OfflineDetector.load(_ckpt(m, tmp_path / "rgb.pt"))  # no "in_depth" key: a file from before depth
    assert not det.uses_depth and det.model.in_channels == 3
    img = np.random.default_rng(0).integers(0, 256, (85, 128, 3), dtype=np.uint8)
    x = (torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255.0 - 0.5) / 0.25
    with torch.no_grad():
        want = torch.sigmoid(m(x)[0])[0].numpy()
    p0, l0 = det.heatmaps(img)
    det._last = None
    p1, l1 = det.heatmaps(img, np.full((85, 128), 1.5, np.float32))
    assert np.array_equal(p0, p1) and np.array_equal(l0, l1)
    assert np.allclose(p0[p0 > 0], want[p0 > 0], atol=1e-6)  # the same network output as before depth existed


def test_depth_checkpoint_reads_the_depth_image(tmp_path):
    from tools.detection.offline import OfflineDetector

    torch.manual_seed(2)
    m = _random_bn(CenterDetector(2, (8, 16, 24), in_depth=True))
    det = OfflineDetector.load(_ckpt(m, tmp_path / "depth.pt", in_depth=True))
    assert det.uses_depth and det.model.in_channels == 4
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (85, 128, 3), dtype=np.uint8)
    near, far = np.full((85, 128), 0.6, np.float32), rng.uniform(1.0, 4.0, (85, 128)).astype(np.float32)
    assert det.detect(img, ["blue box", "drawer"], threshold=0.0, depth=near)  # runs, boxes come back
    a, b, none = (det.heatmaps(img, dep)[0].copy() for dep in (near, far, None))  # the cache keys on depth
    assert not np.array_equal(a, b) and not np.array_equal(a, none)
    with pytest.raises(ValueError, match="does not match"):
        det.heatmaps(img, near[:80])


def test_the_detector_folds_batchnorm_into_its_convolutions_without_changing_the_function(tmp_path):
    from tools.detection.offline import OfflineDetector

    torch.manual_seed(0)
    model = _random_bn(CenterDetector(2, (8, 16, 24)))
    det = OfflineDetector.load(_ckpt(model, tmp_path / "w.pt"))
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in det.model.modules())
    x = torch.randn(2, 3, 85, 128)
    with torch.no_grad():
        (h0, l0), (h1, l1) = model(x), det.model(x.contiguous(memory_format=torch.channels_last))
    assert torch.allclose(h0, h1, atol=1e-4) and torch.allclose(l0, l1, atol=1e-4)
