"""Latent Policy Steering: pick the best of ``B`` policy plans by imagining each in the world
model and scoring it with the robust value function.

One decision (:meth:`Steering.plan`):

1. the world model's posterior ``s_t`` is filtered from the frames seen (:meth:`Steering.observe`):
   by default from the last ``context`` frames only, starting from the initial state, exactly
   as the value function's training filters its start states (a state filtered over a whole
   episode is one the value never saw); ``context=None`` filters the whole episode;
2. the policy samples ``B`` plans from the observation history, encoding it once;
3. all ``B`` plans are imagined from ``s_t`` in **one** batched call;
4. each plan's score is a weighted average of the values of its imagined states
   (``discounted``: weight ``d**(h-1-k)`` for step k, later states weigh more; or ``mean`` /
   ``last`` for the ablation);
5. the best plan is returned (with every score) and executed open-loop for ``h`` steps.

:class:`Consensus` is the control without a world model or a value: the same ``B`` plans, the
one nearest the others chosen. :class:`Oracle` is steering with perfect
foresight: the same ``B`` plans, each executed in the simulator itself and undone
(:meth:`lpsdata.sim.SimEnv.lookahead`), the one that does best there by the task's own shaped
reward chosen: a perfect world model of the executed steps with the task's staged progress as
its value. It needs the simulator's state: a diagnostic, not a method for a robot. It is not an
upper bound for a value that looks past the plan's end (the shaped reward sees only progress
made within it).
"""

from __future__ import annotations

import collections
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor


def plan_weights(horizon: int, weighting: str, discount: float) -> Tensor:
    """(h,) weights summing to 1 over a plan's imagined states."""
    if weighting == "discounted":
        w = discount ** torch.arange(horizon - 1, -1, -1, dtype=torch.float32)
    elif weighting == "mean":
        w = torch.ones(horizon)
    elif weighting == "last":
        w = torch.zeros(horizon)
        w[-1] = 1.0
    else:
        raise ValueError(f"unknown weighting {weighting!r} (discounted, mean, last)")
    return w / w.sum()


@dataclass
class Decision:
    plan: np.ndarray
    """(h, A) the chosen actions in the dataset's units."""
    scores: np.ndarray
    """(B,) score of every sampled plan."""
    best: int
    """Index of the chosen plan."""
    plans: np.ndarray
    """(B, h, A) every sampled plan."""


class Track:
    """One episode's filtering state: the posterior ``state`` (1, ...) of the frames seen, or the
    last ``context`` frames it is filtered from when a plan needs it."""

    def __init__(self, context: int | None):
        self.state: dict | None = None
        self.frames: collections.deque = collections.deque(maxlen=context or 1)


