"""The training toolkit: what the loops of :mod:`lpstrain.world_model.train`,
:mod:`lpstrain.policy.train` and :mod:`lpstrain.value.train` share, written once, and the one
way to load a trained model back (:func:`load_checkpoint`).

* :func:`autocast`: bfloat16 autocast of a forward pass.
* :func:`step_seed`: the seed of a stage's random draws at one training step (:class:`Stream`).
* :func:`step_loader`: the DataLoader of steps ``start .. steps - 1`` for this rank.
* :class:`Checkpoints`: the checkpoints a loop writes: every ``ckpt_every`` steps, the final
  one, and pruning to the newest ``keep_checkpoints``.
* :func:`require_done`, :func:`value_run_name`: the upstream stages a stage reads.
* :func:`load_checkpoint` -> :class:`Loaded`: a trained policy, world model or value.

Run directories, checkpoint files and resume live in :mod:`lpstrain.runs`; ranks in
:mod:`lpstrain.distributed`.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from lpsdata.errors import LpsError
from lpsdata.loader import WindowDataset, collate
from lpsdata.loader import step_loader as data_step_loader
from lpsdata.stats import Normalizer
from lpstrain.distributed import DistInfo, RankBatches
from lpstrain.policy.model import policy_from_meta
from lpstrain.runs import Run, find_checkpoint, load_weights, read_checkpoint_json, resolve_device
from lpstrain.value.model import value_from_meta
from lpstrain.world_model.model import world_model_from_meta


# ---------------------------------------------------------------------------- autocast
@functools.cache
def cpu_bf16_supported() -> bool:
    """Whether this CPU has native bfloat16 matmul/conv kernels (AVX512-BF16 / AMX)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def uses_bf16(device: torch.device, enabled: bool) -> bool:
    """Whether :func:`autocast` runs bfloat16 on ``device``."""
    return enabled and (device.type == "cuda" or (device.type == "cpu" and cpu_bf16_supported()))


def precision(device: torch.device, enabled: bool) -> str:
    """What a stage's header says of its forward pass: ``bfloat16 autocast`` or ``float32``."""
    return "bfloat16 autocast" if uses_bf16(device, enabled) else "float32"


def autocast(device: torch.device, enabled: bool):
    """bfloat16 autocast of a training forward pass when ``enabled`` (every stage's ``amp``):
    on CUDA always; on the CPU only with native bfloat16 kernels (:func:`cpu_bf16_supported`;
    elsewhere it is slower than float32). Otherwise a no-op context. Losses and weights stay
    float32. On such CPUs the world model's train step is about 1.6-1.9x faster
    (``benchmarks/wm_speed.py``), the policy's about 1.4x (``benchmarks/speedup.py``)."""
    if uses_bf16(device, enabled):
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


# ---------------------------------------------------------------------------- step seeds
class Stream(enum.IntEnum):
    """The per-step random streams of the stages. A stream's value is its id in the general
    derivation of :func:`step_seed` (the world model's and the value's streams keep the
    derivations they were first trained with; see there)."""

    WORLD_MODEL = 0
    """The world model's latent sampling noise (each rank its own)."""
    VALUE = 1
    """The value stage's plan noise (drawn for the global batch)."""
    POLICY = 7
    """The policy's random crops, diffusion noise and diffusion steps (for the global batch)."""
    VALUE_BANK = 8
    """The value's plan bank: the plan noise of each block of windows while it is built, then
    each step's draw of windows and plans from it (:class:`lpstrain.value.train.PlanBank`)."""


def step_seed(seed: int, step: int, stream: Stream, rank: int = 0) -> int:
    """The seed of ``stream``'s draws at training step ``step`` (0-based): a function of
    ``(seed, step, stream)`` (and ``rank`` for the world model's per-rank noise) alone, so a run
    resumed from a checkpoint draws what the uninterrupted run drew.

    The derivation is ``SeedSequence([seed, step, stream])`` as a 63-bit integer. The world
    model's and the value's streams keep the derivations they were first trained with
    (``SeedSequence([seed, rank, step])`` as 32 bits; ``seed * 100_003 + step``), so that runs
    checkpointed before continue on the same streams when they resume."""
    if stream is Stream.WORLD_MODEL:
        return int(np.random.SeedSequence([seed, rank, step]).generate_state(1)[0])
    if stream is Stream.VALUE:
        return seed * 100_003 + step
    return int(np.random.SeedSequence([int(seed), int(step), int(stream)]).generate_state(1, dtype=np.uint64)[0]) >> 1


