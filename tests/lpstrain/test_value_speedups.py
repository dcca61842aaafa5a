"""The value stage's speed-up keeps its numbers: both branches imagined in one batched call give
the features of imagining each branch on its own, and so the same value losses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lpsdata.stats import Normalizer
from lpstrain.config import load_config
from lpstrain.policy.model import DiffusionPolicy
from lpstrain.value.model import RobustValue
from lpstrain.value.train import CONTEXT, imagine_branches, policy_obs
from lpstrain.world_model.config import PRESETS, WorldModelConfig
from lpstrain.world_model.model import WorldModel

A, P, H = 7, 9, 8
CAMS = ["agentview", "robot0_eye_in_hand"]


pytestmark = pytest.mark.usefixtures("one_thread")


def _models():
    cfg = load_config(None, ["preset=tiny"])
    norm = Normalizer({"min": [-2.0] * A, "max": [2.0] * A}, "minmax")
    pn = Normalizer({"min": [-1.0] * P, "max": [1.0] * P}, "minmax")
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg.policy, CAMS, A, norm, P, pn)
    wm = WorldModel(WorldModelConfig(**PRESETS["tiny"]["world_model"]), A, ["agentview"])
    return wm.requires_grad_(False), policy.requires_grad_(False), norm


def _windows(B: int, size: int, seed: int = 0) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    W = CONTEXT + H - 1
    batch = {f"image_{c}": torch.from_numpy(rng.integers(0, 256, (B, W, size, size, 3), dtype=np.uint8)) for c in CAMS}
    batch["action"] = torch.from_numpy(rng.uniform(-2, 2, (B, W, A)).astype(np.float32))
    batch["proprio"] = torch.from_numpy(rng.uniform(-1, 1, (B, W, P)).astype(np.float32))
    batch["reward"] = torch.from_numpy((rng.random((B, W)) < 0.3).astype(np.float32))
    batch["is_first"] = torch.zeros(B, W, dtype=torch.bool)
    return batch


def _branches_one_by_one(wm, policy, normalizer, batch, generator):
    """Each branch imagined on its own (the definition)."""
    t = CONTEXT - 1
    img = batch["image_agentview"]
    act = normalizer.normalize(batch["action"].float())
    first = batch["is_first"].clone()
    first[:, 0] = True
    with torch.no_grad():
        post = wm.observe({"agentview": img[:, : t + 1]}, act[:, : t + 1], first[:, : t + 1], sample=False)
        start = {k: v[:, -1] for k, v in post.items()}
        plan = policy.sample(policy_obs(batch, policy, t), num_samples=1, generator=generator)
        plan = normalizer.normalize(plan[:, :H].float()).clamp(-1, 1)
        f0 = wm.feature(start)[:, None]
        feat = torch.cat([f0, wm.feature(wm.imagine(start, act[:, t : t + H], sample=False))], 1)
        feat_p = torch.cat([f0, wm.feature(wm.imagine(start, plan, sample=False))], 1)
    return feat, feat_p, batch["reward"][:, t : t + H].float()


def _value_losses(feat, feat_p, rewards, steps: int = 4) -> list[float]:
    torch.manual_seed(0)
    rv = RobustValue(feat.shape[-1], 16, 2, "lps")
    opt = torch.optim.Adam(rv.value.parameters(), lr=1e-3)
    out = []
    for _ in range(steps):
        loss, _ = rv.loss(feat, feat_p, rewards)
        opt.zero_grad()
        loss.backward()
        opt.step()
        rv.update_target()
        out.append(float(loss.detach()))
    return out


def test_batched_branches_equal_each_branch_imagined_alone():
    wm, policy, norm = _models()
    batch = _windows(3, policy.encoder.image_size)
    got = imagine_branches(wm, policy, norm, batch, H, generator=torch.Generator().manual_seed(4))
    want = _branches_one_by_one(wm, policy, norm, batch, torch.Generator().manual_seed(4))
    assert got[0].shape == want[0].shape == (3, H + 1, wm.feature_dim)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(got[0][:, 1:], got[1][:, 1:])  # the two branches differ
    np.testing.assert_allclose(_value_losses(*got), _value_losses(*want), rtol=1e-5)


def test_several_plans_per_window_are_each_imagined_from_their_window():
    wm, policy, norm = _models()
    batch = _windows(2, policy.encoder.image_size, seed=1)
    K = 3
    feat, feat_p, rewards = imagine_branches(wm, policy, norm, batch, H, generator=torch.Generator().manual_seed(5), plans=K)
    assert feat.shape == (2, H + 1, wm.feature_dim) and feat_p.shape == (2 * K, H + 1, wm.feature_dim)
    t = CONTEXT - 1
    act = norm.normalize(batch["action"].float())
    first = batch["is_first"].clone()
    first[:, 0] = True
    with torch.no_grad():
        post = wm.observe({"agentview": batch["image_agentview"][:, : t + 1]}, act[:, : t + 1], first[:, : t + 1], sample=False)
        plans = policy.sample(policy_obs(batch, policy, t), num_samples=K, generator=torch.Generator().manual_seed(5))
        plans = norm.normalize(plans[:, :H].float()).clamp(-1, 1)
        for i in range(2):
            start = {k: v[i : i + 1, -1] for k, v in post.items()}
            for k in range(K):  # plan k of window i, imagined alone from window i's state
                alone = wm.feature(wm.imagine(start, plans[i * K + k : i * K + k + 1], sample=False))
                torch.testing.assert_close(feat_p[i * K + k, 1:], alone[0], rtol=1e-5, atol=1e-5)
                torch.testing.assert_close(feat_p[i * K + k, 0], feat[i, 0])
    assert not torch.allclose(feat_p[0, 1:], feat_p[1, 1:])  # the plans of one window differ
    rv = RobustValue(feat.shape[-1], 16, 2, "lps")
    loss, metrics = rv.loss(feat, feat_p, rewards)
    assert torch.isfinite(loss) and float(metrics["penalty"]) < 0


class _Windows(torch.utils.data.Dataset):
    """A fixed list of windows, as the value stage's WindowDataset yields them."""

    def __init__(self, batch: dict[str, torch.Tensor]):
        self.batch = batch

    def __len__(self) -> int:
        return next(iter(self.batch.values())).shape[0]

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[i] for k, v in self.batch.items()}


