"""Squared-cosine variance schedule (Nichol & Dhariwal 2021), as the paper's Appendix uses, T = 100.

Pure: a few scalars -> float64 lookup tables, plus ``add_noise`` (the forward process
``x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) eps``) and the DDPM posterior coefficients. Index convention: tables are
indexed by t = 0 .. T-1, where table index t means diffusion step t+1 of the paper (t = T-1 is pure noise).
Nothing here mutates after construction; samplers ask for the timesteps they need.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch


def squared_cosine_betas(T: int = 100, s: float = 0.008, max_beta: float = 0.999) -> np.ndarray:
    """(T,) float64 betas with ``alpha_bar(t) = cos^2(((t/T + s)/(1 + s)) * pi/2)`` (diffusers' 'squaredcos_cap_v2')."""
    def alpha_bar(u: float) -> float:
        return math.cos((u + s) / (1 + s) * math.pi / 2) ** 2

    return np.array([min(1 - alpha_bar((i + 1) / T) / alpha_bar(i / T), max_beta) for i in range(T)], np.float64)


@dataclass(frozen=True)
class NoiseSchedule:
    """Lookup tables of the forward process. All arrays are (T,) float64."""

    T: int = 100
    betas: np.ndarray = field(init=False, repr=False)
    alphas: np.ndarray = field(init=False, repr=False)
    alphas_cumprod: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.T < 2:
            raise ValueError(f"T must be >= 2, got {self.T}")
        betas = squared_cosine_betas(self.T)
        object.__setattr__(self, "betas", betas)
        object.__setattr__(self, "alphas", 1.0 - betas)
        object.__setattr__(self, "alphas_cumprod", np.cumprod(1.0 - betas))

    # ---- forward process ----------------------------------------------------------------------------
    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """x0, noise: (B, C, H, W); t: (B,) long in [0, T) -> x_t, same dtype as x0."""
        ab = torch.as_tensor(self.alphas_cumprod, dtype=torch.float64)[t.cpu()].to(x0.device)
        a = ab.sqrt().to(x0.dtype).view(-1, 1, 1, 1)
        b = (1 - ab).sqrt().to(x0.dtype).view(-1, 1, 1, 1)
        return a * x0 + b * noise

    # ---- DDPM posterior q(x_{t-1} | x_t, x0) ------------------------------------------------------------
    def posterior(self, t: int) -> tuple[float, float, float]:
        """(coef_x0, coef_xt, variance) so that ``mu = coef_x0 * x0 + coef_xt * x_t`` (Ho et al. eq. 7)."""
        ab_t = self.alphas_cumprod[t]
        ab_prev = self.alphas_cumprod[t - 1] if t > 0 else 1.0
        beta_t = self.betas[t]
        coef_x0 = math.sqrt(ab_prev) * beta_t / (1 - ab_t)
        coef_xt = math.sqrt(self.alphas[t]) * (1 - ab_prev) / (1 - ab_t)
        var = beta_t * (1 - ab_prev) / (1 - ab_t)
        return coef_x0, coef_xt, var

    def ddim_timesteps(self, n: int) -> list[int]:
        """n evenly spaced table indices from T-1 down to 0, e.g. T=100, n=5 -> [99, 74, 49, 24, 0]."""
        if not 1 <= n <= self.T:
            raise ValueError(f"number of sampling steps must be in [1, {self.T}], got {n}")
        return [int(round(v)) for v in np.linspace(self.T - 1, 0, n)]