# ---------------------------------------------------------------------------- batches
def step_loader(dataset: WindowDataset, batch_size: int, num_steps: int, start_step: int, seed: int, info: DistInfo,
                key: str, num_workers: int = 0, collate_fn: Callable[[list[dict[str, Any]]], Any] = collate,
                ) -> torch.utils.data.DataLoader:
    """This rank's part of the batches of steps ``start_step .. num_steps-1``: the batch of step
    ``k`` depends only on ``(seed, k)``, whatever the number of ranks (see
    :mod:`lpstrain.distributed`). ``key`` names the manifest's batch size in the error for a
    batch that does not split over the ranks; ``collate_fn`` stacks a batch's windows."""
    return data_step_loader(dataset, batch_size, num_steps, start_step, seed, num_workers=num_workers,
                            collate_fn=collate_fn, batches=lambda steps: RankBatches(steps, info, key))


# ---------------------------------------------------------------------------- checkpoints
class Checkpoints:
    """The checkpoints of one stage's loop over steps ``start .. total``: :meth:`step_done`
    after every step writes checkpoint ``step`` every ``every`` steps and at ``total``;
    :meth:`final` after the loop writes the last step unless it is already the newest (a run
    resumed at its end writes nothing). After each one only the newest ``keep_last`` step
    directories stay (0: all; the one just written always stays).

    ``modules``, ``optimizers``, ``config``, ``stats`` and ``meta`` are what every checkpoint
    holds (:meth:`lpstrain.runs.Run.save`); under DDP only rank 0 writes."""

    def __init__(self, run: Run, modules: dict[str, nn.Module], optimizers: dict[str, torch.optim.Optimizer], *,
                 start: int, total: int, every: int, keep_last: int = 0, config: dict[str, Any],
                 stats: dict[str, Any], meta: dict[str, Any]):
        self.run = run
        self.modules, self.optimizers = modules, optimizers
        self.total, self.every, self.keep_last = total, every, keep_last
        self.contents = {"config": config, "stats": stats, "meta": meta}
        self.saved = start  # the newest step on disk (the resumed one)

    def save(self, step: int) -> None:
        path = self.run.save(step, self.modules, self.optimizers, **self.contents)
        self.saved = step
        if path is not None and self.keep_last > 0:
            prune_checkpoints(self.run.ckpt_dir, self.keep_last, keep=path)

    def step_done(self, step: int) -> None:
        """Called after step ``step`` (1-based: the number of steps done)."""
        if step % self.every == 0 or step == self.total:
            self.save(step)

    def final(self, step: int) -> None:
        """Called after the loop, ``step`` steps done."""
        if self.saved != step or self.run.last_checkpoint() is None:
            self.save(step)


def prune_checkpoints(ckpt_dir: Path, keep_last: int, keep: Path) -> None:
    """Delete all but the newest ``keep_last`` step directories (never ``keep``)."""
    steps = sorted(p for p in ckpt_dir.iterdir() if p.is_dir() and not p.is_symlink() and p.name.isdigit())
    for p in steps[:-keep_last]:
        if p.resolve() != keep.resolve():
            shutil.rmtree(p, ignore_errors=True)


# ---------------------------------------------------------------------------- upstream stages
def value_run_name(mode: str) -> str:
    """Run directory name of a value mode: ``value`` for lps, ``value-<mode>`` for ablations."""
    return "value" if mode == "lps" else f"value-{mode}"


def require_done(cfg, stage: str) -> Path:
    """The run directory of ``stage`` (a stage or a value run name), which must have finished."""
    d = cfg.run_dir(stage)
    if not (d / "done").is_file():
        raise LpsError(f"{d}: stage {stage!r} has not finished (run `lps train stage={stage}` first)")
    return d


