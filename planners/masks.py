"""The three mask channels of x0 (start, goal, trajectory) and the image normaliser.

Masks are {0, 1} rasters mapped to [-1, 1] for diffusion. Pixels are (row, col); a pixel's centre is at integer
coordinates (sim/camera.py).
"""

from __future__ import annotations

import numpy as np
import torch

START, GOAL, TRAJ = 0, 1, 2


def disc_mask(shape: tuple[int, int], center_rc, radius: float) -> np.ndarray:
    """(H, W) bool disc of ``radius`` px around a (row, col) centre (always marks the nearest pixel)."""
    h, w = shape
    rr, cc = np.mgrid[0:h, 0:w]
    r, c = float(center_rc[0]), float(center_rc[1])
    m = (rr - r) ** 2 + (cc - c) ** 2 <= radius ** 2
    ri, ci = int(round(r)), int(round(c))
    if 0 <= ri < h and 0 <= ci < w:
        m[ri, ci] = True
    return m


def rasterize_polyline(shape: tuple[int, int], points_rc: np.ndarray) -> np.ndarray:
    """(H, W) bool: every pixel a (row, col) polyline passes through (segments sampled at 0.25 px)."""
    h, w = shape
    m = np.zeros(shape, bool)
    pts = np.asarray(points_rc, float).reshape(-1, 2)
    if len(pts) == 0:
        return m
    samples = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.25)) + 1)
        samples.append(a + (b - a) * np.linspace(0, 1, n)[:, None])
    s = np.rint(np.concatenate(samples)).astype(int)
    ok = (s[:, 0] >= 0) & (s[:, 0] < h) & (s[:, 1] >= 0) & (s[:, 1] < w)
    m[s[ok, 0], s[ok, 1]] = True
    return m


def dilate_cross(mask: np.ndarray, halfwidth: int) -> np.ndarray:
    """Grow a bool mask by ``halfwidth`` px along rows and columns (a plus-shaped structuring element, repeated)."""
    out = mask.copy()
    for _ in range(halfwidth):
        g = out.copy()
        g[1:] |= out[:-1]
        g[:-1] |= out[1:]
        g[:, 1:] |= out[:, :-1]
        g[:, :-1] |= out[:, 1:]
        out = g
    return out


def trajectory_mask(shape: tuple[int, int], path_rc: np.ndarray, halfwidth: int = 1) -> np.ndarray:
    return dilate_cross(rasterize_polyline(shape, path_rc), halfwidth)


def endpoint_masks_torch(start: torch.Tensor, goal: torch.Tensor, shape: tuple[int, int],
                         radius: float) -> torch.Tensor:
    """start, goal: (B, 2) float (row, col) -> (B, 2, H, W) float32 in [-1, 1] (start disc, goal disc)."""
    h, w = shape
    rr = torch.arange(h, dtype=torch.float32).view(1, h, 1)
    cc = torch.arange(w, dtype=torch.float32).view(1, 1, w)
    out = []
    for p in (start, goal):
        p = p.float()
        d2 = (rr - p[:, 0].view(-1, 1, 1)) ** 2 + (cc - p[:, 1].view(-1, 1, 1)) ** 2
        # the nearest pixel is always marked, as in ``disc_mask``
        near = (rr == p[:, 0].round().view(-1, 1, 1)) & (cc == p[:, 1].round().view(-1, 1, 1))
        out.append(((d2 <= radius ** 2) | near).float())
    return torch.stack(out, 1) * 2 - 1


def with_occupancy(condition: np.ndarray, occupancy: np.ndarray | None) -> np.ndarray:
    """Append the known-obstacle map (1 obstacle, 0 free or not known) as the last channel of a (..., H, W, C)
    condition image; ``None`` (nothing known) is an all-zero channel."""
    occ = np.zeros(condition.shape[:-1], np.float32) if occupancy is None else np.asarray(occupancy, np.float32)
    return np.concatenate([condition, occ[..., None]], -1)


def to_signed(mask01: torch.Tensor) -> torch.Tensor:
    return mask01.float() * 2 - 1


class ImageNormalizer:
    """Per-channel affine normalisation of the conditioning image, fitted on the training split.

    Input: (B, H, W, C) uint8 RGB (+ float depth in metres, + the 0/1 obstacle map) -> (B, C, H, W) float32, zero
    mean, unit std.
    """

    def __init__(self, mean: list[float], std: list[float]):
        self.mean = torch.tensor(mean, dtype=torch.float32).view(1, -1, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32).view(1, -1, 1, 1)

    @classmethod
    def fit(cls, images: np.ndarray) -> "ImageNormalizer":
        x = images.reshape(-1, images.shape[-1]).astype(np.float64)
        return cls(x.mean(0).tolist(), np.maximum(x.std(0), 1e-3).tolist())

    def __call__(self, images) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(images) if not torch.is_tensor(images) else images).float()
        if x.dim() == 3:
            x = x[None]
        return (x.permute(0, 3, 1, 2) - self.mean) / self.std

    def state_dict(self) -> dict:
        return {"mean": self.mean.flatten().tolist(), "std": self.std.flatten().tolist()}

    @classmethod
    def from_state_dict(cls, d: dict) -> "ImageNormalizer":
        return cls(d["mean"], d["std"])
