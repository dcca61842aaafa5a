"""Random windows of ``T`` frames from one or several store datasets, as a torch ``Dataset``.

A window is ``{key: (T, ...) array}`` for the requested keys plus

* ``is_pad``: (T,) bool, True where the frame lies outside its episode (the nearest frame of
  the episode is repeated there, as Diffusion Policy does for its observation history);
* ``source``: index of the mixture entry, ``episode``: episode index, ``start``: first frame
  (relative to the episode, may be negative with ``pad_before``).

Mixtures: :class:`MixtureSampler` draws a mixture entry by weight, then a window uniformly
inside it, so a 3:1 weight gives about three windows of the first for one of the second,
whatever the datasets' sizes.

Low-dim arrays (actions, rewards, flags, proprio) are read into memory once per process:
they are small, and that leaves one zarr read per camera per window. Zarr is opened lazily
in each process, so the dataset works with ``num_workers > 0``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset as TorchDataset
from torch.utils.data import Sampler

from lpsdata.chunks import frame_reader
from lpsdata.errors import LpsError
from lpsdata.flow import decode_flow, require_flow_done
from lpsdata.schema import FLOW_PREFIX
from lpsdata.store import Store, is_frame_key


@dataclass
class MixtureEntry:
    """One dataset of a training mixture."""

    store: str
    """Path of the store."""
    dataset: str
    """Dataset name in that store."""
    weight: float = 1.0
    """Relative sampling weight."""
    episodes: Sequence[int] | None = None
    """Episode indices to use (``None``: all). Lets a stage take the first N demos or hold
    episodes out for evaluation."""


class WindowDataset(TorchDataset):
    """Windows over a mixture of store datasets.

    Args:
        entries: the mixture.
        keys: array names to return (``image_agentview``, ``action``, ``flow_agentview``, ...).
            Every entry must have every key; a missing key is an error naming the dataset.
        window: frames per window ``T``.
        pad_before: how many frames a window may start before its episode (padded).
        pad_after: how many frames a window may extend past its episode's end (padded).
        stride: spacing of window starts (1: every frame).
    """

    def __init__(
        self,
        entries: Sequence[MixtureEntry],
        keys: Sequence[str],
        window: int,
        pad_before: int = 0,
        pad_after: int = 0,
        stride: int = 1,
    ):
        if window < 1:
            raise LpsError(f"window must be >= 1, got {window}")
        if not entries:
            raise LpsError("a mixture needs at least one dataset")
        self.entries = list(entries)
        self.keys = list(keys)
        self.window = window
        self.pad_before = pad_before
        self.pad_after = pad_after
        self._pid: int | None = None
        self._frame_arrays: list[dict[str, Any]] = []
        self._lowdim: list[dict[str, np.ndarray]] = []
        self._decoders: list[dict[str, Any]] = []
        self.specs = []
        starts_per_entry = []
        bounds_per_entry = []
        for entry in self.entries:
            store = Store.open(entry.store)
            ds = store[entry.dataset]
            for key in self.keys:
                if not ds.has(key):
                    if key.startswith(FLOW_PREFIX) and key[len(FLOW_PREFIX):] in ds.spec.cameras:
                        require_flow_done(ds, key[len(FLOW_PREFIX):], entry.episodes)  # names the command to run
                    raise LpsError(f"dataset {entry.dataset!r} in {entry.store} has no array {key!r} (it has {ds.keys})")
            ends = ds.episode_ends
            eps = range(ds.num_episodes) if entry.episodes is None else list(entry.episodes)
            for e in eps:
                if not 0 <= e < ds.num_episodes:
                    raise LpsError(f"dataset {entry.dataset!r} has {ds.num_episodes} episodes; episode {e} does not exist")
            rows = []
            for e in eps:
                start = int(ends[e - 1]) if e > 0 else 0
                length = int(ends[e]) - start
                first = -pad_before
                last = length - window + pad_after
                for s in range(first, last + 1, stride):
                    rows.append((e, s))
            if not rows:
                raise LpsError(f"dataset {entry.dataset!r}: no window of {window} frames fits its episodes")
            starts_per_entry.append(np.asarray(rows, dtype=np.int64))
            bounds_per_entry.append(ends.copy())
            self.specs.append(ds.spec)
            self._lowdim.append({k: ds.read(k) for k in self.keys if not is_frame_key(k)})
            for k in self.keys:
                if k.startswith(FLOW_PREFIX):
                    require_flow_done(ds, k[len(FLOW_PREFIX):], eps)
            self._decoders.append({k: _decoder(ds, k) for k in self.keys if k.startswith(FLOW_PREFIX)})
        self._windows = starts_per_entry
        self._ends = bounds_per_entry
        self.entry_sizes = np.asarray([len(w) for w in starts_per_entry])
        self.offsets = np.concatenate([[0], np.cumsum(self.entry_sizes)])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def _open(self) -> None:
        # zarr handles are opened per process: after a fork the parent's are not reused
        if self._pid == os.getpid():
            return
        self._frame_arrays = []
        for entry in self.entries:
            self._frame_arrays.append({k: frame_reader(entry.store, entry.dataset, k) for k in self.keys if is_frame_key(k)})
        self._pid = os.getpid()

    def locate(self, index: int) -> tuple[int, int, int]:
        """``index`` -> (mixture entry, episode, start frame within the episode)."""
        if not 0 <= index < len(self):
            raise IndexError(index)
        src = int(np.searchsorted(self.offsets, index, side="right") - 1)
        e, s = self._windows[src][index - self.offsets[src]]
        return src, int(e), int(s)

    def __getitem__(self, index: int) -> dict[str, Any]:
        self._open()
        src, e, s = self.locate(index)
        ends = self._ends[src]
        ep_start = int(ends[e - 1]) if e > 0 else 0
        length = int(ends[e]) - ep_start
        t = np.arange(s, s + self.window)
        clipped = np.clip(t, 0, length - 1)
        lo, hi = int(clipped[0]), int(clipped[-1]) + 1
        rel = None if (hi - lo) == self.window else clipped - lo  # None: no padding, no gather
        out: dict[str, Any] = {}
        for key in self.keys:
            if is_frame_key(key):
                raw = self._frame_arrays[src][key][ep_start + lo : ep_start + hi]
                dec = self._decoders[src].get(key)
                block = dec(raw) if dec is not None else raw
            else:
                block = self._lowdim[src][key][ep_start + lo : ep_start + hi]
            block = block if rel is None else block[rel]
            # frames may be views of the reader's chunk cache: hand out a private copy
            out[key] = torch.from_numpy(block.copy() if not block.flags.writeable or rel is None else np.ascontiguousarray(block))
        out["is_pad"] = torch.from_numpy((t < 0) | (t >= length))
        out["source"] = src
        out["episode"] = e
        out["start"] = s
        return out


def _decoder(ds, key: str):
    """Stored flow may be quantized: return a function raw -> float32 pixels (the dataset's
    flow settings are read once, here)."""
    cam = key[len(FLOW_PREFIX):]
    attrs = dict(ds.attrs.get("flow", {}).get(cam, {}))
    return lambda raw: decode_flow(raw, attrs)


def mixture_probabilities(dataset: WindowDataset, weights: Sequence[float] | None = None) -> np.ndarray:
    """Normalized entry weights (the entries' own unless ``weights`` is given)."""
    w = np.asarray(weights if weights is not None else [e.weight for e in dataset.entries], dtype=np.float64)
    if w.shape != (len(dataset.entries),) or (w < 0).any() or w.sum() <= 0:
        raise LpsError(f"mixture weights must be non-negative with a positive sum, got {w.tolist()}")
    return w / w.sum()


def draw_windows(dataset: WindowDataset, p: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` window indices: an entry by ``p``, then a uniform window inside it."""
    src = rng.choice(len(p), size=n, p=p)
    u = rng.random(n)
    return dataset.offsets[src] + (u * dataset.entry_sizes[src]).astype(np.int64)


class MixtureSampler(Sampler[int]):
    """Indices of a :class:`WindowDataset`: entry ``i`` with probability ``w_i / sum(w)``, then a
    uniform window inside it. ``num_samples`` per epoch; a new stream every epoch from
    ``(seed, epoch)`` (call :meth:`set_epoch`), so runs and resumes are reproducible. Under
    DistributedDataParallel give each rank its own ``rank`` so ranks draw different windows."""

    def __init__(self, dataset: WindowDataset, num_samples: int, seed: int = 0, weights: Sequence[float] | None = None, rank: int = 0):
        self.p = mixture_probabilities(dataset, weights)
        self.dataset = dataset
        self.num_samples = num_samples
        self.seed = seed
        self.rank = rank
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self) -> Iterator[int]:
        rng = np.random.default_rng([self.seed, self.rank, self.epoch])
        return iter(draw_windows(self.dataset, self.p, rng, self.num_samples).tolist())


def collate(batch: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack windows into a batch: tensors -> (B, T, ...), ints -> (B,) int64 tensors."""
    out: dict[str, Any] = {}
    for k in batch[0]:
        v = batch[0][k]
        out[k] = torch.stack([b[k] for b in batch]) if isinstance(v, torch.Tensor) else torch.as_tensor([b[k] for b in batch])
    return out


class StepBatchSampler(Sampler[list[int]]):
    """Batches of mixture windows indexed by training step: the batch of step ``k`` depends only
    on ``(seed, rank, k)``. A resumed run that starts at step ``k`` therefore sees exactly the
    batches an uninterrupted run would have seen, with any number of loader workers."""

    def __init__(
        self, dataset: WindowDataset, batch_size: int, num_steps: int, start_step: int = 0,
        seed: int = 0, rank: int = 0, weights: Sequence[float] | None = None,
    ):
        self.p = mixture_probabilities(dataset, weights)
        self.dataset = dataset
        self.batch_size = batch_size
        self.start_step = start_step
        self.num_steps = num_steps
        self.seed = seed
        self.rank = rank

    def __len__(self) -> int:
        return max(0, self.num_steps - self.start_step)

    def batch(self, step: int) -> list[int]:
        rng = np.random.default_rng([self.seed, self.rank, step])
        return draw_windows(self.dataset, self.p, rng, self.batch_size).tolist()

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(self.start_step, self.num_steps):
            yield self.batch(step)


def step_loader(
    dataset: WindowDataset, batch_size: int, num_steps: int, start_step: int = 0, seed: int = 0,
    rank: int = 0, num_workers: int = 0, collate_fn: Callable[[list[dict[str, Any]]], Any] = collate,
    batches: Callable[[StepBatchSampler], Iterable[list[int]]] | None = None,
) -> torch.utils.data.DataLoader:
    """A DataLoader yielding the batches of steps ``start_step .. num_steps-1`` (see
    :class:`StepBatchSampler`), stacked by ``collate_fn``. ``batches`` wraps the step sampler
    (the training stages pass the part of each batch that belongs to one rank of several)."""
    sampler = StepBatchSampler(dataset, batch_size, num_steps, start_step=start_step, seed=seed, rank=rank)
    return torch.utils.data.DataLoader(
        dataset, batch_sampler=batches(sampler) if batches is not None else sampler, num_workers=num_workers,
        collate_fn=collate_fn, persistent_workers=False, prefetch_factor=4 if num_workers > 0 else None,
    )
