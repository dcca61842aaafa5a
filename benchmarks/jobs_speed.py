"""Training throughput of `lps experiment --jobs N` against one job, in the same run.

A grid's time is mostly its training stages. One job trains one run at a time with every core
(torch threads = cores); ``--jobs N`` trains N runs side by side, each at cores / N threads.
This times both on the probes of ``benchmarks/speedup.py`` (the `small` diffusion policy at
``manifests/lift_sim_cpu.yaml``'s batch of 32 windows, two 84 px cameras; its world model at
batch 8 x 16), float32:

* **one job**: one probe process at ``--cores`` threads, its train steps per second;
* **N jobs**: N probe processes at ``--cores / N`` threads started together, the sum of their
  steps per second (each timed over its own steps, all running at once).

The two alternate, round after round, so that both meet the same machine load. Reported per
stage: the medians and their ratio (N jobs / one job, above 1 is more training per second).

    python benchmarks/jobs_speed.py --jobs 2 --rounds 3 --steps 8
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BATCH = {"policy": 32, "world_model": 8}  # lift_sim_cpu.yaml's policy.batch_size, finetune.batch_size


def start_probe(stage: str, steps: int, threads: int) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS=str(threads))
    cmd = [sys.executable, str(ROOT / "benchmarks" / "speedup.py"), "--probe", stage, "--steps", str(steps),
           "--threads", str(threads), "--batch", str(BATCH[stage]), "--no-amp"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def steps_per_s(procs: list[subprocess.Popen]) -> float:
    """The summed train steps per second of probes that ran side by side."""
    total = 0.0
    for p in procs:
        out, _ = p.communicate()
        if p.returncode:
            raise SystemExit(f"a probe failed (exit {p.returncode})")
        wall = json.loads(out.strip().splitlines()[-1])["wall_s"]
        total += len(wall) / sum(wall)
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2, help="runs side by side (lps experiment --jobs)")
    ap.add_argument("--cores", type=int, default=os.cpu_count() or 1, help="cores one job uses (its torch threads)")
    ap.add_argument("--stages", default="policy,world_model", help="comma list of policy, world_model")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=8, help="timed steps per probe (after one warm-up step)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "jobs_speed.json"))
    args = ap.parse_args()
    threads = max(1, args.cores // args.jobs)
    report = {"command": "python benchmarks/jobs_speed.py " + " ".join(sys.argv[1:]), "machine": platform.machine(),
              "cores": args.cores, "jobs": args.jobs, "threads_per_job": threads, "steps_per_probe": args.steps,
              "rounds": args.rounds, "load_average_start": list(os.getloadavg()), "stages": {}}
    for stage in args.stages.split(","):
        one, many = [], []
        for r in range(args.rounds):
            for side in (("one", "many") if r % 2 == 0 else ("many", "one")):
                t = time.perf_counter()
                if side == "one":
                    one.append(steps_per_s([start_probe(stage, args.steps, args.cores)]))
                else:
                    many.append(steps_per_s([start_probe(stage, args.steps, threads) for _ in range(args.jobs)]))
                print(f"{stage} round {r} {side}: {(one if side == 'one' else many)[-1]:.2f} steps/s "
                      f"({time.perf_counter() - t:.0f} s)", flush=True)
        report["stages"][stage] = {
            "batch": BATCH[stage], "one_job_steps_per_s": one, f"{args.jobs}_jobs_steps_per_s": many,
            "ratio": round(statistics.median(many) / statistics.median(one), 3)}
        print(f"{stage}: {args.jobs} jobs at {threads} thread(s) / one job at {args.cores}: "
              f"{report['stages'][stage]['ratio']}x the training steps per second", flush=True)
    report["load_average_end"] = list(os.getloadavg())
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
