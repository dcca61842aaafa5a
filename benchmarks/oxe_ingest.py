"""OXE ingest speed and memory, side by side with a bare decode loop, in one run.

Writes a multi-shard ``fractal20220817_data`` dataset in the real TFDS layout (real feature
spec, 256x320 JPEG frames; see ``tests/oxe_fixtures.py``), then measures, each in a fresh
subprocess (so that its peak RSS is its own):

* ``decode`` (the baseline): read every record of every shard with the same CRC-checked
  framing reader and fully decode it with ``features.deserialize_example_np`` (every step,
  every feature) - what any consumer of the data must pay, with nothing written;
* ``decode_same_path``: the ingest's own decode (only the stored camera, JPEG decoded at a
  reduced DCT scale and resized to 84x84), nothing written - isolates what the writes cost;
* ``ingest``: ``lps ingest oxe`` on the same directory into a fresh store (decode, resize to
  84x84, standardize, atomic appends, index) .

Reported: frames/s of each, ingest / decode (goal >= 0.8), and the peak RSS of each phase on a
small and a 4x larger dataset (bounded memory: the peak should not grow with the dataset).

    python benchmarks/oxe_ingest.py                   # 16 shards x 6 x 100 steps, ~1 min on 2 cores
    python benchmarks/oxe_ingest.py --shards 8 --length 40 --out /tmp/small.json

``--resume`` measures instead what a re-run after a kill costs, in the same run: ``ingest``
(fresh store) against ``resume`` (a store already holding the first half of the episodes,
put there untimed by ``--episodes``; the timed run skips those and ingests the rest), both
as frames/s of the frames they add, and their ratio (goal: about 1). Writes
``benchmarks/results/oxe_ingest_resume.json`` unless ``--out`` says otherwise.

Imports happen before the clock starts in every phase. What remains fixed per ingest (reading
the TFDS metadata, creating the dataset, the statistics and the index at the end: ~0.1 s) is
visible on a small dataset: at 8 shards x 6 x 40 steps the ratio is lower.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PHASES = ("decode", "decode_same_path", "ingest")
RESUME_PHASES = ("ingest", "resume")
sys.path.insert(0, str(ROOT))


def peak_rss_mb() -> float:
    """Peak resident memory of this process. VmHWM, not ru_maxrss: ru_maxrss survives exec and
    would report the parent's peak."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def build(root: Path, shards: int, per_shard: int, length: int) -> Path:
    from tests import oxe_fixtures as fx

    feats = fx.fractal_features()
    records = [fx.fractal_episode(feats, length, i)[0] for i in range(shards * per_shard)]
    return fx.write_tfds_dataset(root, "fractal20220817_data", feats, records, [per_shard] * shards)


def phase_decode(data_dir: Path) -> dict:
    from lpsdata.sources.oxe import open_tfds_dir
    from lpsdata.sources.tfrecord import iter_tfrecord

    src = open_tfds_dir(data_dir)
    t0 = time.perf_counter()
    frames = 0
    for shard in src.shards:
        for _, record in iter_tfrecord(shard.path):
            ex = src.features.deserialize_example_np(record)
            steps = ex["steps"]
            decoded = [steps[i] for i in range(len(steps))]
            frames += len(decoded)
    return {"frames": frames, "seconds": time.perf_counter() - t0}


def phase_decode_same_path(data_dir: Path) -> dict:
    """The ingest's own decode (cameras decoded at store size, nothing written): shows what
    the writes cost on top of decoding."""
    from lpsdata.sources.oxe import Decoder, open_tfds_dir, resolve_cameras, LAYOUTS
    from lpsdata.sources.tfrecord import iter_tfrecord

    src = open_tfds_dir(data_dir)
    dec = Decoder(src, resolve_cameras(src, LAYOUTS[src.name]), (84, 84))
    t0 = time.perf_counter()
    frames = 0
    for shard in src.shards:
        for i, record in iter_tfrecord(shard.path):
            frames += dec.decode(record, f"{shard.path}#{i}").length
    return {"frames": frames, "seconds": time.perf_counter() - t0}


