"""The robust value function of LPS (Algorithm 1) and its two ablations.

For an expert window ``(x, a, r)_{t:t+h}`` and a policy plan ``a' ~ pi(x_t)``, both imagined in
the frozen world model from the same encoded state ``s_t``::

    s_{t:t+h}  = W(s_t, a)           expert branch
    s'_{t:t+h} = W(s_t, a')          policy branch
    r'         = r + (cos(s, s') - 1) / 2          (per step, on the state reached)
    R  = lambda_return(r,  V_target(s))
    R' = lambda_return(r', V_target(s'))
    loss = mse(V(s), R) + mse(V(s'), R')            V_target <- EMA(V)

Modes: ``lps`` (the above), ``vanilla`` (expert branch only), ``bootstrap`` (policy branch
labelled with ``r' = r``, no similarity penalty). Gradients never reach the world model: its
states are computed under ``torch.no_grad`` by the caller and only the value nets train.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

MODES = ("lps", "vanilla", "bootstrap")


class ValueNet(nn.Module):
    """MLP on world-model features: (..., F) -> (...) state value."""

    def __init__(self, feature_dim: int, units: int, layers: int):
        super().__init__()
        dims = [feature_dim] + [units] * layers
        blocks: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            blocks += [nn.Linear(a, b), nn.LayerNorm(b), nn.SiLU()]
        self.body = nn.Sequential(*blocks)
        self.out = nn.Linear(dims[-1], 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.feature_dim = feature_dim

    def forward(self, feat: Tensor) -> Tensor:
        return self.out(self.body(feat)).squeeze(-1)


def similarity_penalty(feat: Tensor, feat_policy: Tensor) -> Tensor:
    """``(cos(s, s') - 1) / 2`` per step: 0 where the policy's imagined state equals the
    expert's, -1/2 where they are orthogonal, -1 where opposite. (B, H, F) x2 -> (B, H)."""
    return (F.cosine_similarity(feat, feat_policy, dim=-1) - 1.0) / 2.0


def lambda_returns(rewards: Tensor, values: Tensor, gamma: float, lam: float) -> Tensor:
    """TD(λ) returns. rewards (B, H): ``rewards[:, k]`` is received on the step from state k to
    k+1; values (B, H+1) of states 0..H. Returns (B, H) targets for states 0..H-1::

        R_H = V_H;   R_k = r_k + gamma * ((1 - lam) * V_{k+1} + lam * R_{k+1})
    """
    assert values.shape[1] == rewards.shape[1] + 1, (rewards.shape, values.shape)
    out = []
    ret = values[:, -1]
    for k in reversed(range(rewards.shape[1])):
        ret = rewards[:, k] + gamma * ((1 - lam) * values[:, k + 1] + lam * ret)
        out.append(ret)
    return torch.stack(out[::-1], 1)


def per_plan(x: Tensor, like: Tensor) -> Tensor:
    """The expert branch's rows ``x`` (B, ...) repeated for the policy branch's ``like`` (B * K,
    ...): K plans per window, rows ``i * K .. (i + 1) * K - 1`` of window ``i``."""
    if like.shape[0] % x.shape[0]:
        raise ValueError(f"{like.shape[0]} policy rows for {x.shape[0]} expert windows: not a whole number of plans each")
    return x.repeat_interleave(like.shape[0] // x.shape[0], dim=0)


def branch_rewards(mode: str, rewards: Tensor, feat: Tensor, feat_policy: Tensor, penalty_scale: float = 1.0) -> Tensor | None:
    """Rewards of the policy branch for ``mode`` (None: the branch is not used).

    rewards (B, H) expert rewards; feat (B, H+1, F) / feat_policy (B * K, H+1, F) features of
    states t..t+h, K plans per window (:func:`per_plan`). The penalty compares the states each
    step reaches (indices 1..H); ``penalty_scale`` 1 is Algorithm 1 as published. Returns
    (B * K, H)."""
    if mode == "vanilla":
        return None
    rewards = per_plan(rewards, feat_policy)
    if mode == "bootstrap":
        return rewards
    if mode == "lps":
        return rewards + penalty_scale * similarity_penalty(per_plan(feat, feat_policy)[:, 1:], feat_policy[:, 1:])
    raise ValueError(f"unknown value mode {mode!r} (valid: {', '.join(MODES)})")


class RobustValue(nn.Module):
    """The value net and its slow EMA target, with the loss of Algorithm 1."""

    def __init__(self, feature_dim: int, units: int, layers: int, mode: str = "lps",
                 gamma: float = 0.99, lam: float = 0.95, tau: float = 0.02, penalty_scale: float = 1.0):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"unknown value mode {mode!r} (valid: {', '.join(MODES)})")
        self.value = ValueNet(feature_dim, units, layers)
        self.target = copy.deepcopy(self.value).requires_grad_(False)
        self.mode, self.gamma, self.lam, self.tau = mode, gamma, lam, tau
        self.penalty_scale = penalty_scale

    def loss(self, feat: Tensor, feat_policy: Tensor, rewards: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """Expects (all from the frozen world model, no grad):
            feat:        (B, H+1, F) features of s_t and the H states imagined with the expert actions
            feat_policy: (B * K, H+1, F) the same from s_t with K policy plans per window
                         (rows ``i * K .. (i + 1) * K - 1`` of window i; K = 1 as published)
            rewards:     (B, H) expert rewards r_t .. r_{t+H-1}
        Returns (loss, metrics)."""
        B, H1, Fd = feat.shape
        assert feat_policy.shape[1:] == feat.shape[1:] and rewards.shape == (B, H1 - 1), (feat.shape, feat_policy.shape, rewards.shape)
        feat, feat_policy = feat.detach(), feat_policy.detach()
        with torch.no_grad():
            ret = lambda_returns(rewards, self.target(feat), self.gamma, self.lam)
        v = self.value(feat[:, :-1])
        loss = F.mse_loss(v, ret)
        metrics = {"value_expert": v.mean().detach(), "return_expert": ret.mean()}
        r_policy = branch_rewards(self.mode, rewards, feat, feat_policy, self.penalty_scale)
        if r_policy is not None:
            with torch.no_grad():
                ret_p = lambda_returns(r_policy, self.target(feat_policy), self.gamma, self.lam)
            v_p = self.value(feat_policy[:, :-1])
            loss = loss + F.mse_loss(v_p, ret_p)
            metrics.update(value_policy=v_p.mean().detach(), return_policy=ret_p.mean(),
                           penalty=(r_policy - per_plan(rewards, r_policy)).mean())
        metrics["loss"] = loss.detach()
        return loss, metrics

    @torch.no_grad()
    def update_target(self) -> None:
        for p, tp in zip(self.value.parameters(), self.target.parameters()):
            tp.lerp_(p, self.tau)

    def forward(self, feat: Tensor) -> Tensor:
        return self.value(feat)


def value_meta(rv: RobustValue, units: int, layers: int, **extra: Any) -> dict[str, Any]:
    return {"kind": "value", "mode": rv.mode, "feature_dim": rv.value.feature_dim, "units": units,
            "layers": layers, "gamma": rv.gamma, "lam": rv.lam, "tau": rv.tau, "penalty_scale": rv.penalty_scale, **extra}


def value_from_meta(meta: dict[str, Any]) -> RobustValue:
    """An untrained robust value with the sizes and constants a checkpoint's ``meta.json``
    records; :func:`lpstrain.training.load_checkpoint` loads its weights."""
    return RobustValue(meta["feature_dim"], meta["units"], meta["layers"], meta["mode"], meta["gamma"], meta["lam"],
                       meta["tau"], meta.get("penalty_scale", 1.0))
