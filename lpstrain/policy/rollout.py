"""Closed-loop rollouts of the policy alone in robosuite: the BC baseline.

Each episode resets the env with its own seed, keeps the last ``obs_horizon`` observations,
asks the policy for a plan, executes its first ``action_horizon`` actions open-loop and
replans, until the task succeeds or ``max_steps`` is reached. The eval stage reuses
:func:`rollout_policy` and :func:`run_episode` with other planners.

Videos show the camera images enlarged to at least 256 px high under a caption: method, seed,
episode and outcome, the step, and for a steering planner the chosen plan, its value, the best
and mean of the ``B`` plans' values and a bar per plan (:func:`lpsdata.viz.caption_frame`).
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tqdm import tqdm

from lpsdata.errors import LpsError
from lpsdata.sim import episode_seed, make_env
from lpsdata.viz import caption_frame, write_video
from lpstrain.training import load_checkpoint

if TYPE_CHECKING:
    from lpstrain.steering import Decision

Planner = Callable[[dict[str, np.ndarray], torch.Generator], "np.ndarray | Decision"]
"""``(obs history {key: (To, ...)}, generator) -> (n, A)`` actions to execute next, or a
steering :class:`lpstrain.steering.Decision` (its ``plan`` is executed; its scores are written
on the video frames)."""

Caption = tuple[list[str], "np.ndarray | None", "int | None"]
"""``(text lines, every plan's score or None, chosen plan or None)`` of one video frame."""

Observer = Callable[[dict[str, np.ndarray], "np.ndarray | None"], None]
"""``(obs, action executed before it | None at the episode's first frame)``: sees every frame
(the steering planner filters its world-model state with it)."""


def stack_history(history: deque) -> dict[str, np.ndarray]:
    """A deque of observation dicts -> {key: (To, ...)} arrays."""
    return {k: np.stack([o[k] for o in history]) for k in history[0]}


def frame_caption(step: int, max_steps: int, decision: "Decision | None", decisions: int) -> Caption:
    """The caption of a video frame at ``step``: the step and, under a steering decision, the
    chosen plan, its value and the best / mean value of the plans it was chosen from."""
    lines = [f"step {step}/{max_steps}   decision {decisions}"]
    if decision is None:
        return lines, None, None
    sc = np.asarray(decision.scores, np.float64)
    lines.append(f"plan {decision.best}/{len(sc)}: value {sc[decision.best]:.4g}  (best {sc.max():.4g}, mean {sc.mean():.4g})")
    return lines, sc, int(decision.best)


def run_episode(
    env: Any,
    planner: Planner,
    obs_horizon: int,
    seed: int,
    max_steps: int,
    generator: torch.Generator | None = None,
    frames: list[np.ndarray] | None = None,
    video_cameras: list[str] | None = None,
    observer: Observer | None = None,
    captions: list[Caption] | None = None,
    observer_cameras: Sequence[str] | None = None,
) -> dict[str, Any]:
    """One episode of ``planner`` in ``env`` (a :class:`lpsdata.sim.SimEnv`). Stops at the first
    success. Returns ``{success, length, seed}``; appends video frames to ``frames`` if given
    (and each frame's :func:`frame_caption` to ``captions``); calls ``observer`` on every frame.

    Only the frames something reads are rendered: the planner reads the last ``obs_horizon``
    frames before each decision, so the steps of a plan before those render only
    ``observer_cameras`` (the images ``observer`` reads on every frame; ``None`` with an observer:
    all of them). A recorded episode renders every frame. Rendering changes no state: the episode
    is the same as with every frame rendered."""
    obs = env.reset(seed=seed)
    if observer is not None:
        observer(obs, None)
    history: deque = deque([obs] * obs_horizon, maxlen=obs_horizon)
    gen = generator if generator is not None else torch.Generator().manual_seed(seed)
    steps = 0
    success = bool(env.success())
    decision, decisions = None, 0

    def record(o: dict[str, np.ndarray]) -> None:
        if frames is not None:
            frames.append(np.concatenate([o[f"image_{c}"] for c in (video_cameras or [])], axis=1))
            if captions is not None:
                captions.append(frame_caption(steps, max_steps, decision, decisions))

    record(obs)
    while not success and steps < max_steps:
        out = planner(stack_history(history), gen)
        decision = out if hasattr(out, "plan") else None
        decisions += 1
        actions = np.asarray(decision.plan if decision is not None else out)
        if actions.ndim != 2 or len(actions) == 0:
            raise LpsError(f"planner returned actions of shape {actions.shape}; expected (n, A)")
        # the frames the next decision reads: the last obs_horizon of this plan's steps
        first_read = len(actions) - obs_horizon
        for k, a in enumerate(actions):
            lazy = frames is None and k < first_read and (observer is None or observer_cameras is not None)
            obs, _, done, info = env.step(a, cameras=list(observer_cameras or ())) if lazy else env.step(a)
            if observer is not None:
                observer(obs, a)
            history.append(obs)
            steps += 1
            record(obs)
            success = bool(info.get("success", env.success()))
            if success or done or steps >= max_steps:
                break
        if done:
            break
    return {"success": success, "length": steps, "seed": int(seed)}


def policy_planner(policy) -> Planner:
    """Plain BC: the policy's first ``action_horizon`` actions of one sample."""

    def plan(history: dict[str, np.ndarray], gen: torch.Generator) -> np.ndarray:
        return policy.act(history, generator=gen).cpu().numpy()

    return plan


def rollout_policy(
    policy,
    env: Any,
    episodes: int,
    seed: int = 0,
    max_steps: int = 200,
    video_dir: str | Path | None = None,
    videos: int = 3,
    planner: Planner | None = None,
    desc: str = "rollout",
    observer: Observer | None = None,
    on_reset: Callable[[], None] | None = None,
    position: int | None = None,
    observer_cameras: Sequence[str] | None = None,
) -> dict[str, Any]:
    """``episodes`` closed-loop episodes; episode ``i`` is reset with
    :func:`lpsdata.sim.episode_seed` ``(seed, i)``. Writes mp4s of the first ``videos``
    episodes to ``video_dir`` when given. Returns ``{success_rate, successes, lengths,
    seeds, episodes}``. ``position``: the progress bar's line, for rollouts run side by side.
    ``observer_cameras``: what ``observer`` reads on every frame (see :func:`run_episode`)."""
    if episodes < 1:
        raise LpsError(f"episodes must be >= 1, got {episodes}")
    missing = [c for c in policy.cameras if c not in env.cameras]
    if missing:
        raise LpsError(f"the policy needs camera {missing[0]!r}; the env renders {env.cameras}")
    plan = planner or policy_planner(policy)
    successes, lengths, seeds = [], [], []
    bar = tqdm(range(episodes), desc=desc, unit="ep", dynamic_ncols=True, position=position)
    for i in bar:
        s = episode_seed(seed, i)
        frames: list[np.ndarray] | None = [] if video_dir is not None and i < videos else None
        captions: list[Caption] = []
        if on_reset is not None:
            on_reset()
        res = run_episode(env, plan, policy.obs_horizon, s, max_steps, torch.Generator().manual_seed(s),
                          frames, list(policy.cameras), observer, captions, observer_cameras)
        successes.append(res["success"])
        lengths.append(res["length"])
        seeds.append(s)
        if frames:
            outcome = f"success at step {res['length']}" if res["success"] else "fail"
            head = f"{desc}   episode {i}   {outcome}"
            strip = any(c[1] is not None for c in captions)
            write_video((caption_frame(f, [head, *lines], scores=sc, chosen=best, score_strip=strip)
                         for f, (lines, sc, best) in zip(frames, captions)),
                        Path(video_dir) / f"episode_{i:03d}_{'success' if res['success'] else 'fail'}.mp4", fps=20)
        bar.set_postfix(success=f"{sum(successes)}/{len(successes)}")
    return {
        "success_rate": float(np.mean(successes)),
        "successes": [bool(x) for x in successes],
        "lengths": [int(x) for x in lengths],
        "seeds": seeds,
        "episodes": episodes,
    }


def rollout_run(
    run_dir: str | Path,
    episodes: int,
    seed: int = 1000,
    max_steps: int | None = None,
    video_dir: str | Path | None = None,
    out: str | Path | None = None,
    device: str = "auto",
) -> dict[str, Any]:
    """Load a trained policy, rebuild its dataset's env (recorded in the checkpoint) and roll it
    out. Writes the result (with the checkpoint path) as JSON to ``out`` when given. The default
    ``seed`` differs from scripted collection's (0), so that episodes start from other initial
    states than the demos."""
    loaded = load_checkpoint(run_dir, "policy", device)
    policy = loaded.model
    env_settings = loaded.meta.get("env")
    if not env_settings:
        raise LpsError(
            f"{loaded.checkpoint}: the policy's dataset {loaded.meta.get('dataset')!r} has no simulator "
            "settings (provenance.env): it was not collected in robosuite"
        )
    steps = int(max_steps if max_steps is not None else env_settings["horizon"])
    env = make_env(
        robot=env_settings["robot"], task=env_settings["task"], cameras=list(policy.cameras),
        image_size=tuple(env_settings["image_size"]), seed=seed, horizon=max(steps, int(env_settings["horizon"])),
        control_freq=env_settings["control_freq"],
    )
    try:
        res = rollout_policy(policy, env, episodes, seed=seed, max_steps=steps, video_dir=video_dir)
    finally:
        env.close()
    res.update({"checkpoint": str(loaded.checkpoint), "task": env_settings["task"], "robot": env_settings["robot"],
                "max_steps": steps, "seed": seed, "train_episodes": loaded.meta.get("train_episodes")})
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(res, indent=2))
    return res
