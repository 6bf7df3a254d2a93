import numpy as np
import torch

from planners.diffusion.schedule import NoiseSchedule, squared_cosine_betas


def test_alpha_bar_is_monotone_and_ends_near_zero():
    s = NoiseSchedule(100)
    ab = s.alphas_cumprod
    assert ab.dtype == np.float64 and ab.shape == (100,)
    assert np.all(np.diff(ab) < 0)
    assert ab[0] > 0.999 and ab[-1] < 1e-3
    assert np.all((s.betas > 0) & (s.betas <= 0.999))


def test_squared_cosine_matches_closed_form():
    # alpha_bar(t) = f(t)/f(0), f(u) = cos^2((u/T + s)/(1+s) * pi/2), for the uncapped steps
    T, s = 100, 0.008
    f = lambda u: np.cos((u / T + s) / (1 + s) * np.pi / 2) ** 2
    ab = np.cumprod(1 - squared_cosine_betas(T))
    assert np.allclose(ab[:90], [f(t + 1) / f(0) for t in range(90)], rtol=1e-9)
    assert abs(ab[49] - f(50) / f(0)) < 1e-12  # about 0.49 at the midpoint
    assert 0.45 < ab[49] < 0.52


def test_ddim_timesteps_for_five_steps():
    assert NoiseSchedule(100).ddim_timesteps(5) == [99, 74, 50, 25, 0]


def test_forward_noising_statistics():
    s = NoiseSchedule(100)
    g = torch.Generator().manual_seed(0)
    x0 = torch.full((4000, 1, 4, 4), 0.7)
    for t in (0, 30, 70, 99):
        noise = torch.randn(x0.shape, generator=g)
        xt = s.add_noise(x0, noise, torch.full((4000,), t))
        ab = s.alphas_cumprod[t]
        assert abs(xt.mean().item() - np.sqrt(ab) * 0.7) < 0.01
        assert abs(xt.std().item() - np.sqrt(1 - ab)) < 0.01


def test_posterior_recovers_x0_at_last_step_and_has_positive_variance():
    s = NoiseSchedule(100)
    c0, ct, var = s.posterior(0)
    assert abs(c0 - 1.0) < 1e-9 and abs(ct) < 1e-9 and var == 0.0
    for t in (1, 50, 99):
        c0, ct, var = s.posterior(t)
        assert var > 0 and c0 > 0 and ct > 0
