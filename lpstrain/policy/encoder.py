"""Observation encoder of the diffusion policy: one small ResNet per camera (GroupNorm, spatial
softmax keypoints) plus optional normalized proprioception, flattened over the observation
horizon into the UNet's global condition.

Images enter as the store keeps them, uint8 ``(N, To, H, W, 3)``; the encoder resizes them to
``image_size``, crops (random crops while training, the centre crop otherwise) and scales them
to [-1, 1] itself, so that callers (the trainer, rollouts, the steering planner) pass raw
observations.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lpstrain.distributed import Shard, draw_rows


def _groups(channels: int) -> int:
    # GroupNorm with ~16 channels per group: batch-size independent (EMA weights and B=1
    # inference see the same statistics as training)
    return max(1, channels // 16)


class BasicBlock(nn.Module):
    """Two 3x3 convs with GroupNorm and a residual connection (stride 2 downsamples)."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.norm1 = nn.GroupNorm(_groups(cout), cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.norm2 = nn.GroupNorm(_groups(cout), cout)
        self.skip = None
        if stride != 1 or cin != cout:
            self.skip = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.GroupNorm(_groups(cout), cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.relu(self.norm1(self.conv1(x)))
        h = self.norm2(self.conv2(h))
        return F.relu(h + (x if self.skip is None else self.skip(x)))


class SpatialSoftmax(nn.Module):
    """(N, C, h, w) -> (N, 2K): expected image coordinates in [-1, 1] of K learned keypoint maps."""

    def __init__(self, channels: int, num_keypoints: int):
        super().__init__()
        self.proj = nn.Conv2d(channels, num_keypoints, 1)
        # A constant added to a keypoint map does not move its softmax: the bias's true gradient
        # is zero, and Adam would turn the float noise in it into learning-rate-sized random
        # steps (runs that should be identical then differ in it). It stays, frozen, so that
        # checkpoints keep their keys.
        self.proj.bias.requires_grad_(False)
        self.num_keypoints = num_keypoints

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        attn = torch.softmax(self.proj(x).flatten(2), dim=-1)  # (N, K, h*w)
        ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=attn.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=attn.dtype)
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        grid = torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)  # (h*w, 2)
        return (attn @ grid).reshape(n, 2 * self.num_keypoints)


class ImageEncoder(nn.Module):
    """One camera: (N, 3, S, S) float in [-1, 1] -> (N, feature_dim)."""

    def __init__(self, channels: list[int], num_keypoints: int, feature_dim: int, stem_pool: bool = True,
                 blocks_per_stage: int = 1):
        super().__init__()
        c0 = channels[0]
        # ResNet layout: a stride-2 stem and a max-pool bring 76 px crops to 19 px before the first
        # stage (stages at 19, 10, 5, 3 px); convolutions at full resolution would dominate the cost
        # (ReLU after the max-pool: the same values and gradients as before it, since ReLU is
        # monotonic, on a quarter of the pixels)
        stem = [nn.Conv2d(3, c0, 3, 2, 1, bias=False), nn.GroupNorm(_groups(c0), c0)]
        if stem_pool:
            stem.append(nn.MaxPool2d(3, 2, 1))
        self.stem = nn.Sequential(*stem, nn.ReLU())
        blocks = []
        cin = c0
        for i, c in enumerate(channels):
            for j in range(blocks_per_stage):
                blocks.append(BasicBlock(cin, c, stride=2 if i > 0 and j == 0 else 1))
                cin = c
        self.blocks = nn.Sequential(*blocks)
        self.pool = SpatialSoftmax(cin, num_keypoints)
        self.out = nn.Linear(2 * num_keypoints, feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.pool(self.blocks(self.stem(x))))


