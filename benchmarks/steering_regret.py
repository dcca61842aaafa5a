"""How far is the value's choice from the simulator's? A diagnostic of steering in closed loop.

LPS episodes of one (variant, training seed) of a grid, exactly as ``lps eval`` runs them in
one simulator (``eval.envs=1``: the same dev episodes, noise and decisions; trying plans in the
simulator undoes itself, see :meth:`lpsdata.sim.SimEnv.lookahead`). At every decision the same B plans the value scored are
also tried in the simulator (:func:`lpstrain.steering.lookahead_scores`, the ``oracle``
method's scores: solving the task within the executed steps, sooner is better, else the task's
shaped reward) and ranked by consensus (:func:`lpstrain.steering.consensus_scores`). Reported
over the decisions:

* ``agree``: how often a rule's pick is one of the simulator's best plans (random: ``chance``);
* ``lookahead_of_pick``: the simulator's score of each rule's pick, beside the best plan's and
  the average plan's (a random pick: BC's one sample is such a plan);
* ``spearman``: the rank correlation of a rule's scores with the simulator's, per decision
  (decisions where the simulator scores every plan alike left out);
* ``solvable``: decisions where some plan solves the task within its executed steps, and on
  those how often a rule's pick is one that solves it (``solves_when_solvable``; random:
  ``chance_when_solvable``).

``--observed-value`` renders the world model's cameras along every tried plan and adds a rule,
``value_observed``: the value on the states the world model filters from the frames each plan
really produced (:meth:`lpstrain.steering.Steering.score_observed`), instead of the states it
imagines. If it ranks plans as the simulator does while the imagined ``value`` does not, the
world model's imagination is what fails steering; if neither does, the value is.
``imagined_vs_observed``: the rank correlation of the two value scores per decision, and how
often they pick the same plan.

    python benchmarks/steering_regret.py manifests/can_sim_cpu_consensus.yaml --train-seed 0 \\
        [--variant 0] [--episodes 25] [--eval-seed 0] [--observed-value] [--out F]
    python benchmarks/steering_regret.py --pool A.json B.json ... [--out F]

``--pool`` summarizes the decisions of several ``--out`` files of one run (e.g. evaluation seeds
run side by side in separate processes) as one: the same summary over all their decisions.

Run from the directory the manifest's relative paths start in (its store and runs). The
episodes' successes are reported too: they are the ``lps`` results of ``lps eval eval.envs=1``
on the same split and seed (the grids evaluate with 4 envs, whose long episodes can differ from
these by float rounding: :mod:`lpstrain.evaluate`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks from 0, tied values sharing their average rank."""
    x = np.asarray(x, dtype=float)
    r = np.empty(len(x))
    r[np.argsort(x, kind="stable")] = np.arange(len(x))
    _, inv = np.unique(x, return_inverse=True)
    return (np.bincount(inv, r) / np.bincount(inv))[inv]


def _spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman's rank correlation (average ranks for ties); None when either side is constant."""
    ra, rb = _ranks(a), _ranks(b)
    if ra.std() == 0 or rb.std() == 0:
        return None
    return float(np.corrcoef(ra, rb)[0, 1])


def summarize(records: list[dict]) -> dict:
    """Per rule (the value's, consensus, a random pick): agreement with the simulator's best,
    the simulator's score of the pick, and the rank correlation."""
    look = [np.asarray(r["lookahead"]) for r in records]
    best = [np.flatnonzero(s == s.max()) for s in look]
    out = {"decisions": len(records),
           "solvable": float(np.mean([s.max() > 1.0 for s in look])) if look else None,
           "chance": float(np.mean([len(b) / len(s) for b, s in zip(best, look)])) if look else None,
           "lookahead_best": float(np.mean([s.max() for s in look])) if look else None,
           "lookahead_mean_plan": float(np.mean([s.mean() for s in look])) if look else None}
    solvable = [i for i, s in enumerate(look) if s.max() > 1.0]
    out["chance_when_solvable"] = float(np.mean([np.mean(look[i] > 1.0) for i in solvable])) if solvable else None
    rules = ("value", "consensus", "value_observed") if records and "value_observed" in records[0] else ("value", "consensus")
    for rule in rules:
        picks = [int(np.argmax(r[rule])) for r in records]
        rhos = [_spearman(np.asarray(r[rule]), s) for r, s in zip(records, look)]
        rhos = [x for x in rhos if x is not None]
        out[rule] = {"agree": float(np.mean([p in b for p, b in zip(picks, best)])) if picks else None,
                     "lookahead_of_pick": float(np.mean([s[p] for p, s in zip(picks, look)])) if picks else None,
                     "spearman": float(np.mean(rhos)) if rhos else None, "spearman_decisions": len(rhos),
                     "solves_when_solvable": float(np.mean([look[i][picks[i]] > 1.0 for i in solvable]))
                     if solvable else None}
    if "value_observed" in rules:
        rhos = [_spearman(np.asarray(r["value"]), np.asarray(r["value_observed"])) for r in records]
        rhos = [x for x in rhos if x is not None]
        out["imagined_vs_observed"] = {
            "spearman": float(np.mean(rhos)) if rhos else None,
            "same_pick": float(np.mean([np.argmax(r["value"]) == np.argmax(r["value_observed"]) for r in records]))}
    return out


