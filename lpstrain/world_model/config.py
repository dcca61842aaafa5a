"""Settings of the world model and of its two training stages (pretrain, finetune)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from lpstrain.ranges import FieldError, fraction, non_negative, path_text, positive


@dataclass
class WorldModelConfig:
    """Sizes of the RSSM, encoder/decoder and heads (DreamerV3 naming)."""

    image_size: int = 64
    """Side of the square images the world model sees (store images are resized)."""
    deter: int = 512
    """Width of the deterministic GRU state."""
    hidden: int = 512
    """Width of the RSSM's hidden layers."""
    stoch: int = 32
    """Number of categorical latent variables."""
    classes: int = 32
    """Classes per categorical latent."""
    cnn_depth: int = 32
    """Channels of the first conv layer of the image encoder/decoder (doubling per stage)."""
    mlp_units: int = 512
    """Width of the reward/continue heads."""
    mlp_layers: int = 2
    """Hidden layers of the heads."""
    flow_depth: int = 16
    """Channels of the first conv layer of the flow encoder."""
    unimix: float = 0.01
    """Uniform mixture of the latent categoricals."""
    free_bits: float = 1.0
    """KL free nats."""
    kl_dyn: float = 0.5
    """Weight of the dynamics KL term."""
    kl_rep: float = 0.1
    """Weight of the representation KL term."""
    reward_bins: int = 255
    """Bins of the two-hot symlog reward head."""
    action_dim: int = 0
    """``|A|``, the width of the action input. 0: the target dataset's action dimension (the
    flow encoder then produces as many numbers as the target robot has action dimensions)."""
    crop: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    """Per camera, the part of its image the world model sees: ``[top, left, height, width]``
    as fractions of the stored image (e.g. ``{agentview: [0.0, 0.2, 0.6, 0.6]}``, the workspace
    of a third-person camera), cut out before the resize to ``image_size`` so that the model's
    pixels go to it; that camera's pretraining flow is cut alike. A camera not named is seen
    whole. Every stage that feeds the model (value training, steering, evaluation, open-loop
    prediction) gets the crop from the model itself."""

    def __post_init__(self) -> None:
        positive(self, "image_size", "deter", "hidden", "stoch", "classes", "cnn_depth", "mlp_units", "flow_depth",
                 "reward_bins")
        non_negative(self, "mlp_layers", "free_bits", "kl_dyn", "kl_rep", "action_dim")
        fraction(self, "unimix", one=False)
        for camera, box in self.crop.items():
            check_crop(box, f"crop.{camera}")


def check_crop(box, name: str) -> None:
    """A crop box ``[top, left, height, width]`` lies inside the image and is not empty."""
    top, left, height, width = box
    if min(top, left) < 0 or height <= 0 or width <= 0 or top + height > 1 + 1e-9 or left + width > 1 + 1e-9:
        raise FieldError(name, f"must be [top, left, height, width] fractions inside the image (top, left >= 0, "
                               f"height, width > 0, top + height <= 1, left + width <= 1), got {list(box)}")


@dataclass
class TrainLoopConfig:
    """What every world-model training stage shares."""

    steps: int = 5000
    """Gradient steps."""
    batch_size: int = 16
    """Sequences per batch."""
    seq_len: int = 32
    """Frames per sequence."""
    lr: float = 1e-4
    """Adam learning rate."""
    eps: float = 1e-8
    """Adam epsilon."""
    grad_clip: float = 1000.0
    """Gradient norm clip."""
    log_every: int = 50
    """Steps between metrics.jsonl rows."""
    ckpt_every: int = 1000
    """Steps between checkpoints (a last one is always written)."""
    keep_checkpoints: int = 3
    """Newest checkpoints kept on disk (older ones are deleted after a new one is whole); 0: all."""
    amp: bool = True
    """bfloat16 autocast on CUDA, and on CPUs with native bfloat16 (AVX512-BF16 / AMX: about
    1.6-1.9x faster train steps there); float32 elsewhere. Losses and weights stay float32."""

    def __post_init__(self) -> None:
        positive(self, "steps", "batch_size", "seq_len", "lr", "eps", "grad_clip", "log_every", "ckpt_every")
        non_negative(self, "keep_checkpoints")


@dataclass
class PretrainConfig(TrainLoopConfig):
    """World-model pretraining on the mixture, flow as the action."""

    action_source: Literal["flow", "eef", "none"] = "flow"
    """``flow``: the flow encoder's output is the action; ``eef``: the datasets' robot actions
    (the flow-vs-eef ablation; every dataset must have actions); ``none``: a zero action (video
    only: the control that shows how much of pretraining's gain comes from the flow action and
    how much from seeing more frames)."""


@dataclass
class FinetuneConfig(TrainLoopConfig):
    """World-model finetuning on the target robot, its normalized actions as the action."""

    from_pretrained: bool = True
    """Start from the ``pretrain`` run's last checkpoint (False: train from scratch)."""
    pretrained_run: str | None = None
    """Explicit pretrain run directory (default: ``<runs_dir>/<name>/pretrain``)."""
    action_norm: Literal["minmax", "quantile", "meanstd"] = "minmax"
    """How robot actions are normalized into the action slots (the target dataset's stats; also
    each dataset's own stats for ``pretrain.action_source=eef``)."""
    gate_lr: float | None = None
    """Adam learning rate of the gates of ``data.extra_cameras`` (one number per camera, starting
    at 0); None: ``lr``. Adam moves a parameter by about its learning rate per step, so at
    ``lr`` 3e-4 a gate can open by at most 0.6 in 2000 steps. (In lift_sim_cpu_camera.yaml's
    agentview + wrist model it ended at -0.13 at 3e-4 and at -0.28 at 1e-2, with the same wrist
    image error: there the rate was not what limited the wrist view.)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        path_text(self, "pretrained_run")
        positive(self, "gate_lr")


PRESETS: dict[str, dict] = {
    "tiny": {
        "world_model": {"image_size": 32, "deter": 32, "hidden": 32, "stoch": 4, "classes": 4, "cnn_depth": 4,
                        "mlp_units": 32, "mlp_layers": 1, "flow_depth": 4, "reward_bins": 15},
        "pretrain": {"steps": 4, "batch_size": 2, "seq_len": 8, "log_every": 1, "ckpt_every": 2},
        "finetune": {"steps": 4, "batch_size": 2, "seq_len": 8, "log_every": 1, "ckpt_every": 2},
    },
    "small": {
        "world_model": {"image_size": 64, "deter": 256, "hidden": 256, "stoch": 16, "classes": 16, "cnn_depth": 16,
                        "mlp_units": 256, "mlp_layers": 2, "flow_depth": 16},
        "pretrain": {"steps": 3000, "batch_size": 16, "seq_len": 32},
        "finetune": {"steps": 3000, "batch_size": 16, "seq_len": 32},
    },
    "paper": {
        "world_model": {"image_size": 64, "deter": 512, "hidden": 512, "stoch": 32, "classes": 32, "cnn_depth": 32,
                        "mlp_units": 512, "mlp_layers": 2, "flow_depth": 32},
        "pretrain": {"steps": 100000, "batch_size": 16, "seq_len": 64},
        "finetune": {"steps": 50000, "batch_size": 16, "seq_len": 64},
    },
}
