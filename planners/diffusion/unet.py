"""The network: a conditional UNet that predicts the clean masks x0 from noisy masks x_t.

Two parts, so that the conditioning image is encoded ONCE per plan and reused at every denoising step and by
every candidate:

* ``ImageEncoder``: image (B, C_img, H, W) -> a pyramid of feature maps, one per UNet level.
* ``MaskDenoiser``: (x_t (N, 3, H, W), t (N,), pyramid) -> x0_hat (N, 3, H, W). The pyramid is added to the
  UNet activations at each level; N may be a multiple of B (K candidates per image share one encoding).

Both work on a pixel-unshuffled grid (``patch`` x ``patch`` pixels per cell, lossless), which is what makes a
64 x 64 planner cheap enough to train and sample on a CPU. Channels of x0: 0 start mask, 1 goal mask,
2 trajectory mask, each in [-1, 1].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass(frozen=True)
class UNetConfig:
    image_channels: int = 3  # 3 RGB (top view), 4 RGB-D (FPV)
    mask_channels: int = 3
    patch: int = 2  # pixel-unshuffle factor before the first level
    widths: tuple[int, ...] = (32, 64, 96)  # denoiser channels per level (level 0 at H/patch)
    enc_widths: tuple[int, ...] = (32, 64, 96)  # encoder channels per level
    mid_blocks: int = 1  # extra blocks at the coarsest level (global context)
    time_dim: int = 64

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "UNetConfig":
        d = dict(d)
        for k in ("widths", "enc_widths"):
            d[k] = tuple(d[k])
        return cls(**d)


def _groups(c: int) -> int:
    for g in (8, 4, 2, 1):
        if c % g == 0:
            return g
    return 1


class ResBlock(nn.Module):
    """GroupNorm-SiLU-conv x 2 with a residual; optional FiLM from the time embedding."""

    def __init__(self, cin: int, cout: int, time_dim: int | None = None):
        super().__init__()
        self.n1, self.c1 = nn.GroupNorm(_groups(cin), cin), nn.Conv2d(cin, cout, 3, padding=1)
        self.n2, self.c2 = nn.GroupNorm(_groups(cout), cout), nn.Conv2d(cout, cout, 3, padding=1)
        self.film = nn.Linear(time_dim, 2 * cout) if time_dim else None
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, temb: torch.Tensor | None = None) -> torch.Tensor:
        h = self.c1(F.silu(self.n1(x)))
        h = self.n2(h)
        if self.film is not None:
            scale, shift = self.film(temb)[:, :, None, None].chunk(2, dim=1)
            h = h * (1 + scale) + shift
        h = self.c2(F.silu(h))
        return h + self.skip(x)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """(N,) integer timesteps -> (N, dim) sinusoidal features."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    a = t.float()[:, None] * freqs[None]
    return torch.cat([a.sin(), a.cos()], dim=1)


class ImageEncoder(nn.Module):
    """(B, C_img, H, W) -> list of (B, widths[l], H/(patch*2^l), W/(patch*2^l)) for each denoiser level."""

    def __init__(self, cfg: UNetConfig):
        super().__init__()
        p, ew, dw = cfg.patch, cfg.enc_widths, cfg.widths
        self.unshuffle = nn.PixelUnshuffle(p) if p > 1 else nn.Identity()
        self.stem = nn.Conv2d(cfg.image_channels * p * p, ew[0], 3, padding=1)
        self.blocks = nn.ModuleList()
        self.downs = nn.ModuleList()
        self.outs = nn.ModuleList()
        for l, c in enumerate(ew):
            cin = ew[l - 1] if l > 0 else ew[0]
            if l > 0:
                self.downs.append(nn.Conv2d(cin, c, 3, stride=2, padding=1))
            self.blocks.append(ResBlock(c, c))
            self.outs.append(nn.Conv2d(c, dw[l], 1))
        self.mid = nn.ModuleList(ResBlock(ew[-1], ew[-1]) for _ in range(cfg.mid_blocks))
        self.mid_out = nn.Conv2d(ew[-1], dw[-1], 1)

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        h = self.stem(self.unshuffle(image))
        feats = []
        for l, block in enumerate(self.blocks):
            if l > 0:
                h = self.downs[l - 1](h)
            h = block(h)
            feats.append(self.outs[l](h))
        for block in self.mid:
            h = block(h)
        feats.append(self.mid_out(h))  # extra entry for the mid blocks
        return feats


class MaskDenoiser(nn.Module):
    """Predicts x0 from (x_t, t) given the image pyramid from ``ImageEncoder``."""

    def __init__(self, cfg: UNetConfig):
        super().__init__()
        p, w, td = cfg.patch, cfg.widths, cfg.time_dim
        self.patch = p
        self.unshuffle = nn.PixelUnshuffle(p) if p > 1 else nn.Identity()
        self.shuffle = nn.PixelShuffle(p) if p > 1 else nn.Identity()
        self.time_mlp = nn.Sequential(nn.Linear(td, td), nn.SiLU(), nn.Linear(td, td))
        self.time_dim = td
        self.stem = nn.Conv2d(cfg.mask_channels * p * p, w[0], 3, padding=1)
        self.down_blocks = nn.ModuleList(ResBlock(c, c, td) for c in w)
        self.downs = nn.ModuleList(nn.Conv2d(w[l], w[l + 1], 3, stride=2, padding=1) for l in range(len(w) - 1))
        self.mid = nn.ModuleList(ResBlock(w[-1], w[-1], td) for _ in range(cfg.mid_blocks))
        self.ups = nn.ModuleList(nn.ConvTranspose2d(w[l + 1], w[l], 2, stride=2) for l in range(len(w) - 1))
        self.up_blocks = nn.ModuleList(ResBlock(2 * w[l], w[l], td) for l in range(len(w) - 1))
        self.out_norm = nn.GroupNorm(_groups(w[0]), w[0])
        self.out = nn.Conv2d(w[0], cfg.mask_channels * p * p, 3, padding=1)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, feats: list[torch.Tensor]) -> torch.Tensor:
        n, b = x_t.shape[0], feats[0].shape[0]
        if n != b:  # K candidates per image: broadcast the (already computed) image features
            if n % b:
                raise ValueError(f"batch {n} is not a multiple of the number of encoded images {b}")
            feats = [f.repeat_interleave(n // b, dim=0) for f in feats]
        temb = self.time_mlp(timestep_embedding(t, self.time_dim))
        h = self.stem(self.unshuffle(x_t)) + feats[0]
        skips = []
        for l, block in enumerate(self.down_blocks):
            if l > 0:
                h = self.downs[l - 1](h) + feats[l]
            h = block(h, temb)
            skips.append(h)
        h = h + feats[-1]
        for block in self.mid:
            h = block(h, temb)
        for l in reversed(range(len(self.up_blocks))):
            h = self.ups[l](h)
            h = self.up_blocks[l](torch.cat([h, skips[l]], dim=1), temb)
        return self.shuffle(self.out(F.silu(self.out_norm(h))))


class ConditionalUNet(nn.Module):
    """Encoder + denoiser. ``forward`` does both (training); sampling calls ``encode`` once, ``denoise`` often."""

    def __init__(self, cfg: UNetConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = ImageEncoder(cfg)
        self.denoiser = MaskDenoiser(cfg)

    def encode(self, image: torch.Tensor) -> list[torch.Tensor]:
        return self.encoder(image)

    def denoise(self, x_t: torch.Tensor, t: torch.Tensor, feats: list[torch.Tensor]) -> torch.Tensor:
        return self.denoiser(x_t, t, feats)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        return self.denoise(x_t, t, self.encode(image))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
