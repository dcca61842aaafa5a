"""``lps train stage=value``: Algorithm 1 on the finetuned world model and the trained policy.

Each step: a batch of expert windows from the target dataset; the world model filters the
first ``context`` frames into ``s_t``; the policy samples ``value.plans`` plans (one as published)
from the observation at ``t``; the expert actions and the plans are imagined from ``s_t`` (no
gradient into the world model or the policy); :class:`RobustValue` regresses on the λ-returns of
both branches. With ``value.plan_bank`` K > 0 (:class:`PlanBank`) every window is imagined once
before training, with K plans, and the steps draw from that bank.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from lpsdata.errors import LpsError
from lpsdata.loader import WindowDataset, collate
from lpstrain.data import target_entry
from lpstrain.distributed import Shard, barrier, data_parallel, finish, init_distributed, local_device, mean_over_ranks
from lpstrain.metrics import StepTimer, announce, header, progress
from lpstrain.runs import Run, resolve_device, seed_everything
from lpstrain.training import Checkpoints, Stream, load_checkpoint, require_done, step_loader, step_seed, value_run_name
from lpstrain.value.model import RobustValue, per_plan, value_meta

CONTEXT = 4  # frames the world model filters before s_t


def policy_obs(batch: dict[str, torch.Tensor], policy, t: int) -> dict[str, torch.Tensor]:
    """The policy's observation at window frame ``t``: frames ``t - To + 1 .. t``."""
    To = policy.obs_horizon
    obs = {f"image_{c}": batch[f"image_{c}"][:, t - To + 1 : t + 1] for c in policy.cameras}
    if policy.uses_proprio:
        obs["proprio"] = batch["proprio"][:, t - To + 1 : t + 1]
    return obs


@torch.no_grad()
def imagine_branches(wm, policy, normalizer, batch, horizon: int, generator=None, shard: Shard | None = None,
                     plans: int = 1):
    """Features of both branches from the same ``s_t``, ``plans`` policy plans per window.

    batch windows of ``CONTEXT + horizon - 1`` frames; frame ``CONTEXT - 1`` is ``t``; under
    ``shard`` the batch is a block of a global batch and its plans draw that block's noise.
    Returns (feat (B, H+1, F), feat_policy (B * plans, H+1, F), rewards (B, H)); rows
    ``i * plans .. (i + 1) * plans - 1`` of feat_policy are window i's."""
    t = CONTEXT - 1
    dev = wm.device
    images = {c: batch[f"image_{c}"][:, : t + 1].to(dev) for c in wm.cameras}
    act = normalizer.normalize(batch["action"].to(dev).float())
    first = batch["is_first"].to(dev).clone()
    first[:, 0] = True
    post = wm.observe(images, act[:, : t + 1], first[:, : t + 1], sample=False)
    start = {k: v[:, -1] for k, v in post.items()}
    expert_actions = act[:, t : t + horizon]
    plan = policy.sample({k: v.to(dev) for k, v in policy_obs(batch, policy, t).items()}, num_samples=plans,
                         generator=generator, shard=shard)
    plan = normalizer.normalize(plan[:, :horizon].float()).clamp(-1, 1)
    # both branches from the same s_t in one batched imagination ((1 + plans) B rows)
    B = expert_actions.shape[0]
    both = wm.imagine({k: torch.cat([v, v.repeat_interleave(plans, dim=0)]) for k, v in start.items()},
                      torch.cat([expert_actions, plan.to(expert_actions.dtype)]), sample=False)
    f0 = wm.feature(start)[:, None]
    f_both = wm.feature(both)
    feat = torch.cat([f0, f_both[:B]], 1).float()
    feat_p = torch.cat([f0.repeat_interleave(plans, dim=0), f_both[B:]], 1).float()
    rewards = batch["reward"][:, t : t + horizon].to(dev).float()
    return feat, feat_p, rewards