# ---------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class Loaded:
    """A trained model read back from its checkpoint (:func:`load_checkpoint`)."""

    model: nn.Module
    """The model with the checkpoint's weights, in eval mode on the device asked for: a
    :class:`~lpstrain.policy.model.DiffusionPolicy` (its EMA weights), a
    :class:`~lpstrain.world_model.model.WorldModel` or a :class:`~lpstrain.value.model.RobustValue`."""
    meta: dict[str, Any]
    """The checkpoint's ``meta.json``: its kind and what rebuilds the model, plus the stage's records
    (dataset, episodes, the checkpoints it was trained from, ...)."""
    stats: dict[str, Any]
    """The checkpoint's ``stats.json``: the normalization statistics the model was trained with."""
    config: dict[str, Any]
    """The run's resolved config (the checkpoint's ``config.json``)."""
    checkpoint: Path
    """The checkpoint directory that was loaded."""
    normalizer: Normalizer | None
    """Maps the robot's actions to the normalized actions the model works with: the policy's
    action normalizer (which the policy also holds), or, for a world model and a value trained
    on one, the world model's; None for a world model pretrained with flow as its action only."""


@dataclass(frozen=True)
class _Kind:
    meta_kind: str  # meta.json's "kind"
    label: str  # for errors
    build: Callable[[dict[str, Any], dict[str, Any], Path], nn.Module]
    modules: Callable[[Any], dict[str, nn.Module]]  # the weights' module prefixes -> the model's parts
    normalizer: str  # the stats.json key of the action normalizer


KINDS: dict[str, _Kind] = {
    "policy": _Kind("diffusion_policy", "diffusion-policy", lambda meta, stats, ckpt: policy_from_meta(meta, stats),
                    lambda p: {"ema": p}, "action"),
    "world_model": _Kind("world_model", "world-model", lambda meta, stats, ckpt: world_model_from_meta(meta, str(ckpt / "meta.json")),
                         lambda wm: wm.named_modules_for_checkpoint(), "action_normalizer"),
    "value": _Kind("value", "value", lambda meta, stats, ckpt: value_from_meta(meta),
                   lambda rv: {"value": rv.value, "target": rv.target}, "action_normalizer"),
}
"""What :func:`load_checkpoint` accepts as ``kind``."""


def checkpoint_meta(ckpt: Path, kind: str) -> dict[str, Any]:
    """The ``meta.json`` of checkpoint directory ``ckpt``, which must be a ``kind`` checkpoint."""
    if kind not in KINDS:
        raise LpsError(f"unknown checkpoint kind {kind!r} (valid: {', '.join(KINDS)})")
    meta = read_checkpoint_json(ckpt, "meta.json")
    k = KINDS[kind]
    if not isinstance(meta, dict) or meta.get("kind") != k.meta_kind:
        found = meta.get("kind") if isinstance(meta, dict) else None
        raise LpsError(f"{ckpt}: not a {k.label} checkpoint (meta.json kind={found!r})")
    return meta


def load_checkpoint(path: str | Path, kind: str, device: str | torch.device = "cpu") -> Loaded:
    """The trained ``kind`` model (``policy``, ``world_model`` or ``value``) of a run directory
    (its ``checkpoints/selected`` when a policy checkpoint was selected, else ``last``) or of a
    checkpoint directory, with its checkpoint's records; ``device`` may be ``auto``. A file
    that is missing or damaged, or weights that do not fit, are an error naming the file."""
    ckpt = find_checkpoint(path)
    meta = checkpoint_meta(ckpt, kind)
    k = KINDS[kind]
    stats = read_checkpoint_json(ckpt, "stats.json")
    config = read_checkpoint_json(ckpt, "config.json")
    model = k.build(meta, stats, ckpt)
    load_weights(ckpt / "model.safetensors", k.modules(model))
    model.to(resolve_device(device) if isinstance(device, str) else device).eval()
    norm = stats.get(k.normalizer)
    return Loaded(model, meta, stats, config, ckpt, Normalizer.from_json(norm) if norm else None)
