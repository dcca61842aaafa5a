"""The store -> LeRobot -> store round trip on a real dataset, and interoperability with
LeRobot's own dataset code both ways (not a test: LeRobot does not install beside the
project's torch; benchmarks/lerobot_side.py says how its venv is made).

    lps collect robosuite --store lift.zarr --episodes 3 --seed 0 -q    # 84x84, two cameras
    python benchmarks/lerobot_interop.py --store lift.zarr --dataset Lift_Panda \
        [--lerobot-python /path/to/lerobot-venv/bin/python]

0. For AV1 and H.264 (crf 30): export, ingest back; low-dim arrays must be equal; per camera
   the PSNR of all frames, of the worst episode and of the worst frame; mp4 bytes against the
   store's image bytes; seconds.
1. (with --lerobot-python) LeRobot's ``LeRobotDataset`` reads every frame of the AV1 export:
   low-dim features must be equal, video frames are compared by PSNR.
2. (with --lerobot-python) LeRobot's writer (``LeRobotDataset.create`` / ``add_frame`` /
   ``save_episode``, its AV1 encoder) writes a small dataset; ``lps ingest lerobot`` reads it.

Writes benchmarks/results/lerobot_interop.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpsdata.export_lerobot import export_lerobot  # noqa: E402
from lpsdata.sources.lerobot import ingest_lerobot  # noqa: E402
from lpsdata.store import Store  # noqa: E402


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def side(python: str, *args: str) -> dict:
    p = subprocess.run([python, str(ROOT / "benchmarks/lerobot_side.py"), *args], capture_output=True, text=True)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    if p.returncode or not lines:
        raise SystemExit(f"LeRobot side failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lerobot-python", default=None)
    ap.add_argument("--store", required=True)
    ap.add_argument("--dataset", required=True)
    args = ap.parse_args()
    out: dict = {"dataset": args.dataset, "round_trip": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with Store.open(args.store) as s:
            ds = s[args.dataset]
            lowdim = [k for k in ("action", "proprio", "reward", "is_first", "is_last", "is_terminal") if ds.has(k)]
            arrays = {k: ds.read(k) for k in lowdim}
            arrays.update({f"image_{c}": ds.read(f"image_{c}") for c in ds.spec.cameras})
            bounds = [ds.episode_bounds(i) for i in range(ds.num_episodes)]
            image_bytes = sum(ds.nbytes_on_disk(f"image_{c}") for c in ds.spec.cameras)
            cams = list(ds.spec.cameras)
        for vcodec in ("av1", "h264"):
            t0 = time.perf_counter()
            export_lerobot(args.store, args.dataset, tmp / vcodec, vcodec=vcodec)
            t1 = time.perf_counter()
            ingest_lerobot(tmp / vcodec, tmp / f"{vcodec}.zarr", "back")
            t2 = time.perf_counter()
            with Store.open(tmp / f"{vcodec}.zarr") as s:
                back = s["back"]
                for k in lowdim:
                    assert np.array_equal(back.read(k), arrays[k]), k
                row = {"low_dim_exact": True, "export_s": round(t1 - t0, 2), "ingest_s": round(t2 - t1, 2),
                       "mp4_bytes": sum(p.stat().st_size for p in (tmp / vcodec / "videos").rglob("*.mp4")),
                       "store_image_bytes": image_bytes, "psnr_db": {}}
                for c in cams:
                    a, b = arrays[f"image_{c}"], back.read(f"image_{c}")
                    row["psnr_db"][c] = {
                        "all_frames": round(psnr(a, b), 2),
                        "worst_episode": round(min(psnr(a[i:j], b[i:j]) for i, j in bounds), 2),
                        "worst_frame": round(min(psnr(x, y) for x, y in zip(a, b)), 2),
                    }
            out["round_trip"][vcodec] = row
        if args.lerobot_python:
            np.savez(tmp / "expected.npz", **arrays)
            out["lerobot_reads_lps_export"] = side(args.lerobot_python, "read", str(tmp / "av1"), str(tmp / "expected.npz"))
            out["lps_ingests_lerobot_written"] = ingest_lerobot_written(args.lerobot_python, tmp)
    print(json.dumps(out, indent=2))
    res = ROOT / "benchmarks/results"
    res.mkdir(exist_ok=True)
    (res / "lerobot_interop.json").write_text(json.dumps(out, indent=2) + "\n")


def ingest_lerobot_written(python: str, tmp: Path) -> dict:
    """LeRobot's writer makes a small dataset; ``lps ingest lerobot`` reads it back."""
    written = side(python, "write", str(tmp / "written"))
    exp = np.load(str(tmp / "written") + ".npz")
    r = ingest_lerobot(tmp / "written", tmp / "written.zarr", "written")
    with Store.open(tmp / "written.zarr") as s:
        ds = s["written"]
        for key, ref in (("proprio", "state"), ("action", "action"), ("reward", "reward"), ("is_terminal", "done")):
            assert np.array_equal(ds.read(key), exp[ref]), key
        frames = ds.read("image_top")
        return {
            **written, "episodes_added": r.episodes_added, "low_dim_exact": True,
            "psnr_db": round(psnr(frames, exp["frames"]), 2),
            "worst_frame_psnr_db": round(min(psnr(a, b) for a, b in zip(frames, exp["frames"])), 2),
            "embodiment": ds.spec.embodiment, "fps": ds.spec.fps,
            "language": [ds.episode_meta(i)["language"] for i in range(ds.num_episodes)],
        }


if __name__ == "__main__":
    main()
