"""Closed-loop rollouts of the policy alone in robosuite: the BC baseline.

Each episode resets the env with its own seed, keeps the last ``obs_horizon`` observations,
asks the policy for a plan, executes its first ``action_horizon`` actions open-loop and
replans, until the task succeeds or ``max_steps`` is reached. The eval stage reuses
:func:`rollout_policy` and :func:`run_episode` with other planners.

:func:`rollout_batched` runs the same episodes in the envs of an :class:`EnvPool` (simulator
processes) side by side: one batched :class:`BatchPlanner` call per decision for the envs
waiting for one, while the others step their plans. Each episode keeps its seed, its own
generator and observation history and renders the same frames, so its outcome is the one
:func:`rollout_policy` gives it (up to the float summation order of a batch).

Videos show the camera images enlarged to at least 256 px high under a caption: method, seed,
episode and outcome, the step, and for a planner that chooses among ``B`` plans the chosen
plan, its score, the best and mean of the plans' scores and a bar per plan
(:func:`lpsdata.viz.caption_frame`).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tqdm import tqdm

from lpsdata.errors import LpsError
from lpsdata.sim import EnvPool, episode_seed, make_env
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
    chosen plan, its score (a steering value's, or consensus's) and the best / mean score of the
    plans it was chosen from."""
    lines = [f"step {step}/{max_steps}   decision {decisions}"]
    if decision is None:
        return lines, None, None
    sc = np.asarray(decision.scores, np.float64)
    lines.append(f"plan {decision.best}/{len(sc)}: score {sc[decision.best]:.4g}  (best {sc.max():.4g}, mean {sc.mean():.4g})")
    return lines, sc, int(decision.best)


def plan_actions(out: "np.ndarray | Decision") -> np.ndarray:
    """A planner's output -> the (n, A) actions to execute (a steering decision's ``plan``)."""
    actions = np.asarray(out.plan if hasattr(out, "plan") else out)
    if actions.ndim != 2 or len(actions) == 0:
        raise LpsError(f"planner returned actions of shape {actions.shape}; expected (n, A)")
    return actions


def step_cameras(n: int, obs_horizon: int, recording: bool, observed: bool,
                 observer_cameras: Sequence[str] | None) -> list[list[str] | None]:
    """The cameras to render after each of a plan's ``n`` steps (``None``: every camera of the
    env). The next decision reads the last ``obs_horizon`` frames of the plan, a recorded
    episode every frame, an observer every frame's ``observer_cameras`` (``None``: all)."""
    first_read = n - obs_horizon
    lazy = not recording and (not observed or observer_cameras is not None)
    return [list(observer_cameras or ()) if lazy and k < first_read else None for k in range(n)]


def write_episode_video(frames: list[np.ndarray], captions: list[Caption], video_dir: str | Path, desc: str,
                        index: int, success: bool, length: int) -> None:
    """``episode_<index>_<outcome>.mp4`` of an episode's frames under their captions."""
    outcome = f"success at step {length}" if success else "fail"
    head = f"{desc}   episode {index}   {outcome}"
    strip = any(c[1] is not None for c in captions)
    write_video((caption_frame(f, [head, *lines], scores=sc, chosen=best, score_strip=strip)
                 for f, (lines, sc, best) in zip(frames, captions)),
                Path(video_dir) / f"episode_{index:03d}_{'success' if success else 'fail'}.mp4", fps=20)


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
        actions = plan_actions(out)
        cams = step_cameras(len(actions), obs_horizon, frames is not None, observer is not None, observer_cameras)
        for k, a in enumerate(actions):
            obs, _, done, info = env.step(a) if cams[k] is None else env.step(a, cameras=cams[k])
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


