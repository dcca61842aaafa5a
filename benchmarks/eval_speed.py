"""Evaluation throughput: BC episodes per minute of today's rollout loop against its floor, the
simulator step plus rendering alone for the same episodes, in the same run.

Three loops over the same episode seeds, interleaved episode by episode so that all three see
the same machine load:

* ``rollout``: :func:`lpstrain.policy.rollout.run_episode` with the plain BC planner of a
  ``small`` policy (random weights: a policy that never succeeds runs every episode to the
  horizon, so every loop does the same number of steps), two 84 px cameras;
* ``sim+render``: the same env reset with the same seeds and stepped with zero actions for the
  same number of steps, rendering the same cameras (the floor of any evaluation of an image
  policy in this simulator);
* ``sim``: the same without cameras (what the physics alone costs).

    python benchmarks/eval_speed.py [--episodes 3] [--steps 400] [--threads 1]

Reports episodes/min of each, ``rollout / floor`` (1.0 would be a free policy) and where the
rollout's time goes (policy calls vs env steps).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpsdata.sim import EVAL_HORIZON, episode_seed, make_env  # noqa: E402
from lpsdata.stats import Normalizer  # noqa: E402
from lpstrain.config import load_config  # noqa: E402
from lpstrain.policy.model import DiffusionPolicy  # noqa: E402
from lpstrain.policy.rollout import policy_planner, run_episode  # noqa: E402

CAMS = ["agentview", "robot0_eye_in_hand"]


def make_policy(preset: str, proprio_dim: int) -> DiffusionPolicy:
    cfg = load_config(None, [f"preset={preset}"]).policy
    an = Normalizer({"min": [-1.0] * 7, "max": [1.0] * 7}, "minmax")
    pn = Normalizer({"min": [-1.0] * proprio_dim, "max": [1.0] * proprio_dim}, "minmax")
    return DiffusionPolicy(cfg, CAMS, 7, an, proprio_dim, pn).eval()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--steps", type=int, default=EVAL_HORIZON["Lift"], help="steps per episode (the Lift horizon)")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--robot", default="Panda")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "eval_speed.json"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    env = make_env(args.robot, "Lift", cameras=CAMS, image_size=84, seed=args.seed, horizon=args.steps)
    bare = make_env(args.robot, "Lift", cameras=[], seed=args.seed, horizon=args.steps)
    policy = make_policy(args.preset, env.proprio_dim)
    planner = policy_planner(policy)
    policy_s = [0.0]

    def timed_planner(history, gen):
        t = time.perf_counter()
        with torch.no_grad():
            out = planner(history, gen)
        policy_s[0] += time.perf_counter() - t
        return out

    zero = np.zeros(7, np.float32)
    times = {"rollout": [], "sim+render": [], "sim": []}
    steps = {"rollout": [], "sim+render": [], "sim": []}
    for i in range(args.episodes):
        s = episode_seed(args.seed, i)
        t = time.perf_counter()
        res = run_episode(env, timed_planner, policy.obs_horizon, s, args.steps, torch.Generator().manual_seed(s))
        times["rollout"].append(time.perf_counter() - t)
        steps["rollout"].append(res["length"])
        for name, e in (("sim+render", env), ("sim", bare)):
            t = time.perf_counter()
            e.reset(seed=s)
            for _ in range(res["length"]):
                e.step(zero)
            times[name].append(time.perf_counter() - t)
            steps[name].append(res["length"])
        print(f"episode {i}: " + ", ".join(f"{k} {v[-1]:.1f} s" for k, v in times.items()), file=sys.stderr, flush=True)
    env.close()
    bare.close()
    out = {"benchmark": "eval_speed", "preset": args.preset, "robot": args.robot, "steps": args.steps,
           "episodes": args.episodes, "threads": args.threads, "torch": torch.__version__,
           "load_average": list(os.getloadavg()), "loops": {}}
    for k in times:
        total = sum(times[k])
        out["loops"][k] = {"episodes_per_min": 60.0 * args.episodes / total, "s_per_episode": total / args.episodes,
                           "steps_per_s": sum(steps[k]) / total}
    out["rollout_over_floor"] = sum(times["rollout"]) / sum(times["sim+render"])
    out["rollout_policy_share"] = policy_s[0] / sum(times["rollout"])
    out["render_share_of_floor"] = 1.0 - sum(times["sim"]) / sum(times["sim+render"])
    print(json.dumps(out, indent=2))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
