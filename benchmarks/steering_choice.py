"""Which plans does the value prefer? A diagnostic of trained LPS checkpoints on expert frames.

On frames of the target dataset's demos: filter the world model over the 4 frames before t
(as the value's training does), sample B plans from the policy at t, score them with the value,
and compare every plan with the demo's own next actions. A value that steers towards the expert
gives high scores to plans near the expert's actions (negative correlation of score with that
distance, chosen plan nearer than the average plan); one that is fooled picks outliers.

The same plans are also ranked by two scores that need no value (see ``world_model_scores``):
the imagined states' similarity to the expert branch, which tells whether the world model
itself tells plans apart, and the world model's reward head; and by ``consensus``, which needs
neither the world model nor the value (``lpstrain.steering.consensus_scores``: the plan nearest
the others, the sampled plans' mode; the ``consensus`` evaluation method), a selection rule a
value has to beat to be worth its imagination.
``chosen_minus_mean_plan`` is the signed per-dimension bias of the value's choice against the
average plan (for Lift's OSC actions: x, y, z, three rotations, gripper), beside the demo's own
bias; ``plan_spread`` is how much the sampled plans differ per dimension (their standard
deviation across the B plans, averaged over the plan's steps and the decisions).

    python benchmarks/steering_choice.py runs/lift_sim_cpu_30 --store data/lift_sim.zarr \\
        [--value runs/lift_sim_cpu_30/value] [--episodes 30] [--plans 16] [--horizon 8]

A grid with training seeds keeps each seed's runs in ``<stage>/seed<k>/``: ``--train-seed k``
reads those (the policy, finetuned world model and value of training seed k).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from lpsdata.store import Store
from lpstrain.steering import Steering, consensus_scores
from lpstrain.training import load_checkpoint


@torch.no_grad()
def world_model_scores(steer: Steering, plans: np.ndarray, expert: np.ndarray) -> dict[str, np.ndarray]:
    """Two scores that need no value function, for comparison with the value's:

    ``similarity``: the mean cosine of each plan's imagined states to the states the demo's own
    actions imagine from the same start (what the penalty of Algorithm 1 measures; it needs the
    expert's actions, so it is a bound on what a value can learn from this world model, not a
    planner). ``reward``: the world model's predicted rewards, weighted as the value's scores."""
    wm, B = steer.wm, len(plans)
    acts = torch.as_tensor(np.concatenate([plans, expert[None]]), dtype=torch.float32)
    start = {k: v.expand(B + 1, *v.shape[1:]) for k, v in steer.state.items()}
    feat = wm.feature(wm.imagine(start, steer.normalizer.normalize(acts).clamp(-1, 1), sample=False)).float()
    sim = torch.nn.functional.cosine_similarity(feat[:B], feat[B:], dim=-1).mean(-1)
    reward = (wm.reward(feat[:B]) * steer.weights).sum(-1)
    return {"similarity": sim.numpy(), "reward": reward.numpy()}


def diagnose(policy_dir, wm_dir, value_dir, store, dataset: str = "Lift_Panda", episodes: int = 30, decisions: int = 12,
             plans: int = 16, horizon: int = 8, seed: int = 0) -> dict:
    """The diagnosis of one (policy, finetuned world model, value) on ``dataset``'s demos: per
    scorer (the value, the two scores of :func:`world_model_scores` and consensus's),
    the mean over decisions of the chosen plan's distance from the demo over the average plan's,
    and of the correlation of score with that distance; the signed bias of the value's choice."""
    policy = load_checkpoint(policy_dir, "policy").model
    loaded_wm = load_checkpoint(wm_dir, "world_model")
    loaded_value = load_checkpoint(value_dir, "value")
    wm = loaded_wm.model
    context = loaded_value.meta.get("context", 4)
    steer = Steering(wm, loaded_wm.normalizer, policy, loaded_value.model, num_plans=plans, horizon=horizon, context=context,
                     generator=torch.Generator().manual_seed(seed))
    rng = np.random.default_rng(seed)
    rows, chosen_dev, expert_dev, spread = [], [], [], []
    with Store.open(store) as s:
        ds = s[dataset]
        for e in rng.choice(episodes, min(decisions, episodes), replace=False):
            a, b = ds.episode_bounds(int(e))
            for t in range(a + context, b - 2 * horizon, 15):
                frames = {c: ds.array(f"image_{c}")[t - context + 1 : t + 1] for c in wm.cameras}
                acts = ds.array("action")[t - context : t]
                steer.reset()
                for i in range(context):
                    steer.observe({c: f[i] for c, f in frames.items()}, None if i == 0 else acts[i])
                obs = {f"image_{c}": ds.array(f"image_{c}")[t - policy.obs_horizon + 1 : t + 1] for c in policy.cameras}
                if policy.uses_proprio:
                    obs["proprio"] = ds.array("proprio")[t - policy.obs_horizon + 1 : t + 1]
                d = steer.plan(obs)
                expert = ds.array("action")[t : t + horizon]
                scorers = {"value": d.scores, **world_model_scores(steer, d.plans, expert),
                           "consensus": consensus_scores(torch.as_tensor(d.plans)).numpy()}
                dist = np.abs(d.plans - expert[None]).mean((1, 2))
                row = {}
                for name, score in scorers.items():
                    best = int(np.argmax(score))
                    row[f"{name}/chosen_distance_over_mean"] = float(dist[best] / dist.mean())
                    row[f"{name}/corr_score_distance"] = float(np.corrcoef(score, dist)[0, 1])
                rows.append(row)
                chosen_dev.append((d.plans[d.best] - d.plans.mean(0)).mean(0))
                expert_dev.append((expert - d.plans.mean(0)).mean(0))
                spread.append(d.plans.std(0).mean(0))
    summary = {k: round(float(np.nanmean([r[k] for r in rows])), 4) for k in rows[0]}
    return {"policy": str(policy_dir), "world_model": str(wm_dir), "value": str(value_dir), "decisions": len(rows),
            "plans": plans, "horizon": horizon, "context": context, "mean": summary,
            "chosen_minus_mean_plan": np.round(np.mean(chosen_dev, 0), 4).tolist(),
            "expert_minus_mean_plan": np.round(np.mean(expert_dev, 0), 4).tolist(),
            "plan_spread": np.round(np.mean(spread, 0), 4).tolist()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="experiment run directory with policy/, finetune/ and value/")
    ap.add_argument("--store", required=True)
    ap.add_argument("--dataset", default="Lift_Panda")
    ap.add_argument("--value", help="value run directory (default: RUN/value)")
    ap.add_argument("--policy", help="policy run directory (default: RUN/policy)")
    ap.add_argument("--episodes", type=int, default=30, help="draw decisions from the first N episodes")
    ap.add_argument("--decisions", type=int, default=12, help="episodes sampled")
    ap.add_argument("--plans", type=int, default=16)
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-seed", type=int, help="read RUN/<stage>/seed<k>/ (a grid with train_seeds)")
    ap.add_argument("--out", help="JSON results (default: print only)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    run = Path(args.run)
    sub = f"seed{args.train_seed}" if args.train_seed is not None else ""
    res = {"run": str(run), "train_seed": args.train_seed,
           **diagnose(args.policy or run / "policy" / sub, run / "finetune" / sub, args.value or run / "value" / sub,
                      args.store, args.dataset, args.episodes, args.decisions, args.plans, args.horizon, args.seed)}
    print(json.dumps(res, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
