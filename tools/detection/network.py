"""The offline detector's network: a small CenterNet-style fully convolutional detector (network only).

    image (B, C, H, W) float, normalised  ->  heat (B, K, H/2, W/2) logits, ltrb (B, 4, H/2, W/2) [px]

C is 3 (RGB) or, with ``in_depth`` (the checkpoint stores it), 4: RGB plus the FPV depth encoded by
``encode_depth``; images without depth (the top view) get the channel at ``NO_DEPTH`` (0), which reads as
"nothing within range". ``with_depth_input`` turns RGB weights into depth weights that ignore the new channel
until trained.

``heat[k]`` peaks at the centre of each visible instance of category k; ``ltrb`` at a cell is the distance
[input pixels] from the cell's centre to the box's top, left, bottom and right edges. The same weights serve
the top view and the FPV view (any H, W; padded to a multiple of 8 inside). ``width`` sets the channels per
stage (the checkpoint stores it): (16, 32, 48) is ~90 M multiply-adds on a 128 x 128 image (~5 ms for the
network on one idle CPU thread), the shipped (32, 64, 96) ~4x that (~11 ms). ``extra`` adds dilated layers at
H/8 (not used by the shipped weights).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

STRIDE = 2
NO_DEPTH = 0.0
NEAR_DEPTH_M = 0.5  # depth channel = NEAR_DEPTH_M / depth, clipped to [0, 1]


def encode_depth(depth: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) metric depth [m] -> (H, W) float32 depth channel: inverse depth scaled so 0.5 m and nearer is 1,
    5 m is 0.1. Inverse depth keeps resolution where objects are near, and the renderer's 0 (no return: beyond
    range, or a dropped pixel) maps to 0 like the far end and like ``NO_DEPTH``. ``None``: all ``NO_DEPTH``."""
    if depth is None:
        return np.full(shape, NO_DEPTH, np.float32)
    if depth.shape != tuple(shape):
        raise ValueError(f"depth shape {depth.shape} does not match the image's {tuple(shape)}")
    d = np.asarray(depth, np.float32)
    with np.errstate(divide="ignore"):
        return np.where(d > 0, np.minimum(NEAR_DEPTH_M / d, 1.0), 0.0).astype(np.float32)


def _cbr(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class CenterDetector(nn.Module):
    def __init__(self, num_classes: int, width: tuple[int, int, int] = (16, 32, 48), extra: int = 0,
                 in_depth: bool = False) -> None:
        """``width``: channels at H/2, H/4, H/8; ``extra``: more dilated 3x3 layers at H/8 (wider context);
        ``in_depth``: a 4th input channel (depth)."""
        super().__init__()
        c1, c2, c3 = width
        self.num_classes, self.width, self.extra, self.in_depth = num_classes, tuple(width), int(extra), bool(in_depth)
        self.in_channels = 4 if self.in_depth else 3
        self.stem = nn.Sequential(_cbr(self.in_channels, c1, 2), _cbr(c1, c1))        # H/2
        self.enc2 = nn.Sequential(_cbr(c1, c2, 2), _cbr(c2, c2))                       # H/4
        self.enc3 = nn.Sequential(_cbr(c2, c3, 2), _cbr(c3, c3, dilation=2), _cbr(c3, c3, dilation=4),  # H/8
                                  *[_cbr(c3, c3, dilation=(1, 2, 4)[i % 3]) for i in range(self.extra)])
        self.dec2 = _cbr(c3 + c2, c2)
        self.dec1 = _cbr(c2 + c1, c1)
        self.heat = nn.Conv2d(c1, num_classes, 1)
        self.ltrb = nn.Conv2d(c1, 4, 1)
        nn.init.constant_(self.heat.bias, -4.0)  # CenterNet's prior: almost every cell is background

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h, w = x.shape[-2:]
        ph, pw = (-h) % 8, (-w) % 8
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        s1 = self.stem(x)
        s2 = self.enc2(s1)
        s3 = self.enc3(s2)
        d2 = self.dec2(torch.cat([F.interpolate(s3, size=s2.shape[-2:], mode="nearest"), s2], 1))
        d1 = self.dec1(torch.cat([F.interpolate(d2, size=s1.shape[-2:], mode="nearest"), s1], 1))
        oh, ow = (h + STRIDE - 1) // STRIDE, (w + STRIDE - 1) // STRIDE
        heat = self.heat(d1)[..., :oh, :ow]
        ltrb = F.softplus(self.ltrb(d1)[..., :oh, :ow]) * 4.0
        return heat, ltrb


def with_depth_input(rgb_state_dict: dict) -> dict:
    """An RGB (3-channel) state dict as a depth (4-channel) one: the stem's first filters get a zero-weight depth
    input, so the depth model computes exactly what the RGB one did until training moves those weights."""
    sd = dict(rgb_state_dict)
    w = sd["stem.0.0.weight"]
    if w.shape[1] != 3:
        raise ValueError(f"expected RGB input filters, got {w.shape[1]} input channels")
    sd["stem.0.0.weight"] = torch.cat([w, torch.zeros_like(w[:, :1])], 1)
    return sd


def cell_centres(oh: int, ow: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(oh, ow) row and col, in input pixels, of each output cell's centre."""
    r = torch.arange(oh, device=device, dtype=torch.float32) * STRIDE + (STRIDE - 1) / 2
    c = torch.arange(ow, device=device, dtype=torch.float32) * STRIDE + (STRIDE - 1) / 2
    return r[:, None].expand(oh, ow), c[None, :].expand(oh, ow)