@dataclass
class PlanBank:
    """Every window of a dataset imagined once, in both branches (:func:`imagine_branches`):
    ``expert`` (N, H+1, F) and ``policy`` (N, K, H+1, F) features in float16, ``rewards`` (N, H).
    The world model and the policy are frozen, so these are the features a step would compute
    for the same window and plan; a step then only draws rows (:meth:`draw`)."""

    expert: torch.Tensor
    policy: torch.Tensor
    rewards: torch.Tensor

    BLOCK = 64
    """Windows imagined per call while building (block ``b``'s plan noise is seeded by ``b``)."""

    @classmethod
    @torch.no_grad()
    def build(cls, wm, policy, normalizer, dataset: WindowDataset, horizon: int, plans: int, seed: int,
              num_workers: int = 0, show: bool = True) -> PlanBank:
        """Imagine windows ``0 .. len(dataset) - 1`` in blocks of :attr:`BLOCK`, ``plans`` plans
        each; the result depends on ``seed`` alone (not on ``num_workers``)."""
        n = len(dataset)
        blocks = torch.utils.data.DataLoader(dataset, batch_size=cls.BLOCK, shuffle=False, num_workers=num_workers,
                                             collate_fn=collate)
        expert = policy_feat = rewards = None
        gen = torch.Generator(device="cpu")
        bar = progress("value bank", n, 0, show, unit="window")
        row = 0
        for b, batch in enumerate(blocks):
            gen.manual_seed(step_seed(seed, b, Stream.VALUE_BANK))
            feat, feat_p, rew = imagine_branches(wm, policy, normalizer, batch, horizon, generator=gen, plans=plans)
            m = feat.shape[0]
            if expert is None:  # sizes known from the first block
                expert = torch.empty((n, *feat.shape[1:]), dtype=torch.float16)
                policy_feat = torch.empty((n, plans, *feat.shape[1:]), dtype=torch.float16)
                rewards = torch.empty((n, rew.shape[1]), dtype=torch.float32)
            expert[row : row + m] = _half(feat)
            policy_feat[row : row + m] = _half(feat_p).view(m, plans, *feat.shape[1:])
            rewards[row : row + m] = rew.cpu()
            row += m
            bar.update(m)
        bar.close()
        return cls(expert, policy_feat, rewards)

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in (self.expert, self.policy, self.rewards))

    def draw(self, seed: int, step: int, batch_size: int, plans: int, shard: Shard | None = None,
             device: torch.device | str = "cpu"):
        """Step ``step``'s batch: ``batch_size`` windows drawn uniformly (as the step loader draws
        them from one dataset), ``plans`` of each window's K plans (with replacement), both from
        ``(seed, step)`` alone; under ``shard`` this rank's block of them. Returns what
        :func:`imagine_branches` returns: (feat (b, H+1, F), feat_policy (b * plans, H+1, F),
        rewards (b, H)) in float32."""
        rng = np.random.default_rng(step_seed(seed, step, Stream.VALUE_BANK))
        rows = rng.integers(0, self.expert.shape[0], batch_size)
        picks = rng.integers(0, self.policy.shape[1], (batch_size, plans))
        if shard is not None and shard.count > 1:
            block = shard.block(batch_size // shard.count)
            rows, picks = rows[block], picks[block]
        rows_t, picks_t = torch.from_numpy(rows), torch.from_numpy(picks)
        feat = self.expert[rows_t].to(device, torch.float32)
        feat_p = self.policy[rows_t[:, None], picks_t].flatten(0, 1).to(device, torch.float32)
        return feat, feat_p, self.rewards[rows_t].to(device)


def _half(x: torch.Tensor) -> torch.Tensor:
    if not torch.isfinite(x).all() or x.abs().max() > torch.finfo(torch.float16).max:
        raise LpsError("the world model's features do not fit float16 (value.plan_bank): train with plan_bank=0")
    return x.detach().to("cpu", torch.float16)


def run_value(cfg) -> Path:
    """``lps train stage=value``: Algorithm 1 for ``value.steps`` steps (resumed from the run's
    last checkpoint). Under torchrun each rank imagines its block of every batch (plans drawn as
    for the whole batch) and the value's gradients are averaged."""
    vc = cfg.value
    device = resolve_device(cfg.device)
    dist = init_distributed(device)
    device = local_device(device, dist)
    run = Run(cfg.run_dir(value_run_name(vc.mode)), is_main=dist.is_main, config=cfg.to_dict(), stage="value")
    barrier(dist)  # rank 0 may have moved a changed run aside (--force): then no rank reuses it
    if run.done:
        announce(f"value ({vc.mode}): {run.root} is done; reusing it", dist.is_main)
        return run.root
    seed_everything(cfg.seed)
    loaded_wm = load_checkpoint(require_done(cfg, "finetune"), "world_model", device)
    loaded_policy = load_checkpoint(require_done(cfg, "policy"), "policy", device)
    wm, policy, normalizer = loaded_wm.model, loaded_policy.model, loaded_wm.normalizer
    if normalizer is None:
        raise LpsError("the finetuned world model has no action normalizer")
    if policy.pred_horizon < vc.horizon:
        raise LpsError(f"value.horizon={vc.horizon} is longer than the policy's plans ({policy.pred_horizon})")
    dist.local_batch(vc.batch_size, "value.batch_size")
    wm.requires_grad_(False)
    policy.requires_grad_(False)

    keys = sorted({*[f"image_{c}" for c in (*wm.cameras, *policy.cameras)], "action", "reward", "is_first"}
                  | ({"proprio"} if policy.uses_proprio else set()))
    window = CONTEXT + vc.horizon - 1
    entry = target_entry(cfg, "train")
    dataset = WindowDataset([entry], keys, window, pad_before=CONTEXT - 1, pad_after=vc.horizon - 1)
    rv = RobustValue(wm.feature_dim, vc.units, vc.layers, vc.mode, vc.gamma, vc.lam, vc.target_tau, vc.penalty_scale).to(device)
    opt = torch.optim.Adam(rv.value.parameters(), lr=vc.lr, fused=True)
    run.start(cfg.to_dict())
    start_step, _ = run.restore({"value": rv.value, "target": rv.target}, {"value": opt})
    meta = value_meta(rv, vc.units, vc.layers, world_model=str(loaded_wm.checkpoint), policy=str(loaded_policy.checkpoint),
                      horizon=vc.horizon, context=CONTEXT)
    ckpts = Checkpoints(run, {"value": rv.value, "target": rv.target}, {"value": opt}, start=start_step, total=vc.steps,
                        every=vc.ckpt_every, keep_last=vc.keep_checkpoints, config=cfg.to_dict(),
                        stats={"action_normalizer": normalizer.to_json()}, meta=meta)
    loss_fn = data_parallel(rv, device, dist, "loss")
    extra = f"horizon {vc.horizon}, {vc.plans} plan(s) per window"
    if vc.plan_bank:
        # every rank builds the whole bank (the same, from the same seed) and takes its block of each step
        bank = PlanBank.build(wm, policy, normalizer, dataset, vc.horizon, vc.plan_bank, cfg.seed, cfg.data.num_workers,
                              show=dist.is_main)
        extra += f" of a bank of {vc.plan_bank} ({len(dataset)} windows, {bank.nbytes / 2**20:.0f} MiB)"
        steps = (bank.draw(cfg.seed, step, vc.batch_size, vc.plans, dist.shard, device) for step in range(start_step, vc.steps))
    else:
        gen = torch.Generator(device="cpu").manual_seed(cfg.seed)
        loader = step_loader(dataset, vc.batch_size, vc.steps, start_step, cfg.seed, dist, "value.batch_size",
                             cfg.data.num_workers)

        def imagined(step: int, batch):
            gen.manual_seed(step_seed(cfg.seed, step, Stream.VALUE))  # the plan of step k depends only on k
            return imagine_branches(wm, policy, normalizer, batch, vc.horizon, generator=gen, shard=dist.shard,
                                    plans=vc.plans)

        steps = (imagined(step, batch) for step, batch in enumerate(loader, start=start_step))
    announce(header(f"value ({vc.mode})", sum(p.numel() for p in rv.value.parameters()), device, dist.world_size, [entry],
                    start_step, vc.steps, vc.batch_size, extra=extra), dist.is_main)
    bar = progress(f"value ({vc.mode})", vc.steps, start_step, dist.is_main)
    timer = StepTimer()
    done = start_step
    for step, (feat, feat_p, rewards) in enumerate(steps, start=start_step):
        loss, metrics = loss_fn(feat, feat_p, rewards)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        rv.update_target()
        timer.tick()
        done = step + 1
        if done % vc.log_every == 0 or done == vc.steps:
            row = mean_over_ranks(value_metrics(metrics, feat, feat_p), dist)
            run.log(done, {**row, **timer.rates()})
            bar.set_postfix(loss=f"{row['train/loss']:.4f}")
        bar.update(1)
        ckpts.step_done(done)
    bar.close()
    ckpts.final(done)
    finish(run, dist)
    return run.root


def value_metrics(metrics: dict[str, torch.Tensor], feat: torch.Tensor, feat_p: torch.Tensor) -> dict[str, float]:
    """A step's metric row (names of :mod:`lpstrain.metrics`): ``train/loss`` and ``value/*``:
    the mean value and λ-return of each branch, the mean penalty of the policy branch
    (``r' - r``; absent in ``vanilla``, 0 in ``bootstrap``) and ``value/cos_sim``, the mean
    cosine similarity of the expert's and the policy's imagined states (the states each step
    reaches, those the penalty compares; logged in every mode)."""
    row = {"train/loss": float(metrics["loss"])}
    row.update({f"value/{k}": float(v) for k, v in metrics.items() if k != "loss"})
    row["value/cos_sim"] = float(F.cosine_similarity(per_plan(feat, feat_p)[:, 1:], feat_p[:, 1:], dim=-1).mean())
    return row