def phase_ingest(data_dir: Path, store: Path) -> dict:
    import lpsdata.store  # noqa: F401  (imports are not ingest time: the decode phases import first too)
    import lpsdata.stats  # noqa: F401
    import tqdm  # noqa: F401
    from lpsdata.sources.oxe import ingest_oxe

    t0 = time.perf_counter()
    r = ingest_oxe(data_dir, store, image_size=84, progress=False)
    return {"frames": r.frames_added, "seconds": time.perf_counter() - t0,
            "decode_seconds": r.read_seconds, "write_seconds": r.write_seconds}


def phase_prefill(data_dir: Path, store: Path, episodes: int) -> dict:
    from lpsdata.sources.oxe import ingest_oxe

    r = ingest_oxe(data_dir, store, image_size=84, episodes=episodes, progress=False)
    return {"frames": r.frames_added, "episodes": r.episodes_added}


def phase_resume(data_dir: Path, store: Path) -> dict:
    """The second run of an interrupted ingest: the stored episodes are skipped, the rest added."""
    import lpsdata.store  # noqa: F401
    import lpsdata.stats  # noqa: F401
    import tqdm  # noqa: F401
    from lpsdata.sources.oxe import ingest_oxe

    t0 = time.perf_counter()
    r = ingest_oxe(data_dir, store, image_size=84, progress=False)
    return {"frames": r.frames_added, "present": r.episodes_existing, "seconds": time.perf_counter() - t0}


def resume_main(args, large: Path, tmp: Path) -> dict:
    from lpsdata.sources.oxe import open_tfds_dir

    half = (open_tfds_dir(large).num_episodes or args.shards * args.per_shard) // 2
    speed: dict[str, list[float]] = {p: [] for p in RESUME_PHASES}
    for rep in range(args.repeats):
        for phase in RESUME_PHASES:
            store = tmp / f"{phase}_{rep}.zarr"
            if phase == "resume":
                run_phase("prefill", large, store, ["--episodes", str(half)])
            r = run_phase(phase, large, store)
            speed[phase].append(r["frames"] / r["seconds"])
            print(f"{phase:7s} rep {rep}: {r['frames']} frames added in {r['seconds']:.2f} s, "
                  f"{speed[phase][-1]:.0f} frames/s", file=sys.stderr)
    best = {k: max(v) for k, v in speed.items()}
    return {
        "benchmark": "oxe_ingest_resume",
        "dataset": f"fractal20220817_data layout, 256x320 JPEG, {args.shards} shards x {args.per_shard} episodes x {args.length} steps",
        "baseline": "a fresh ingest of the same directory in the same run",
        "resume_setup": f"the store holds the first {half} episodes (ingested untimed with --episodes {half})",
        "ingest_frames_per_s": round(best["ingest"], 1),
        "resume_frames_per_s": round(best["resume"], 1),
        "ratio_resume_over_ingest": round(best["resume"] / best["ingest"], 3),
        "all_frames_per_s": {k: [round(x, 1) for x in v] for k, v in speed.items()},
        "repeats": args.repeats,
        "load_average_1min_end": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        "command": "python benchmarks/oxe_ingest.py " + " ".join(sys.argv[1:]),
    }


