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
