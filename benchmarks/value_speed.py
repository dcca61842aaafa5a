"""The value stage's training throughput: fresh plans at every step against a plan bank, in one run.

Both ways train the same :class:`~lpstrain.value.model.RobustValue` on the models of a grid
manifest (default ``manifests/can_sim_cpu.yaml``: its finetuned world model and ``small``
diffusion policy with two 84 px cameras, random weights, the manifest's value sizes) over the
same synthetic windows:

* **fresh** (``value.plan_bank=0``, Algorithm 1 as published): each step samples a plan per
  window from the policy and imagines both branches, then the value's loss, backward and Adam;
* **bank** (``value.plan_bank=K``): :meth:`PlanBank.build` imagines every window once with K
  plans, then each step draws its rows from the bank.

The two are timed in the same process, one after the other, at ``--threads`` and the paper's
batch of 64 windows (``--batch``). Reported: windows per second of each way's steps, the bank's
build rate, and the time each would take for the paper's value budget (20000 steps of 64
windows) on a dataset of ``--dataset-windows`` windows (default 6393, Can's 30 demos; the
bank's build scaled from its measured rate), with their ratio.

    python benchmarks/value_speed.py --windows 512 --plans 8 --steps 10 --threads 1
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpsdata.stats import Normalizer  # noqa: E402
from lpstrain.config import load_config  # noqa: E402
from lpstrain.policy.model import DiffusionPolicy  # noqa: E402
from lpstrain.value.model import RobustValue  # noqa: E402
from lpstrain.value.train import CONTEXT, PlanBank, imagine_branches  # noqa: E402
from lpstrain.world_model.model import WorldModel  # noqa: E402

A, P = 7, 9
PAPER_STEPS, PAPER_BATCH = 20000, 64


class Windows(torch.utils.data.Dataset):
    """``n`` synthetic value windows (``CONTEXT + horizon - 1`` frames of every camera)."""

    def __init__(self, n: int, horizon: int, cameras: list[str], size: int, seed: int = 0):
        rng = np.random.default_rng(seed)
        W = CONTEXT + horizon - 1
        self.data = {f"image_{c}": torch.from_numpy(rng.integers(0, 256, (n, W, size, size, 3), dtype=np.uint8)) for c in cameras}
        self.data["action"] = torch.from_numpy(rng.uniform(-1, 1, (n, W, A)).astype(np.float32))
        self.data["proprio"] = torch.from_numpy(rng.uniform(-1, 1, (n, W, P)).astype(np.float32))
        self.data["reward"] = torch.from_numpy((rng.random((n, W)) < 0.05).astype(np.float32))
        self.data["is_first"] = torch.zeros(n, W, dtype=torch.bool)
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[i] for k, v in self.data.items()}

    def batch(self, rows: np.ndarray) -> dict[str, torch.Tensor]:
        idx = torch.from_numpy(rows)
        return {k: v[idx] for k, v in self.data.items()}


def models(manifest: Path):
    cfg = load_config(manifest)
    norm = Normalizer({"min": [-1.0] * A, "max": [1.0] * A}, "minmax")
    pn = Normalizer({"min": [-1.0] * P, "max": [1.0] * P}, "minmax")
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg.policy, list(cfg.data.policy_cameras), A, norm, P, pn).eval().requires_grad_(False)
    wm = WorldModel(cfg.world_model, A, [cfg.data.camera]).eval().requires_grad_(False)
    return cfg, wm, policy, norm


def value_step(rv: RobustValue, opt: torch.optim.Optimizer, feat, feat_p, rewards) -> float:
    loss, _ = rv.loss(feat, feat_p, rewards)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    rv.update_target()
    return float(loss.detach())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--manifest", default=str(ROOT / "manifests" / "can_sim_cpu.yaml"))
    ap.add_argument("--windows", type=int, default=256, help="synthetic windows (the bank's rows)")
    ap.add_argument("--plans", type=int, default=8, help="plans per window in the bank (value.plan_bank)")
    ap.add_argument("--steps", type=int, default=20, help="timed fresh-plan steps (the bank's: 50x as many)")
    ap.add_argument("--batch", type=int, default=PAPER_BATCH, help="windows per step")
    ap.add_argument("--dataset-windows", type=int, default=6393, help="windows of the dataset the budget is for")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "value_speed.json"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg, wm, policy, norm = models(Path(args.manifest))
    vc = cfg.value
    B = args.batch
    data = Windows(args.windows, vc.horizon, sorted({cfg.data.camera, *cfg.data.policy_cameras}), policy.encoder.image_size)
    rng = np.random.default_rng(0)

    def fresh_value():
        torch.manual_seed(0)
        rv = RobustValue(wm.feature_dim, vc.units, vc.layers, vc.mode, vc.gamma, vc.lam, vc.target_tau)
        return rv, torch.optim.Adam(rv.value.parameters(), lr=vc.lr)

    # fresh plans at every step (one warm-up step first)
    rv, opt = fresh_value()
    gen = torch.Generator().manual_seed(0)
    batches = [data.batch(rng.integers(0, args.windows, B)) for _ in range(args.steps + 1)]
    value_step(rv, opt, *imagine_branches(wm, policy, norm, batches[0], vc.horizon, generator=gen))
    t0 = time.perf_counter()
    for b in batches[1:]:
        value_step(rv, opt, *imagine_branches(wm, policy, norm, b, vc.horizon, generator=gen))
    fresh_s = (time.perf_counter() - t0) / args.steps

    # the bank: built once, then steps that only draw from it
    t0 = time.perf_counter()
    bank = PlanBank.build(wm, policy, norm, data, vc.horizon, args.plans, seed=0, show=False)
    build_s = time.perf_counter() - t0
    rv, opt = fresh_value()
    bank_steps = 50 * args.steps
    value_step(rv, opt, *bank.draw(0, 0, B, 1))
    t0 = time.perf_counter()
    for step in range(1, bank_steps + 1):
        value_step(rv, opt, *bank.draw(0, step, B, 1))
    bank_s = (time.perf_counter() - t0) / bank_steps

    paper_windows = PAPER_STEPS * PAPER_BATCH
    fresh_paper = fresh_s / B * paper_windows
    bank_paper = build_s / args.windows * args.dataset_windows + bank_s / B * paper_windows
    res = {
        "manifest": str(Path(args.manifest).relative_to(ROOT) if Path(args.manifest).is_relative_to(ROOT) else args.manifest),
        "machine": platform.machine(), "threads": args.threads, "windows": args.windows, "bank_plans": args.plans,
        "batch": B, "world_model_feature_dim": wm.feature_dim, "value_units": vc.units,
        "fresh": {"step_s": round(fresh_s, 4), "windows_per_s": round(B / fresh_s, 1), "steps_timed": args.steps},
        "bank": {"build_s": round(build_s, 2), "build_windows_per_s": round(args.windows / build_s, 1),
                 "step_s": round(bank_s, 5), "windows_per_s": round(B / bank_s, 1), "steps_timed": bank_steps,
                 "mib": round(bank.nbytes / 2**20, 1)},
        "step_ratio_bank_over_fresh": round(bank_s / fresh_s, 4),
        "paper_budget": {"steps": PAPER_STEPS, "batch": PAPER_BATCH, "dataset_windows": args.dataset_windows, "fresh_h": round(fresh_paper / 3600, 2),
                         "bank_h": round(bank_paper / 3600, 3), "ratio_bank_over_fresh": round(bank_paper / fresh_paper, 4)},
    }
    print(json.dumps(res, indent=2))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