def run_phase(phase: str, data_dir: Path, store: Path | None = None, extra: list[str] | None = None) -> dict:
    cmd = [sys.executable, __file__, "--phase", phase, "--data-dir", str(data_dir), *(extra or [])]
    if store is not None:
        cmd += ["--store", str(store)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shards", type=int, default=16, help="shards of the large dataset (the small one has a quarter)")
    ap.add_argument("--per-shard", type=int, default=6, help="episodes per shard")
    ap.add_argument("--length", type=int, default=100, help="steps per episode")
    ap.add_argument("--repeats", type=int, default=2, help="best of N for the speed numbers")
    ap.add_argument("--out", type=Path, default=None, help="result file (default benchmarks/results/oxe_ingest[_resume].json)")
    ap.add_argument("--resume", action="store_true", help="measure a resumed ingest against a fresh one (see above)")
    ap.add_argument("--phase", choices=PHASES + ("prefill", "resume"), help=argparse.SUPPRESS)
    ap.add_argument("--episodes", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--data-dir", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--store", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    name = "oxe_ingest_resume.json" if args.resume else "oxe_ingest.json"
    args.out = args.out or ROOT / "benchmarks" / "results" / name

    if args.phase:  # child process: one measurement, JSON on the last stdout line
        if args.phase == "ingest":
            res = phase_ingest(args.data_dir, args.store)
        elif args.phase == "prefill":
            res = phase_prefill(args.data_dir, args.store, args.episodes)
        elif args.phase == "resume":
            res = phase_resume(args.data_dir, args.store)
        else:
            res = (phase_decode if args.phase == "decode" else phase_decode_same_path)(args.data_dir)
        res["peak_rss_mb"] = peak_rss_mb()
        print(json.dumps(res))
        return

    load_start = os.getloadavg()[0]  # other jobs on the machine make every number noisier
    if args.resume:
        with tempfile.TemporaryDirectory(prefix="lps_oxe_resume_") as tmp:
            tmp = Path(tmp)
            result = resume_main(args, build(tmp / "large", args.shards, args.per_shard, args.length), tmp)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result, indent=2))
        return
    with tempfile.TemporaryDirectory(prefix="lps_oxe_bench_") as tmp:
        tmp = Path(tmp)
        small_shards = max(1, args.shards // 4)
        t0 = time.perf_counter()
        large = build(tmp / "large", args.shards, args.per_shard, args.length)
        small = build(tmp / "small", small_shards, args.per_shard, args.length)
        print(f"built datasets in {time.perf_counter() - t0:.1f}s", file=sys.stderr)
        dataset_mb = {k: sum(p.stat().st_size for p in d.glob("*.tfrecord-*")) / 2**20 for k, d in (("small", small), ("large", large))}

        speed = {p: [] for p in PHASES}
        peak = {}
        split: list[dict] = []
        for rep in range(args.repeats):
            for phase in PHASES:  # interleaved: drift hits all alike
                store = tmp / f"store_{rep}.zarr" if phase == "ingest" else None
                r = run_phase(phase, large, store)
                speed[phase].append(r["frames"] / r["seconds"])
                if phase == "ingest":
                    split.append({k: round(r[k] / r["frames"] * 1000, 3) for k in ("seconds", "decode_seconds", "write_seconds")})
                peak[f"{phase}_large"] = max(peak.get(f"{phase}_large", 0.0), r["peak_rss_mb"])
                print(f"{phase:7s} large rep {rep}: {r['frames']} frames, {speed[phase][-1]:.0f} frames/s, "
                      f"peak RSS {r['peak_rss_mb']:.0f} MB", file=sys.stderr)
        for phase in ("decode", "ingest"):
            r = run_phase(phase, small, tmp / "store_small.zarr" if phase == "ingest" else None)
            peak[f"{phase}_small"] = r["peak_rss_mb"]

    best = {k: max(v) for k, v in speed.items()}
    result = {
        "benchmark": "oxe_ingest",
        "dataset": f"fractal20220817_data layout, 256x320 JPEG, {args.shards} shards x {args.per_shard} episodes x {args.length} steps",
        "baseline": "bare loop: CRC-checked record read + features.deserialize_example_np of every step (nothing written)",
        "decode_frames_per_s": round(best["decode"], 1),
        "ingest_frames_per_s": round(best["ingest"], 1),
        "ratio_ingest_over_decode": round(best["ingest"] / best["decode"], 3),
        "same_path_decode_frames_per_s": round(best["decode_same_path"], 1),
        "ratio_ingest_over_same_path_decode": round(best["ingest"] / best["decode_same_path"], 3),
        "note": "the ingest decodes only the camera it stores, JPEG at a reduced DCT scale, then resizes to "
                "84x84; decode_same_path is exactly that decode and resize, without standardization or writes",
        "goal_ratio": 0.8,
        "ingest_ms_per_frame_split": split[int(np.argmax(speed["ingest"]))] | {
            "_meaning": "seconds: wall; decode_seconds: read+decode+standardize (main thread); "
                        "write_seconds: Dataset.append_episode (writer thread, overlapping)"},
        "peak_rss_mb": {k: round(v, 1) for k, v in sorted(peak.items())},
        "dataset_mb": {k: round(v, 1) for k, v in dataset_mb.items()},
        "small_dataset_shards": small_shards,
        "repeats": args.repeats,
        "load_average_1min_start_end": [round(load_start, 2), round(os.getloadavg()[0], 2)],
        "cpus": os.cpu_count(),
        "command": "python benchmarks/oxe_ingest.py " + " ".join(sys.argv[1:]),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
