"""Success rate of every scripted expert over N episodes (low-dim env: no cameras, the same
physics and controller as collection). Episode i uses the same seeds as `lps collect robosuite
--seed S` (env: episode_seed(S, i); expert: default_rng([that, 1])), so the rates are the
rates collection sees.

    python benchmarks/expert_success.py --episodes 50 [--tasks Lift,PickPlaceCan,NutAssemblySquare] [--robots ...]

Writes benchmarks/results/expert_success.json (merged with the pairs already there), rewritten
after every episode so that a killed run keeps what it measured. Each row lists the episodes
(seed, success, steps; for TwoArmTransport also which half of the task was done: the trash in
the trash bin, the hammer in the target bin). A pair without an expert is listed on stdout and
left out of the file.

    python benchmarks/expert_success.py --tasks TwoArmTransport --robots Panda \
        --out benchmarks/results/expert_transport.json

A long run split over processes (--first, each its own --out) is joined afterwards:

    python benchmarks/expert_success.py --merge part0.json part25.json --out benchmarks/results/expert_transport.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def summarize(episodes: list[dict], horizon: int, seed: int, seconds: float) -> dict:
    """One (task, robot) row from its episodes."""
    succ = [e["success"] for e in episodes]
    lengths = [e["steps"] for e in episodes]
    return {
        "episodes": len(succ), "successes": int(sum(succ)), "success_rate": float(np.mean(succ)),
        "mean_length": float(np.mean(lengths)), "min_length": int(min(lengths)),
        "max_length": int(max(lengths)), "failed_indices": [e["index"] for e in episodes if not e["success"]],
        "horizon": horizon, "seconds": round(seconds, 1), "seed": seed, "per_episode": episodes,
    }


def merge(parts: list[str], out_path: Path) -> None:
    """Join the rows of split runs (the same pairs, other episode indices) into ``out_path``."""
    rows: dict[str, list[dict]] = {}
    for part in parts:
        for key, row in json.loads(Path(part).read_text()).items():
            rows.setdefault(key, []).append(row)
    results = json.loads(out_path.read_text()) if out_path.exists() else {}
    for key, rs in rows.items():
        if len({(r["horizon"], r["seed"]) for r in rs}) > 1:
            raise SystemExit(f"{key}: the parts differ in horizon or base seed, they cannot be joined")
        episodes = sorted({e["index"]: e for r in rs for e in r["per_episode"]}.values(), key=lambda e: e["index"])
        grip = {"gripper": rs[0]["gripper"]} if "gripper" in rs[0] else {}
        results[key] = {**grip, **summarize(episodes, rs[0]["horizon"], rs[0]["seed"], sum(r["seconds"] for r in rs))}
        row = results[key]
        print(f"{key}: success {row['successes']}/{row['episodes']} = {row['success_rate']:.2f}", flush=True)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(results, indent=2))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=50, help="episodes per (task, robot)")
    p.add_argument("--tasks", default="Lift,PickPlaceCan,NutAssemblySquare,TwoArmTransport", help="comma-separated tasks")
    p.add_argument("--robots", default="Panda,IIWA,UR5e,Kinova3", help="comma-separated robots")
    p.add_argument("--seed", type=int, default=0, help="base seed, as lps collect robosuite --seed")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "expert_success.json"))
    p.add_argument("--first", type=int, default=0, help="first episode index (to split a long run)")
    p.add_argument("--verbose", action="store_true", help="print every episode")
    p.add_argument("--merge", nargs="+", metavar="PART", help="join the result files of a split run into --out, run nothing")
    args = p.parse_args()
    if args.merge:
        merge(args.merge, Path(args.out))
        return

    from lpsdata.experts import EXPERT_TASKS, expert_gripper, make_expert, run_episode
    from lpsdata.sim import episode_seed, make_env

    out_path = Path(args.out)
    results = json.loads(out_path.read_text()) if out_path.exists() else {}
    for task in args.tasks.split(","):
        for robot in args.robots.split(","):
            if robot not in EXPERT_TASKS.get(task, ()):
                print(f"{task:17s} {robot:8s} no scripted expert", flush=True)
                continue
            env = make_env(robot, task, cameras=(), gripper=expert_gripper(task, robot))
            t0 = time.perf_counter()
            episodes = []
            for i in range(args.first, args.first + args.episodes):
                s = episode_seed(args.seed, i)
                r = run_episode(env, make_expert(env, np.random.default_rng([s, 1])), s)
                ep = {"index": i, "seed": int(s), "success": bool(r["success"]), "steps": r["length"]}
                if task == "TwoArmTransport":  # which half of the task was done
                    tr = env.raw.transport
                    ep.update(trash_in_trash_bin=bool(tr.trash_in_trash_bin),
                              hammer_in_target_bin=bool(tr.payload_in_target_bin),
                              hammer_pos=[round(float(v), 3) for v in tr.payload_pos])
                episodes.append(ep)
                dt = time.perf_counter() - t0
                row = {"gripper": env.gripper, **summarize(episodes, env.horizon, args.seed, dt)}
                results[f"{task}/{robot}"] = row
                out_path.parent.mkdir(parents=True, exist_ok=True)
                out_path.write_text(json.dumps(results, indent=2))
                if args.verbose:
                    print(f"  episode {i}: {'success' if ep['success'] else 'failure'} in {r['length']} steps", flush=True)
            env.close()
            print(f"{task:17s} {robot:8s} success {row['successes']}/{row['episodes']} = {row['success_rate']:.2f}  "
                  f"length {row['mean_length']:.0f} [{row['min_length']}, {row['max_length']}]  {dt:.0f}s", flush=True)


if __name__ == "__main__":
    main()
