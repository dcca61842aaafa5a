"""``lps train stage=policy``: behaviour cloning of the diffusion policy on the target dataset.

Per step: a batch of windows (observation frames ``t-1, t``, actions ``a_t .. a_{t+15}``), the
DDPM loss with random crops, AdamW (linear warmup, cosine decay), gradient clipping and an EMA
of the weights (the EMA is what :func:`lpstrain.training.load_checkpoint` loads). Everything random in step ``k``
(the batch, the crops, the noise, the diffusion steps) is drawn from ``(seed, k)``, so a
resumed run continues exactly as an uninterrupted one would, and under ``torchrun`` N ranks
(each on its block of the batch, gradients averaged) train as one process does.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset as TorchDataset

from lpsdata.errors import LpsError
from lpsdata.loader import MixtureEntry, WindowDataset
from lpsdata.stats import Normalizer, get_stats
from lpstrain.data import target_entry, target_split
from lpstrain.distributed import barrier, data_parallel, finish, init_distributed, local_device, mean_over_ranks
from lpstrain.metrics import StepTimer, announce, header, progress
from lpstrain.policy.model import DiffusionPolicy
from lpstrain.runs import Run, resolve_device, seed_everything
from lpstrain.training import Checkpoints, Stream, autocast, precision, step_loader, step_seed


class PolicyWindows(TorchDataset):
    """Training windows of the policy: for a current step ``t``

    * ``image_<cam>``: uint8 (To, H, W, 3), frames ``t-To+1 .. t``
    * ``proprio``: (To, P) at the same frames (when requested)
    * ``action``: (Tp, A), actions ``a_t .. a_{t+Tp-1}``
    * ``obs_is_pad`` (To,), ``action_is_pad`` (Tp,): frames outside the episode (the nearest
      frame is repeated there, so padded actions repeat the last one)

    Two aligned :class:`WindowDataset` s share one index: the low-dim one spans the whole
    window, the image one only the observation frames (reading images for the 15 future
    frames would cost 8x the I/O for nothing). ``t`` ranges over the episode from its first
    frame to the last one whose first ``action_horizon`` actions are all real.
    """

    def __init__(self, entries: Sequence[MixtureEntry], cameras: Sequence[str], use_proprio: bool,
                 obs_horizon: int, pred_horizon: int, action_horizon: int):
        to, tp = obs_horizon, pred_horizon
        span = to - 1 + tp
        pad_before = to - 1
        pad_after = min(max(action_horizon + to - 2, 0), tp - 1)
        low_keys = ["action"] + (["proprio"] if use_proprio else [])
        self.low = WindowDataset(entries, low_keys, span, pad_before=pad_before, pad_after=pad_after)
        # same window starts: the image window is shorter by tp - 1 frames
        self.img = WindowDataset(entries, [f"image_{c}" for c in cameras], to, pad_before=pad_before,
                                 pad_after=pad_after - (tp - 1))
        if len(self.low) != len(self.img) or any(
            self.low.locate(i) != self.img.locate(i) for i in {0, len(self.low) // 2, len(self.low) - 1}
        ):
            raise AssertionError("policy windows: image and action windows are not aligned")
        self.cameras = list(cameras)
        self.use_proprio = use_proprio
        self.obs_horizon, self.pred_horizon = to, tp
        # what StepBatchSampler reads
        self.entries = self.low.entries
        self.offsets = self.low.offsets
        self.entry_sizes = self.low.entry_sizes

    def __len__(self) -> int:
        return len(self.low)

    def __getitem__(self, index: int) -> dict[str, Any]:
        lo = self.low[index]
        im = self.img[index]
        to = self.obs_horizon
        out: dict[str, Any] = {f"image_{c}": im[f"image_{c}"] for c in self.cameras}
        out["action"] = lo["action"][to - 1:].float()
        if self.use_proprio:
            out["proprio"] = lo["proprio"][:to].float()
        out["obs_is_pad"] = lo["is_pad"][:to]
        out["action_is_pad"] = lo["is_pad"][to - 1:]
        out["episode"] = lo["episode"]
        out["start"] = lo["start"]
        return out


def lr_at(step: int, cfg) -> float:
    """Linear warmup (at most a tenth of the run) then cosine decay to zero."""
    warm = min(cfg.warmup_steps, cfg.steps // 10)
    if warm and step < warm:
        return cfg.lr * (step + 1) / warm
    progress = (step - warm) / max(1, cfg.steps - warm)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


@torch.no_grad()
def ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    e = [p for p in ema.parameters()]
    m = [p.detach() for p in model.parameters()]
    torch._foreach_mul_(e, decay)
    torch._foreach_add_(e, m, alpha=1 - decay)


def ema_decay_at(step: int, max_decay: float) -> float:
    """Warmed-up EMA decay: short runs average their recent weights, long runs reach ``max_decay``."""
    return min(max_decay, (1 + step) / (10 + step))


def build_policy(cfg) -> tuple[DiffusionPolicy, list[int]]:
    """The untrained policy for ``cfg``'s target dataset and the training episode indices;
    checks cameras, actions and statistics before anything is written."""
    pc = cfg.policy
    ds, train_eps, _ = target_split(cfg)
    spec = ds.spec
    cams = list(cfg.data.policy_cameras)
    missing = [c for c in cams if c not in spec.cameras]
    if missing:
        raise LpsError(
            f"data.policy_cameras: dataset {ds.name!r} has no camera {missing[0]!r} (it has {', '.join(spec.cameras)})"
        )
    if spec.action_space is None or not ds.has("action"):
        raise LpsError(f"dataset {ds.name!r} has no actions: the policy is trained on robot actions")
    an = Normalizer(get_stats(ds, "action"), "minmax")
    use_proprio = bool(pc.use_proprio and spec.proprio_dim and ds.has("proprio"))
    pn = Normalizer(get_stats(ds, "proprio"), "minmax") if use_proprio else None
    policy = DiffusionPolicy(pc, cams, spec.action_space.dim, an, spec.proprio_dim if use_proprio else 0, pn)
    policy.meta = {
        "dataset": ds.name,
        "store": str(ds.store.path),
        "train_episodes": len(train_eps),
        "store_image_size": list(spec.image_size),
        "action_names": list(spec.action_space.names),
        "env": (spec.provenance or {}).get("env"),
    }
    return policy, train_eps


def run_policy(cfg) -> Path:
    """Train (or resume) the diffusion policy of ``cfg``; returns the run directory. Under
    torchrun each rank trains on its block of every batch (see :mod:`lpstrain.distributed`)."""
    pc = cfg.policy
    device = resolve_device(cfg.device)
    dist = init_distributed(device)
    device = local_device(device, dist)
    run = Run(cfg.run_dir("policy"), is_main=dist.is_main, config=cfg.to_dict(), stage="policy")
    barrier(dist)  # rank 0 may have moved a changed run aside (--force): then no rank reuses it
    if run.done:
        announce(f"policy: {run.root} is done; reusing it", dist.is_main)
        return run.root
    seed_everything(cfg.seed)
    policy, _ = build_policy(cfg)
    policy.to(device).train()
    ema = copy.deepcopy(policy).requires_grad_(False).eval()
    # fused: one kernel for all parameters (10x faster than the per-tensor loop on a CPU)
    opt = torch.optim.AdamW(policy.parameters(), lr=pc.lr, betas=(0.95, 0.999), weight_decay=pc.weight_decay, fused=True)
    entry = target_entry(cfg)
    dataset = PolicyWindows([entry], policy.cameras, policy.uses_proprio, pc.obs_horizon,
                            pc.pred_horizon, pc.action_horizon)
    dist.local_batch(pc.batch_size, "policy.batch_size")  # before anything is written
    run.start(cfg.to_dict())
    step, _ = run.restore({"model": policy, "ema": ema}, {"adamw": opt})
    ckpts = Checkpoints(run, {"model": policy, "ema": ema}, {"adamw": opt}, start=step, total=pc.steps, every=pc.ckpt_every,
                        keep_last=pc.keep_checkpoints, config=cfg.to_dict(), stats=policy.stats_json(),
                        meta=policy.build_meta())
    loader = step_loader(dataset, pc.batch_size, pc.steps, step, cfg.seed, dist, "policy.batch_size", cfg.data.num_workers)
    loss_fn = data_parallel(policy, device, dist, "compute_loss")
    n_params = sum(p.numel() for p in policy.parameters())
    announce(header("policy", n_params, device, dist.world_size, [entry], step, pc.steps, pc.batch_size,
                    extra=f"{len(dataset):,} windows | {precision(device, pc.amp)}"), dist.is_main)
    bar = progress("policy", pc.steps, step, dist.is_main)
    losses: list[float] = []
    timer = StepTimer()
    for batch in loader:
        lr = lr_at(step, pc)
        for group in opt.param_groups:
            group["lr"] = lr
        gen = torch.Generator(device=device).manual_seed(step_seed(cfg.seed, step, Stream.POLICY))
        with autocast(device, pc.amp):
            loss = loss_fn(batch, gen, dist.shard)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = torch.nn.utils.clip_grad_norm_(policy.parameters(), pc.grad_clip if pc.grad_clip > 0 else float("inf"))
        opt.step()
        ema_update(ema, policy, ema_decay_at(step, pc.ema_decay))
        step += 1
        losses.append(float(loss.detach()))
        timer.tick()
        bar.update(1)
        if step % pc.log_every == 0 or step == pc.steps:
            row = mean_over_ranks({"train/loss": float(np.mean(losses))}, dist)
            row.update({"train/lr": lr, "train/grad_norm": float(gnorm), **timer.rates()})
            run.log(step, row)
            bar.set_postfix(loss=f"{row['train/loss']:.4f}")
            losses = []
        ckpts.step_done(step)
    bar.close()
    ckpts.final(step)
    finish(run, dist)
    return run.root
