"""``lps train stage=select``: the policy's learning curve on dev episodes and the checkpoint
that BC and steering use (a converged baseline, chosen without test episodes).

After the policy stage, every kept checkpoint (``checkpoints/<step>/``) is rolled out on the
same ``policy.select_episodes`` dev episodes (evaluation seed 0 of the ``dev`` stream,
:mod:`lpstrain.evaluate`) at the evaluation horizon. Then ``policy.select`` picks one:
``last``, or ``best_dev`` (highest dev success; ties go to the later step). Beside the run::

    policy/selection/curve.json           split, episodes, horizon, the selected step and, per
                                          checkpoint: dev success, episode lengths, train loss
    policy/selection/curve.png            dev success and train loss against steps
    policy/selection/step_<step>.json     one checkpoint's dev result with what it depends on
                                          (reused by later runs: an interrupted selection resumes)
    policy/checkpoints/selected           link to the chosen checkpoint

:func:`lpstrain.runs.find_checkpoint` prefers ``checkpoints/selected`` over ``last``, so the
value stage, ``lps eval`` and steering all load the selected policy. ``last`` stays the resume
point of training.
"""

from __future__ import annotations

import contextlib
import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lpsdata.errors import LpsError
from lpsdata.sim import EnvPool, env_settings_from_spec, make_env_from_dataset
from lpstrain.data import target_spec
from lpstrain.distributed import barrier, init_distributed
from lpstrain.policy.rollout import job_threads, rollout_batched, rollout_policy, torch_threads
from lpstrain.runs import (cached_result, checkpoint_digest, checkpoint_name, keep_result, point_link, resolve_device,
                          seed_everything)
from lpstrain.training import load_checkpoint, require_done

DEV_SEED = 0
"""Evaluation seed (of the dev stream) whose episodes the selection rolls out."""


def kept_checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """``(step, directory)`` of every complete checkpoint of a run, by step."""
    ckdir = Path(run_dir) / "checkpoints"
    out = []
    for d in ckdir.iterdir() if ckdir.is_dir() else []:
        if d.name.isdigit() and not d.is_symlink() and (d / "model.safetensors").is_file():
            out.append((int(d.name), d))
    return sorted(out)


def train_loss_at(metrics: list[dict[str, Any]], start: int, stop: int) -> float | None:
    """Mean logged training loss of the rows with ``start < step <= stop``."""
    vals = [m["train/loss"] for m in metrics if "train/loss" in m and start < m["step"] <= stop]
    return float(np.mean(vals)) if vals else None


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    f = Path(run_dir) / "metrics.jsonl"
    return [json.loads(line) for line in f.read_text().splitlines() if line.strip()] if f.is_file() else []


def choose(points: list[dict[str, Any]], select: str) -> int:
    """The selected step: the last one, or the best dev success (ties: the later step)."""
    if not points:
        raise LpsError("policy selection: no checkpoints")
    if select == "last":
        return points[-1]["step"]
    if select == "best_dev":
        best = max(p["success_rate"] for p in points)
        return max(p["step"] for p in points if p["success_rate"] == best)
    raise LpsError(f"policy.select: unknown choice {select!r} (valid: last, best_dev)")


def checkpoint_key(ckpt: Path, episodes: int, max_steps: int, base_seed: int, env: dict[str, Any]) -> dict[str, Any]:
    """What a checkpoint's dev result depends on: its contents (not its path: a copied run
    reuses its curve), the episodes and the simulator settings ``env`` of the target dataset."""
    return {"checkpoint": checkpoint_digest(ckpt), "split": "dev", "episodes": episodes, "max_steps": max_steps,
            "episode_seed_base": base_seed, "env": env}


