"""Random 16-frame windows/s (84x84, two cameras + actions): the lps store through its loader
versus the same data in a robomimic-layout HDF5 file read with h5py, in one run.

    python benchmarks/loader_vs_hdf5.py [--source STORE --dataset NAME] [--windows 3000]

With ``--source`` the frames come from a real store (e.g. robosuite renders); otherwise a
synthetic dataset of smooth moving textures is made. Also reports the size on disk of both
and of the store under other frame codecs, to justify the default (blosc-lz4).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from lpsdata import store as store_mod
from lpsdata.loader import MixtureEntry, WindowDataset, step_loader
from lpsdata.store import Store

CAMS = ("agentview", "robot0_eye_in_hand")
T = 16


def episodes_from_source(path: str, name: str, limit: int):
    ds = Store.open(path)[name]
    keys = [f"image_{c}" for c in CAMS] + ["action"]
    for i in range(min(limit, ds.num_episodes)):
        yield ds.episode(i, keys)


def synthetic_episodes(n: int, length: int = 120):
    from tests.factories import textured_image

    for i in range(n):
        base = textured_image(84, 84 + length, seed=i)
        frames = np.stack([base[:, t : t + 84] for t in range(length)])
        yield {
            "image_agentview": frames,
            "image_robot0_eye_in_hand": frames[:, ::-1].copy(),
            "action": np.random.default_rng(i).normal(size=(length, 7)).astype(np.float32),
        }


def build(episodes, root: Path):
    from lpsdata.schema import ActionSpace, DatasetSpec, Episode

    spec = DatasetSpec("bench", "bench", "Panda", "Lift", 20, list(CAMS), (84, 84), ActionSpace(7, [f"a{i}" for i in range(7)]))
    h5 = h5py.File(root / "robomimic.hdf5", "w")
    data = h5.create_group("data")
    with Store.open(root / "store.zarr", "a", create=True) as s:
        ds = s.create_dataset(spec)
        for i, ep in enumerate(episodes):
            ds.append_episode(Episode(f"e{i}", images={c: ep[f"image_{c}"] for c in CAMS}, action=ep["action"]))
            g = data.create_group(f"demo_{i}")
            for c in CAMS:
                g.create_dataset(f"obs/{c}_image", data=ep[f"image_{c}"])
            g.create_dataset("actions", data=ep["action"])
            g.attrs["num_samples"] = len(ep["action"])
    h5.close()
    return root / "store.zarr", root / "robomimic.hdf5"


class H5Windows(Dataset):
    """The baseline: robomimic-style sequence reads from HDF5 with h5py (file opened per worker)."""

    def __init__(self, path: Path):
        self.path = path
        with h5py.File(path, "r") as f:
            self.demos = sorted(f["data"].keys(), key=lambda k: int(k.split("_")[1]))
            self.lengths = [f["data"][d]["actions"].shape[0] for d in self.demos]
        self.index = [(d, s) for d, n in zip(self.demos, self.lengths) for s in range(n - T + 1)]
        self.f = None

    def __len__(self):
        return len(self.index)

    def __getitem__(self, i):
        if self.f is None:
            self.f = h5py.File(self.path, "r")
        d, s = self.index[i]
        g = self.f["data"][d]
        out = {f"image_{c}": torch.from_numpy(g["obs"][f"{c}_image"][s : s + T]) for c in CAMS}
        out["action"] = torch.from_numpy(g["actions"][s : s + T])
        return out


def rate(loader, n_batches: int, bs: int) -> float:
    it = iter(loader)
    next(it)  # worker start-up is not what we measure
    t = time.perf_counter()
    for _ in range(n_batches):
        next(it)
    return n_batches * bs / (time.perf_counter() - t)


def du(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else p.stat().st_size


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--source", help="store to take real frames from")
    ap.add_argument("--dataset", default="Lift_Panda")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--windows", type=int, default=3200)
    ap.add_argument("--out", default="benchmarks/results/loader_vs_hdf5.json")
    args = ap.parse_args()
    torch.set_num_threads(2)
    root = Path(tempfile.mkdtemp(prefix="lps-bench-"))
    eps = list(episodes_from_source(args.source, args.dataset, args.episodes) if args.source else synthetic_episodes(args.episodes))
    zpath, hpath = build(eps, root)
    bs = 32
    nb = args.windows // bs
    res = {"frames": int(sum(len(e["action"]) for e in eps)), "source": args.source or "synthetic", "batch_size": bs}
    wds = WindowDataset([MixtureEntry(str(zpath), "bench")], [f"image_{c}" for c in CAMS] + ["action"], T)
    hds = H5Windows(hpath)
    for workers in (0, 2):
        g = torch.Generator().manual_seed(0)
        h_loader = DataLoader(hds, batch_size=bs, sampler=torch.utils.data.RandomSampler(hds, True, nb * bs + bs, generator=g), num_workers=workers)
        z_loader = step_loader(wds, bs, nb + 1, seed=0, num_workers=workers)
        res[f"hdf5_windows_per_s_w{workers}"] = rate(h_loader, nb, bs)
        res[f"store_windows_per_s_w{workers}"] = rate(z_loader, nb, bs)
        res[f"ratio_w{workers}"] = res[f"store_windows_per_s_w{workers}"] / res[f"hdf5_windows_per_s_w{workers}"]
    res["hdf5_bytes"] = du(hpath)
    res["store_bytes"] = du(zpath)
    res["size_ratio"] = res["store_bytes"] / res["hdf5_bytes"]
    # the same frames under other codecs (size only), to document the choice
    arr = eps[0]["image_agentview"]
    sizes = {}
    import zarr
    from zarr.codecs import BloscCodec

    for name, codec in {"none": None, "blosc-lz4": BloscCodec(cname="lz4", clevel=5, shuffle="shuffle"),
                        "blosc-zstd3": BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")}.items():
        p = root / f"codec-{name}.zarr"
        a = zarr.create_array(str(p), shape=arr.shape, dtype="uint8", chunks=(store_mod.FRAME_CHUNK, 84, 84, 3), compressors=codec)
        a[:] = arr
        sizes[name] = du(p)
    res["codec_bytes_one_episode"] = sizes
    shutil.rmtree(root)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
