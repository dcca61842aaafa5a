"""The diffusion policy: observation encoder + conditional UNet + noise schedule + the action
normalizer, with the API the BC rollout and the steering planner call.

Time convention: the condition is the observation frames ``t - To + 1 .. t`` and a plan is the
actions ``a_t .. a_{t + pred_horizon - 1}``, so ``plan[:, k]`` is executed at step ``t + k``.
Actions go in and come out in the dataset's units; inside, they are min/max normalized to
[-1, 1] with the statistics stored in the checkpoint's ``stats.json``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from lpsdata.errors import LpsError
from lpsdata.stats import Normalizer
from lpstrain.distributed import Shard
from lpstrain.policy.config import PolicyConfig
from lpstrain.policy.diffusion import NoiseSchedule, ddim_sample, ddpm_loss
from lpstrain.policy.encoder import ObsEncoder
from lpstrain.policy.unet import ConditionalUnet1D
from lpstrain.typed_config import from_dict


def _tensor(x: Any) -> torch.Tensor:
    return x if isinstance(x, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(x))


class DiffusionPolicy(nn.Module):
    """Diffusion Policy (Chi et al. 2023) over camera images and optional proprioception.

    Args:
        cfg: sizes and sampling settings.
        cameras: camera names; observations hold ``image_<cam>`` for each.
        action_dim: ``A``.
        action_normalizer: maps dataset actions to [-1, 1] (``minmax`` of the store's stats).
        proprio_dim: ``P`` (0: no proprioception).
        proprio_normalizer: maps proprio to about [-1, 1]; required when ``proprio_dim > 0``.
    """

    def __init__(
        self,
        cfg: PolicyConfig,
        cameras: list[str],
        action_dim: int,
        action_normalizer: Normalizer,
        proprio_dim: int = 0,
        proprio_normalizer: Normalizer | None = None,
    ):
        super().__init__()
        if proprio_dim and proprio_normalizer is None:
            raise LpsError("a policy with proprioception needs the proprio statistics")
        if cfg.pred_horizon % (2 ** (len(cfg.down_dims) - 1)):
            raise LpsError(
                f"policy.pred_horizon={cfg.pred_horizon} must be divisible by 2**(len(down_dims)-1)="
                f"{2 ** (len(cfg.down_dims) - 1)}"
            )
        if not 1 <= cfg.action_horizon <= cfg.pred_horizon:
            raise LpsError(f"policy.action_horizon={cfg.action_horizon} must be in 1..pred_horizon={cfg.pred_horizon}")
        if not cameras:
            raise LpsError("the policy needs at least one camera (data.policy_cameras is empty)")
        self.cfg = cfg
        self.cameras = list(cameras)
        self.obs_horizon = cfg.obs_horizon
        self.pred_horizon = cfg.pred_horizon
        self.action_horizon = cfg.action_horizon
        self.action_dim = action_dim
        self.proprio_dim = proprio_dim
        self.action_normalizer = action_normalizer
        self.proprio_normalizer = proprio_normalizer
        pc = torch.from_numpy(proprio_normalizer.center) if proprio_dim else None
        ps = torch.from_numpy(proprio_normalizer.scale) if proprio_dim else None
        self.encoder = ObsEncoder(
            self.cameras, cfg.obs_horizon, cfg.image_size, cfg.crop, list(cfg.encoder_channels),
            cfg.num_keypoints, cfg.image_feature_dim, proprio_dim, pc, ps, cfg.stem_pool, cfg.encoder_blocks,
        )
        self.unet = ConditionalUnet1D(
            action_dim, self.encoder.cond_dim, list(cfg.down_dims), cfg.kernel_size, cfg.n_groups, cfg.step_embed_dim
        )
        self.schedule = NoiseSchedule(cfg.train_timesteps)
        self.register_buffer("action_center", torch.from_numpy(action_normalizer.center).float(), persistent=False)
        self.register_buffer("action_scale", torch.from_numpy(action_normalizer.scale).float(), persistent=False)
        self.meta: dict[str, Any] = {}

    # ------------------------------------------------------------------ properties
    @property
    def uses_proprio(self) -> bool:
        return self.proprio_dim > 0

    @property
    def device(self) -> torch.device:
        return self.action_center.device

    def normalize_action(self, a: torch.Tensor) -> torch.Tensor:
        return (a - self.action_center) / self.action_scale

    def unnormalize_action(self, a: torch.Tensor) -> torch.Tensor:
        return a * self.action_scale + self.action_center

    # ------------------------------------------------------------------ observations
    def prepare_obs(self, obs: dict[str, Any]) -> dict[str, torch.Tensor]:
        """Observations in store units -> batched tensors on the policy's device.

        Accepts ``image_<cam>`` (N, To', H, W, 3) or unbatched (To', H, W, 3) uint8 and
        ``proprio`` (N, To', P) / (To', P), numpy or torch. The last ``obs_horizon`` frames are
        used; a shorter history is padded by repeating its first frame (episode start)."""
        out = {}
        keys = [f"image_{c}" for c in self.cameras] + (["proprio"] if self.uses_proprio else [])
        unbatched = None
        for key in keys:
            if key not in obs:
                raise LpsError(f"policy observation has no {key!r} (it has {sorted(obs)}; the policy needs {keys})")
            x = _tensor(obs[key])
            nd = 4 if key.startswith("image_") else 2
            if x.ndim not in (nd, nd + 1):
                raise LpsError(f"policy observation {key!r}: expected {nd + 1} dims (N, To, ...), got shape {tuple(x.shape)}")
            if unbatched is None:
                unbatched = x.ndim == nd
            x = x.unsqueeze(0) if x.ndim == nd else x
            to = self.obs_horizon
            if x.shape[1] >= to:
                x = x[:, -to:]
            else:
                x = torch.cat([x[:, :1].expand(-1, to - x.shape[1], *x.shape[2:]), x], dim=1)
            if key.startswith("image_") and x.dtype != torch.uint8:
                raise LpsError(f"policy observation {key!r}: expected uint8 images, got {x.dtype}")
            out[key] = x.to(self.device, non_blocking=True)
        return out

    def encode_obs(self, obs: dict[str, Any], generator: torch.Generator | None = None,
                   shard: Shard | None = None) -> torch.Tensor:
        """Observations (see :meth:`prepare_obs`) -> condition (N, cond_dim). Random crops in
        training mode, centre crops in eval mode."""
        return self.encoder(self.prepare_obs(obs), generator, shard)

    # ------------------------------------------------------------------ training
    def compute_loss(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None,
                     shard: Shard | None = None) -> torch.Tensor:
        """DDPM loss of one batch (under ``shard``: a block of a global batch, whose crops and
        noise it draws; see :mod:`lpstrain.distributed`). Expects:
            ``image_<cam>``: uint8 (B, To, H, W, 3) for every camera
            ``proprio``: float (B, To, P) when the policy uses proprioception
            ``action``: float (B, pred_horizon, A) in dataset units
        """
        a = batch["action"]
        assert a.ndim == 3 and a.shape[1:] == (self.pred_horizon, self.action_dim), tuple(a.shape)
        cond = self.encode_obs(batch, generator, shard)
        x0 = self.normalize_action(a.to(self.device).float())
        return ddpm_loss(self.unet, self.schedule, x0, cond, generator, shard)

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def sample_from_cond(self, cond: torch.Tensor, num_samples: int = 1,
                         generator: torch.Generator | Sequence[torch.Generator] | None = None,
                         shard: Shard | None = None) -> torch.Tensor:
        """cond (N, C) -> (N * num_samples, pred_horizon, A) actions in dataset units; rows
        ``i * B .. (i + 1) * B - 1`` belong to observation ``i``. ``generator``: one, or one per
        observation (row block ``i`` drawn from generator ``i``, as observation ``i`` alone
        would draw it: a batched evaluation keeps each episode's noise stream)."""
        # each condition row is passed once: the UNet shares it over its num_samples rows
        x = ddim_sample(self.unet, self.schedule, cond, (cond.shape[0] * num_samples, self.pred_horizon, self.action_dim),
                        self.cfg.inference_steps, generator, shard=shard)
        return self.unnormalize_action(x)

    @torch.no_grad()
    def sample(self, obs: dict[str, Any], num_samples: int = 1,
               generator: torch.Generator | Sequence[torch.Generator] | None = None,
               shard: Shard | None = None) -> torch.Tensor:
        """``num_samples`` plans per observation in one batched DDIM loop; the observation is
        encoded once. Returns (N * B, pred_horizon, A) in dataset units ((B, 16, A) for one
        observation); ``plan[:, k]`` is the action for step ``t + k``."""
        if num_samples < 1:
            raise LpsError(f"num_samples must be >= 1, got {num_samples}")
        was_training = self.training
        self.eval()
        try:
            cond = self.encode_obs(obs)
            return self.sample_from_cond(cond, num_samples, generator, shard)
        finally:
            self.train(was_training)

    @torch.no_grad()
    def act(self, obs: dict[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """Plain BC: one plan for one observation, its first ``action_horizon`` actions (H_a, A)."""
        plan = self.sample(obs, num_samples=1, generator=generator)
        if plan.shape[0] != 1:
            raise LpsError(f"act() takes one observation, got a batch of {plan.shape[0]}")
        return plan[0, : self.action_horizon]

    # ------------------------------------------------------------------ persistence
    def build_meta(self) -> dict[str, Any]:
        """What :func:`policy_from_meta` needs besides the weights and the stats."""
        meta = dict(self.meta)
        meta.update({
            "kind": "diffusion_policy",
            "cameras": self.cameras,
            "action_dim": self.action_dim,
            "proprio_dim": self.proprio_dim,
            "policy": dataclasses.asdict(self.cfg),
        })
        return meta

    def stats_json(self) -> dict[str, Any]:
        return {
            "action": self.action_normalizer.to_json(),
            "proprio": self.proprio_normalizer.to_json() if self.proprio_normalizer is not None else None,
        }


def policy_from_meta(meta: dict[str, Any], stats: dict[str, Any]) -> DiffusionPolicy:
    """An untrained policy with the architecture and normalizers a checkpoint's ``meta.json``
    and ``stats.json`` describe; :func:`lpstrain.training.load_checkpoint` loads its weights."""
    cfg = from_dict(PolicyConfig, meta["policy"], "checkpoint meta.json", "policy.")
    pn = Normalizer.from_json(stats["proprio"]) if stats.get("proprio") else None
    policy = DiffusionPolicy(cfg, meta["cameras"], int(meta["action_dim"]), Normalizer.from_json(stats["action"]),
                             int(meta["proprio_dim"]), pn)
    policy.meta = {k: v for k, v in meta.items() if k not in ("kind", "cameras", "action_dim", "proprio_dim", "policy")}
    return policy