def check_rollout(policy, cameras: Sequence[str], episodes: int) -> None:
    """The checks before a rollout: at least one episode, and every camera the policy reads
    among those the env renders."""
    if episodes < 1:
        raise LpsError(f"episodes must be >= 1, got {episodes}")
    missing = [c for c in policy.cameras if c not in cameras]
    if missing:
        raise LpsError(f"the policy needs camera {missing[0]!r}; the env renders {cameras}")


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
    check_rollout(policy, env.cameras, episodes)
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
            write_episode_video(frames, captions, video_dir, desc, i, res["success"], res["length"])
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
        control_freq=env_settings["control_freq"], gripper=env_settings.get("gripper"),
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


# ---------------------------------------------------------------------------- batched episodes
def job_threads(workers: int) -> int | None:
    """Torch threads of each of ``workers`` processes that run evaluation jobs side by side: the
    cores split between the jobs, never more than this process has (``OMP_NUM_THREADS`` or
    ``torch.set_num_threads`` of the caller), ``None`` (keep the current count) for one job.

    A job's own simulator processes (``eval.envs``) are not counted: the batched loop plans for
    every env that waits at once, so they mostly wait while it plans, and the planner is what
    needs the cores (on 2 idle cores, ``eval_speed.py``: the planner at one thread made the pool
    of 4 envs 0.93x (BC) and 0.67x (LPS) of two sequential processes, at two threads 1.17x and
    1.01x)."""
    if workers <= 1:
        return None
    return max(1, min(torch.get_num_threads(), (os.cpu_count() or 1) // workers))


@contextlib.contextmanager
def torch_threads(n: int | None):
    """torch's thread count set to ``n`` inside the block (``None``: unchanged), restored after."""
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class BatchPlanner:
    """Decisions for the episodes of several envs at once; plain BC: one batched policy call,
    each plan's first ``action_horizon`` actions. Subclasses (steering) also see every frame of
    every episode: :meth:`start` at an episode's reset, :meth:`observe` on each frame (reading
    only ``observer_cameras`` on the frames no decision reads)."""

    observes = False
    """Whether :meth:`observe` must see every frame."""
    observer_cameras: list[str] | None = None
    """The images :meth:`observe` reads on every frame (``None``: all of them)."""

    def __init__(self, policy):
        self.policy = policy

    def start(self, slot: int) -> None:
        """A new episode begins in env ``slot``."""

    def observe(self, slot: int, obs: dict[str, np.ndarray], action: np.ndarray | None) -> None:
        """Env ``slot`` shows ``obs`` after executing ``action`` (None at the reset frame)."""

    def plan(self, slots: list[int], histories: list[dict[str, np.ndarray]],
             generators: list[torch.Generator]) -> list["np.ndarray | Decision"]:
        """One decision per env of ``slots`` from its observation history, with its episode's
        generator; the same decisions as one :func:`policy_planner` call per env."""
        obs = {k: np.stack([h[k] for h in histories]) for k in histories[0]}
        plans = self.policy.sample(obs, num_samples=1, generator=generators)[:, : self.policy.action_horizon]
        return list(plans.cpu().numpy())


class _Episode:
    """One episode's progress in the batched loop (what :func:`run_episode` keeps in locals)."""

    def __init__(self, index: int, seed: int, recording: bool):
        self.index, self.seed = index, seed
        self.gen = torch.Generator().manual_seed(seed)
        self.history: deque | None = None
        self.steps, self.success, self.done = 0, False, False
        self.decision, self.decisions = None, 0
        self.actions: np.ndarray | None = None
        self.frames: list[np.ndarray] | None = [] if recording else None
        self.captions: list[Caption] = []


def rollout_batched(
    policy,
    pool: EnvPool,
    episodes: int,
    seed: int = 0,
    max_steps: int = 200,
    video_dir: str | Path | None = None,
    videos: int = 3,
    planner: BatchPlanner | None = None,
    desc: str = "rollout",
    position: int | None = None,
    groups: int = 1,
) -> dict[str, Any]:
    """The episodes of :func:`rollout_policy` run in the envs of ``pool`` side by side, with one
    batched ``planner`` call per decision for the envs that need one (the others go on stepping
    their plans in their processes). Every episode is what :func:`rollout_policy` makes of it:
    reset with ``episode_seed(seed, i)``, its own generator (seeded with its reset seed) and
    observation history, the same frames rendered; the result is the same dict.

    ``groups``: the envs are split into that many groups, each deciding when all its running
    envs wait for a decision; with 2 groups one group steps while the policy plans for the other."""
    check_rollout(policy, pool.cameras, episodes)
    planner = planner or BatchPlanner(policy)
    to = policy.obs_horizon
    results: list[dict[str, Any] | None] = [None] * episodes
    running: dict[int, _Episode] = {}
    waiting: set[int] = set()  # envs whose episode waits for a decision
    next_index = 0
    bar = tqdm(total=episodes, desc=desc, unit="ep", dynamic_ncols=True, position=position)

    def record(ep: _Episode, obs: dict[str, np.ndarray]) -> None:
        if ep.frames is not None:
            ep.frames.append(np.concatenate([obs[f"image_{c}"] for c in policy.cameras], axis=1))
            ep.captions.append(frame_caption(ep.steps, max_steps, ep.decision, ep.decisions))

    def begin(slot: int) -> None:
        nonlocal next_index
        if next_index >= episodes:
            running.pop(slot, None)
            return
        i = next_index
        next_index += 1
        running[slot] = _Episode(i, episode_seed(seed, i), video_dir is not None and i < videos)
        planner.start(slot)
        pool.send(slot, "reset", running[slot].seed)

    def finish(slot: int) -> None:
        ep = running[slot]
        results[ep.index] = {"success": ep.success, "length": ep.steps, "seed": ep.seed}
        if ep.frames:
            write_episode_video(ep.frames, ep.captions, video_dir, desc, ep.index, ep.success, ep.steps)
        bar.update(1)
        bar.set_postfix(success=f"{sum(bool(r and r['success']) for r in results)}/{sum(r is not None for r in results)}")
        begin(slot)

    def receive(slot: int, reply: Any) -> None:
        ep = running[slot]
        if ep.history is None:  # the reset
            obs, ep.success = reply
            if planner.observes:
                planner.observe(slot, obs, None)
            ep.history = deque([obs] * to, maxlen=to)
            record(ep, obs)
        else:
            out, ep.success, ep.done = reply
            for obs, a in zip(out, ep.actions):
                if planner.observes:
                    planner.observe(slot, obs, a)
                ep.history.append(obs)
                ep.steps += 1
                record(ep, obs)
        if ep.success or ep.done or ep.steps >= max_steps:
            finish(slot)
        else:
            waiting.add(slot)

    def decide(slots: list[int]) -> None:
        eps = [running[s] for s in slots]
        outs = planner.plan(slots, [stack_history(ep.history) for ep in eps], [ep.gen for ep in eps])
        for slot, ep, out in zip(slots, eps, outs):
            actions = plan_actions(out)
            ep.decision = out if hasattr(out, "plan") else None
            ep.decisions += 1
            cams = step_cameras(len(actions), to, ep.frames is not None, planner.observes, planner.observer_cameras)
            n = min(len(actions), max_steps - ep.steps)
            ep.actions = actions[:n]
            waiting.discard(slot)
            pool.send(slot, "run", ep.actions, cams[:n])

    try:
        for slot in range(min(len(pool), episodes)):
            begin(slot)
        while running:
            for g in range(groups):
                members = [s for s in sorted(running) if s % groups == g]
                if members and all(s in waiting for s in members):
                    decide(members)
            busy = [s for s in sorted(running) if s not in waiting]
            if busy:
                for slot, reply in pool.replies(busy):
                    receive(slot, reply)
    finally:
        bar.close()
    return {
        "success_rate": float(np.mean([r["success"] for r in results])),
        "successes": [bool(r["success"]) for r in results],
        "lengths": [int(r["length"]) for r in results],
        "seeds": [int(r["seed"]) for r in results],
        "episodes": episodes,
    }
