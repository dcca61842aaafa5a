"""1-D temporal conditional UNet (Chi et al. 2023): residual conv blocks over the action
sequence, each modulated by FiLM from the global condition (diffusion-step embedding and the
encoded observation)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def mish(x: torch.Tensor) -> torch.Tensor:
    """x * tanh(softplus(x)). Without gradients (sampling) as x * n / (n + 2) with
    n = e^x (e^x + 2), the same function written with one exp: the same values to float rounding
    and about 3x faster than ``F.mish`` on the CPU, where the UNet's sampling spends a fifth of
    its time in it. With gradients (or in half precision, where e^x overflows), ``F.mish``."""
    if torch.is_grad_enabled() or x.dtype not in (torch.float32, torch.float64):
        return F.mish(x)
    e = x.clamp(max=20.0).exp_()  # beyond 20, n / (n + 2) is 1 in float32
    n = e.add(2.0).mul_(e)
    return n.add(2.0).reciprocal_().mul_(n).mul_(x)


class SinusoidalEmbedding(nn.Module):
    """(N,) diffusion steps -> (N, dim) sinusoidal features."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device, dtype=torch.float32) * (-math.log(10000.0) / max(half - 1, 1)))
        ang = t.float()[:, None] * freqs[None]
        return torch.cat([ang.sin(), ang.cos()], dim=-1)


GEMM_CAPABILITIES = ("AVX2",)
"""CPU capabilities (``torch.backends.cpu.get_cpu_capability()``) on which :class:`TemporalConv`
computes its convolutions as one matrix product. Measured on an AMD EPYC with AVX2 only: the
deepest level (64x256x4, kernel 5) ran 1.5-1.7x faster as one GEMM. On an AMD EPYC with
AVX512-BF16, ``nn.Conv1d``'s own kernel was faster: a decision's sampling of 16-64 plans took
0.62-0.80x as long with it by hand, 0.81x in ``benchmarks/speedup.py`` (``speedup_avx512_*.json``).
On CUDA (not measured) and on every other CPU, the library's kernel."""


CPU_CAPABILITY = torch.backends.cpu.get_cpu_capability()
"""This process's CPU kernels, read once (a constant to ``torch.compile`` as well)."""


def gemm_convolutions(x: torch.Tensor) -> bool:
    """Whether :class:`TemporalConv` computes ``x``'s convolution as one GEMM
    (:data:`GEMM_CAPABILITIES`); the two ways agree to float rounding."""
    return x.device.type == "cpu" and CPU_CAPABILITY in GEMM_CAPABILITIES


