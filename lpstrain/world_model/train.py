"""World-model training: ``pretrain`` (cross-embodiment mixture, flow as the action) and
``finetune`` (the target robot, its normalized actions in the same slots).

Both stages share one explicit loop (:func:`train_loop`): the batch of step ``k`` comes from
:class:`lpsdata.loader.StepBatchSampler` and the latent sampling noise from the torch RNG seeded by
``(seed, rank, k)``, so a run resumed from ``checkpoints/last`` (weights, Adam state, RNG)
reproduces the uninterrupted run step for step. Under ``torchrun --nproc_per_node N`` the model
is wrapped in DistributedDataParallel, each rank trains on its block of the step's global batch
(see :mod:`lpstrain.distributed`; the latent noise is the rank's own) and rank 0 alone writes
metrics and checkpoints. With ``amp``
the forward pass runs under bfloat16 autocast on CUDA and on CPUs with native bf16 kernels.

Checkpoints (``runs/<exp>/<stage>/checkpoints/<step>/``) hold the modules ``encoder``, ``rssm``,
``decoder``, ``reward_head``, ``cont_head`` (+ ``flow_encoder`` after pretraining with flow);
(+ ``extra_cameras`` when finetuning sees ``data.extra_cameras``); ``meta.json`` holds the sizes,
action dim and cameras; ``stats.json`` the action normalizer.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lpsdata.errors import LpsError
from lpsdata.flow import require_flow_done
from lpsdata.loader import WindowDataset, collate
from lpsdata.schema import flow_key, image_key
from lpsdata.stats import Normalizer, get_stats
from lpsdata.store import Store
from lpstrain.data import pretrain_entries, target_entry, target_split
from lpstrain.distributed import barrier, data_parallel, finish, init_distributed, local_device, mean_over_ranks
from lpstrain.metrics import StepTimer, announce, header, progress
from lpstrain.runs import Run, find_checkpoint, load_weights, resolve_device, seed_everything
from lpstrain.training import Checkpoints, Stream, autocast, checkpoint_meta, precision, step_loader, step_seed
from lpstrain.world_model.config import TrainLoopConfig
from lpstrain.world_model.model import CORE_MODULES, WorldModel, config_from_meta, resize_flow, resize_images, world_model_meta

Batch = dict[str, torch.Tensor]


# ---------------------------------------------------------------------------- stage setup
@dataclasses.dataclass
class StageData:
    """What a stage trains on and how its batches become model inputs."""

    dataset: WindowDataset
    prepare: Callable[[dict[str, Any], torch.device], Batch]
    action_dim: int
    stats: dict[str, Any]
    meta: dict[str, Any]


def _action_dim_for_pretrain(cfg) -> int:
    if cfg.world_model.action_dim > 0:
        return cfg.world_model.action_dim
    if not cfg.data.target:
        raise LpsError(
            "manifest: world_model.action_dim is 0 and data.target is not set: pretraining needs |A|, "
            "the target robot's action dimension (set one of them)"
        )
    _, spec = _target_spec(cfg)
    return spec.action_space.dim


def _target_spec(cfg):
    store = cfg.data.target_store or cfg.store
    ds = Store.open(store)[cfg.data.target]
    if ds.spec.action_space is None:
        raise LpsError(f"dataset {ds.name!r} in {store} has no actions: the target robot's dataset needs them")
    return ds, ds.spec


def _frames(batch: dict[str, Any], key: str, device: torch.device) -> torch.Tensor:
    return batch[key].to(device, non_blocking=True)


def _common(batch: dict[str, Any], cameras: list[str], device: torch.device) -> Batch:
    return {
        **{image_key(c): _frames(batch, image_key(c), device) for c in cameras},
        "reward": batch["reward"].to(device).float(),
        "is_first": batch["is_first"].to(device).bool(),
        "is_terminal": batch["is_terminal"].to(device).bool(),
    }


def pretrain_data(cfg) -> StageData:
    """The pretraining mixture: images + flow (``flow``), per-dataset normalized actions
    (``eef``) or zero actions (``none``, video only)."""
    entries = pretrain_entries(cfg)
    cam = cfg.data.camera
    source = cfg.pretrain.action_source
    action_dim = _action_dim_for_pretrain(cfg)
    keys = [image_key(cam), "reward", "is_first", "is_terminal"]
    norms: list[Normalizer] = []
    for e in entries:
        ds = Store.open(e.store)[e.dataset]
        if cam not in ds.spec.cameras:
            raise LpsError(f"dataset {e.dataset!r} has no camera {cam!r} (cameras: {', '.join(ds.spec.cameras)}); set data.camera")
        if source == "flow":
            require_flow_done(ds, cam, e.episodes)
        elif source == "eef":
            if ds.spec.action_space is None:
                raise LpsError(f"dataset {e.dataset!r} has no actions: pretrain.action_source=eef needs them (use flow)")
            if ds.spec.action_space.dim != action_dim:
                raise LpsError(
                    f"dataset {e.dataset!r} has {ds.spec.action_space.dim}-dim actions, the world model {action_dim}: "
                    "pretrain.action_source=eef needs equal action dimensions"
                )
            norms.append(Normalizer(get_stats(ds, "action"), cfg.finetune.action_norm))
    keys += {"flow": [flow_key(cam)], "eef": ["action"], "none": []}[source]
    window = WindowDataset(entries, keys, cfg.pretrain.seq_len)

    if source == "flow":
        def prepare(batch, device):
            out = _common(batch, [cam], device)
            out["flow"] = _frames(batch, flow_key(cam), device).float()
            return out
        stats: dict[str, Any] = {"action_normalizer": None}
    elif source == "none":
        def prepare(batch, device):
            out = _common(batch, [cam], device)
            out["action"] = torch.zeros(*out["reward"].shape, action_dim, device=device)
            return out
        stats = {"action_normalizer": None}
    else:
        centers = torch.from_numpy(np.stack([n.center for n in norms]))
        scales = torch.from_numpy(np.stack([n.scale for n in norms]))

        def prepare(batch, device):
            out = _common(batch, [cam], device)
            src = batch["source"].long()
            a = (batch["action"].float() - centers[src][:, None]) / scales[src][:, None]
            out["action"] = a.clamp(-1, 1).to(device)
            return out
        stats = {"action_normalizer": None,
                 "pretrain_action_normalizers": {e.dataset: n.to_json() for e, n in zip(entries, norms)}}
    meta = {"action_source": source, "datasets": [e.dataset for e in entries]}
    return StageData(window, prepare, action_dim, stats, meta)


def finetune_data(cfg) -> StageData:
    """The target dataset's training episodes (every camera of ``data.world_model_cameras()``) with
    normalized robot actions."""
    ds, train, held = target_split(cfg)
    if ds.spec.action_space is None:
        raise LpsError(f"dataset {ds.name!r} has no actions: finetuning needs the robot's actions")
    cams = cfg.data.world_model_cameras()
    for cam, key in zip(cams, ["data.camera"] + [f"data.extra_cameras[{i}]" for i in range(len(cams) - 1)]):
        if cam not in ds.spec.cameras:
            raise LpsError(f"dataset {ds.name!r} has no camera {cam!r} (cameras: {', '.join(ds.spec.cameras)}); set {key}")
    norm = Normalizer(get_stats(ds, "action"), cfg.finetune.action_norm)
    keys = [*(image_key(c) for c in cams), "action", "reward", "is_first", "is_terminal"]
    window = WindowDataset([target_entry(cfg, "train")], keys, cfg.finetune.seq_len)
    center, scale = torch.from_numpy(norm.center), torch.from_numpy(norm.scale)

    def prepare(batch, device):
        out = _common(batch, cams, device)
        out["action"] = ((batch["action"].float() - center) / scale).clamp(-1, 1).to(device)
        return out

    meta = {"action_source": "robot", "dataset": ds.name, "train_episodes": len(train), "heldout_episodes": held}
    return StageData(window, prepare, ds.spec.action_space.dim, {"action_normalizer": norm.to_json()}, meta)


# ---------------------------------------------------------------------------- stages
def run_pretrain(cfg) -> Path:
    """``lps train stage=pretrain``: the world model + flow encoder on the pretraining mixture."""
    data = pretrain_data(cfg)
    seed_everything(cfg.seed)  # the initial weights depend on the seed only
    model = WorldModel(cfg.world_model, data.action_dim, [cfg.data.camera], use_flow=cfg.pretrain.action_source == "flow")
    return train_loop(cfg, "pretrain", cfg.pretrain, model, data, init=None)


def run_finetune(cfg) -> Path:
    """``lps train stage=finetune``: load the pretrained world model (or start from scratch),
    drop the flow encoder, add the encoders and decoders of ``data.extra_cameras`` (new, their
    gates at 0), train on the target robot's normalized actions and rewards."""
    data = finetune_data(cfg)
    wm_cfg = cfg.world_model
    init = None
    if cfg.finetune.from_pretrained:
        src = cfg.finetune.pretrained_run or cfg.run_dir("pretrain")
        try:
            ckpt = find_checkpoint(src)
        except LpsError as e:
            raise LpsError(f"{e}; run `lps train stage=pretrain` first or set finetune.from_pretrained=false") from None
        meta = checkpoint_meta(ckpt, "world_model")
        # the pretrained architecture is the one finetuned, whatever the manifest's sizes say
        wm_cfg = config_from_meta(meta, str(ckpt / "meta.json"))
        if int(meta["action_dim"]) != data.action_dim:
            raise LpsError(
                f"{ckpt}: the pretrained world model has {meta['action_dim']}-dim actions, dataset "
                f"{cfg.data.target!r} {data.action_dim}: pretrain with world_model.action_dim={data.action_dim}"
            )
        if meta["camera"] != cfg.data.camera:
            raise LpsError(f"{ckpt}: pretrained on camera {meta['camera']!r}, data.camera is {cfg.data.camera!r}")
        if wm_cfg.crop != cfg.world_model.crop:
            raise LpsError(f"{ckpt}: pretrained with world_model.crop {wm_cfg.crop or {}}, the manifest sets "
                           f"{cfg.world_model.crop or {}}: the finetuned model sees what the pretrained one saw")
        init = ckpt
        data.meta["pretrained"] = str(ckpt)
    seed_everything(cfg.seed)
    model = WorldModel(wm_cfg, data.action_dim, cfg.data.world_model_cameras(), use_flow=False)
    return train_loop(cfg, "finetune", cfg.finetune, model, data, init=init)


