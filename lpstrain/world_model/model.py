"""The world model: image encoder, RSSM, image decoder, reward and continue heads, and the
optical-flow encoder that plays the action during pretraining.

This is the API the other stages (value training, steering, evaluation) call::

    wm = load_checkpoint("runs/lift_sim/finetune", "world_model", device).model   # lpstrain.training
    post = wm.observe(images, actions, is_first)       # images {camera: (B, T, H, W, 3)}: wm.cameras
                                                       # -> (B, T, ...) posterior states
    start = {k: v[:, -1] for k, v in post.items()}     # the state after the last frame
    plans = wm.imagine(start, action_plans)            # (B, H, ...) states after each action
    feat = wm.feature(plans)                           # (B, H, F)
    r, c, frames = wm.reward(feat), wm.cont(feat), wm.decode(feat)

Conventions
-----------
* Images: a dict ``{camera: uint8 (..., H, W, 3)}`` holding every camera of ``wm.cameras``, of
  any size (cropped to ``world_model.crop`` and resized to ``image_size`` inside: :meth:`WorldModel.view`). ``wm.camera`` (the first) is the one the model
  was pretrained on, whose flow is the pretraining action; each further camera (finetuning
  only, ``data.extra_cameras``) has its own encoder, whose embedding is added to the first's
  through a gate that starts at 0 (so finetuning starts from the pretrained model), and its own
  decoder.
* Actions: normalized, ``(..., action_dim)``. ``actions[:, t]`` is the store's action at frame
  ``t`` (taken at ``t``, leading to ``t + 1``). ``observe`` shifts them itself: the posterior
  at ``t`` is computed from the action of ``t - 1``.
* States: dicts ``{"deter": (..., D), "stoch": (..., S, K) one-hot, "logits": (..., S, K)}``.
* Features: ``deter`` concatenated with the flattened ``stoch``: ``(..., feature_dim)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lpsdata.errors import LpsError
from lpstrain.nets import MLP, ConvDecoder, ConvEncoder, TwoHot, symlog, variance_scaling_
from lpstrain.typed_config import from_dict
from lpstrain.world_model.config import WorldModelConfig
from lpstrain.world_model.rssm import RSSM, State

# module names in model.safetensors; finetuning loads the core modules of a pretrained model
CORE_MODULES = ("encoder", "rssm", "decoder", "reward_head", "cont_head")
FLOW_MODULE = "flow_encoder"
EXTRA_MODULE = "extra_cameras"


def to_float_images(images: Tensor, size: int) -> Tensor:
    """uint8 (N, H, W, 3) -> float (N, 3, size, size) in [0, 1], channels-last memory."""
    x = images.permute(0, 3, 1, 2)  # a channels-last view of the HWC bytes
    x = x.to(torch.float32).mul_(1.0 / 255.0)
    if x.shape[-1] != size or x.shape[-2] != size:
        x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return x.contiguous(memory_format=torch.channels_last)


def crop(x: Tensor, box: Sequence[float] | None) -> Tensor:
    """(..., H, W, C) -> the box ``[top, left, height, width]`` (fractions of H and W, rounded to
    whole pixels, at least one) of every frame, a view; ``None``: ``x`` itself."""
    if box is None:
        return x
    H, W = x.shape[-3], x.shape[-2]
    top, left, height, width = box
    r0, c0 = min(round(top * H), H - 1), min(round(left * W), W - 1)
    r1, c1 = max(r0 + 1, min(round((top + height) * H), H)), max(c0 + 1, min(round((left + width) * W), W))
    return x[..., r0:r1, c0:c1, :]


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


class ExtraCameras(nn.Module):
    """The encoders and decoders of the cameras after a world model's first, and the gates
    (one per camera, starting at 0) that scale their embeddings into the first camera's."""

    def __init__(self, n: int, cfg: WorldModelConfig, feature_dim: int):
        super().__init__()
        self.encoders = nn.ModuleList(ConvEncoder(3, cfg.cnn_depth, cfg.image_size) for _ in range(n))
        self.decoders = nn.ModuleList(ConvDecoder(feature_dim, 3, cfg.cnn_depth, cfg.image_size) for _ in range(n))
        self.gates = nn.Parameter(torch.zeros(n))


