"""Speed of ``lps flow compute`` end to end against a bare OpenCV loop, in one run.

Workload: a store of E episodes x T frames at S px whose frames pan and turn over real
photographs (so DIS does real work). Measured on the same frames:

* ``bare``: one ``cv2.DISOpticalFlow`` object, ``calc`` over every consecutive pair of every
  episode, grayscale frames already in memory (nothing read, converted or written) - the
  fastest anyone can call the same OpenCV routine;
* ``bare+gray``: the same with the RGB -> gray conversion in the loop (for information);
* ``compute_flow(workers=1)`` and ``compute_flow(workers=2)``: the real stage on a fresh copy of
  the store - open, read the images, convert, compute, encode float16, write, commit per episode.

Each is run ``--repeat`` times interleaved and the best time is kept (other processes share
the machine; the 1-minute load average is recorded, and CPU seconds per frame too, which other
processes disturb far less than wall time). Rates are frames of the store per second. Goals: workers=1 >= 0.85 x bare, and
workers=2 >= 1.6 x workers=1. Results: stdout and ``benchmarks/results/flow_speed.json``.

    python benchmarks/flow_speed.py                 # sizes 84 and 128, 20000 frames, ~8 min on 2 cores
    python benchmarks/flow_speed.py --sizes 84 --episodes 60

The default workload (200 episodes x 100 frames, the size of a small pretraining dataset) runs for
10-30 s per configuration; at 6000 frames (2-3 s) the pool's start-up (spawning two interpreters,
about 0.3 s) is a visible part of the 2-worker time.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# Light imports only at the top: spawned workers re-import this script as their main module.
from lpsdata.flow import METHODS, compute_flow, resolve_method, to_gray  # noqa: E402


def photographs() -> list[np.ndarray]:
    import matplotlib

    paths = [Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"]
    try:
        import robosuite

        tex = Path(robosuite.__file__).parent / "models" / "assets" / "textures"
        paths += [tex / f"{n}.png" for n in ("brass-ambra", "ceramic", "lemon", "red-wood", "white-bricks", "wood-tiles")]
    except ImportError:
        pass
    return [cv2.imread(str(p))[..., ::-1].copy() for p in paths if p.exists()]


def pan_episode(photo: np.ndarray, T: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """``(T, size, size, 3)`` uint8: a virtual camera drifting and turning over ``photo``."""
    H, W = photo.shape[:2]
    s = 0.6 * min(H, W) / size  # photo pixels per frame pixel
    cx, cy = W / 2, H / 2
    v = rng.uniform(-1.5, 1.5, 2) * s
    w = np.deg2rad(rng.uniform(-0.5, 0.5))
    frames, ang = [], 0.0
    for t in range(T):
        c, si = np.cos(ang) * s, np.sin(ang) * s
        # frame pixel (x, y) -> photo: rotate/scale about the frame centre, then the camera centre
        M = np.array([[c, -si, cx - c * size / 2 + si * size / 2], [si, c, cy - si * size / 2 - c * size / 2]])
        frames.append(cv2.warpAffine(photo, M, (size, size), flags=cv2.INTER_AREA | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT))
        cx, cy, ang = cx + v[0], cy + v[1], ang + w
        if not (0.25 * W < cx < 0.75 * W):
            v[0] = -v[0]
        if not (0.25 * H < cy < 0.75 * H):
            v[1] = -v[1]
    return np.stack(frames)


def make_workload(path: Path, size: int, episodes: int, length: int, seed: int) -> list[np.ndarray]:
    from lpsdata.schema import DatasetSpec, Episode
    from lpsdata.store import Store

    rng = np.random.default_rng(seed)
    photos = photographs()
    spec = DatasetSpec(name="pan", source="benchmark", embodiment="camera", task="pan", fps=20.0,
                       cameras=["main"], image_size=(size, size))
    eps = []
    with Store.open(path, mode="a", create=True) as s:
        ds = s.create_dataset(spec)
        for e in range(episodes):
            frames = pan_episode(photos[e % len(photos)], length, size, rng)
            ds.append_episode(Episode(source_id=f"pan-{e}", images={"main": frames}, reward=np.zeros(length, np.float32)))
            eps.append(frames)
    return eps


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (the pool's workers)."""
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def bare_loop(episodes: list[np.ndarray], preset: int, gray_in_loop: bool) -> tuple[float, float]:
    """(wall s, CPU s) of the bare OpenCV loop."""
    d = cv2.DISOpticalFlow_create(preset)
    grays = None if gray_in_loop else [[to_gray(f) for f in ep] for ep in episodes]
    c0, t0 = cpu_seconds(), time.perf_counter()
    for i, ep in enumerate(episodes):
        g = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in ep] if gray_in_loop else grays[i]
        for t in range(len(g) - 1):
            d.calc(g[t], g[t + 1], None)
    return time.perf_counter() - t0, cpu_seconds() - c0


