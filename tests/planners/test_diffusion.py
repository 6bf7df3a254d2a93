"""Sampler inpainting, network shapes."""

import pytest
import torch

from planners.diffusion.sampler import sample
from planners.diffusion.schedule import NoiseSchedule
from planners.diffusion.unet import ConditionalUNet, UNetConfig
from planners.masks import endpoint_masks_torch

TINY = UNetConfig(patch=2, widths=(8, 16), enc_widths=(8, 16), time_dim=16)


def _known(h=16):
    return endpoint_masks_torch(torch.tensor([[2.0, 3.0]]), torch.tensor([[12.0, 13.0]]), (h, h), 1.5)


def test_unet_shapes_and_candidate_broadcast():
    m = ConditionalUNet(TINY).eval()
    feats = m.encode(torch.randn(2, 3, 16, 16))
    out = m.denoise(torch.randn(6, 3, 16, 16), torch.tensor([0, 5, 9, 20, 50, 99]), feats)
    assert out.shape == (6, 3, 16, 16)
    # candidates 0..2 share image 0: same x_t and t give the same prediction as a lone call
    x = torch.randn(1, 3, 16, 16)
    lone = m.denoise(x, torch.tensor([7]), [f[:1] for f in feats])
    batched = m.denoise(x.repeat(3, 1, 1, 1), torch.tensor([7, 7, 7]), [f[:1] for f in feats])
    assert torch.allclose(lone, batched[:1], atol=1e-5)
    with pytest.raises(ValueError):
        m.denoise(torch.randn(5, 3, 16, 16), torch.zeros(5, dtype=torch.long), feats)


@pytest.mark.parametrize("steps", [None, 5])
def test_inpainting_keeps_start_and_goal_exact(steps):
    m = ConditionalUNet(TINY).eval()
    s = NoiseSchedule(100)
    known = _known()
    seen = []
    real = m.denoise

    def spy(x, t, feats):  # every network call must see the clean start/goal channels
        seen.append(torch.equal(x[:, :2], known.repeat_interleave(4, 0)))
        return real(x, t, feats)

    m.denoise = spy
    x0 = sample(m, s, m.encode(torch.randn(1, 3, 16, 16)), known, candidates=4, steps=steps,
                generator=torch.Generator().manual_seed(0))
    assert len(seen) == (100 if steps is None else 5) and all(seen)
    assert torch.equal(x0[:, :2], known.repeat_interleave(4, 0))
    assert x0.shape == (4, 3, 16, 16) and x0.abs().max() <= 1


@pytest.mark.parametrize("steps", [None, 5])
def test_known_obstacle_pixels_are_inpainted_as_not_trajectory(steps):
    """Every x0 prediction is -1 on the forbidden pixels before the next step is taken from it, so the
    sample elsewhere changes too (the network sees the constraint), and the output keeps it."""
    m = ConditionalUNet(TINY).eval()
    s, known = NoiseSchedule(100), _known()
    f = m.encode(torch.randn(1, 3, 16, 16))
    forbid = torch.zeros(1, 16, 16, dtype=torch.bool)
    forbid[0, 5:11, 5:11] = True
    free = sample(m, s, f, known, candidates=3, steps=steps, generator=torch.Generator().manual_seed(1))
    held = sample(m, s, f, known, candidates=3, steps=steps, generator=torch.Generator().manual_seed(1),
                  forbid=forbid)
    assert torch.all(held[:, 2][forbid.repeat(3, 1, 1)] == -1.0)
    assert not torch.all(free[:, 2][forbid.repeat(3, 1, 1)] == -1.0)
    outside = ~forbid.repeat(3, 1, 1)
    assert not torch.allclose(held[:, 2][outside], free[:, 2][outside])
    assert torch.equal(held[:, :2], known.repeat_interleave(3, 0))


def test_sampler_is_seeded():
    m = ConditionalUNet(TINY).eval()
    s, known = NoiseSchedule(100), _known()
    f = m.encode(torch.randn(1, 3, 16, 16))
    a = sample(m, s, f, known, candidates=2, steps=None, generator=torch.Generator().manual_seed(3))
    b = sample(m, s, f, known, candidates=2, steps=None, generator=torch.Generator().manual_seed(3))
    c = sample(m, s, f, known, candidates=2, steps=None, generator=torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and not torch.equal(a, c)
