"""The reference diffusion policy (real-stanford/diffusion_policy), built at run time from a
checkout of it, for the benchmarks that time it beside ours (``policy_speed.py``,
``steering_latency.py``). Nothing of the reference is kept in this repository: its
``diffusion_policy`` package is read from ``--reference`` (a checkout, or a git directory whose
HEAD is unpacked into a temporary directory) and imported unmodified.

The reference model is ``DiffusionUnetImagePolicy`` as its image workspace config builds it:
``MultiImageObsEncoder`` with one torchvision ResNet-18 per camera (no pretrained weights,
BatchNorm replaced by GroupNorm, 76 px random crops, ImageNet input normalization), low-dim
observations concatenated, a ``ConditionalUnet1D`` conditioned globally on ``n_obs_steps``
frames, a diffusers DDPM schedule of 100 steps (squared cosine, epsilon prediction) for
training and a DDIM schedule for sampling. Its ``predict_action`` encodes the observation once
per sampled plan, so B plans of one observation are B copies of it.

It needs torchvision, diffusers and einops in the running environment (see the benchmarks'
docstrings for the environment that has them beside lps).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch


def reference_dir(path: str | Path) -> Path:
    """A directory holding the ``diffusion_policy`` package: ``path`` itself when it is a
    checkout, else ``path``'s git HEAD unpacked into a temporary directory."""
    p = Path(path)
    if (p / "diffusion_policy" / "policy").is_dir():
        return p
    out = Path(tempfile.mkdtemp(prefix="diffusion-policy-ref-"))
    git = ["git", f"--git-dir={p}"]
    names = subprocess.run([*git, "ls-tree", "-r", "--name-only", "HEAD", "diffusion_policy"],
                           check=True, capture_output=True, text=True).stdout.split()
    for name in names:  # the Python sources only (a snapshot may lack its large data files)
        if name.endswith(".py"):
            dest = out / name
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(subprocess.run([*git, "show", f"HEAD:{name}"], check=True, capture_output=True).stdout)
    return out


def camera_key(cam: str) -> str:
    return f"{cam}_image"


class ReferencePolicy:
    """The reference policy at given sizes, fed the same synthetic batch layout as ours."""

    def __init__(self, ref: Path, cameras: list[str], image_px: int, crop_px: int, proprio_dim: int,
                 action_dim: int, down_dims: list[int], step_embed_dim: int, obs_steps: int = 2,
                 horizon: int = 16, action_steps: int = 8, inference_steps: int = 10):
        sys.path.insert(0, str(ref))
        from diffusers.schedulers.scheduling_ddim import DDIMScheduler
        from diffusers.schedulers.scheduling_ddpm import DDPMScheduler
        from diffusion_policy.common.normalize_util import get_image_range_normalizer
        from diffusion_policy.model.common.normalizer import LinearNormalizer, SingleFieldLinearNormalizer
        from diffusion_policy.model.vision.model_getter import get_resnet
        from diffusion_policy.model.vision.multi_image_obs_encoder import MultiImageObsEncoder
        from diffusion_policy.policy.diffusion_unet_image_policy import DiffusionUnetImagePolicy

        self.cameras = list(cameras)
        self.proprio_dim = proprio_dim
        shape_meta = {"obs": {**{camera_key(c): {"shape": [3, image_px, image_px], "type": "rgb"} for c in cameras},
                              "proprio": {"shape": [proprio_dim], "type": "low_dim"}},
                      "action": {"shape": [action_dim]}}
        encoder = MultiImageObsEncoder(shape_meta=shape_meta, rgb_model=get_resnet("resnet18", weights=None),
                                       resize_shape=None, crop_shape=(crop_px, crop_px), random_crop=True,
                                       use_group_norm=True, share_rgb_model=False, imagenet_norm=True)
        schedule = dict(num_train_timesteps=100, beta_start=1e-4, beta_end=0.02, beta_schedule="squaredcos_cap_v2",
                        clip_sample=True, prediction_type="epsilon")
        self.train_policy = DiffusionUnetImagePolicy(
            shape_meta=shape_meta, noise_scheduler=DDPMScheduler(variance_type="fixed_small", **schedule),
            obs_encoder=encoder, horizon=horizon, n_action_steps=action_steps, n_obs_steps=obs_steps,
            num_inference_steps=inference_steps, obs_as_global_cond=True, diffusion_step_embed_dim=step_embed_dim,
            down_dims=tuple(down_dims), kernel_size=5, n_groups=8, cond_predict_scale=True)
        # sampling: the same weights under a DDIM schedule of `inference_steps` steps
        self.train_policy.noise_scheduler_ddim = DDIMScheduler(**schedule)
        normalizer = LinearNormalizer()
        for c in cameras:
            normalizer[camera_key(c)] = get_image_range_normalizer()
        unit = {"min": -np.ones(proprio_dim, np.float32), "max": np.ones(proprio_dim, np.float32)}
        normalizer["proprio"] = SingleFieldLinearNormalizer.create_fit(
            torch.from_numpy(np.stack([unit["min"], unit["max"]])), mode="limits")
        normalizer["action"] = SingleFieldLinearNormalizer.create_fit(
            torch.from_numpy(np.stack([-np.ones(action_dim, np.float32), np.ones(action_dim, np.float32)])), mode="limits")
        self.train_policy.set_normalizer(normalizer)
        self.params = sum(p.numel() for p in self.train_policy.parameters())
        self.unet_params = sum(p.numel() for p in self.train_policy.model.parameters())
        self.encoder_params = sum(p.numel() for p in self.train_policy.obs_encoder.parameters())

    def batch(self, ours: dict[str, torch.Tensor]) -> dict[str, object]:
        """Our batch layout (uint8 ``image_<cam>`` (N, To, H, W, 3), ``proprio``, ``action``) in
        the reference's (float (N, To, 3, H, W) in [0, 1] under ``obs``)."""
        obs = {camera_key(c): ours[f"image_{c}"].permute(0, 1, 4, 2, 3).float().div(255.0) for c in self.cameras}
        obs["proprio"] = ours["proprio"].float()
        out: dict[str, object] = {"obs": obs}
        if "action" in ours:
            out["action"] = ours["action"].float()
        return out

    def compute_loss(self, batch: dict[str, object]) -> torch.Tensor:
        self.train_policy.train()
        return self.train_policy.compute_loss(batch)

    @torch.no_grad()
    def predict_action(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The reference's own ``predict_action`` under the DDIM schedule."""
        pol = self.train_policy
        pol.eval()
        ddpm = pol.noise_scheduler
        pol.noise_scheduler = pol.noise_scheduler_ddim
        try:
            return pol.predict_action(obs)["action_pred"]
        finally:
            pol.noise_scheduler = ddpm

    def parameters(self):
        return self.train_policy.parameters()