def rollout_checkpoints(cfg, ckpts: list[str], episodes: int, max_steps: int, base_seed: int,
                        position: int | None = None, threads: int | None = None,
                        on_result: Callable[[int, dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """BC rollouts of each checkpoint on the same dev episodes, in one simulator of their own
    (``eval.envs`` > 1: that many simulator processes, batched as in ``lps eval``; the same
    episodes); ``on_result(i, result)`` is called as checkpoint ``i`` finishes."""
    if threads:
        torch.set_num_threads(threads)
    device = resolve_device(cfg.device)
    policy = load_checkpoint(ckpts[0], "policy", device).model
    make = functools.partial(make_env_from_dataset, target_spec(cfg), seed=base_seed, cameras=list(policy.cameras),
                             horizon=max_steps)
    envs = min(cfg.eval.envs, episodes)
    rollout = rollout_batched if envs > 1 else rollout_policy
    out = []
    with EnvPool(make, envs) if envs > 1 else contextlib.closing(make()) as sim:
        for i, ckpt in enumerate(ckpts):
            policy = policy if i == 0 else load_checkpoint(ckpt, "policy", device).model
            seed_everything(base_seed)
            out.append(rollout(policy, sim, episodes, seed=base_seed, max_steps=max_steps, video_dir=None, videos=0,
                               desc=f"select {Path(ckpt).name}", position=position))
            if on_result is not None:
                on_result(len(out) - 1, out[-1])
    return out


def point_selected(run_dir: Path, step: int) -> Path:
    """Point ``checkpoints/selected`` at checkpoint ``step`` (atomically)."""
    ckdir = Path(run_dir) / "checkpoints"
    target = ckdir / checkpoint_name(step)
    if not (target / "model.safetensors").is_file():
        raise LpsError(f"{target}: no such checkpoint to select")
    point_link(ckdir / "selected", target.name)
    return target


def run_select(cfg) -> Path:
    """Dev learning curve of the finished policy run of ``cfg`` and its selected checkpoint;
    returns the policy run directory. Under torchrun (``stage=all``) rank 0 alone selects (it
    writes the run's ``selection/`` and ``checkpoints/selected``); the other ranks wait for it."""
    dist = init_distributed(resolve_device(cfg.device))
    run_dir = select_policy(cfg) if dist.is_main else require_done(cfg, "policy")
    barrier(dist)
    return run_dir


def select_policy(cfg) -> Path:
    """The selection itself, in one process (see :func:`run_select`)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    from lpstrain.evaluate import eval_horizon, split_base_seed  # cycle: evaluate -> report -> policy.select

    pc = cfg.policy
    run_dir = require_done(cfg, "policy")
    if pc.select_episodes < 0:
        raise LpsError(f"policy.select_episodes must be >= 0, got {pc.select_episodes}")
    if pc.select == "best_dev" and pc.select_episodes < 1:
        raise LpsError("policy.select=best_dev needs policy.select_episodes >= 1 (dev episodes per checkpoint)")
    ckpts = kept_checkpoints(run_dir)
    if not ckpts:
        raise LpsError(f"{run_dir}: the policy run has no checkpoints to select from")
    if pc.select_episodes == 0:  # no curve: the last checkpoint
        point_selected(run_dir, ckpts[-1][0])
        return run_dir
    if pc.select == "best_dev" and len(ckpts) < 2:
        raise LpsError(f"{run_dir}: policy.select=best_dev needs several kept checkpoints, the run has one "
                       f"(lower policy.ckpt_every)")
    out = run_dir / "selection"
    out.mkdir(exist_ok=True)
    max_steps = eval_horizon(cfg)
    base = split_base_seed("dev", DEV_SEED)
    results: dict[int, dict[str, Any]] = {}
    todo = []
    env = env_settings_from_spec(target_spec(cfg))
    for step, ckpt in ckpts:
        key = checkpoint_key(ckpt, pc.select_episodes, max_steps, base, env)
        res = cached_result(out / f"step_{step:08d}.json", key)
        if res is not None:
            results[step] = res
        else:
            todo.append((step, ckpt, key))

    def keep(item: tuple[int, Path, dict[str, Any]], res: dict[str, Any]) -> None:
        step, ckpt, key = item
        keep_result(out / f"step_{step:08d}.json", key, res, {"checkpoint": str(Path(ckpt).resolve())})
        results[step] = res

    workers = min(cfg.eval.workers, len(todo))
    threads = job_threads(workers)
    if workers == 1:  # one simulator (or pool) for every checkpoint; each result kept as it comes
        with torch_threads(threads):
            rollout_checkpoints(cfg, [str(c) for _, c, _ in todo], pc.select_episodes, max_steps, base,
                                on_result=lambda i, r: keep(todo[i], r))
    elif workers > 1:
        chunks = [todo[i::workers] for i in range(workers)]
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(rollout_checkpoints, cfg, [str(c) for _, c, _ in chunk], pc.select_episodes, max_steps,
                                   base, i, threads): chunk for i, chunk in enumerate(chunks)}
            for fut in as_completed(futures):
                for item, r in zip(futures[fut], fut.result()):
                    keep(item, r)

    metrics = read_metrics(run_dir)
    points, prev = [], 0
    for step, _ in ckpts:
        r = results[step]
        points.append({"step": step, "success_rate": r["success_rate"], "successes": r["successes"],
                       "lengths": r["lengths"], "train_loss": train_loss_at(metrics, prev, step)})
        prev = step
    selected = choose(points, pc.select)
    curve = {"run": str(run_dir), "split": "dev", "episodes": pc.select_episodes, "max_steps": max_steps,
             "episode_seed_base": base, "select": pc.select, "selected_step": selected, "last_step": ckpts[-1][0],
             "points": points,
             "train_loss": [{"step": m["step"], "loss": m["train/loss"]} for m in metrics if "train/loss" in m]}
    tmp = out / ".curve.tmp"
    tmp.write_text(json.dumps(curve, indent=2))
    tmp.replace(out / "curve.json")
    plot_curve(curve, out / "curve.png", f"{run_dir}: policy on dev episodes")
    point_selected(run_dir, selected)
    return run_dir


def plot_curve(curve: dict[str, Any], path: Path, title: str) -> None:
    """Dev success (left axis) and training loss (right axis) against steps; the selected step marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=120)
    steps = [p["step"] for p in curve["points"]]
    ax.plot(steps, [100 * p["success_rate"] for p in curve["points"]], "o-", color="#3a7bd5", label="dev success")
    ax.axvline(curve["selected_step"], color="#3a7bd5", ls=":", lw=1)
    ax.set_xlabel("policy step")
    ax.set_ylabel(f"dev success (%), {curve['episodes']} episodes")
    ax.set_ylim(-2, 102)
    loss = curve["train_loss"]
    if loss:
        ax2 = ax.twinx()
        ax2.plot([m["step"] for m in loss], [m["loss"] for m in loss], color="#888888", lw=0.8, label="train loss")
        ax2.set_ylabel("train loss")
        ax2.set_yscale("log")
    ax.set_title(f"{title}\nselected ({curve['select']}): step {curve['selected_step']}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def read_selection(run_dir: Path) -> dict[str, Any] | None:
    """A policy run's ``selection/curve.json`` (``None`` when it has none)."""
    f = Path(run_dir) / "selection" / "curve.json"
    return json.loads(f.read_text()) if f.is_file() else None
