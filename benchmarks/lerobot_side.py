"""The LeRobot half of benchmarks/lerobot_interop.py: runs in a separate venv that has LeRobot's
own dataset code beside the project's torch and PyAV. It cannot be the project's venv (see the
module docstring of tests/lpsdata/test_lerobot.py). Made with::

    python -m venv /tmp/lrvenv
    echo "$PROJECT_VENV/lib/python3.11/site-packages" > /tmp/lrvenv/lib/python3.11/site-packages/zz_project.pth
    /tmp/lrvenv/bin/pip install "datasets>=4.0,<4.2" "huggingface-hub<0.36" pandas jsonlines deepdiff "numpy>=2,<2.3"
    /tmp/lrvenv/bin/pip install --no-deps lerobot-dataset==0.4.4

(numpy 2.4 breaks LeRobot's writer: ``datasets`` calls ``float()`` on its (1,) arrays.)

torchvision does not import beside torch 2.13 CPU and torchcodec is absent, so the torchvision
import is stubbed and LeRobot's ``decode_video_frames`` is replaced by a PyAV decoder with the
same contract (frames at the requested timestamps, asserted within LeRobot's ``tolerance_s``).
Everything else - metadata, tasks, episodes, parquet through ``datasets``, the per-episode
``from_timestamp`` shift, ``delta_timestamps`` windows, the writer and its AV1 encoder - is
LeRobot's.

    python benchmarks/lerobot_side.py read DIR EXPECTED.npz   # LeRobotDataset reads an lps export
    python benchmarks/lerobot_side.py write DIR               # LeRobot writes DIR and DIR.npz
"""

from __future__ import annotations

import importlib.machinery
import json
import sys
import types

import numpy as np


def _stub_torchvision() -> None:
    tv = types.ModuleType("torchvision")
    tr = types.ModuleType("torchvision.transforms")
    v2 = types.ModuleType("torchvision.transforms.v2")
    fn = types.ModuleType("torchvision.transforms.v2.functional")
    for m in (tv, tr, v2, fn):
        m.__path__ = []
        m.__spec__ = importlib.machinery.ModuleSpec(m.__name__, None)
    for n in ("Transform", "Compose", "ColorJitter", "RandomAffine", "RandomResizedCrop", "Resize"):
        setattr(v2, n, type(n, (), {}))
    for n in ("ToTensor", "Compose"):
        setattr(tr, n, type(n, (), {}))
    v2.functional, tr.v2, tv.transforms = fn, v2, tr
    sys.modules.update({m.__name__: m for m in (tv, tr, v2, fn)})


_stub_torchvision()
import av  # noqa: E402
import torch  # noqa: E402
import ledataset.datasets.lerobot_dataset as lds  # noqa: E402


def _decode_pyav(video_path, timestamps, tolerance_s, backend=None):
    with av.open(str(video_path)) as c:
        s = c.streams.video[0]
        got = [(float(f.pts * s.time_base), f.to_ndarray(format="rgb24")) for f in c.decode(s)]
    ts = np.array([t for t, _ in got])
    out = []
    for q in timestamps:
        i = int(np.argmin(np.abs(ts - q)))
        assert abs(ts[i] - q) < tolerance_s, (q, ts[i], tolerance_s)
        out.append(torch.from_numpy(got[i][1]).permute(2, 0, 1).float() / 255)
    return torch.stack(out)


lds.decode_video_frames = _decode_pyav


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def read(root: str, expected: str) -> dict:
    exp = np.load(expected)
    ds = lds.LeRobotDataset("local/export", root=root, video_backend="pyav")
    assert len(ds) == len(exp["action"]), (len(ds), len(exp["action"]))
    worst = {}
    for i in range(len(ds)):
        it = ds[i]
        assert np.array_equal(it["action"].numpy(), exp["action"][i]), i
        assert np.array_equal(it["observation.state"].numpy(), exp["proprio"][i]), i
        assert float(it["next.reward"]) == float(exp["reward"][i]) and bool(it["next.done"]) == bool(exp["is_terminal"][i])
        for key in ds.meta.video_keys:
            img = (it[key].permute(1, 2, 0).numpy() * 255).round()
            worst[key] = min(worst.get(key, 99.0), psnr(img, exp["image_" + key.split(".")[-1]][i]))
        assert isinstance(it["task"], str)
    window = lds.LeRobotDataset("local/export", root=root, delta_timestamps={"action": [0, 1 / ds.fps, 2 / ds.fps]})
    assert np.array_equal(window[0]["action"].numpy(), exp["action"][0:3])
    return {"frames": len(ds), "episodes": ds.meta.total_episodes, "tasks": ds.meta.tasks.index.tolist(),
            "low_dim_exact": True, "worst_frame_psnr_db": worst}


def write(root: str) -> dict:
    features = {
        "observation.images.top": {"dtype": "video", "shape": (32, 48, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (6,), "names": [f"j{i}" for i in range(6)]},
        "action": {"dtype": "float32", "shape": (6,), "names": [f"j{i}" for i in range(6)]},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    }
    ds = lds.LeRobotDataset.create("local/written", fps=15, features=features, root=root, robot_type="koch", use_videos=True)
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:32, 0:48]
    rec = {k: [] for k in ("frames", "state", "action", "reward", "done")}
    for e, T in enumerate((10, 7)):
        for t in range(T):
            img = np.stack([(xx * 5 + t * 3 + e * 40) % 256, (yy * 7 + t * 2) % 256, ((xx + yy) * 3) % 256], -1).astype(np.uint8)
            s, a = rng.normal(size=6).astype(np.float32), rng.normal(size=6).astype(np.float32)
            r, d = np.array([float(t == T - 1)], np.float32), np.array([t == T - 1])
            ds.add_frame({"observation.images.top": img, "observation.state": s, "action": a, "next.reward": r,
                          "next.done": d, "task": f"task {e}"})
            for k, v in zip(rec, (img, s, a, r[0], d[0])):
                rec[k].append(v)
        ds.save_episode()
    ds.finalize()
    np.savez(root + ".npz", **{k: np.stack(v) for k, v in rec.items()})
    return {"episodes": ds.meta.total_episodes, "frames": ds.meta.total_frames}


if __name__ == "__main__":
    cmd = sys.argv[1]
    result = read(sys.argv[2], sys.argv[3]) if cmd == "read" else write(sys.argv[2])
    print("RESULT " + json.dumps(result))