class TemporalConv(nn.Conv1d):
    """``nn.Conv1d`` (zero padding, no dilation or groups; the same parameters and state-dict
    keys) that, on the CPUs of :data:`GEMM_CAPABILITIES`, is computed as one matrix product over
    the unfolded windows: (N * T_out, C * K) x (C * K, O). The action sequences here are 4-16
    steps long, where on those CPUs the library's direct convolution spends much of its time
    outside the arithmetic. Elsewhere it is ``nn.Conv1d`` itself. The same outputs and gradients
    either way, to float rounding."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int = 1, padding: int = 0):
        super().__init__(cin, cout, kernel, stride=stride, padding=padding)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not gemm_convolutions(x):
            return super().forward(x)
        n, c, _ = x.shape
        o, _, k = self.weight.shape
        p, st = self.padding[0], self.stride[0]
        cols = F.pad(x, (p, p)).unfold(2, k, st)  # (N, C, T_out, K)
        t = cols.shape[2]
        cols = cols.permute(0, 2, 1, 3).reshape(n * t, c * k)
        y = torch.addmm(self.bias, cols, self.weight.reshape(o, c * k).t())
        return y.view(n, t, o).transpose(1, 2)


class ConvBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, cin: int, cout: int, kernel: int, groups: int):
        super().__init__()
        self.conv = TemporalConv(cin, cout, kernel, padding=kernel // 2)
        self.norm = nn.GroupNorm(groups, cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return mish(self.norm(self.conv(x)))


class FiLMResBlock(nn.Module):
    """Two conv blocks; the condition scales and shifts the first one's output per channel."""

    def __init__(self, cin: int, cout: int, cond_dim: int, kernel: int, groups: int):
        super().__init__()
        self.block1 = ConvBlock(cin, cout, kernel, groups)
        self.block2 = ConvBlock(cout, cout, kernel, groups)
        self.film = nn.Linear(cond_dim, 2 * cout)
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x (N, cin, T), cond (M, cond_dim) already through Mish -> (N, cout, T). ``M`` divides
        ``N``: each group of ``N / M`` consecutive rows of ``x`` shares one condition row (the
        FiLM layer then runs on ``M`` rows only)."""
        h = self.block1(x)
        m, r = cond.shape[0], x.shape[0] // cond.shape[0]
        scale, shift = self.film(cond).view(m, 1, -1, 1).chunk(2, dim=2)  # (M, 1, cout, 1) each
        h = (h.view(m, r, *h.shape[1:]) * scale + shift).view(h.shape)
        h = self.block2(h)
        return h + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """eps_theta(x_k, k, cond): (N, T, A) noisy actions -> (N, T, A) predicted noise.

    ``down_dims`` are the channels per level; every level but the last halves the time axis
    (T must be divisible by ``2 ** (len(down_dims) - 1)``)."""

    def __init__(self, action_dim: int, cond_dim: int, down_dims: list[int], kernel: int = 5, groups: int = 8, step_embed_dim: int = 128):
        super().__init__()
        self.action_dim = action_dim
        self.levels = len(down_dims)
        self.step_embed = nn.Sequential(
            SinusoidalEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        gdim = step_embed_dim + cond_dim
        dims = [action_dim, *down_dims]
        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == len(down_dims) - 1
            self.down.append(nn.ModuleList([
                FiLMResBlock(cin, cout, gdim, kernel, groups),
                FiLMResBlock(cout, cout, gdim, kernel, groups),
                nn.Identity() if last else TemporalConv(cout, cout, 3, 2, 1),
            ]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([FiLMResBlock(mid, mid, gdim, kernel, groups), FiLMResBlock(mid, mid, gdim, kernel, groups)])
        self.up = nn.ModuleList()
        rev = list(reversed(down_dims))
        for i, (cin, cout) in enumerate(zip(rev[:-1], rev[1:])):
            self.up.append(nn.ModuleList([
                FiLMResBlock(2 * cin, cout, gdim, kernel, groups),
                FiLMResBlock(cout, cout, gdim, kernel, groups),
                nn.ConvTranspose1d(cout, cout, 4, 2, 1),
            ]))
        self.final = nn.Sequential(ConvBlock(down_dims[0], down_dims[0], kernel, groups), nn.Conv1d(down_dims[0], action_dim, 1))

    def forward(self, x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x (N, T, A), k (N,) int diffusion steps, cond (N, cond_dim) -> (N, T, A).

        ``cond`` may also have ``M`` rows, ``M`` dividing ``N``, when each group of ``N / M``
        consecutive rows of ``x`` has the same condition and the same step ``k``."""
        assert x.ndim == 3 and x.shape[-1] == self.action_dim, tuple(x.shape)
        n, m = x.shape[0], cond.shape[0]
        if n % m:
            raise ValueError(f"{n} rows of actions for {m} condition rows: each row needs one, or groups of equal size")
        # sampling B plans per observation passes each condition once: its B consecutive rows
        # share the condition and the diffusion step, so FiLM runs on M rows, not N
        g = mish(torch.cat([self.step_embed(k[:: n // m]), cond], dim=-1))
        h = x.transpose(1, 2)
        skips = []
        for res1, res2, down in self.down:
            h = res2(res1(h, g), g)
            skips.append(h)
            h = down(h)
        for block in self.mid:
            h = block(h, g)
        # the deepest skip has the mid's resolution; the up path consumes the others in reverse
        for (res1, res2, up), skip in zip(self.up, reversed(skips[1:])):
            h = res2(res1(torch.cat([h, skip], dim=1), g), g)
            h = up(h)
        return self.final(h).transpose(1, 2)
