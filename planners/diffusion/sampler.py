"""Reverse diffusion: DDPM with all T steps (the paper) and a DDIM-style fast sampler from the same weights.

Both: the image is encoded once; K candidates per image run as one batch; the start and goal channels are
inpainted (overwritten with their known clean values) before every network call and in the output. Pixels
known to be obstacles (``forbid``) are inpainted the same way in the trajectory channel of each x0 prediction:
-1, not trajectory.

    x:     (B*K, 3, H, W)  noisy masks, channels (start, goal, traj)
    known: (B*K, 2, H, W)  clean start/goal masks in [-1, 1]
"""

from __future__ import annotations

import math

import torch

from planners.diffusion.schedule import NoiseSchedule
from planners.diffusion.unet import ConditionalUNet
from planners.masks import TRAJ


@torch.no_grad()
def sample(model: ConditionalUNet, schedule: NoiseSchedule, feats: list[torch.Tensor], known: torch.Tensor, *,
           candidates: int, steps: int | None = None, generator: torch.Generator | None = None,
           forbid: torch.Tensor | None = None) -> torch.Tensor:
    """Return the predicted clean masks x0 (B*K, 3, H, W) in [-1, 1].

    ``feats``: ``model.encode(image)`` for B images; ``known``: (B, 2, H, W) clean start/goal masks.
    ``steps=None`` or ``steps == T``: ancestral DDPM over all T steps, each step the posterior
    q(x_{t-1} | x_t, x0_hat) with the network's x0 prediction. ``steps < T``: deterministic DDIM (eta = 0) on
    ``steps`` evenly spaced timesteps. ``forbid``: optional (B, H, W) bool of known obstacle pixels.
    """
    known = known.repeat_interleave(candidates, dim=0)
    if forbid is not None:
        forbid = forbid.repeat_interleave(candidates, dim=0)
    n, _, h, w = known.shape
    x = torch.randn((n, TRAJ + 1, h, w), generator=generator)
    ddpm = steps is None or steps >= schedule.T
    timesteps = list(range(schedule.T - 1, -1, -1)) if ddpm else schedule.ddim_timesteps(steps)
    x0 = x
    for i, t in enumerate(timesteps):
        # 1. inpaint: the start/goal channels are known exactly
        x[:, :TRAJ] = known
        # 2. predict the clean masks
        x0 = model.denoise(x, torch.full((n,), t, dtype=torch.long), feats).clamp(-1, 1)
        x0[:, :TRAJ] = known
        if forbid is not None:
            x0[:, TRAJ][forbid] = -1.0
        if t == 0 or i == len(timesteps) - 1:
            break
        # 3. step to the next (less noisy) sample
        if ddpm:
            c0, ct, var = schedule.posterior(t)
            x = c0 * x0 + ct * x + math.sqrt(var) * torch.randn(x.shape, generator=generator)
        else:
            t_prev = timesteps[i + 1]
            ab, ab_prev = float(schedule.alphas_cumprod[t]), float(schedule.alphas_cumprod[t_prev])
            eps = (x - math.sqrt(ab) * x0) / math.sqrt(1 - ab)
            x = math.sqrt(ab_prev) * x0 + math.sqrt(1 - ab_prev) * eps
    return x0
