"""DDPM training and DDIM sampling for epsilon-prediction models.

Schedule: squared cosine (Nichol & Dhariwal 2021) with ``beta <= 0.999``. Training draws a
step ``k`` uniformly from ``[0, K)`` and regresses the added noise. Sampling is deterministic
DDIM (eta = 0) on ``S`` evenly spaced steps; the predicted clean sample is clipped to [-1, 1]
(actions are normalized to that range) and the final step goes to alpha_bar = 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from lpstrain.distributed import Shard, draw_rows


def squared_cosine_betas(num_steps: int, max_beta: float = 0.999) -> torch.Tensor:
    """(K,) float64 betas of the squared-cosine schedule."""
    def abar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - abar((i + 1) / num_steps) / abar(i / num_steps), max_beta) for i in range(num_steps)]
    return torch.tensor(betas, dtype=torch.float64)


class NoiseSchedule(nn.Module):
    """Holds ``alphas_cumprod`` (a non-persistent buffer: it is rebuilt from the config)."""

    def __init__(self, num_steps: int):
        super().__init__()
        self.num_steps = num_steps
        abar = torch.cumprod(1.0 - squared_cosine_betas(num_steps), dim=0)
        self.register_buffer("alphas_cumprod", abar.float(), persistent=False)

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """q(x_k | x_0): x0, noise (N, ...) and k (N,) int -> x_k."""
        a = self.alphas_cumprod[k].reshape(-1, *([1] * (x0.ndim - 1)))
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def ddim_timesteps(self, num_inference_steps: int) -> list[int]:
        """Evenly spaced steps, largest first: ``[K - K/S, ..., K/S, 0]``-style leading spacing."""
        s = max(1, min(num_inference_steps, self.num_steps))
        ratio = self.num_steps // s
        return [i * ratio for i in reversed(range(s))]


def ddpm_loss(
    model: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor],
    schedule: NoiseSchedule,
    x0: torch.Tensor,
    cond: torch.Tensor,
    generator: torch.Generator | None = None,
    shard: Shard | None = None,
) -> torch.Tensor:
    """Epsilon-prediction loss. x0 (N, T, A) normalized actions, cond (N, C) -> scalar MSE.
    Under ``shard`` the rows are a block of a global batch and draw that block's noise."""
    n = x0.shape[0]
    dev = generator.device if generator is not None else x0.device
    noise = draw_rows(lambda m: torch.randn((m, *x0.shape[1:]), generator=generator, device=dev), n, shard)
    noise = noise.to(x0.device, x0.dtype)
    k = draw_rows(lambda m: torch.randint(0, schedule.num_steps, (m,), generator=generator, device=dev), n, shard)
    k = k.to(x0.device)
    pred = model(schedule.add_noise(x0, noise, k), k, cond)
    return F.mse_loss(pred.float(), noise.float())


def per_generator_noise(generators: Sequence[torch.Generator], shape: tuple[int, ...]) -> torch.Tensor:
    """Gaussian noise of ``shape`` whose ``len(generators)`` blocks of rows are each drawn from
    their own generator (on the generator's device)."""
    n = len(generators)
    if n == 0 or shape[0] % n:
        raise ValueError(f"{shape[0]} noise rows do not split over {n} generators")
    rows = shape[0] // n
    return torch.cat([torch.randn((rows, *shape[1:]), generator=g, device=g.device).to(generators[0].device)
                      for g in generators])


@torch.no_grad()
def ddim_sample(
    model: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor],
    schedule: NoiseSchedule,
    cond: torch.Tensor,
    shape: tuple[int, ...],
    num_inference_steps: int,
    generator: torch.Generator | Sequence[torch.Generator] | None = None,
    clip: float = 1.0,
    shard: Shard | None = None,
) -> torch.Tensor:
    """Deterministic DDIM from Gaussian noise. cond (N, C) (or (M, C) for a model that shares
    each row over N / M samples), shape (N, T, A) -> x_0 (N, T, A).

    Only the initial noise is random, so a seeded ``generator`` makes samples reproducible and
    different noise rows give different samples (under ``shard``: the rows of this block of a
    global batch). A sequence of generators (one per block of ``shape[0] / len`` rows, e.g. one
    per episode of a batched evaluation) draws each block from its own generator, as that
    block alone would draw it."""
    dev = cond.device
    if isinstance(generator, Sequence):
        x = per_generator_noise(generator, shape).to(dev, cond.dtype)
    else:
        gdev = generator.device if generator is not None else dev
        x = draw_rows(lambda m: torch.randn((m, *shape[1:]), generator=generator, device=gdev), shape[0], shard)
        x = x.to(dev, cond.dtype)
    abar = schedule.alphas_cumprod
    steps = schedule.ddim_timesteps(num_inference_steps)
    ratio = schedule.num_steps // len(steps)
    k_buf = torch.empty(shape[0], dtype=torch.long, device=dev)
    for k in steps:
        eps = model(x, k_buf.fill_(k), cond).to(x.dtype)
        a_t = abar[k]
        prev = k - ratio
        a_prev = abar[prev] if prev >= 0 else torch.ones((), device=dev)
        x0 = (x - (1 - a_t).sqrt() * eps) / a_t.sqrt()
        if clip:
            x0 = x0.clamp(-clip, clip)
        x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
    return x
