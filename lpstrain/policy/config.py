"""Settings of the diffusion policy and its training stage."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from lpstrain.ranges import fraction, non_negative, positive, positive_items


@dataclass
class PolicyConfig:
    """Diffusion Policy (Chi et al. 2023): 1-D conditional UNet, DDPM training, DDIM sampling."""

    obs_horizon: int = 2
    """Observation frames the policy conditions on."""
    pred_horizon: int = 16
    """Actions predicted per sample (the plan length)."""
    action_horizon: int = 8
    """Actions executed per policy call in plain BC execution."""
    image_size: int = 84
    """Side of the images the policy sees (store images are resized)."""
    crop: float = 0.9
    """Random-crop fraction during training (centre crop at inference)."""
    use_proprio: bool = True
    """Condition on proprioception when the dataset has it."""
    encoder_channels: list[int] = field(default_factory=lambda: [32, 64, 128, 256])
    """Channels of the ResNet stages of the image encoder (one residual block per stage; every
    stage after the first halves the resolution)."""
    encoder_blocks: int = 1
    """Residual blocks per encoder stage (2 with channels 64/128/256/512 is ResNet-18's trunk)."""
    stem_pool: bool = True
    """Max-pool after the image encoder's stride-2 stem (ResNet layout; off for tiny images)."""
    num_keypoints: int = 32
    """Spatial-softmax keypoints of each camera's encoder."""
    image_feature_dim: int = 64
    """Feature width per camera after the spatial softmax."""
    down_dims: list[int] = field(default_factory=lambda: [256, 512, 1024])
    """Channels of the UNet's levels."""
    kernel_size: int = 5
    """Temporal conv kernel."""
    n_groups: int = 8
    """GroupNorm groups."""
    step_embed_dim: int = 128
    """Width of the diffusion-step embedding."""
    train_timesteps: int = 100
    """DDPM steps (squared-cosine schedule, epsilon prediction)."""
    inference_steps: int = 10
    """DDIM steps at sampling time."""
    ema_decay: float = 0.999
    """EMA of the weights used for sampling."""
    steps: int = 20000
    """Gradient steps."""
    batch_size: int = 64
    """Windows per batch."""
    lr: float = 1e-4
    """AdamW learning rate (peak; linear warmup then cosine decay to zero)."""
    warmup_steps: int = 500
    """Linear learning-rate warmup steps (capped at a tenth of ``steps``)."""
    grad_clip: float = 10.0
    """Gradient norm clip (0: off)."""
    weight_decay: float = 1e-6
    """AdamW weight decay."""
    log_every: int = 50
    """Steps between metrics.jsonl rows."""
    ckpt_every: int = 2000
    """Steps between checkpoints (a last one is always written)."""
    keep_checkpoints: int = 0
    """Newest checkpoints kept on disk (older ones are deleted after a new one is whole); 0: all
    (``select=best_dev`` and the learning curve choose among the kept ones)."""
    amp: bool = True
    """bfloat16 autocast on CUDA, and on CPUs with native bfloat16 (AVX512-BF16 / AMX); float32
    elsewhere (:func:`lpstrain.training.autocast`, the rule of every stage). Losses and weights
    stay float32."""
    select: Literal["last", "best_dev"] = "last"
    """Which checkpoint BC and steering use (:mod:`lpstrain.policy.select`): ``last``, or
    ``best_dev``, the kept checkpoint with the highest success on dev episodes (ties: the later
    one). Either way the dev learning curve is written beside the run when ``select_episodes`` > 0."""
    select_episodes: int = 0
    """Dev episodes per kept checkpoint for the learning curve (0: none; ``best_dev`` needs >= 1)."""

    def __post_init__(self) -> None:
        positive(self, "obs_horizon", "pred_horizon", "action_horizon", "image_size", "encoder_blocks", "num_keypoints",
                 "image_feature_dim", "kernel_size", "n_groups", "step_embed_dim", "train_timesteps",
                 "inference_steps", "steps", "batch_size", "lr", "log_every", "ckpt_every")
        non_negative(self, "warmup_steps", "grad_clip", "weight_decay", "keep_checkpoints")
        fraction(self, "crop", zero=False)
        fraction(self, "ema_decay")
        positive_items(self, "encoder_channels", "down_dims")


PRESETS: dict[str, dict] = {
    "tiny": {"policy": {"image_size": 32, "encoder_channels": [8, 8, 16, 16], "down_dims": [16, 32],
                        "step_embed_dim": 16, "n_groups": 4, "steps": 4, "batch_size": 4,
                        "num_keypoints": 8, "image_feature_dim": 16, "stem_pool": False,
                        "log_every": 1, "ckpt_every": 2, "inference_steps": 4}},
    "small": {"policy": {"image_size": 84, "encoder_channels": [16, 32, 64, 128], "down_dims": [64, 128, 256],
                         "step_embed_dim": 64, "steps": 3000, "batch_size": 64}},
    "paper": {"policy": {"image_size": 84, "encoder_channels": [64, 128, 256, 512], "down_dims": [512, 1024, 2048],
                         "step_embed_dim": 128, "steps": 100000, "batch_size": 64}},
}