def diagnose(cfg, train_seed: int, episodes: int, eval_seed: int, split: str = "dev", observed_value: bool = False) -> dict:
    from lpsdata.sim import make_env_from_dataset
    from lpstrain.data import target_spec
    from lpstrain.evaluate import load_steering, resolve_eval, split_base_seed, steering_callbacks
    from lpstrain.policy.rollout import rollout_policy
    from lpstrain.runs import resolve_device, seed_everything
    from lpstrain.steering import consensus_scores, lookahead_score, lookahead_scores
    from lpstrain.training import load_checkpoint, require_done

    cfg.eval.split = split
    cfg = resolve_eval(cfg, split)
    device = resolve_device(cfg.device)
    policy = load_checkpoint(require_done(cfg, "policy"), "policy", device).model
    cams = list(dict.fromkeys([*policy.cameras, *cfg.data.world_model_cameras()]))
    base = split_base_seed(split, eval_seed)
    env = make_env_from_dataset(target_spec(cfg), seed=base, cameras=cams, horizon=cfg.eval.max_steps)
    records: list[dict] = []
    try:
        seed_everything(eval_seed)  # as an evaluation job seeds itself
        steering = load_steering("lps", cfg, policy, device)
        plan, observe, reset, observed = steering_callbacks(steering)

        def plan_and_try(history, gen):
            d = plan(history, gen)
            plans = torch.as_tensor(d.plans)
            rec = {"value": d.scores.tolist(), "consensus": consensus_scores(plans.float()).tolist()}
            if observed_value:  # the same tries, each rendering what the world model sees
                cams = list(steering.wm.cameras)
                tried = [env.lookahead(p, cameras=cams) for p in plans.float().cpu().numpy()]
                rec["lookahead"] = [lookahead_score(r, plans.shape[1]) for r in tried]
                frames = {c: np.stack([r["frames"][c] for r in tried]) for c in cams}
                rec["value_observed"] = steering.score_observed(plans, frames).tolist()
            else:
                rec["lookahead"] = lookahead_scores(env, plans).tolist()
            records.append(rec)
            return d

        res = rollout_policy(policy, env, episodes, seed=base, max_steps=cfg.eval.max_steps, planner=plan_and_try,
                             observer=observe, on_reset=reset, desc=f"lps + lookahead, seed {eval_seed}",
                             observer_cameras=observed)
    finally:
        env.close()
    return {"train_seed": train_seed, "split": split, "eval_seed": eval_seed, "episodes": episodes,
            "max_steps": cfg.eval.max_steps, "num_plans": cfg.eval.num_plans, "execute_steps": cfg.eval.execute_steps,
            "success_rate": res["success_rate"], "successes": res["successes"], "lengths": res["lengths"],
            "summary": summarize(records), "decisions": records}


def pool(results: list[dict], names: list[str] | None = None) -> dict:
    """One result from the ``--out`` results of several evaluation seeds (or splits' episodes)
    of one (manifest, variant, training seed): their episodes side by side and the summary of all
    their decisions. ``names`` (e.g. their files) name them in errors."""
    if not results:
        raise ValueError("nothing to pool")
    names = names or [f"eval seed {r.get('eval_seed')}" for r in results]
    same = ("manifest", "variant", "variant_index", "train_seed", "split", "max_steps", "num_plans", "execute_steps")
    for r in results[1:]:
        diff = [k for k in same if r.get(k) != results[0].get(k)]
        if diff:
            raise ValueError(f"results of different runs cannot be pooled: they differ in {', '.join(diff)}")
    for name, r in zip(names, results):
        if "decisions" not in r:
            raise ValueError(f"{name}: no decisions (a run's own --out file holds them, a pooled one does not)")
    records = [d for r in results for d in r["decisions"]]
    successes = [s for r in results for s in r["successes"]]
    return {**{k: results[0].get(k) for k in same}, "eval_seeds": [r["eval_seed"] for r in results],
            "episodes": len(successes), "success_rate": float(np.mean(successes)), "successes": successes,
            "lengths": [n for r in results for n in r["lengths"]], "summary": summarize(records),
            "per_eval_seed": {str(r["eval_seed"]): r["summary"] for r in results}}


def main() -> None:
    from lpstrain.experiment import grid_runs

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("manifest", nargs="?", help="a manifest with a grid (its variant's runs are read, nothing trained)")
    ap.add_argument("--variant", type=int, default=0, help="position of the grid variant (default 0)")
    ap.add_argument("--train-seed", type=int)
    ap.add_argument("--episodes", type=int, default=25)
    ap.add_argument("--eval-seed", type=int, default=0)
    ap.add_argument("--split", default="dev", choices=["dev", "test"])
    ap.add_argument("--observed-value", action="store_true",
                    help="also score every plan by the value on the states filtered from the frames it really produced")
    ap.add_argument("--pool", nargs="+", metavar="JSON",
                    help="summarize the decisions of these --out files of one run together (nothing is run)")
    ap.add_argument("--out", help="JSON results (default: print the summary only)")
    args = ap.parse_args()
    if args.pool:
        try:
            res = pool([json.loads(Path(f).read_text()) for f in args.pool], names=args.pool)
        except ValueError as e:
            raise SystemExit(f"--pool: {e}")
        res["pooled_from"] = [str(f) for f in args.pool]
        print(json.dumps({k: v for k, v in res.items() if k != "per_eval_seed"}, indent=2))
        _write(res, args.out)
        return
    if args.manifest is None or args.train_seed is None:
        ap.error("a manifest and --train-seed are needed (or --pool)")
    torch.set_num_threads(1)
    runs = [r for r in grid_runs(args.manifest) if r.index == args.variant and r.train_seed == args.train_seed]
    if not runs:
        raise SystemExit(f"{args.manifest}: no grid variant {args.variant} with training seed {args.train_seed}")
    res = {"manifest": str(args.manifest), "variant": runs[0].variant.label, "variant_index": args.variant,
           **diagnose(runs[0].cfg, args.train_seed, args.episodes, args.eval_seed, args.split, args.observed_value)}
    print(json.dumps({k: v for k, v in res.items() if k != "decisions"}, indent=2))
    _write(res, args.out)


def _write(res: dict, out: str | None) -> None:
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
