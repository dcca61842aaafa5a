"""Interoperability with LeRobot's own dataset code, both ways (not a test: LeRobot does not
install beside the project's torch; benchmarks/lerobot_side.py says how its venv is made).

    python benchmarks/lerobot_interop.py --lerobot-python /path/to/lerobot-venv/bin/python \
        --store lift.zarr --dataset Lift_Panda [--vcodec av1]

1. ``lps export lerobot`` the dataset; LeRobot's ``LeRobotDataset`` reads every frame: low-dim
   features must be equal, video frames are compared by PSNR.
2. LeRobot's writer (``LeRobotDataset.create`` / ``add_frame`` / ``save_episode``, its AV1
   encoder) writes a small dataset; ``lps ingest lerobot`` reads it: same checks.

Writes benchmarks/results/lerobot_interop.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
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
    ap.add_argument("--lerobot-python", required=True)
    ap.add_argument("--store", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--vcodec", default="av1")
    args = ap.parse_args()
    out: dict = {"dataset": args.dataset, "vcodec": args.vcodec}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        export_lerobot(args.store, args.dataset, tmp / "export", vcodec=args.vcodec)
        with Store.open(args.store) as s:
            ds = s[args.dataset]
            arrays = {k: ds.read(k) for k in ("action", "proprio", "reward", "is_terminal")}
            arrays.update({f"image_{c}": ds.read(f"image_{c}") for c in ds.spec.cameras})
        np.savez(tmp / "expected.npz", **arrays)
        out["lerobot_reads_lps_export"] = side(args.lerobot_python, "read", str(tmp / "export"), str(tmp / "expected.npz"))

        written = side(args.lerobot_python, "write", str(tmp / "written"))
        exp = np.load(str(tmp / "written") + ".npz")
        r = ingest_lerobot(tmp / "written", tmp / "back.zarr", "written")
        with Store.open(tmp / "back.zarr") as s:
            ds = s["written"]
            for key, ref in (("proprio", "state"), ("action", "action"), ("reward", "reward"), ("is_terminal", "done")):
                assert np.array_equal(ds.read(key), exp[ref]), key
            frames = ds.read("image_top")
            out["lps_ingests_lerobot_written"] = {
                **written, "episodes_added": r.episodes_added, "low_dim_exact": True,
                "psnr_db": psnr(frames, exp["frames"]),
                "worst_frame_psnr_db": min(psnr(a, b) for a, b in zip(frames, exp["frames"])),
                "embodiment": ds.spec.embodiment, "fps": ds.spec.fps,
                "language": [ds.episode_meta(i)["language"] for i in range(ds.num_episodes)],
            }
    print(json.dumps(out, indent=2))
    res = ROOT / "benchmarks/results"
    res.mkdir(exist_ok=True)
    (res / "lerobot_interop.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
