"""A finished run's whole evaluation (every method x evaluation seed job, as ``lps eval`` runs
them) at this tree and at an earlier revision, in the same run on the same machine.

``lps eval`` runs its jobs one after another. Each job needs ``eval.envs`` simulator processes;
where they are started for every job, each start (a Python process, its imports, the first env)
costs several seconds of CPU per process, on top of the episodes. This benchmark times what a
user waits for: one ``evaluate()`` of the same finished run (its checkpoints, its store, its
episodes) on each side, in a fresh process per side with ``PYTHONPATH`` on that side's tree,
the sides alternating round after round. The baseline is ``--baseline-rev`` unpacked with
``git archive`` (its ``lpsdata`` and ``lpstrain``, as ``speedup.py`` does it).

Reported: each side's seconds per round and their medians, the ratio (this tree / baseline,
below 1 is faster), each job's progress-bar time (the episodes alone) and whether both sides
gave the same successes, episode by episode (they must: the same episodes).

    lps quickstart                      # a finished run to evaluate (runs/quickstart)
    python benchmarks/eval_jobs_speed.py --baseline-rev 23dd6fe --rounds 2 \\
        store=runs/quickstart/store.zarr runs_dir=runs/quickstart/runs
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from quickstart_speed import parse_bars  # noqa: E402
from speedup import revisions, unpack  # noqa: E402


def probe(manifest: str, overrides: list[str]) -> dict:
    """One side: ``evaluate()`` of the run into a fresh directory (nothing reused)."""
    from lpstrain.config import load_config
    from lpstrain.evaluate import evaluate

    import lpstrain

    cfg = load_config(manifest, overrides)
    out = tempfile.mkdtemp(prefix="lps-eval-")
    t = time.perf_counter()
    res = evaluate(cfg, out_dir=Path(out))
    wall = time.perf_counter() - t
    successes = {m: {s: r["successes"] for s, r in v["per_seed"].items()} for m, v in res["methods"].items()}
    return {"wall_s": wall, "successes": successes, "lpstrain": str(Path(lpstrain.__file__).parent)}


def run_side(tree: Path, args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.setdefault("MUJOCO_GL", "egl")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--probe", "--manifest", args.manifest, *args.overrides]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"evaluation at {tree} failed:\n{proc.stderr[-3000:]}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    if Path(res["lpstrain"]).resolve() != (tree / "lpstrain").resolve():
        raise RuntimeError(f"the probe imported lpstrain from {res['lpstrain']}, not from {tree}")
    res["job_bar_s"] = {k: v["seconds"] for k, v in parse_bars(proc.stderr).items()}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-rev", help="the earlier revision (git rev); required")
    ap.add_argument("--manifest", default=str(ROOT / "manifests" / "quickstart.yaml"),
                    help="the run's manifest (default: the quickstart's)")
    ap.add_argument("--rounds", type=int, default=2, help="evaluations per side; rounds alternate the order")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "eval_jobs_speed.json"))
    ap.add_argument("--probe", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("overrides", nargs="*", help="key=value overrides (store=..., runs_dir=..., eval.envs=...)")
    args = ap.parse_args()
    if args.probe:
        print(json.dumps(probe(args.manifest, args.overrides)))
        return
    if not args.baseline_rev:
        ap.error("--baseline-rev is required")
    rev, head, dirty = revisions(args.baseline_rev)
    sides = {"baseline": unpack(rev), "current": ROOT}
    results = {"benchmark": "eval_jobs_speed", "command": " ".join(["python", "benchmarks/eval_jobs_speed.py", *sys.argv[1:]]),
               "baseline_rev": rev, "current_rev": head, "current_uncommitted_changes": dirty,
               "machine": platform.machine(), "cpu_count": os.cpu_count(), "load_average_start": list(os.getloadavg()),
               "runs": {k: [] for k in sides}}
    for r in range(args.rounds):
        for side in (list(sides) if r % 2 == 0 else list(sides)[::-1]):
            print(f"round {r}: {side} ...", flush=True)
            res = run_side(sides[side], args)
            print(f"  {res['wall_s']:.1f} s", flush=True)
            results["runs"][side].append(res)
    med = {side: statistics.median(x["wall_s"] for x in rs) for side, rs in results["runs"].items()}
    results["median_s"] = med
    results["ratio_current_over_baseline"] = round(med["current"] / med["baseline"], 3)
    results["same_successes"] = all(x["successes"] == results["runs"]["baseline"][0]["successes"]
                                    for rs in results["runs"].values() for x in rs)
    results["load_average_end"] = list(os.getloadavg())
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2))
    print(json.dumps({k: results[k] for k in ("median_s", "ratio_current_over_baseline", "same_successes")}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
