"""Normalization statistics of low-dim arrays, stored in the dataset attrs under ``stats``.

``stats[key] = {min, max, mean, std, q01, q99, count}`` (lists of per-dimension floats).
Every checkpoint copies the stats it was trained with; normalizing a key without stats is
an error, never a silent pass-through.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lpsdata.errors import LpsError
from lpsdata.store import Dataset

STATS_KEYS = ("action", "proprio", "reward")


def array_stats(x: np.ndarray) -> dict[str, Any]:
    """Per-dimension statistics of ``x`` with shape (N,) or (N, D)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if len(x) == 0:
        raise LpsError("cannot compute statistics of an empty array")
    q01, q99 = np.quantile(x, [0.01, 0.99], axis=0)
    return {
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "q01": q01.tolist(),
        "q99": q99.tolist(),
        "count": int(len(x)),
    }


def compute_stats(ds: Dataset, keys: tuple[str, ...] | None = None, write: bool = True) -> dict[str, Any]:
    """Statistics of every low-dim key the dataset has (or of ``keys``); stored in its attrs."""
    keys = tuple(k for k in (keys or STATS_KEYS) if ds.has(k))
    if ds.num_frames == 0:
        raise LpsError(f"dataset {ds.name!r} has no episodes: nothing to compute statistics of")
    stats = {k: array_stats(ds.read(k)) for k in keys}
    if write:
        old = dict(ds.attrs.get("stats") or {})
        old.update(stats)
        ds.set_attrs(stats=old, stats_frames=ds.num_frames)
    return stats


def get_stats(ds: Dataset, key: str) -> dict[str, Any]:
    """Stored statistics of ``key``; an error naming the dataset and key when there are none or
    when they are older than the data."""
    stats = ds.attrs.get("stats") or {}
    if key not in stats:
        raise LpsError(f"dataset {ds.name!r} has no statistics for {key!r}: run `lps stats --store {ds.store.path} --dataset {ds.name}`")
    if ds.attrs.get("stats_frames") != ds.num_frames:
        raise LpsError(
            f"dataset {ds.name!r}: statistics were computed on {ds.attrs.get('stats_frames')} frames, "
            f"the dataset now has {ds.num_frames}: run `lps stats --store {ds.store.path} --dataset {ds.name}`"
        )
    return stats[key]


class Normalizer:
    """Affine map of a low-dim key to about [-1, 1] and back.

    ``mode``: ``minmax`` (min/max), ``quantile`` (q01/q99, values outside are clipped) or
    ``meanstd``. Dimensions listed in ``skip`` (e.g. a gripper already in [-1, 1]) pass
    unchanged; dimensions with zero range map to 0.
    """

    def __init__(self, stats: dict[str, Any], mode: str = "minmax", skip: tuple[int, ...] = ()):
        if mode not in ("minmax", "quantile", "meanstd"):
            raise LpsError(f"unknown normalization mode {mode!r} (minmax, quantile, meanstd)")
        self.mode = mode
        self.stats = stats
        self.skip = tuple(skip)
        if mode == "meanstd":
            center = np.asarray(stats["mean"], np.float64)
            scale = np.asarray(stats["std"], np.float64)
        else:
            lo = np.asarray(stats["min" if mode == "minmax" else "q01"], np.float64)
            hi = np.asarray(stats["max" if mode == "minmax" else "q99"], np.float64)
            center, scale = (hi + lo) / 2, (hi - lo) / 2
        scale = np.where(scale < 1e-8, 1.0, scale)
        for i in self.skip:
            center[i], scale[i] = 0.0, 1.0
        self.center = center.astype(np.float32)
        self.scale = scale.astype(np.float32)

    def normalize(self, x):
        y = (x - _like(self.center, x)) / _like(self.scale, x)
        if self.mode == "quantile":
            y = y.clip(-1, 1)
        return y

    def unnormalize(self, y):
        return y * _like(self.scale, y) + _like(self.center, y)

    def to_json(self) -> dict[str, Any]:
        return {"mode": self.mode, "stats": self.stats, "skip": list(self.skip)}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Normalizer:
        return cls(d["stats"], d["mode"], tuple(d.get("skip", ())))


def _like(a: np.ndarray, x):
    """``a`` as the array type of ``x`` (numpy or torch, same device)."""
    if isinstance(x, np.ndarray):
        return a
    import torch

    return torch.as_tensor(a, device=x.device, dtype=x.dtype)
