"""Settings of the robust value function, of steering and of closed-loop evaluation."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from lpstrain.ranges import FieldError, fraction, non_negative, non_negative_items, positive


@dataclass
class ValueConfig:
    """Robust value (Algorithm 1)."""

    mode: Literal["lps", "vanilla", "bootstrap"] = "lps"
    """``lps``: expert + policy branches with the similarity penalty; ``vanilla``: expert
    states only; ``bootstrap``: policy states labelled with the expert reward."""
    horizon: int = 16
    """Imagined steps per window (the plan length)."""
    gamma: float = 0.99
    """Discount."""
    lam: float = 0.95
    """λ of the λ-returns."""
    units: int = 256
    """Width of the value MLP."""
    layers: int = 2
    """Hidden layers of the value MLP."""
    target_tau: float = 0.02
    """EMA rate of the target critic."""
    penalty_scale: float = 1.0
    """Multiplies the similarity penalty ``(cos(s, s') - 1) / 2`` (1: Algorithm 1 as published).
    Where a world model's features are all nearly parallel (cosine ~0.99 between the expert and
    policy branches) the penalty is tiny beside the returns; the training log's ``value/penalty``
    shows its size."""
    plans: int = 1
    """Policy plans sampled and imagined per expert window (the policy branch); each is labelled
    with its own penalty and the policy branch's loss averages over them (1: Algorithm 1 as
    published). At inference the value ranks ``eval.num_plans`` plans of one observation and the
    chosen one is the spread's extreme: more plans per window show the value that spread."""
    plan_bank: int = 0
    """0: every step samples its plans from the policy and imagines both branches (Algorithm 1
    as published). ``K > 0``: before training, every window of the target dataset is imagined
    once, with the expert's actions and with ``K`` policy plans, and each step draws its
    windows and, per window, ``plans`` of its ``K`` plans from that bank. The world model and
    the policy are frozen, so a window's features depend on its plan alone: a step is then the
    value MLP's alone, and the paper's budget (20000 steps of 64 windows) takes minutes on a
    CPU instead of hours. The bank holds ``windows x (K + 1) x (horizon + 1)`` float16 features
    (the training header prints its size); the value sees K plans per window instead of a
    fresh one at every visit."""
    steps: int = 3000
    """Gradient steps."""
    batch_size: int = 32
    """Expert windows per batch."""
    lr: float = 3e-4
    """Adam learning rate."""
    log_every: int = 50
    """Steps between metrics.jsonl rows."""
    ckpt_every: int = 1000
    """Steps between checkpoints (a last one is always written)."""
    keep_checkpoints: int = 0
    """Newest checkpoints kept on disk (older ones are deleted after a new one is whole); 0: all."""

    def __post_init__(self) -> None:
        positive(self, "horizon", "units", "plans", "steps", "batch_size", "lr", "log_every", "ckpt_every")
        non_negative(self, "layers", "penalty_scale", "keep_checkpoints", "plan_bank")
        fraction(self, "gamma", "lam")
        fraction(self, "target_tau", zero=False)
        if self.plan_bank and self.plans > self.plan_bank:
            raise FieldError("plans", f"draws {self.plans} plans per window from a bank of {self.plan_bank} "
                                      f"(value.plan_bank): use plans <= plan_bank")


@dataclass
class EvalConfig:
    """Closed-loop evaluation in robosuite and the steering planner's settings."""

    methods: list[str] = field(default_factory=lambda: ["bc", "lps"])
    """Methods to evaluate: ``bc`` (the policy alone), ``lps`` and its value ablations
    (``vanilla``, ``bootstrap``), ``consensus`` (of ``num_plans`` sampled plans the one
    nearest the others: best-of-B with no world model or value, a control for steering) and
    ``oracle`` (of ``num_plans`` plans the one that does best by the task's shaped reward when
    tried in the simulator itself: perfect foresight of the executed steps, a diagnostic that
    reads the simulator)."""
    episodes: int = 50
    """Episodes per method and seed."""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    """Evaluation seeds (each in ``[0, 1_000_000)``): seed ``s`` of split ``p`` runs the episodes
    of base seed ``SPLIT_SEED_BASE[p] + s`` (:mod:`lpstrain.evaluate`)."""
    split: Literal["dev", "test"] | None = None
    """Which stream of evaluation episodes: ``dev`` for every choice (checkpoint, budget, camera,
    planner settings), ``test`` only for reported tables. ``None``: ``dev`` for ``lps eval``,
    ``test`` for ``lps experiment``. The streams are disjoint from each other and from collection."""
    num_plans: int = 64
    """Plans ``B`` sampled per decision."""
    execute_steps: int = 16
    """Steps of the chosen plan executed open-loop before replanning (``h``)."""
    weighting: Literal["discounted", "mean", "last"] = "discounted"
    """How a plan's state values become its score."""
    score_discount: float = 0.9
    """For ``discounted``: weight of step t is ``score_discount**(h-1-t)``, later states weigh more."""
    filter: Literal["context", "episode"] = "context"
    """How the planner's start state is filtered: ``context``, from the last frames only, as
    many as the value's training used (its start states); ``episode``, over every frame so far."""
    max_steps: int | None = None
    """Episode horizon in the simulator. ``None``: the task's standard evaluation horizon,
    :data:`lpsdata.sim.EVAL_HORIZON` (robomimic's rollout horizons: Lift 400)."""
    videos: int = 2
    """Rollout mp4s written per method."""
    workers: int = 1
    """Processes that run (method, seed) jobs side by side, each with its own simulator and
    ``cpu_count // workers`` torch threads. Results do not depend on it."""
    envs: int = 4
    """Simulator processes per (method, seed) job (at most ``episodes``): its episodes run side
    by side in that many envs, the policy (and the steering planner) batched across them in the
    job's process; 1: one env, in the job's process. A job then uses ``envs + 1`` processes (a
    simulator process holds about 1 GB), ``workers * (envs + 1)`` in all: with envs > 1, one
    worker already keeps 2 cores busy. 4 did the least work per episode on 2 cores
    (``benchmarks/eval_speed.py``). Single long episodes can differ with it (a decision batched
    over N envs equals one env's to float rounding, which contacts can amplify), not what they
    estimate: keep one value for every row of a table (:mod:`lpstrain.evaluate`)."""

    def __post_init__(self) -> None:
        positive(self, "episodes", "num_plans", "execute_steps", "max_steps", "workers", "envs")
        non_negative(self, "videos")
        non_negative_items(self, "seeds")
        fraction(self, "score_discount", zero=False)


PRESETS: dict[str, dict] = {
    "tiny": {"value": {"units": 16, "layers": 1, "steps": 4, "batch_size": 2, "horizon": 4, "log_every": 1, "ckpt_every": 2},
             "eval": {"episodes": 1, "seeds": [0], "num_plans": 4, "execute_steps": 4, "max_steps": 20, "videos": 1}},
    "small": {"value": {"units": 256, "layers": 2, "steps": 2000, "batch_size": 32}},
    "paper": {"value": {"units": 512, "layers": 2, "steps": 20000, "batch_size": 64}},
}
