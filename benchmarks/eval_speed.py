"""Evaluation throughput: BC episodes per minute of the rollout loop against the same loop
rendering every frame (as it did before it rendered only the frames the policy reads) and
against the simulator alone, for the same episodes, in the same run.

Four loops over the same episode seeds, interleaved episode by episode so that all see the same
machine load:

* ``rollout``: :func:`lpstrain.policy.rollout.run_episode` with the plain BC planner of a
  ``small`` policy (random weights: a policy that never succeeds runs every episode to the
  horizon, so every loop does the same number of steps), two 84 px cameras, rendered only on
  the frames a decision reads;
* ``rollout_every_frame``: the same episodes with both cameras rendered on every frame (the
  baseline);
* ``sim+render``: the same env reset with the same seeds and stepped with zero actions for the
  same number of steps, rendering both cameras every step;
* ``sim``: the same without cameras (what the physics alone costs: the floor of a loop that
  renders only what it reads is between the two).

    python benchmarks/eval_speed.py [--episodes 3] [--steps 400] [--threads 1]

Reports episodes/min of each, ``rollout_speedup_vs_every_frame``, ``rollout / sim+render`` and
where the rollout's time goes (policy calls vs env steps).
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
    loops = ("rollout", "rollout_every_frame", "sim+render", "sim")
    times = {k: [] for k in loops}
    steps = {k: [] for k in loops}
    policy_by_loop = {"rollout": 0.0, "rollout_every_frame": 0.0}
    for i in range(args.episodes):
        s = episode_seed(args.seed, i)
        for name in ("rollout", "rollout_every_frame"):
            # every_frame: an observer that reads every camera on every frame makes the loop render
            # them all, as it did before it rendered only the frames the policy reads
            observer = (lambda obs, action: None) if name == "rollout_every_frame" else None
            before = policy_s[0]
            t = time.perf_counter()
            res = run_episode(env, timed_planner, policy.obs_horizon, s, args.steps, torch.Generator().manual_seed(s),
                              observer=observer)
            times[name].append(time.perf_counter() - t)
            steps[name].append(res["length"])
            policy_by_loop[name] += policy_s[0] - before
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
    out["rollout_speedup_vs_every_frame"] = sum(times["rollout_every_frame"]) / sum(times["rollout"])
    out["rollout_over_floor"] = sum(times["rollout"]) / sum(times["sim+render"])
    out["rollout_policy_share"] = policy_by_loop["rollout"] / sum(times["rollout"])
    out["render_share_of_floor"] = 1.0 - sum(times["sim"]) / sum(times["sim+render"])
    print(json.dumps(out, indent=2))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