class WorldModel(nn.Module):
    """DreamerV3 world model on one camera or several (see the module docstring for the conventions).

    Args:
        cfg: sizes.
        action_dim: ``|A|``, the target robot's action dimension.
        cameras: the cameras it sees, the first the pretrained one (recorded for the stages
            that feed it).
        use_flow: build the flow encoder (pretraining with ``action_source=flow``).
    """

    def __init__(self, cfg: WorldModelConfig, action_dim: int, cameras: Sequence[str] = ("agentview",),
                 use_flow: bool = False):
        super().__init__()
        size = cfg.image_size
        if size < 8 or size & (size - 1):
            raise LpsError(f"world_model.image_size must be a power of two >= 8 (the conv stacks halve it to 4), got {size}")
        if action_dim < 1:
            raise LpsError(f"the world model needs at least one action dimension, got {action_dim}")
        if isinstance(cameras, str) or not cameras or len(set(cameras)) != len(cameras):
            raise LpsError(f"a world model needs a list of distinct cameras, got {cameras!r}")
        self.cfg = cfg
        self.action_dim = action_dim
        self.cameras = tuple(cameras)
        self.camera = self.cameras[0]
        self.image_size = cfg.image_size
        self.encoder = ConvEncoder(3, cfg.cnn_depth, cfg.image_size)
        self.rssm = RSSM(cfg.deter, cfg.hidden, cfg.stoch, cfg.classes, action_dim, self.encoder.out_dim, cfg.unimix)
        self.feature_dim = self.rssm.feature_dim
        self.decoder = ConvDecoder(self.feature_dim, 3, cfg.cnn_depth, cfg.image_size)
        self.reward_head = MLP(self.feature_dim, cfg.mlp_units, cfg.mlp_layers, cfg.reward_bins, zero_out=True)
        self.cont_head = MLP(self.feature_dim, cfg.mlp_units, cfg.mlp_layers, 1)
        self.twohot = TwoHot(cfg.reward_bins)
        self.flow_encoder = FlowEncoder(action_dim, cfg.flow_depth, cfg.image_size) if use_flow else None
        n_extra = len(self.cameras) - 1
        self.extra_cameras = ExtraCameras(n_extra, cfg, self.feature_dim) if n_extra else None

    # ------------------------------------------------------------------ module groups
    def named_modules_for_checkpoint(self) -> dict[str, nn.Module]:
        mods = {name: getattr(self, name) for name in CORE_MODULES}
        if self.flow_encoder is not None:
            mods[FLOW_MODULE] = self.flow_encoder
        if self.extra_cameras is not None:
            mods[EXTRA_MODULE] = self.extra_cameras
        return mods

    @property
    def device(self) -> torch.device:
        return self.rssm.init_deter.device

    # ------------------------------------------------------------------ the public API
    def camera_images(self, images: Mapping[str, Tensor]) -> list[Tensor]:
        """``images[c]`` for each camera ``c`` of the model, in its order (an error naming the
        missing ones)."""
        missing = [c for c in self.cameras if c not in images]
        if missing:
            raise LpsError(f"the world model sees cameras {list(self.cameras)}; no images of {missing} were given "
                           f"(given: {sorted(images)})")
        return [images[c] for c in self.cameras]

    def _fuse(self, frames: list[Tensor]) -> Tensor:
        """Float frames (N, 3, S, S) in [0, 1], one per camera -> embeddings (N, E)."""
        embed = self.encoder(frames[0] - 0.5)
        if self.extra_cameras is not None:
            ex = self.extra_cameras
            for k, (enc, x) in enumerate(zip(ex.encoders, frames[1:])):
                embed = embed + ex.gates[k] * enc(x - 0.5)
        return embed

    def view(self, images: Tensor, camera: str) -> Tensor:
        """uint8 (N, H, W, 3) of ``camera`` -> the float frames (N, 3, S, S) in [0, 1] the model
        sees: its crop (``world_model.crop``), resized to ``image_size``."""
        return to_float_images(crop(images, self.cfg.crop.get(camera)), self.image_size)

    def embed(self, images: Mapping[str, Tensor]) -> Tensor:
        """{camera: uint8 (..., H, W, 3)} -> image embeddings (..., E)."""
        frames = self.camera_images(images)
        lead = frames[0].shape[:-3]
        flat = [self.view(f.reshape(-1, *f.shape[-3:]), c) for c, f in zip(self.cameras, frames)]
        return self._fuse(flat).reshape(*lead, -1)

    def initial(self, batch_size: int) -> State:
        """The state before any frame, (B, ...)."""
        return self.rssm.initial(batch_size)

    @staticmethod
    def shift_actions(actions: Tensor) -> Tensor:
        """(B, T, A) actions at t -> the actions before t (zero before frame 0)."""
        return torch.cat([torch.zeros_like(actions[:, :1]), actions[:, :-1]], 1)

    def observe(self, images: Tensor, actions: Tensor, is_first: Tensor, start: State | None = None, sample: bool = True) -> State:
        """Posterior states of a sequence.

        images {camera: uint8 (B, T, H, W, 3)}; actions (B, T, A) normalized, ``actions[:, t]`` taken at t;
        is_first (B, T) bool. Returns states (B, T, ...). Without ``start`` frame 0 starts from
        the initial state (mark it ``is_first``). With ``start`` (the state before frame 0),
        the action leading into frame 0 is taken as zero: to continue a filtered sequence with
        its real action, use :meth:`obs_step`."""
        post, _ = self.rssm.observe(self.embed(images), self.shift_actions(actions), is_first.bool(), start, sample)
        return post

    def obs_step(self, prev_state: State, prev_action: Tensor, image: Tensor, is_first: Tensor, sample: bool = True) -> State:
        """Filter one frame during closed-loop control.

        prev_state (B, ...), prev_action (B, A) (the action executed since the previous frame),
        image {camera: uint8 (B, H, W, 3)}, is_first (B,) bool. Returns the posterior state (B, ...)."""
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

    def _decoder(self, camera: str) -> nn.Module:
        if camera not in self.cameras:
            raise LpsError(f"the world model sees cameras {list(self.cameras)}, not {camera!r}")
        k = self.cameras.index(camera)
        return self.decoder if k == 0 else self.extra_cameras.decoders[k - 1]

    def decode(self, feature: Tensor, camera: str | None = None) -> Tensor:
        """Feature (..., F) -> predicted images (..., S, S, 3) float, about [0, 1], of ``camera``
        (default: the first)."""
        lead = feature.shape[:-1]
        x = self._decoder(camera or self.camera)(feature.reshape(-1, feature.shape[-1])) + 0.5
        return x.permute(0, 2, 3, 1).reshape(*lead, self.image_size, self.image_size, 3)

    def reward(self, feature: Tensor) -> Tensor:
        """Feature (..., F) -> expected reward (...)."""
        return self.twohot.mean(self.reward_head(feature))

    def cont(self, feature: Tensor) -> Tensor:
        """Feature (..., F) -> probability (...) that the episode continues."""
        return torch.sigmoid(self.cont_head(feature).squeeze(-1).float())

    def flow_action(self, flow: Tensor) -> Tensor:
        """Flow (..., H, W, 2) pixels of the first camera -> pretraining actions (..., action_dim)
        in (-1, 1); the flow is cropped like that camera's images."""
        if self.flow_encoder is None:
            raise RuntimeError("this world model has no flow encoder (it was finetuned on robot actions)")
        lead = flow.shape[:-3]
        flow = crop(flow.reshape(-1, *flow.shape[-3:]), self.cfg.crop.get(self.camera))
        return self.flow_encoder(flow).reshape(*lead, self.action_dim)

    # ------------------------------------------------------------------ training
    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        """The training loss (forward is the loss so that DistributedDataParallel can wrap it).

        Expects batch to hold:
            "image_<camera>": uint8 (B, T, H, W, 3) for each camera of the model
            "action": (B, T, A) normalized, or "flow": (B, T, H', W', 2) pixels (flow encoder)
            "reward": (B, T), "is_first": (B, T) bool, "is_terminal": (B, T) bool
        Returns (total loss, {name: detached scalar}). Each window starts from the initial state
        (frame 0 is treated as first)."""
        assert {"reward", "is_first", "is_terminal"} <= set(batch), sorted(batch)
        images = self.camera_images({k[len("image_"):]: v for k, v in batch.items() if k.startswith("image_")})
        B, T = images[0].shape[:2]
        actions = self.flow_action(batch["flow"]) if "flow" in batch else batch["action"]
        assert actions.shape == (B, T, self.action_dim), (actions.shape, (B, T, self.action_dim))
        is_first = batch["is_first"].bool().clone()
        is_first[:, 0] = True
        # the frames in [0, 1] once: the decoders' targets, and (centred) the encoders' inputs
        targets = [self.view(x.reshape(B * T, *x.shape[2:]), c) for c, x in zip(self.cameras, images)]
        embed = self._fuse(targets).reshape(B, T, -1)
        post, prior = self.rssm.observe(embed, self.shift_actions(actions), is_first)
        feat = self.feature(post)  # (B, T, F)
        flat = feat.reshape(B * T, -1)

        image_losses = {c: ((self._decoder(c)(flat) + 0.5).float() - target).square().sum((1, 2, 3)).mean()
                        for c, target in zip(self.cameras, targets)}
        image_loss = sum(image_losses.values())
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
        if self.extra_cameras is not None:  # each camera's share of the image loss
            metrics.update({f"image_{c}": v.detach() for c, v in image_losses.items()})
        return loss, metrics


