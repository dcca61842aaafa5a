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
"""

from __future__ import annotations

import collections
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
    """

    def __init__(self, wm, normalizer, policy, value, num_plans: int = 64, horizon: int = 16,
                 weighting: str = "discounted", discount: float = 0.9, generator: torch.Generator | None = None,
                 context: int | None = None):
        if horizon > policy.pred_horizon:
            raise ValueError(f"horizon {horizon} exceeds the policy's plan length {policy.pred_horizon}")
        if context is not None and context < 1:
            raise ValueError(f"context must be >= 1 frame, got {context}")
        self.wm, self.normalizer, self.policy, self.value = wm, normalizer, policy, value
        self.num_plans, self.horizon, self.context = num_plans, horizon, context
        self.weights = plan_weights(horizon, weighting, discount).to(wm.device)
        self.generator = generator
        self.state = None
        self._frames: collections.deque = collections.deque(maxlen=context or 1)

    def reset(self) -> None:
        self.state = None
        self._frames.clear()

    @torch.no_grad()
    def observe(self, image: np.ndarray, action: np.ndarray | None) -> None:
        """See one frame: ``image`` (H, W, 3) uint8 seen after executing ``action`` (None at
        the first frame of an episode)."""
        dev = self.wm.device
        img = torch.as_tensor(np.ascontiguousarray(image), device=dev)[None]
        if self.state is None and not self._frames:
            prev = None
        else:
            if action is None:
                raise ValueError("observe() needs the executed action after the first frame")
            prev = self.normalizer.normalize(torch.as_tensor(action, dtype=torch.float32, device=dev)[None]).clamp(-1, 1)
        if self.context is None:
            self.state = self._filter(self.state, [(img, prev)])
        else:  # filtered when a plan is needed, from the last `context` frames
            self._frames.append((img, prev))
            self.state = None

    def _filter(self, state, frames) -> dict:
        """Filter frames ``[(image (1, H, W, 3), action before it or None)]`` from ``state``
        (None: the initial state, the first frame's action counting as zero)."""
        dev = self.wm.device
        for img, prev in frames:
            first = state is None
            if first:
                state = self.wm.initial(1)
            if first or prev is None:
                prev = torch.zeros(1, self.wm.action_dim, device=dev)
            state = self.wm.obs_step(state, prev, img, torch.tensor([first], device=dev), sample=False)
        return state

    @torch.no_grad()
    def score(self, plans: Tensor) -> Tensor:
        """(B, h, A) plans in dataset units -> (B,) scores, all imagined in one batched call."""
        B = plans.shape[0]
        start = {k: v.expand(B, *v.shape[1:]) for k, v in self.state.items()}
        acts = self.normalizer.normalize(plans.float()).clamp(-1, 1)
        states = self.wm.imagine(start, acts, sample=False)
        values = self.value(self.wm.feature(states).float())  # (B, h)
        return (values * self.weights).sum(-1)

    @torch.no_grad()
    def plan(self, obs: dict[str, np.ndarray | Tensor]) -> Decision:
        """``obs``: the policy's observation history (``image_<cam>`` (To, H, W, 3), ``proprio``
        (To, P)). Requires :meth:`observe` to have seen the current frame."""
        if self.state is None and self._frames:
            self.state = self._filter(None, list(self._frames))
        if self.state is None:
            raise RuntimeError("observe() the current frame before planning")
        dev = self.wm.device
        batch = {k: torch.as_tensor(np.ascontiguousarray(v), device=dev)[None] for k, v in obs.items()}
        plans = self.policy.sample(batch, num_samples=self.num_plans, generator=self.generator)[:, : self.horizon]
        scores = self.score(plans)
        best = int(scores.argmax())
        return Decision(plans[best].cpu().numpy(), scores.cpu().numpy(), best, plans.cpu().numpy())
