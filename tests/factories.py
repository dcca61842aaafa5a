"""Factories for tiny fixtures: stores, datasets and episodes made in a few milliseconds."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lpsdata.schema import ActionSpace, DatasetSpec, Episode
from lpsdata.store import Store


def textured_image(h: int, w: int, seed: int = 0) -> np.ndarray:
    """A smooth, natural-looking RGB image (sum of random low-frequency waves + blobs)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.zeros((h, w, 3), np.float32)
    for _ in range(12):
        fx, fy = rng.uniform(0.5, 6, 2) * 2 * np.pi / np.array([w, h])
        ph = rng.uniform(0, 2 * np.pi)
        img += rng.uniform(0.2, 1.0, 3) * np.sin(fx * xx + fy * yy + ph)[..., None]
    img = (img - img.min()) / (np.ptp(img) + 1e-6)
    return (img * 255).astype(np.uint8)


def natural_image(h: int, w: int, seed: int = 0) -> np.ndarray:
    """RGB with the 1/f amplitude spectrum of natural images (texture at every scale)."""
    rng = np.random.default_rng(seed)
    fy, fx = np.fft.fftfreq(h)[:, None], np.fft.rfftfreq(w)[None, :]
    f = np.sqrt(fx**2 + fy**2)
    f[0, 0] = 1
    chans = []
    for _ in range(3):
        spec = (rng.normal(size=f.shape) + 1j * rng.normal(size=f.shape)) / f
        spec[0, 0] = 0
        chans.append(np.fft.irfft2(spec, s=(h, w)))
    img = np.stack(chans, -1)
    img = (img - img.mean((0, 1))) / img.std()
    return np.clip(128 + 50 * img, 0, 255).astype(np.uint8)


def make_spec(
    name: str = "ds",
    cameras: tuple[str, ...] = ("agentview",),
    image_size: int | tuple[int, int] = 16,
    action_dim: int | None = 7,
    proprio_dim: int = 0,
    embodiment: str = "Panda",
    source: str = "test",
    task: str = "Lift",
    fps: float = 20.0,
) -> DatasetSpec:
    hw = (image_size, image_size) if isinstance(image_size, int) else image_size
    space = None if action_dim is None else ActionSpace(action_dim, [f"a{i}" for i in range(action_dim)], "raw")
    return DatasetSpec(
        name=name, source=source, embodiment=embodiment, task=task, fps=fps,
        cameras=list(cameras), image_size=hw, action_space=space, proprio_dim=proprio_dim,
    )


def make_episode(spec: DatasetSpec, length: int, index: int = 0, seed: int = 0, success: bool | None = True) -> Episode:
    """An episode whose every value encodes (episode index, frame): easy to check after reads.
    Images are a textured background shifted one pixel per frame; ``action[t] = index*1000 + t``."""
    rng = np.random.default_rng(seed + index)
    h, w = spec.image_size
    base = textured_image(h, w + length, seed=index)
    images = {cam: np.stack([base[:, t : t + w] for t in range(length)]) for cam in spec.cameras}
    t = np.arange(length, dtype=np.float32)
    action = None
    if spec.action_space is not None:
        action = (index * 1000 + t)[:, None] + np.zeros((1, spec.action_space.dim), np.float32)
    reward = (t == length - 1).astype(np.float32) if success else np.zeros(length, np.float32)
    proprio = rng.normal(size=(length, spec.proprio_dim)).astype(np.float32) if spec.proprio_dim else None
    return Episode(
        source_id=f"{spec.name}-{index}", images=images, action=action, reward=reward,
        proprio=proprio, success=success, language="lift the cube", seed=index,
        info={"made_by": "tests.factories"},
    )


def make_store(path: Path, datasets: dict[str, tuple[DatasetSpec, list[int]]] | None = None) -> Path:
    """A store with ``{name: (spec, [episode lengths])}``; default: one 16 px dataset of 3 episodes."""
    datasets = datasets or {"ds": (make_spec("ds"), [12, 9, 15])}
    with Store.open(path, mode="a", create=True) as s:
        for name, (spec, lengths) in datasets.items():
            ds = s.create_dataset(spec)
            for i, n in enumerate(lengths):
                ds.append_episode(make_episode(spec, n, index=i))
    return path