def test_a_plan_bank_holds_the_features_a_step_would_imagine(monkeypatch):
    """``value.plan_bank``: every window imagined once, block by block; each block's rows are
    what imagine_branches gives for those windows with that block's plan noise."""
    from lpstrain.training import Stream, step_seed
    from lpstrain.value.train import PlanBank

    wm, policy, norm = _models()
    batch = _windows(5, policy.encoder.image_size, seed=2)
    monkeypatch.setattr(PlanBank, "BLOCK", 2)  # blocks of 2, 2 and 1 windows
    K = 3
    bank = PlanBank.build(wm, policy, norm, _Windows(batch), H, K, seed=7, show=False)
    F_ = wm.feature_dim
    assert bank.expert.shape == (5, H + 1, F_) and bank.policy.shape == (5, K, H + 1, F_) and bank.rewards.shape == (5, H)
    assert bank.expert.dtype == bank.policy.dtype == torch.float16
    assert bank.nbytes == 2 * (5 * (H + 1) * F_ * (K + 1)) + 4 * 5 * H
    for b, rows in enumerate((slice(0, 2), slice(2, 4), slice(4, 5))):
        block = {k: v[rows] for k, v in batch.items()}
        gen = torch.Generator().manual_seed(step_seed(7, b, Stream.VALUE_BANK))
        feat, feat_p, rew = imagine_branches(wm, policy, norm, block, H, generator=gen, plans=K)
        torch.testing.assert_close(bank.expert[rows].float(), feat, rtol=2e-3, atol=2e-3)  # float16 storage
        torch.testing.assert_close(bank.policy[rows].float().flatten(0, 1), feat_p, rtol=2e-3, atol=2e-3)
        torch.testing.assert_close(bank.rewards[rows], rew)
    # the plans of a window differ; the bank is a function of its seed
    assert not torch.allclose(bank.policy[0, 0, 1:], bank.policy[0, 1, 1:])
    again = PlanBank.build(wm, policy, norm, _Windows(batch), H, K, seed=7, show=False)
    assert torch.equal(again.policy, bank.policy) and torch.equal(again.expert, bank.expert)


def test_a_plan_bank_draw_depends_on_the_step_alone_and_splits_over_ranks():
    from lpstrain.distributed import Shard
    from lpstrain.value.train import PlanBank

    N, K, F_ = 6, 4, 5
    g = torch.Generator().manual_seed(0)
    expert = torch.randn(N, H + 1, F_, generator=g).half()
    # each plan's features carry its (window, plan) number, to check which rows were drawn
    policy = (torch.arange(N * K, dtype=torch.float16).view(N, K, 1, 1) * torch.ones(1, 1, H + 1, F_)).half()
    bank = PlanBank(expert, policy, torch.arange(N, dtype=torch.float32)[:, None].repeat(1, H))
    feat, feat_p, rew = bank.draw(seed=3, step=11, batch_size=8, plans=2)
    assert feat.shape == (8, H + 1, F_) and feat_p.shape == (16, H + 1, F_) and rew.shape == (8, H)
    assert feat.dtype == feat_p.dtype == torch.float32
    rows = rew[:, 0].long()  # the windows drawn
    torch.testing.assert_close(feat, expert[rows].float())
    ids = feat_p[:, 0, 0].long().view(8, 2)  # each window's plans are its own
    assert torch.equal(ids // K, rows[:, None].expand(8, 2))
    # step k's draw depends on (seed, k) alone; other steps draw other rows
    torch.testing.assert_close(bank.draw(seed=3, step=11, batch_size=8, plans=2)[1], feat_p)
    assert not torch.equal(bank.draw(seed=3, step=12, batch_size=8, plans=2)[1], feat_p)
    # two ranks hold the two halves of the global batch
    halves = [bank.draw(seed=3, step=11, batch_size=8, plans=2, shard=Shard(r, 2)) for r in (0, 1)]
    for i in range(3):
        torch.testing.assert_close(torch.cat([h[i] for h in halves]), (feat, feat_p, rew)[i])


def test_plans_beyond_the_bank_are_refused():
    from lpstrain.ranges import FieldError
    from lpstrain.value.config import ValueConfig

    assert ValueConfig(plan_bank=4, plans=4).plans == 4
    with pytest.raises(FieldError, match="plans: draws 5 plans per window from a bank of 4"):
        ValueConfig(plan_bank=4, plans=5)
    with pytest.raises(FieldError, match="plan_bank: must be >= 0"):
        ValueConfig(plan_bank=-1)
