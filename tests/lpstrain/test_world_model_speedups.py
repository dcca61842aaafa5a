"""The world model's speed-ups keep its numbers: each is compared with the plain math it
replaces, on the same weights, batch and latent noise."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lpstrain.world_model.config import PRESETS, WorldModelConfig
from lpstrain.world_model.model import WorldModel, to_float_images

A = 7


pytestmark = pytest.mark.usefixtures("one_thread")


def _config(**sizes) -> WorldModelConfig:
    return WorldModelConfig(**{**PRESETS["tiny"]["world_model"], **sizes})


def _batch(B: int, T: int, size: int, seed: int = 0, reset_at: int | None = None) -> dict[str, torch.Tensor]:
    """Smooth random images, actions in [-1, 1], sparse rewards; a second episode starting at
    ``reset_at`` in the first sequence."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 255, (B, 1, size // 4, size // 4, 3)).astype(np.float32)
    img = np.repeat(np.repeat(base, 4, 2), 4, 3) + rng.normal(0, 8, (B, T, size, size, 3))
    is_first = np.zeros((B, T), bool)
    is_first[:, 0] = True
    terminal = np.zeros((B, T), bool)
    if reset_at is not None:
        is_first[0, reset_at] = True
        terminal[0, reset_at - 1] = True
    return {
        "image_agentview": torch.from_numpy(np.clip(img, 0, 255).astype(np.uint8)),
        "action": torch.from_numpy(rng.uniform(-1, 1, (B, T, A)).astype(np.float32)),
        "reward": torch.from_numpy((rng.random((B, T)) < 0.2).astype(np.float32)),
        "is_first": torch.from_numpy(is_first),
        "is_terminal": torch.from_numpy(terminal),
    }


def test_forward_loss_is_the_loss_of_the_public_pieces():
    """The training loss converts the frames once for the encoder and the decoder's target:
    the same terms as embedding, filtering and decoding through the public API."""
    cfg = _config(image_size=16, deter=24, hidden=24, stoch=4, classes=6, cnn_depth=4)
    torch.manual_seed(0)
    wm = WorldModel(cfg, A)
    batch = _batch(2, 6, 24, reset_at=3)  # 24 px frames: resized to the model's 16
    torch.manual_seed(7)
    _, metrics = wm(batch)
    torch.manual_seed(7)
    images = batch["image_agentview"]
    is_first = batch["is_first"].clone()
    is_first[:, 0] = True
    post, prior = wm.rssm.observe(wm.embed({"agentview": images}), wm.shift_actions(batch["action"]), is_first)
    recon = wm.decode(wm.feature(post))  # (B, T, S, S, 3)
    target = to_float_images(images.flatten(0, 1), 16).permute(0, 2, 3, 1).reshape(recon.shape)
    image_loss = (recon - target).square().sum((2, 3, 4)).mean()
    dyn = wm.rssm.kl(post["logits"], prior).clamp(min=cfg.free_bits).mean()
    torch.testing.assert_close(metrics["image"], image_loss, rtol=1e-6, atol=1e-4)
    torch.testing.assert_close(metrics["dyn"], dyn, rtol=1e-6, atol=1e-6)
