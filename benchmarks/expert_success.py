"""Success rate of every scripted expert over N episodes (low-dim env: no cameras, the same
physics and controller as collection). Episode i uses the same seeds as `lps collect robosuite
--seed S` (env: episode_seed(S, i); expert: default_rng([that, 1])), so the rates are the
rates collection sees.

    python benchmarks/expert_success.py --episodes 50 [--tasks Lift,PickPlaceCan,NutAssemblySquare] [--robots ...]

Writes benchmarks/results/expert_success.json (merged with the pairs already there). A pair
without an expert is listed on stdout and left out of the file.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=50, help="episodes per (task, robot)")
    p.add_argument("--tasks", default="Lift,PickPlaceCan,NutAssemblySquare,TwoArmTransport", help="comma-separated tasks")
    p.add_argument("--robots", default="Panda,IIWA,UR5e,Kinova3", help="comma-separated robots")
    p.add_argument("--seed", type=int, default=0, help="base seed, as lps collect robosuite --seed")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "expert_success.json"))
    args = p.parse_args()

    from lpsdata.experts import EXPERT_TASKS, make_expert, run_episode
    from lpsdata.sim import episode_seed, make_env

    out_path = Path(args.out)
    results = json.loads(out_path.read_text()) if out_path.exists() else {}
    for task in args.tasks.split(","):
        for robot in args.robots.split(","):
            if robot not in EXPERT_TASKS.get(task, ()):
                print(f"{task:17s} {robot:8s} no scripted expert", flush=True)
                continue
            env = make_env(robot, task, cameras=())
            t0 = time.perf_counter()
            succ, lengths = [], []
            for i in range(args.episodes):
                s = episode_seed(args.seed, i)
                r = run_episode(env, make_expert(env, np.random.default_rng([s, 1])), s)
                succ.append(bool(r["success"]))
                lengths.append(r["length"])
            env.close()
            dt = time.perf_counter() - t0
            row = {
                "episodes": args.episodes, "successes": int(sum(succ)), "success_rate": float(np.mean(succ)),
                "mean_length": float(np.mean(lengths)), "min_length": int(min(lengths)),
                "max_length": int(max(lengths)), "failed_indices": [i for i, s in enumerate(succ) if not s],
                "seconds": round(dt, 1), "seed": args.seed,
            }
            results[f"{task}/{robot}"] = row
            print(f"{task:17s} {robot:8s} success {row['successes']}/{args.episodes} = {row['success_rate']:.2f}  "
                  f"length {row['mean_length']:.0f} [{row['min_length']}, {row['max_length']}]  {dt:.0f}s", flush=True)
            out_path.parent.mkdir(parents=True, exist_ok=True)
            out_path.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