def crop_images(x: torch.Tensor, size: int, random: bool, generator: torch.Generator | None = None,
                shard: Shard | None = None) -> torch.Tensor:
    """Square crops of side ``size`` from (N, C, H, W) (any dtype): an independent random offset
    per image when ``random`` (under ``shard``: the offsets of this block of a global batch),
    else the centre."""
    n, c, h, w = x.shape
    if size >= h and size >= w:
        return x
    if not random:
        top, left = (h - size) // 2, (w - size) // 2
        return x[:, :, top : top + size, left : left + size]
    dev = generator.device if generator is not None else x.device
    top = draw_rows(lambda m: torch.randint(0, h - size + 1, (m,), generator=generator, device=dev), n, shard)
    left = draw_rows(lambda m: torch.randint(0, w - size + 1, (m,), generator=generator, device=dev), n, shard)
    # one slice per image: on the CPU, 8x faster than one advanced-indexing gather of the batch
    # (benchmarks/policy_speed.py --baseline-rev); the same pixels. Channels-last input (the
    # images as stored, permuted) is stacked as it lies, so the crops stay channels-last and no
    # copy transposes them
    nhwc = c > 1 and x.is_contiguous(memory_format=torch.channels_last)
    crops = [x[i, :, t : t + size, l : l + size] for i, (t, l) in enumerate(zip(top.tolist(), left.tolist()))]
    if nhwc:
        return torch.stack([v.permute(1, 2, 0) for v in crops]).permute(0, 3, 1, 2)
    return torch.stack(crops)


class ObsEncoder(nn.Module):
    """All cameras (+ proprio) over ``obs_horizon`` frames -> the global condition (N, cond_dim).

    ``proprio_center`` / ``proprio_scale`` (from the dataset's min/max statistics) map
    proprioception to about [-1, 1]; they are buffers so they follow the module's device."""

    def __init__(
        self,
        cameras: list[str],
        obs_horizon: int,
        image_size: int,
        crop: float,
        channels: list[int],
        num_keypoints: int,
        feature_dim: int,
        proprio_dim: int = 0,
        proprio_center: torch.Tensor | None = None,
        proprio_scale: torch.Tensor | None = None,
        stem_pool: bool = True,
        blocks_per_stage: int = 1,
    ):
        super().__init__()
        self.cameras = list(cameras)
        self.obs_horizon = obs_horizon
        self.image_size = image_size
        self.crop_size = max(1, int(round(crop * image_size)))
        self.proprio_dim = proprio_dim
        self.nets = nn.ModuleDict({cam: ImageEncoder(channels, num_keypoints, feature_dim, stem_pool, blocks_per_stage) for cam in self.cameras})
        center = proprio_center if proprio_center is not None else torch.zeros(proprio_dim)
        scale = proprio_scale if proprio_scale is not None else torch.ones(proprio_dim)
        self.register_buffer("proprio_center", center.float().reshape(proprio_dim), persistent=False)
        self.register_buffer("proprio_scale", scale.float().reshape(proprio_dim), persistent=False)
        self.cond_dim = obs_horizon * (len(self.cameras) * feature_dim + proprio_dim)

    def prepare_images(self, img: torch.Tensor, generator: torch.Generator | None = None,
                       shard: Shard | None = None) -> torch.Tensor:
        """uint8 (M, H, W, 3) -> float (M, 3, S, S) in [-1, 1], resized and cropped, in the
        channels-last memory format (the convolutions' fast layout on the CPU; the pixels keep
        the layout they are stored in from the crop on, so no copy transposes them)."""
        x = img.permute(0, 3, 1, 2)
        resize = x.shape[-2:] != (self.image_size, self.image_size)
        if not resize:
            # at the stored size the crop comes before the conversion: fewer bytes, the same values
            x = crop_images(x, self.crop_size, random=self.training, generator=generator, shard=shard)
        x = x.float().div_(127.5).sub_(1.0)
        if resize:
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", antialias=True, align_corners=False)
            x = crop_images(x, self.crop_size, random=self.training, generator=generator, shard=shard)
        return x.contiguous(memory_format=torch.channels_last)

    def forward(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None,
                shard: Shard | None = None) -> torch.Tensor:
        """obs: ``image_<cam>`` uint8 (N, To, H, W, 3) for every camera, ``proprio`` float
        (N, To, P) when ``proprio_dim > 0``. Returns (N, cond_dim)."""
        feats = []
        n = to = None
        for cam in self.cameras:
            img = obs[f"image_{cam}"]
            assert img.ndim == 5 and img.shape[1] == self.obs_horizon and img.shape[-1] == 3, (cam, tuple(img.shape))
            n, to = img.shape[:2]
            x = self.prepare_images(img.reshape(n * to, *img.shape[2:]), generator, shard)
            feats.append(self.nets[cam](x).reshape(n, to, -1))
        if self.proprio_dim:
            p = obs["proprio"].float()
            assert p.shape[1:] == (self.obs_horizon, self.proprio_dim), tuple(p.shape)
            feats.append((p - self.proprio_center) / self.proprio_scale)
        return torch.cat(feats, dim=-1).reshape(feats[0].shape[0], -1)
