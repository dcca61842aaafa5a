"""The world model: image encoder, RSSM, image decoder, reward and continue heads, and the
optical-flow encoder that plays the action during pretraining.

This is the API the other stages (value training, steering, evaluation) call::

    wm = load_checkpoint("runs/lift_sim/finetune", "world_model", device).model   # lpstrain.training
    post = wm.observe(images, actions, is_first)       # (B, T, ...) posterior states
    start = {k: v[:, -1] for k, v in post.items()}     # the state after the last frame
    plans = wm.imagine(start, action_plans)            # (B, H, ...) states after each action
    feat = wm.feature(plans)                           # (B, H, F)
    r, c, frames = wm.reward(feat), wm.cont(feat), wm.decode(feat)

Conventions
-----------
* Images: uint8 ``(..., H, W, 3)`` of any size (resized to ``image_size`` inside).
* Actions: normalized, ``(..., action_dim)``. ``actions[:, t]`` is the store's action at frame
  ``t`` (taken at ``t``, leading to ``t + 1``). ``observe`` shifts them itself: the posterior
  at ``t`` is computed from the action of ``t - 1``.
* States: dicts ``{"deter": (..., D), "stoch": (..., S, K) one-hot, "logits": (..., S, K)}``.
* Features: ``deter`` concatenated with the flattened ``stoch``: ``(..., feature_dim)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lpsdata.errors import LpsError
from lpstrain.nets import MLP, ConvDecoder, ConvEncoder, TwoHot, symlog, variance_scaling_
from lpstrain.typed_config import from_dict
from lpstrain.world_model.config import WorldModelConfig
from lpstrain.world_model.rssm import RSSM, State

# module names in model.safetensors; finetuning loads all but the flow encoder
CORE_MODULES = ("encoder", "rssm", "decoder", "reward_head", "cont_head")
FLOW_MODULE = "flow_encoder"


def to_float_images(images: Tensor, size: int) -> Tensor:
    """uint8 (N, H, W, 3) -> float (N, 3, size, size) in [0, 1], channels-last memory."""
    x = images.permute(0, 3, 1, 2)  # a channels-last view of the HWC bytes
    x = x.to(torch.float32).mul_(1.0 / 255.0)
    if x.shape[-1] != size or x.shape[-2] != size:
        x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return x.contiguous(memory_format=torch.channels_last)


def resize_flow(flow: Tensor, size: int) -> Tensor:
    """Flow (N, H, W, 2) in pixels -> (N, size, size, 2) float in pixels of the new size
    (area-averaged vectors, rescaled per axis)."""
    N, H, W, _ = flow.shape
    flow = flow.float()
    if (H, W) == (size, size):
        return flow
    x = F.interpolate(flow.permute(0, 3, 1, 2), size=(size, size), mode="area")
    scale = torch.tensor([size / W, size / H], device=x.device, dtype=x.dtype)
    return (x * scale.view(1, 2, 1, 1)).permute(0, 2, 3, 1)


def resize_images(images: Tensor, size: int) -> Tensor:
    """uint8 (N, H, W, 3) -> uint8 (N, size, size, 3) (antialiased bilinear)."""
    if images.shape[1:3] == (size, size):
        return images
    x = to_float_images(images, size).mul_(255.0).round_().clamp_(0, 255)
    return x.to(torch.uint8).permute(0, 2, 3, 1).contiguous()


class FlowEncoder(nn.Module):
    """Optical flow -> an ``action_dim`` vector in (-1, 1), the pretraining action.

    Input (N, H, W, 2) float pixels (dx, dy) of the stored image; it is area-downsampled to
    ``size`` (values rescaled to pixels of that size), symlog-squashed, then a conv encoder and a
    linear layer produce the action; ``tanh`` bounds it like normalized robot actions."""

    def __init__(self, action_dim: int, depth: int, size: int):
        super().__init__()
        self.size = size
        self.conv = ConvEncoder(2, depth, size)
        self.out = nn.Linear(self.conv.out_dim, action_dim)
        variance_scaling_(self.out, 1.0, "uniform")

    def forward(self, flow: Tensor) -> Tensor:
        x = resize_flow(flow, self.size).permute(0, 3, 1, 2)
        return torch.tanh(self.out(self.conv(symlog(x))))


class WorldModel(nn.Module):
    """DreamerV3 world model on one camera (see the module docstring for the conventions).

    Args:
        cfg: sizes.
        action_dim: ``|A|``, the target robot's action dimension.
        camera: the camera it sees (recorded for the stages that feed it).
        use_flow: build the flow encoder (pretraining with ``action_source=flow``).
    """

    def __init__(self, cfg: WorldModelConfig, action_dim: int, camera: str = "agentview", use_flow: bool = False):
        super().__init__()
        size = cfg.image_size
        if size < 8 or size & (size - 1):
            raise LpsError(f"world_model.image_size must be a power of two >= 8 (the conv stacks halve it to 4), got {size}")
        if action_dim < 1:
            raise LpsError(f"the world model needs at least one action dimension, got {action_dim}")
        self.cfg = cfg
        self.action_dim = action_dim
        self.camera = camera
        self.image_size = cfg.image_size
        self.encoder = ConvEncoder(3, cfg.cnn_depth, cfg.image_size)
        self.rssm = RSSM(cfg.deter, cfg.hidden, cfg.stoch, cfg.classes, action_dim, self.encoder.out_dim, cfg.unimix)
        self.feature_dim = self.rssm.feature_dim
        self.decoder = ConvDecoder(self.feature_dim, 3, cfg.cnn_depth, cfg.image_size)
        self.reward_head = MLP(self.feature_dim, cfg.mlp_units, cfg.mlp_layers, cfg.reward_bins, zero_out=True)
        self.cont_head = MLP(self.feature_dim, cfg.mlp_units, cfg.mlp_layers, 1)
        self.twohot = TwoHot(cfg.reward_bins)
        self.flow_encoder = FlowEncoder(action_dim, cfg.flow_depth, cfg.image_size) if use_flow else None

    # ------------------------------------------------------------------ module groups
    def named_modules_for_checkpoint(self) -> dict[str, nn.Module]:
        mods = {name: getattr(self, name) for name in CORE_MODULES}
        if self.flow_encoder is not None:
            mods[FLOW_MODULE] = self.flow_encoder
        return mods

    @property
    def device(self) -> torch.device:
        return self.rssm.init_deter.device

    # ------------------------------------------------------------------ the public API
    def embed(self, images: Tensor) -> Tensor:
        """uint8 (..., H, W, 3) -> image embeddings (..., E)."""
        lead = images.shape[:-3]
        x = to_float_images(images.reshape(-1, *images.shape[-3:]), self.image_size) - 0.5
        return self.encoder(x).reshape(*lead, -1)

    def initial(self, batch_size: int) -> State:
        """The state before any frame, (B, ...)."""
        return self.rssm.initial(batch_size)

    @staticmethod
    def shift_actions(actions: Tensor) -> Tensor:
        """(B, T, A) actions at t -> the actions before t (zero before frame 0)."""
        return torch.cat([torch.zeros_like(actions[:, :1]), actions[:, :-1]], 1)

    def observe(self, images: Tensor, actions: Tensor, is_first: Tensor, start: State | None = None, sample: bool = True) -> State:
        """Posterior states of a sequence.

        images uint8 (B, T, H, W, 3); actions (B, T, A) normalized, ``actions[:, t]`` taken at t;
        is_first (B, T) bool. Returns states (B, T, ...). Without ``start`` frame 0 starts from
        the initial state (mark it ``is_first``). With ``start`` (the state before frame 0),
        the action leading into frame 0 is taken as zero: to continue a filtered sequence with
        its real action, use :meth:`obs_step`."""
        post, _ = self.rssm.observe(self.embed(images), self.shift_actions(actions), is_first.bool(), start, sample)
        return post

    def obs_step(self, prev_state: State, prev_action: Tensor, image: Tensor, is_first: Tensor, sample: bool = True) -> State:
        """Filter one frame during closed-loop control.

        prev_state (B, ...), prev_action (B, A) (the action executed since the previous frame),
        image uint8 (B, H, W, 3), is_first (B,) bool. Returns the posterior state (B, ...)."""
        return self.rssm.obs_step(prev_state, prev_action, self.embed(image), is_first.bool(), sample)

    def imagine(self, start: State, actions: Tensor, sample: bool = True) -> State:
        """start (B, ...), actions (B, H, A) -> the prior states after each action, (B, H, ...).
        ``sample=False`` follows each latent's mode (deterministic plans). Under
        ``torch.autocast("cpu", dtype=torch.bfloat16)`` it runs about 2x faster on CPUs with
        AMX (``benchmarks/wm_speed.py``)."""
        return self.rssm.imagine(start, actions, sample)

    @staticmethod
    def feature(state: State) -> Tensor:
        """State (..., ) -> feature (..., F): deter concatenated with the flattened stoch."""
        return torch.cat([state["deter"], state["stoch"].flatten(-2).to(state["deter"].dtype)], -1)

    def decode(self, feature: Tensor) -> Tensor:
        """Feature (..., F) -> predicted images (..., S, S, 3) float, about [0, 1]."""
        lead = feature.shape[:-1]
        x = self.decoder(feature.reshape(-1, feature.shape[-1])) + 0.5
        return x.permute(0, 2, 3, 1).reshape(*lead, self.image_size, self.image_size, 3)

    def reward(self, feature: Tensor) -> Tensor:
        """Feature (..., F) -> expected reward (...)."""
        return self.twohot.mean(self.reward_head(feature))

    def cont(self, feature: Tensor) -> Tensor:
        """Feature (..., F) -> probability (...) that the episode continues."""
        return torch.sigmoid(self.cont_head(feature).squeeze(-1).float())

    def flow_action(self, flow: Tensor) -> Tensor:
        """Flow (..., H, W, 2) pixels -> pretraining actions (..., action_dim) in (-1, 1)."""
        if self.flow_encoder is None:
            raise RuntimeError("this world model has no flow encoder (it was finetuned on robot actions)")
        lead = flow.shape[:-3]
        return self.flow_encoder(flow.reshape(-1, *flow.shape[-3:])).reshape(*lead, self.action_dim)

    # ------------------------------------------------------------------ training
    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        """The training loss (forward is the loss so that DistributedDataParallel can wrap it).

        Expects batch to hold:
            "image": uint8 (B, T, H, W, 3)
            "action": (B, T, A) normalized, or "flow": (B, T, H', W', 2) pixels (flow encoder)
            "reward": (B, T), "is_first": (B, T) bool, "is_terminal": (B, T) bool
        Returns (total loss, {name: detached scalar}). Each window starts from the initial state
        (frame 0 is treated as first)."""
        assert {"image", "reward", "is_first", "is_terminal"} <= set(batch), sorted(batch)
        images = batch["image"]
        B, T = images.shape[:2]
        actions = self.flow_action(batch["flow"]) if "flow" in batch else batch["action"]
        assert actions.shape == (B, T, self.action_dim), (actions.shape, (B, T, self.action_dim))
        is_first = batch["is_first"].bool().clone()
        is_first[:, 0] = True
        # the frames in [0, 1] once: the decoder's target, and (centred) the encoder's input
        target = to_float_images(images.reshape(B * T, *images.shape[2:]), self.image_size)
        embed = self.encoder(target - 0.5).reshape(B, T, -1)
        post, prior = self.rssm.observe(embed, self.shift_actions(actions), is_first)
        feat = self.feature(post)  # (B, T, F)
        flat = feat.reshape(B * T, -1)

        recon = self.decoder(flat) + 0.5
        image_loss = (recon.float() - target).square().sum((1, 2, 3)).mean()
        reward_loss = self.twohot.loss(self.reward_head(flat), batch["reward"].reshape(-1).float()).mean()
        cont_target = 1.0 - batch["is_terminal"].reshape(-1).float()
        cont_loss = F.binary_cross_entropy_with_logits(self.cont_head(flat).squeeze(-1).float(), cont_target)
        post_logits = post["logits"]
        dyn = self.rssm.kl(post_logits.detach(), prior)
        rep = self.rssm.kl(post_logits, prior.detach())
        cfg = self.cfg
        dyn_loss = dyn.clamp(min=cfg.free_bits).mean()
        rep_loss = rep.clamp(min=cfg.free_bits).mean()
        loss = image_loss + reward_loss + cont_loss + cfg.kl_dyn * dyn_loss + cfg.kl_rep * rep_loss
        metrics = {
            "loss": loss.detach(), "image": image_loss.detach(), "reward": reward_loss.detach(),
            "cont": cont_loss.detach(), "dyn": dyn_loss.detach(), "rep": rep_loss.detach(),
            "kl": dyn.mean().detach(),
        }
        return loss, metrics


# ---------------------------------------------------------------------------- checkpoints
def config_from_meta(meta: dict[str, Any], where: str) -> WorldModelConfig:
    """The architecture a world-model checkpoint's ``meta.json`` (the file ``where``) records."""
    return from_dict(WorldModelConfig, meta["world_model"], where, "world_model.")


def world_model_from_meta(meta: dict[str, Any], where: str) -> WorldModel:
    """An untrained world model with the architecture, action size, camera and flow encoder a
    checkpoint's ``meta.json`` (the file ``where``) describes; :func:`lpstrain.training.load_checkpoint`
    loads its weights."""
    return WorldModel(config_from_meta(meta, where), int(meta["action_dim"]), meta["camera"],
                      use_flow=bool(meta.get("flow_encoder")))


def world_model_meta(wm: WorldModel, stage: str, **extra: Any) -> dict[str, Any]:
    """What ``meta.json`` records to rebuild ``wm``."""
    return {
        "kind": "world_model",
        "stage": stage,
        "world_model": dataclasses.asdict(wm.cfg),
        "action_dim": wm.action_dim,
        "camera": wm.camera,
        "image_size": wm.image_size,
        "flow_encoder": wm.flow_encoder is not None,
        **extra,
    }

