"""The planners' training loss: clean endpoints in x_t, per-channel MSE and its weights, gradients."""

import numpy as np
import pytest
import torch

from planners.config import LossWeights
from planners.diffusion.schedule import NoiseSchedule
from planners.diffusion.unet import ConditionalUNet, UNetConfig
from planners.masks import endpoint_masks_torch
from training.planner_train import compute_loss, masked_channel_losses, noisy_input, planner_loss

TINY = UNetConfig(patch=2, widths=(8, 16), enc_widths=(8, 16), time_dim=16)


def _known(h=16):
    return endpoint_masks_torch(torch.tensor([[2.0, 3.0]]), torch.tensor([[12.0, 13.0]]), (h, h), 1.5)


def test_training_input_keeps_endpoints_clean_and_noises_trajectory():
    s = NoiseSchedule(100)
    x0 = torch.cat([_known(), torch.ones(1, 1, 16, 16)], 1).repeat(3, 1, 1, 1)
    xt = noisy_input(s, x0, torch.tensor([10, 50, 99]), torch.randn(3, 3, 16, 16))
    assert torch.equal(xt[:, :2], x0[:, :2])
    assert not torch.allclose(xt[:, 2], x0[:, 2])


def test_loss_weights_act_on_their_channels():
    x0 = -torch.ones(2, 3, 8, 8)
    pred = x0.clone()
    pred[:, 0] += 1.0  # error only in the start channel: MSE 1
    pred[:, 2, :4] += 2.0  # error in half the trajectory channel: MSE 2
    parts = masked_channel_losses(pred, x0)
    assert parts["start"].item() == pytest.approx(1.0)
    assert parts["goal"].item() == pytest.approx(0.0)
    assert parts["traj"].item() == pytest.approx(2.0)
    base = LossWeights(lambda_path=1, lambda_endpoint=1, w_t=1, w_s=1, w_g=1)
    assert planner_loss(parts, base).item() == pytest.approx(2.0 + 0.5)
    assert planner_loss(parts, LossWeights(lambda_path=3, lambda_endpoint=1, w_t=2, w_s=1, w_g=1)).item() == \
        pytest.approx(12.0 + 0.5)
    assert planner_loss(parts, LossWeights(lambda_path=1, lambda_endpoint=2, w_t=1, w_s=3, w_g=100)).item() == \
        pytest.approx(2.0 + 3.0)  # w_g multiplies the (zero) goal error only
    assert planner_loss(parts, LossWeights(lambda_path=0, lambda_endpoint=1, w_t=1, w_s=0, w_g=1)).item() == 0.0


def test_compute_loss_backpropagates():
    m = ConditionalUNet(TINY)
    x0 = torch.cat([_known(), -torch.ones(1, 1, 16, 16)], 1).repeat(2, 1, 1, 1)
    loss, parts = compute_loss(m, NoiseSchedule(100), torch.randn(2, 3, 16, 16), x0, LossWeights(),
                               generator=torch.Generator().manual_seed(0))
    loss.backward()
    assert np.isfinite(loss.item()) and set(parts) == {"start", "goal", "traj"}
    assert all(p.grad is not None for p in m.parameters() if p.requires_grad)