# ---------------------------------------------------------------------------- the loop
def train_loop(cfg, stage: str, tc: TrainLoopConfig, model: WorldModel, data: StageData, init: Path | None) -> Path:
    """Train ``model`` for ``tc.steps`` steps; resume from the run's ``last`` checkpoint."""
    device = resolve_device(cfg.device)
    dist = init_distributed(device)
    device = local_device(device, dist)
    run = Run(cfg.run_dir(stage), is_main=dist.is_main, config=cfg.to_dict(), stage=stage)
    barrier(dist)  # rank 0 may have moved a changed run aside (--force): then no rank reuses it
    if run.done:
        announce(f"{stage}: {run.root} is done; reusing it", dist.is_main)
        return run.root
    dist.local_batch(tc.batch_size, f"{stage}.batch_size")  # before anything is written
    run.start(cfg.to_dict())
    model.to(device)
    modules = model.named_modules_for_checkpoint()
    opt = _adam(model, tc, device)
    start_step, _ = run.restore(modules, {"world_model": opt})
    if start_step == 0 and init is not None:
        # every pretrained module but the flow encoder (the action input is now the robot's);
        # further cameras' encoders and decoders start new
        load_weights(init / "model.safetensors", {k: modules[k] for k in CORE_MODULES})
    meta = world_model_meta(model, stage, **data.meta)
    net = data_parallel(model, device, dist)
    loader = step_loader(data.dataset, tc.batch_size, tc.steps, start_step, cfg.seed, dist, f"{stage}.batch_size",
                         cfg.data.num_workers, collate_fn=window_collate(data.dataset, model))
    ckpts = Checkpoints(run, modules, {"world_model": opt}, start=start_step, total=tc.steps, every=tc.ckpt_every,
                        keep_last=tc.keep_checkpoints, config=cfg.to_dict(), stats=data.stats, meta=meta)

    n_params = sum(p.numel() for p in model.parameters())
    announce(header(stage, n_params, device, dist.world_size, data.dataset.entries, start_step, tc.steps, tc.batch_size,
                    extra=f"action {data.meta['action_source']} | {precision(device, tc.amp)}"), dist.is_main)
    bar = progress(stage, tc.steps, start_step, dist.is_main)
    step = start_step
    timer = StepTimer()
    model.train()
    try:
        for raw in loader:
            batch = data.prepare(raw, device)
            # latent sampling noise depends only on (seed, rank, step): exact resume
            torch.manual_seed(step_seed(cfg.seed, step, Stream.WORLD_MODEL, rank=dist.rank))
            with autocast(device, tc.amp):
                loss, metrics = net(batch)
            if not torch.isfinite(loss):  # before the update: the last checkpoint stays usable
                raise LpsError(f"{stage}: the loss became {float(loss)} at step {step + 1}; lower {stage}.lr")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            opt.step()
            step += 1
            timer.tick()
            if step % tc.log_every == 0 or step == tc.steps:
                row = mean_over_ranks({f"train/{k}": float(v) for k, v in metrics.items()}, dist)
                row["train/grad_norm"] = float(grad_norm)
                run.log(step, {**row, **timer.rates()})
                bar.set_postfix({k: f"{row[f'train/{k}']:.3g}" for k in ("loss", "image", "reward", "dyn")})
            bar.update(1)
            ckpts.step_done(step)
        ckpts.final(step)
    finally:
        bar.close()
    finish(run, dist)
    return run.root