def stage(pristine: Path, work: Path, method: str, workers: int) -> tuple[float, float]:
    """(wall s, CPU s) of the real stage on a fresh copy of the store."""
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(pristine, work)
    c0, t0 = cpu_seconds(), time.perf_counter()
    compute_flow(work, method=method, workers=workers, progress=False)
    return time.perf_counter() - t0, cpu_seconds() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[84, 128])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--length", type=int, default=100)
    ap.add_argument("--method", default="dis-medium", choices=[m for m in METHODS if m.startswith("dis-")])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "flow_speed.json"))
    args = ap.parse_args()

    from lpsdata.flow import read_flow
    from lpsdata.store import Store

    resolve_method(args.method)
    preset = {"dis-ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST, "dis-fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
              "dis-medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}[args.method]
    cv2.setNumThreads(1)  # the stage computes single-threaded; the baseline does the same
    results = []
    with tempfile.TemporaryDirectory(prefix="lps-flow-speed-") as tmp:
        for size in args.sizes:
            pristine = Path(tmp) / f"pristine{size}.zarr"
            eps = make_workload(pristine, size, args.episodes, args.length, args.seed)
            n = sum(len(e) for e in eps)
            times: dict[str, list[float]] = {"bare": [], "bare+gray": [], "workers=1": [], "workers=2": []}
            cpu: dict[str, list[float]] = {k: [] for k in times}
            load0 = os.getloadavg()[0]
            for _ in range(args.repeat):
                for name, run in (
                    ("bare", lambda: bare_loop(eps, preset, gray_in_loop=False)),
                    ("bare+gray", lambda: bare_loop(eps, preset, gray_in_loop=True)),
                    ("workers=1", lambda: stage(pristine, Path(tmp) / "w1.zarr", args.method, 1)),
                    ("workers=2", lambda: stage(pristine, Path(tmp) / "w2.zarr", args.method, 2)),
                ):
                    wall, c = run()
                    times[name].append(wall)
                    cpu[name].append(c)
            best = {k: min(v) for k, v in times.items()}
            fps = {k: n / v for k, v in best.items()}
            cpu_ms = {k: 1e3 * min(v) / n for k, v in cpu.items()}
            # the stage's output is right: compare with the bare loop's flow on one episode
            with Store.open(Path(tmp) / "w2.zarr") as s:
                stored = read_flow(s["pan"], "main", 0, len(eps[0]))
            d = cv2.DISOpticalFlow_create(preset)
            g = [to_gray(f) for f in eps[0]]
            direct = np.stack([d.calc(g[t], g[t + 1], None) for t in range(len(g) - 1)])
            r = {
                "size": size, "frames": n, "episodes": args.episodes, "method": args.method,
                "seconds_best": best, "seconds_all": times, "frames_per_s": fps,
                "ratio_workers1_vs_bare": fps["workers=1"] / fps["bare"],
                "ratio_workers1_vs_bare_gray": fps["workers=1"] / fps["bare+gray"],
                "speedup_workers2_vs_workers1": fps["workers=2"] / fps["workers=1"],
                "cpu_ms_per_frame": cpu_ms,
                "load_average_1min": [load0, os.getloadavg()[0]],
                "max_abs_diff_vs_bare_px": float(np.abs(stored[:-1] - direct).max()),
                "store_bytes_per_flow_frame": None,
            }
            with Store.open(Path(tmp) / "w2.zarr") as s:
                r["store_bytes_per_flow_frame"] = s["pan"].nbytes_on_disk("flow_main") / n
            results.append(r)
            print(f"{size}px, {n} frames, {args.method}: " + ", ".join(f"{k} {v:.0f} frames/s" for k, v in fps.items()))
            print(f"  workers=1 / bare = {r['ratio_workers1_vs_bare']:.2f} (goal >= 0.85; vs bare+gray {r['ratio_workers1_vs_bare_gray']:.2f}); "
                  f"workers=2 / workers=1 = {r['speedup_workers2_vs_workers1']:.2f} (goal >= 1.6); "
                  f"max |stored - bare| {r['max_abs_diff_vs_bare_px']:.4f} px; {r['store_bytes_per_flow_frame']:.0f} B/frame on disk")
            print("  CPU ms/frame: " + ", ".join(f"{k} {v:.3f}" for k, v in cpu_ms.items())
                  + f"; load average {load0:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
            shutil.rmtree(pristine)
    out = {"benchmark": "flow_speed", "opencv": cv2.__version__, "cpus": os.cpu_count(), "repeat": args.repeat, "results": results}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
