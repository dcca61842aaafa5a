"""Algorithm 1: the similarity penalty, λ-returns, the three modes, no gradient into the WM."""

from __future__ import annotations

import math

import pytest
import torch

from lpstrain.value.model import RobustValue, branch_rewards, lambda_returns, similarity_penalty


def test_penalty_zero_for_equal_and_half_for_orthogonal_states():
    feat = torch.randn(3, 5, 8)
    assert torch.allclose(similarity_penalty(feat, feat.clone()), torch.zeros(3, 5), atol=1e-6)
    a = torch.zeros(2, 4, 6)
    a[..., 0] = 1.0
    b = torch.zeros(2, 4, 6)
    b[..., 1] = 2.0
    assert torch.allclose(similarity_penalty(a, b), torch.full((2, 4), -0.5))
    assert torch.allclose(similarity_penalty(a, -a), torch.full((2, 4), -1.0))


def test_branch_rewards_per_mode():
    r = torch.rand(2, 4)
    feat = torch.randn(2, 5, 6)
    orth = torch.zeros(2, 5, 6)
    feat_o = torch.zeros(2, 5, 6)
    orth[..., 0] = 1
    feat_o[..., 1] = 1
    assert branch_rewards("vanilla", r, feat, feat) is None
    assert torch.equal(branch_rewards("bootstrap", r, orth, feat_o), r)  # r' = r, no penalty
    assert torch.allclose(branch_rewards("lps", r, orth, feat_o), r - 0.5)  # -1/2 per step
    assert torch.allclose(branch_rewards("lps", r, feat, feat.clone()), r, atol=1e-6)
    assert torch.allclose(branch_rewards("lps", r, orth, feat_o, penalty_scale=10.0), r - 5.0)  # scaled
    assert torch.equal(branch_rewards("bootstrap", r, orth, feat_o, penalty_scale=10.0), r)
    with pytest.raises(ValueError):
        branch_rewards("best", r, feat, feat)


def test_several_plans_per_window_are_each_penalised_against_their_window():
    r = torch.rand(2, 4)
    expert = torch.zeros(2, 5, 6)
    expert[0, ..., 0] = 1  # window 0's expert states point along axis 0, window 1's along axis 1
    expert[1, ..., 1] = 1
    plans = torch.zeros(4, 5, 6)  # 2 plans per window: rows 0, 1 of window 0, rows 2, 3 of window 1
    plans[0, ..., 0] = 1  # equal to its window's expert states
    plans[1, ..., 1] = 1  # orthogonal to them
    plans[2, ..., 1] = 3  # parallel
    plans[3, ..., 1] = -1  # opposite
    got = branch_rewards("lps", r, expert, plans)
    want = torch.stack([r[0], r[0] - 0.5, r[1], r[1] - 1.0])
    assert torch.allclose(got, want, atol=1e-6)
    assert torch.equal(branch_rewards("bootstrap", r, expert, plans), r.repeat_interleave(2, dim=0))
    with pytest.raises(ValueError, match="not a whole number of plans"):
        branch_rewards("lps", r, expert, plans[:3])


def test_a_plan_repeated_k_times_gives_the_loss_of_one_plan():
    torch.manual_seed(0)
    B, H, F = 3, 4, 6
    feat, feat_p, r = torch.randn(B, H + 1, F), torch.randn(B, H + 1, F), torch.rand(B, H)
    rv = RobustValue(F, 16, 2, "lps")
    one, m1 = rv.loss(feat, feat_p, r)
    three, m3 = rv.loss(feat, feat_p.repeat_interleave(3, dim=0), r)
    assert torch.allclose(one, three, atol=1e-6)
    assert torch.allclose(m1["penalty"], m3["penalty"], atol=1e-6)


def test_lambda_returns_match_the_recursion():
    r = torch.tensor([[1.0, 0.0, 2.0]])
    v = torch.tensor([[0.5, 1.0, 1.5, 2.0]])
    g, lam = 0.9, 0.8
    R3 = 2.0
    R2 = 2.0 + g * ((1 - lam) * 2.0 + lam * R3)
    R1 = 0.0 + g * ((1 - lam) * 1.5 + lam * R2)
    R0 = 1.0 + g * ((1 - lam) * 1.0 + lam * R1)
    assert torch.allclose(lambda_returns(r, v, g, lam), torch.tensor([[R0, R1, R2]]))
    # lam = 0: one-step TD targets
    assert torch.allclose(lambda_returns(r, v, g, 0.0), r + g * v[:, 1:])


def test_modes_use_exactly_their_branches():
    torch.manual_seed(0)
    B, H, F = 4, 3, 6
    feat, feat_p, r = torch.randn(B, H + 1, F), torch.randn(B, H + 1, F), torch.rand(B, H)
    losses = {}
    for mode in ("lps", "vanilla", "bootstrap"):
        torch.manual_seed(1)
        rv = RobustValue(F, 8, 1, mode, gamma=0.9, lam=0.9)
        with torch.no_grad():
            for p in rv.value.parameters():
                p.normal_()
            rv.target.load_state_dict(rv.value.state_dict())
        loss, metrics = rv.loss(feat, feat_p, r)
        losses[mode] = loss.item()
        v, v_p = rv.value(feat[:, :-1]), rv.value(feat_p[:, :-1])
        tv, tv_p = rv.target(feat), rv.target(feat_p)
        expert = ((v - lambda_returns(r, tv, 0.9, 0.9)) ** 2).mean()
        if mode == "vanilla":
            assert math.isclose(loss.item(), expert.item(), rel_tol=1e-5)
            assert "value_policy" not in metrics
        else:
            rp = r if mode == "bootstrap" else r + similarity_penalty(feat[:, 1:], feat_p[:, 1:])
            policy = ((v_p - lambda_returns(rp, tv_p, 0.9, 0.9)) ** 2).mean()
            assert math.isclose(loss.item(), (expert + policy).item(), rel_tol=1e-5)
    assert len({round(x, 6) for x in losses.values()}) == 3


def test_gradients_reach_only_the_value_net_and_target_follows_by_ema():
    rv = RobustValue(6, 8, 1, "lps", tau=0.5)
    feat = torch.randn(2, 4, 6, requires_grad=True)  # stands for world-model features
    feat_p = torch.randn(2, 4, 6, requires_grad=True)
    loss, _ = rv.loss(feat, feat_p, torch.rand(2, 3))
    loss.backward()
    assert feat.grad is None and feat_p.grad is None
    assert all(p.grad is None for p in rv.target.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in rv.value.parameters())
    with torch.no_grad():
        for p in rv.value.parameters():
            p.add_(1.0)
    before = [p.clone() for p in rv.target.parameters()]
    rv.update_target()
    for b, p, t in zip(before, rv.value.parameters(), rv.target.parameters()):
        assert torch.allclose(t, b + 0.5 * (p - b))