class ResizeCollate:
    """Collate windows of datasets with different image sizes: frames are resized to one
    ``size`` per window first (flow vectors rescaled), then stacked."""

    def __init__(self, size: int):
        self.size = size

    def __call__(self, items: list[dict[str, Any]]) -> dict[str, Any]:
        for it in items:
            for k, v in it.items():
                if k.startswith("image_"):
                    it[k] = resize_images(v, self.size)
                elif k.startswith("flow_"):
                    it[k] = resize_flow(v, self.size)
        return collate(items)


def window_collate(dataset: WindowDataset, model: WorldModel) -> Callable[[list[dict[str, Any]]], dict[str, Any]]:
    """How a batch of ``dataset``'s windows is stacked: mixtures of several image sizes are
    resized while collating, to the world model's size, or (when it crops: ``world_model.crop``)
    to the largest stored side, so that its crop keeps the stored resolution."""
    sizes = {tuple(spec.image_size) for spec in dataset.specs}
    if len(sizes) == 1:
        return collate
    return ResizeCollate(max(max(s) for s in sizes) if model.cfg.crop else model.image_size)


def _adam(model: WorldModel, tc: TrainLoopConfig, device: torch.device) -> torch.optim.Optimizer:
    """Adam over every weight; the extra cameras' gates in a group of their own at
    ``finetune.gate_lr`` when it is set. The fused kernel updates each tensor in one pass (a
    large share of a CPU step otherwise)."""
    gate_lr = getattr(tc, "gate_lr", None)
    if gate_lr is None or model.extra_cameras is None:
        return torch.optim.Adam(model.parameters(), lr=tc.lr, eps=tc.eps, fused=True)
    gates = model.extra_cameras.gates
    rest = [p for p in model.parameters() if p is not gates]
    return torch.optim.Adam([{"params": rest}, {"params": [gates], "lr": gate_lr}], lr=tc.lr, eps=tc.eps, fused=True)

