"""``lps eval``: closed-loop episodes in robosuite for each method over seeds.

Methods:

* ``bc``: the diffusion policy alone (its first ``action_horizon`` actions per call);
* ``lps``: steering with the robust value trained in mode ``lps``;
* ``vanilla`` / ``bootstrap``: steering with the value ablations of those modes.

The simulator is the same env factory that collected the target data
(:func:`lpsdata.sim.make_env_from_dataset`); evaluation seeds are a stream separate from the
collection seeds, so no evaluation episode starts where a demonstration did. Writes to
``runs/<experiment>/eval/``: ``results.json``, ``results.md`` (the paper's table layout),
``success.png`` (bars with error bars) and ``videos/<method>_seed<S>/episode_<I>_<outcome>.mp4``.
Episodes run through :func:`lpstrain.policy.rollout.rollout_policy`, the same loop as the BC
baseline's rollouts: steering methods only swap in their planner and observer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from lpsdata.errors import LpsError

EVAL_SEED_BASE = 1_000_000  # evaluation env seeds never coincide with collection seeds
METHODS = ("bc", "lps", "vanilla", "bootstrap")


def steering_planner(method: str, cfg, policy, device):
    """(planner, observer, reset) of a steering method for :func:`rollout_policy`."""
    if method not in METHODS or method == "bc":
        raise LpsError(f"unknown steering method {method!r} (valid: {', '.join(METHODS[1:])})")
    from lpstrain.steering import Steering
    from lpstrain.value.model import load_value
    from lpstrain.value.train import require_done, value_run_name
    from lpstrain.world_model.model import load_world_model

    wm, info = load_world_model(require_done(cfg, "finetune"), device)
    rv, rv_info = load_value(require_done(cfg, value_run_name(method)), device)
    ec = cfg.eval
    # start states filtered as the value's training filtered them (older checkpoints: 4 frames)
    context = rv_info["meta"].get("context", 4) if ec.filter == "context" else None
    steering = Steering(wm, info["normalizer"], policy, rv, num_plans=ec.num_plans, horizon=ec.execute_steps,
                        weighting=ec.weighting, discount=ec.score_discount, context=context)
    cam = f"image_{wm.camera}"

    def observe(obs: dict[str, np.ndarray], action: np.ndarray | None) -> None:
        if cam not in obs:
            raise LpsError(f"the world model sees camera {wm.camera!r}, which the evaluation env does not render")
        steering.observe(obs[cam], action)

    def plan(history: dict[str, np.ndarray], gen: torch.Generator) -> np.ndarray:
        steering.generator = gen
        return steering.plan(history).plan

    return plan, observe, steering.reset


def evaluate(cfg, out_dir: Path | None = None) -> dict[str, Any]:
    """Evaluate every method of ``cfg.eval.methods`` over ``cfg.eval.seeds``; write the artifacts."""
    from lpsdata.sim import make_env_from_dataset
    from lpstrain.data import target_spec
    from lpstrain.policy.model import load_policy
    from lpstrain.policy.rollout import rollout_policy
    from lpstrain.report import write_results
    from lpstrain.runs import resolve_device, seed_everything
    from lpstrain.value.train import require_done

    ec = cfg.eval
    for m in ec.methods:
        if m not in METHODS:
            raise LpsError(f"eval.methods: unknown method {m!r} (valid: {', '.join(METHODS)})")
    device = resolve_device(cfg.device)
    out_dir = Path(out_dir or cfg.run_dir("eval"))
    spec = target_spec(cfg)
    policy = load_policy(require_done(cfg, "policy"), device)
    wm_cam = [cfg.data.camera] if any(m != "bc" for m in ec.methods) else []
    cams = list(dict.fromkeys([*policy.cameras, *wm_cam]))
    env = make_env_from_dataset(spec, seed=cfg.seed, cameras=cams, horizon=ec.max_steps)
    results: dict[str, Any] = {"experiment": cfg.name, "task": spec.task, "robot": spec.embodiment,
                               "episodes_per_seed": ec.episodes, "seeds": list(ec.seeds), "methods": {}}
    try:
        for method in ec.methods:
            per_seed = {}
            for seed in ec.seeds:
                seed_everything(seed)
                planner, observer, reset = (None, None, None) if method == "bc" else steering_planner(method, cfg, policy, device)
                videos = out_dir / "videos" / f"{method}_seed{seed}" if seed == ec.seeds[0] and ec.videos else None
                per_seed[str(seed)] = rollout_policy(
                    policy, env, ec.episodes, seed=EVAL_SEED_BASE + seed, max_steps=ec.max_steps, video_dir=videos,
                    videos=ec.videos, planner=planner, observer=observer, on_reset=reset, desc=f"{method} seed {seed}",
                )
            rates = np.array([r["success_rate"] for r in per_seed.values()])
            results["methods"][method] = {"per_seed": per_seed, "mean": float(rates.mean()), "std": float(rates.std())}
    finally:
        env.close()
    write_results(results, out_dir)
    return results