class Steering:
    """The LPS planner around a trained world model, policy and value function.

    Args:
        wm: world model (``lpstrain.world_model.model.WorldModel``), finetuned on the target robot.
        normalizer: the world model's action normalizer (dataset units -> its inputs).
        policy: diffusion policy (``sample(obs, num_samples)``).
        value: a callable features (..., F) -> values (...), e.g. ``RobustValue``.
        num_plans: ``B``.
        horizon: ``h``, steps imagined and executed per decision.
        weighting / discount: how state values become a plan's score.
        context: frames the start state is filtered from (the value's training context,
            ``meta["context"]`` of its checkpoint); ``None``: every frame of the episode.

    :meth:`observe` / :meth:`plan` steer one episode; several episodes (a batched evaluation)
    each keep a :class:`Track` (:meth:`new_track`) and :meth:`plan_many` decides for all of
    them at once: the same decisions, with every episode's ``N x B`` plans sampled in one
    policy call and imagined in one world-model call.
    """

    def __init__(self, wm, normalizer, policy, value, num_plans: int = 64, horizon: int = 16,
                 weighting: str = "discounted", discount: float = 0.9, generator: torch.Generator | None = None,
                 context: int | None = None):
        check_horizon(horizon, policy)
        if context is not None and context < 1:
            raise ValueError(f"context must be >= 1 frame, got {context}")
        self.wm, self.normalizer, self.policy, self.value = wm, normalizer, policy, value
        self.num_plans, self.horizon, self.context = num_plans, horizon, context
        self.weights = plan_weights(horizon, weighting, discount).to(wm.device)
        self.generator = generator
        self.track = self.new_track()

    @property
    def state(self) -> dict | None:
        """The posterior state of :meth:`observe`'s episode (None until a plan filtered it)."""
        return self.track.state

    def new_track(self) -> Track:
        return Track(self.context)

    def reset(self) -> None:
        self.track = self.new_track()

    @torch.no_grad()
    def observe(self, images: Mapping[str, np.ndarray], action: np.ndarray | None, track: Track | None = None) -> None:
        """See one frame: ``images`` ``{camera: (H, W, 3) uint8}`` (every camera of the world
        model's ``cameras``) seen after executing ``action`` (None at the first frame of an
        episode), in ``track`` (default: this planner's own episode)."""
        track = track or self.track
        dev = self.wm.device
        imgs = {c: torch.as_tensor(np.ascontiguousarray(x), device=dev)[None]
                for c, x in zip(self.wm.cameras, self.wm.camera_images(images))}
        if track.state is None and not track.frames:
            prev = None
        else:
            if action is None:
                raise ValueError("observe() needs the executed action after the first frame")
            prev = self.normalizer.normalize(torch.as_tensor(action, dtype=torch.float32, device=dev)[None]).clamp(-1, 1)
        if self.context is None:
            track.state = self._filter(track.state, [(imgs, prev)])
        else:  # filtered when a plan is needed, from the last `context` frames
            track.frames.append((imgs, prev))
            track.state = None

    def _filter(self, state, frames) -> dict:
        """Filter frames ``[({camera: image (n, H, W, 3)}, action before it (n, A) or None)]`` of
        ``n`` episodes from ``state`` (None: the initial state, the first frame's action counting
        as zero)."""
        dev = self.wm.device
        for imgs, prev in frames:
            n = next(iter(imgs.values())).shape[0]
            first = state is None
            if first:
                state = self.wm.initial(n)
            if first or prev is None:
                prev = torch.zeros(n, self.wm.action_dim, device=dev)
            state = self.wm.obs_step(state, prev, imgs, torch.full((n,), first, device=dev), sample=False)
        return state

    def _start_states(self, tracks: list[Track]) -> dict:
        """The start states (N, ...) of ``tracks``; those filtered from their last frames are
        filtered together, one batch per number of frames."""
        todo = [t for t in tracks if t.state is None and t.frames]
        for n in sorted({len(t.frames) for t in todo}):
            group = [t for t in todo if len(t.frames) == n]
            zero = torch.zeros(1, self.wm.action_dim, device=self.wm.device)
            frames = [({c: torch.cat([t.frames[k][0][c] for t in group]) for c in self.wm.cameras},
                       torch.cat([zero if t.frames[k][1] is None else t.frames[k][1] for t in group]))
                      for k in range(n)]
            state = self._filter(None, frames)
            for i, t in enumerate(group):
                t.state = {k: v[i : i + 1] for k, v in state.items()}
        if any(t.state is None for t in tracks):
            raise RuntimeError("observe() the current frame before planning")
        return {k: torch.cat([t.state[k] for t in tracks]) for k in tracks[0].state}

    @torch.no_grad()
    def score(self, plans: Tensor, start: dict | None = None) -> Tensor:
        """(N * B, h, A) plans in dataset units -> (N * B,) scores, all imagined in one batched
        call: rows ``i * B .. (i + 1) * B - 1`` from start state ``i`` of ``start`` (N, ...)
        (default: :meth:`observe`'s episode, N = 1)."""
        start = self.state if start is None else start
        per_start = plans.shape[0] // next(iter(start.values())).shape[0]
        start = {k: v.repeat_interleave(per_start, dim=0) for k, v in start.items()}
        acts = self.normalizer.normalize(plans.float()).clamp(-1, 1)
        states = self.wm.imagine(start, acts, sample=False)
        values = self.value(self.wm.feature(states).float())  # (N * B, h)
        return (values * self.weights).sum(-1)

    @torch.no_grad()
    def score_observed(self, plans: Tensor, frames: Mapping[str, np.ndarray], start: dict | None = None) -> Tensor:
        """(B, h, A) plans of one decision, with the images each one really produced (``frames``:
        ``{camera: (B, h, H, W, 3) uint8}``, the frame after each action, e.g. from
        :meth:`lpsdata.sim.SimEnv.lookahead`) -> (B,) scores as :meth:`score` weighs them, of the
        value on the states filtered from those frames (the world model's posterior) instead of
        imagined ones: the value's ranking with the world model's imagination taken out. A
        diagnostic: a robot sees these frames only after executing the plan."""
        start = self.state if start is None else start
        b, h = plans.shape[:2]
        dev = self.wm.device
        state = {k: v.repeat_interleave(b // next(iter(start.values())).shape[0], dim=0) for k, v in start.items()}
        acts = self.normalizer.normalize(plans.float().to(dev)).clamp(-1, 1)
        not_first = torch.zeros(b, dtype=torch.bool, device=dev)
        feats = []
        for k in range(h):
            imgs = {c: torch.as_tensor(np.ascontiguousarray(frames[c][:, k]), device=dev)
                    for c in self.wm.cameras}
            state = self.wm.obs_step(state, acts[:, k], imgs, not_first, sample=False)
            feats.append(self.wm.feature(state))
        values = self.value(torch.stack(feats, 1).float())  # (B, h)
        return (values * self.weights).sum(-1)

    @torch.no_grad()
    def plan(self, obs: dict[str, np.ndarray | Tensor]) -> Decision:
        """``obs``: the policy's observation history (``image_<cam>`` (To, H, W, 3), ``proprio``
        (To, P)). Requires :meth:`observe` to have seen the current frame."""
        return self.plan_many([obs], [self.generator], [self.track])[0]

    @torch.no_grad()
    def plan_many(self, obs: list[dict[str, np.ndarray | Tensor]], generators: list[torch.Generator | None],
                  tracks: list[Track]) -> list[Decision]:
        """One decision per episode: its observation history (as :meth:`plan` takes it), the
        generator its plans' noise is drawn from, its :class:`Track`. The ``N x B`` plans are
        sampled in one policy call and imagined in one world-model call."""
        start = self._start_states(tracks)
        plans = sample_plans(self.policy, obs, generators, self.num_plans, self.horizon, self.wm.device)
        scores = self.score(plans.flatten(0, 1), start).view(len(tracks), self.num_plans)
        return decisions(plans, scores)


def check_horizon(horizon: int, policy) -> None:
    """A planner executes the first ``horizon`` actions of a plan: at most the policy's plan length."""
    if horizon > policy.pred_horizon:
        raise ValueError(f"horizon {horizon} exceeds the policy's plan length {policy.pred_horizon}")


def sample_plans(policy, obs: list[dict[str, np.ndarray | Tensor]], generators: list[torch.Generator | None],
                 num_plans: int, horizon: int, device) -> Tensor:
    """(N, B, h, A): ``num_plans`` plans of the first ``horizon`` actions for each of N
    observation histories, in one policy call; episode ``i``'s noise from ``generators[i]``."""
    batch = {k: torch.stack([torch.as_tensor(np.ascontiguousarray(o[k]), device=device) for o in obs]) for k in obs[0]}
    gens = generators if all(g is not None for g in generators) else None
    plans = policy.sample(batch, num_samples=num_plans, generator=gens)[:, :horizon]
    return plans.view(len(obs), num_plans, *plans.shape[1:])


def decisions(plans: Tensor, scores: Tensor) -> list[Decision]:
    """(N, B, h, A) plans and their (N, B) scores -> each episode's :class:`Decision` (its best plan)."""
    best = scores.argmax(-1)
    return [Decision(plans[i, best[i]].cpu().numpy(), scores[i].cpu().numpy(), int(best[i]), plans[i].cpu().numpy())
            for i in range(len(plans))]


def consensus_scores(plans: Tensor) -> Tensor:
    """(..., B, h, A) plans -> (..., B): minus each plan's mean distance to the other plans of
    its decision (the mean absolute difference of their actions, in the dataset's units). The
    highest is the plan nearest the others: the mode of what the policy samples."""
    d = (plans[..., :, None, :, :] - plans[..., None, :, :, :]).abs().mean((-2, -1))
    return -d.sum(-1) / max(plans.shape[-3] - 1, 1)


class Consensus:
    """Best-of-B without a world model or a value (the ``consensus`` evaluation method, a
    control for steering): of ``num_plans`` plans the policy samples, the one nearest the others
    (:func:`consensus_scores`), its first ``horizon`` actions executed. A value that steers has
    to beat this rule, which costs only the policy's sampling of B plans."""

    def __init__(self, policy, num_plans: int = 64, horizon: int = 16, generator: torch.Generator | None = None):
        check_horizon(horizon, policy)
        self.policy, self.num_plans, self.horizon, self.generator = policy, num_plans, horizon, generator

    @torch.no_grad()
    def plan(self, obs: dict[str, np.ndarray | Tensor]) -> Decision:
        """``obs``: the policy's observation history, as :meth:`Steering.plan` takes it."""
        return self.plan_many([obs], [self.generator])[0]

    @torch.no_grad()
    def plan_many(self, obs: list[dict[str, np.ndarray | Tensor]],
                  generators: list[torch.Generator | None]) -> list[Decision]:
        """One decision per observation history, every ``N x B`` plan sampled in one policy call."""
        plans = sample_plans(self.policy, obs, generators, self.num_plans, self.horizon, self.policy.device)
        return decisions(plans, consensus_scores(plans.float()))


def lookahead_scores(env, plans: Tensor) -> Tensor:
    """(B, h, A) plans of one decision -> (B,): each plan executed from ``env``'s current state
    and undone (:meth:`lpsdata.sim.SimEnv.lookahead`). A plan that solves the task scores
    ``2 - steps / h`` (sooner is higher); one that does not, the task's shaped reward where it
    ends (below the task's ``reward_scale``, 1, for every task here: below any solving plan)."""
    return torch.tensor([lookahead_score(env.lookahead(plan), len(plan)) for plan in plans.float().cpu().numpy()],
                        dtype=torch.float32)


def lookahead_score(tried: dict, h: int) -> float:
    """The score :func:`lookahead_scores` gives the outcome ``tried`` of
    :meth:`lpsdata.sim.SimEnv.lookahead` of ``h`` actions."""
    return 2.0 - tried["steps"] / h if tried["success"] else min(tried["reward"], 1.0)


class Oracle:
    """Best-of-B by the simulator's own foresight (the ``oracle`` evaluation method): of
    ``num_plans`` plans the policy samples, the one whose first ``horizon`` actions do best when
    executed in ``env`` from its current state (:func:`lookahead_scores`), then executed for
    real: a perfect world model of those steps, the task's shaped reward as the value (myopic: it
    sees the progress a plan makes within its steps, not what it sets up). It reads the
    simulator's state, which no robot has."""

    def __init__(self, policy, env, num_plans: int = 64, horizon: int = 16, generator: torch.Generator | None = None):
        check_horizon(horizon, policy)
        self.policy, self.env, self.num_plans, self.horizon, self.generator = policy, env, num_plans, horizon, generator

    @torch.no_grad()
    def plan(self, obs: dict[str, np.ndarray | Tensor]) -> Decision:
        """``obs``: the policy's observation history of ``env``'s episode, as :meth:`Steering.plan` takes it."""
        plans = sample_plans(self.policy, [obs], [self.generator], self.num_plans, self.horizon, self.policy.device)
        return decisions(plans, lookahead_scores(self.env, plans[0])[None])[0]
