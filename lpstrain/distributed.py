"""DistributedDataParallel under torch's own launcher (``torchrun --nproc_per_node N``).

``torchrun`` sets RANK / WORLD_SIZE / LOCAL_RANK; without them everything runs in one process.
Backend: NCCL on CUDA, gloo on the CPU. Only ``lps train`` runs distributed (every stage, and
``stage=all``); :func:`refusal` names the commands that do not.

One rule for every stage: ``<stage>.batch_size`` is the *global* batch. The batch of step ``k``
is drawn as in one process (:class:`lpsdata.loader.StepBatchSampler`, rank 0's seed) and rank
``r`` of ``N`` loads the contiguous block ``r * B/N .. (r+1) * B/N - 1`` of it
(:class:`RankBatches`); DDP averages the gradients, so every rank applies the update of the
whole batch. Random draws that belong to batch rows (policy crops and diffusion noise, the
value stage's plan noise) are made for the global batch and sliced the same way
(:func:`draw_rows`), so 2 ranks train the policy and the value as 1 process does (up to float
summation order). Rank 0 alone writes config, metrics, checkpoints and ``done``; ``done`` is
written only after every rank finished its last step (:func:`finish`).
"""

from __future__ import annotations

import atexit
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.utils.data import Sampler

from lpsdata.errors import LpsError
from lpsdata.loader import StepBatchSampler


@dataclass(frozen=True)
class Shard:
    """This process holds rows ``index * n .. (index + 1) * n - 1`` of a global batch of
    ``count * n`` rows (``n`` the local batch size)."""

    index: int = 0
    count: int = 1

    def block(self, n: int) -> slice:
        return slice(self.index * n, (self.index + 1) * n)


@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def shard(self) -> Shard:
        return Shard(self.rank, self.world_size)

    def local_batch(self, batch_size: int, key: str) -> int:
        """This rank's share of the global batch ``batch_size`` (the manifest key ``key``)."""
        if batch_size % self.world_size:
            raise LpsError(f"{key}={batch_size} does not split over {self.world_size} ranks: "
                           f"use a multiple of {self.world_size}")
        return batch_size // self.world_size


def launched_ranks() -> int:
    """How many processes torchrun started (1 outside torchrun)."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def init_distributed(device: torch.device) -> DistInfo:
    """Join the process group when launched by torchrun; a no-op otherwise. The group is joined
    once per process (``stage=all`` runs several stages in it) and left at exit."""
    world = launched_ranks()
    if world <= 1:
        return DistInfo()
    info = DistInfo(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(info.local_rank)
        dist.init_process_group(backend=backend)
        atexit.register(_leave)
    return info


def _leave() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def local_device(device: torch.device, info: DistInfo) -> torch.device:
    """Under torchrun on CUDA each rank takes the GPU of its local rank."""
    if info.enabled and device.type == "cuda":
        return torch.device("cuda", info.local_rank)
    return device


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()


def finish(run, info: DistInfo) -> None:
    """Mark ``run`` done once every rank has finished: a rank that crashed never reaches the
    first barrier (torchrun then stops the others), so a crash leaves no ``done``; the second
    barrier keeps the other ranks from reading the stage's ``done`` before it exists."""
    barrier(info)
    run.finish()
    barrier(info)


# ---------------------------------------------------------------------------- batches
class RankBatches(Sampler[list[int]]):
    """This rank's block of each global batch of ``batches`` (see the module docstring)."""

    def __init__(self, batches: StepBatchSampler, info: DistInfo, key: str):
        self.batches = batches
        self.shard = info.shard
        self.n = info.local_batch(batches.batch_size, key)

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self) -> Iterator[list[int]]:
        for batch in self.batches:
            yield batch[self.shard.block(self.n)]


def draw_rows(sample: Callable[[int], torch.Tensor], n: int, shard: Shard | None) -> torch.Tensor:
    """Random values for this rank's ``n`` rows: ``sample(m)`` draws them for ``m`` rows; under
    a shard they are drawn for the whole global batch and this rank's block is kept, so a row's
    randomness does not depend on how many ranks share the batch."""
    if shard is None or shard.count == 1:
        return sample(n)
    return sample(n * shard.count)[shard.block(n)]


# ---------------------------------------------------------------------------- gradients
class _Method(torch.nn.Module):
    """A module whose forward is ``owner.<method>``: DDP then hooks the gradients of a loss that
    a model computes in a method other than its forward (the policy's ``compute_loss``)."""

    def __init__(self, owner: torch.nn.Module, method: str):
        super().__init__()
        self.owner = owner
        self.method = method

    def forward(self, *args, **kwargs):
        return getattr(self.owner, self.method)(*args, **kwargs)


def data_parallel(module: torch.nn.Module, device: torch.device, info: DistInfo, method: str = "forward") -> Callable:
    """``module.<method>`` with gradients averaged over the ranks (DDP) under torchrun; the plain
    method in one process. Parameters without ``requires_grad`` are not synchronized."""
    if not info.enabled:
        return getattr(module, method)
    from torch.nn.parallel import DistributedDataParallel as DDP

    wrapped = module if method == "forward" else _Method(module, method)
    return DDP(wrapped, device_ids=[device.index] if device.type == "cuda" else None)


def mean_over_ranks(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    """The mean of each value over the ranks (every rank gets it; one all-reduce)."""
    if not info.enabled or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    return {k: float(v) / info.world_size for k, v in zip(keys, t.tolist())}


# ---------------------------------------------------------------------------- commands
def refusal(command: str) -> str | None:
    """The one-line refusal of a command that cannot run under torchrun (None: it can, or this
    is not a torchrun launch). Only ``lps train`` trains in parallel; evaluation, experiments,
    ingest and the rest are single-process and would otherwise run N times over the same files."""
    world = launched_ranks()
    if world <= 1 or command == "train":
        return None
    return (f"`lps {command}` cannot run under torchrun (WORLD_SIZE={world}): only `lps train` is distributed; "
            f"run `lps {command}` as a single process")