# ---------------------------------------------------------------------------- checkpoints
def config_from_meta(meta: dict[str, Any], where: str) -> WorldModelConfig:
    """The architecture a world-model checkpoint's ``meta.json`` (the file ``where``) records."""
    return from_dict(WorldModelConfig, meta["world_model"], where, "world_model.")


def world_model_from_meta(meta: dict[str, Any], where: str) -> WorldModel:
    """An untrained world model with the architecture, action size, cameras and flow encoder a
    checkpoint's ``meta.json`` (the file ``where``) describes; :func:`lpstrain.training.load_checkpoint`
    loads its weights. (A checkpoint written before world models had several cameras records
    its one ``camera``.)"""
    return WorldModel(config_from_meta(meta, where), int(meta["action_dim"]), meta.get("cameras") or [meta["camera"]],
                      use_flow=bool(meta.get("flow_encoder")))


def world_model_meta(wm: WorldModel, stage: str, **extra: Any) -> dict[str, Any]:
    """What ``meta.json`` records to rebuild ``wm``."""
    return {
        "kind": "world_model",
        "stage": stage,
        "world_model": dataclasses.asdict(wm.cfg),
        "action_dim": wm.action_dim,
        "camera": wm.camera,
        "cameras": list(wm.cameras),
        "image_size": wm.image_size,
        "flow_encoder": wm.flow_encoder is not None,
        **extra,
    }

