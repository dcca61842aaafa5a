"""Which plans does the value prefer? A diagnostic of trained LPS checkpoints on expert frames.

On frames of the target dataset's demos: filter the world model over the 4 frames before t
(as the value's training does), sample B plans from the policy at t, score them with the value,
and compare every plan with the demo's own next actions. A value that steers towards the expert
gives high scores to plans near the expert's actions (negative correlation of score with that
distance, chosen plan nearer than the average plan); one that is fooled picks outliers.

    python benchmarks/steering_choice.py runs/lift_sim_cpu_30 --store data/lift_sim.zarr \\
        [--value runs/lift_sim_cpu_30/value] [--episodes 30] [--plans 16] [--horizon 8]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from lpsdata.store import Store
from lpstrain.policy.model import load_policy
from lpstrain.steering import Steering
from lpstrain.value.model import load_value
from lpstrain.world_model.model import load_world_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="experiment run directory with policy/, finetune/ and value/")
    ap.add_argument("--store", required=True)
    ap.add_argument("--dataset", default="Lift_Panda")
    ap.add_argument("--value", help="value run directory (default: RUN/value)")
    ap.add_argument("--episodes", type=int, default=30, help="draw decisions from the first N episodes")
    ap.add_argument("--decisions", type=int, default=12, help="episodes sampled")
    ap.add_argument("--plans", type=int, default=16)
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="JSON results (default: print only)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    run = Path(args.run)
    policy = load_policy(run / "policy")
    wm, info = load_world_model(run / "finetune")
    value, vinfo = load_value(args.value or run / "value")
    context = vinfo["meta"].get("context", 4)
    steer = Steering(wm, info["normalizer"], policy, value, num_plans=args.plans, horizon=args.horizon, context=context,
                     generator=torch.Generator().manual_seed(args.seed))
    rng = np.random.default_rng(args.seed)
    rows = []
    with Store.open(args.store) as s:
        ds = s[args.dataset]
        cam = f"image_{wm.camera}"
        for e in rng.choice(args.episodes, min(args.decisions, args.episodes), replace=False):
            a, b = ds.episode_bounds(int(e))
            for t in range(a + context, b - 2 * args.horizon, 15):
                frames, acts = ds.array(cam)[t - context + 1 : t + 1], ds.array("action")[t - context : t]
                steer.reset()
                for i in range(context):
                    steer.observe(frames[i], None if i == 0 else acts[i])
                obs = {f"image_{c}": ds.array(f"image_{c}")[t - policy.obs_horizon + 1 : t + 1] for c in policy.cameras}
                if policy.uses_proprio:
                    obs["proprio"] = ds.array("proprio")[t - policy.obs_horizon + 1 : t + 1]
                d = steer.plan(obs)
                expert = ds.array("action")[t : t + args.horizon]
                dist = np.abs(d.plans - expert[None]).mean((1, 2))
                rot = np.abs(d.plans[:, :, 3:6]).mean((1, 2)) if d.plans.shape[-1] >= 6 else np.zeros(len(dist))
                rows.append({"corr_score_distance": float(np.corrcoef(d.scores, dist)[0, 1]),
                             "corr_score_rotation": float(np.corrcoef(d.scores, rot)[0, 1]),
                             "chosen_distance_over_mean": float(dist[d.best] / dist.mean()),
                             "chosen_rotation_over_mean": float(rot[d.best] / max(rot.mean(), 1e-9)),
                             "score_std": float(d.scores.std())})
    summary = {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0]}
    res = {"run": str(run), "value": str(args.value or run / "value"), "decisions": len(rows), "plans": args.plans,
           "horizon": args.horizon, "context": context, "mean": summary}
    print(json.dumps(res, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
