"""Training-step speed of this tree against an earlier revision of itself, in the same run.

The baseline is the project at ``--baseline-rev`` (a commit, tag or branch of this repository),
unpacked with ``git archive`` into a temporary directory. Each round runs one probe process per
side (the order alternates from round to round so that both meet the same machine load); a probe
imports ``lpsdata`` / ``lpstrain`` from its side's tree, builds the stage's model at the same
sizes from the same seed, and times ``--steps`` train steps (loss, backward, optimizer) on one
fixed synthetic batch after a warm-up step, under the autocast its own training loop uses with
``amp`` on (``--no-amp``: float32 on both sides, the code alone). Reported per stage: the median step time of each
side, their ratio (this tree / baseline, below 1 is faster), and the largest relative difference
between the two sides' losses at the same step (the speed-up's numerics: same batch, same seed).

    python benchmarks/speedup.py --baseline-rev 42ade66 --stages policy,world_model

Stages: ``policy`` (the ``small`` diffusion policy, two 84 px cameras + proprio, To=2, batch
``--batch``), ``world_model`` (the world model of ``manifests/lift_sim_cpu.yaml``: 64 px,
deter 256, batch 8 x 16, action input), ``policy_sample`` (not a train step: one decision's
sampling of ``--batch`` plans, 64 by default, as BC and the steering do it; its "losses" are a
fixed random projection of the plans), ``value`` is not probed (its step is dominated by the
world model's imagination, which ``world_model`` covers).

``--compile`` wraps this tree's side in ``torch.compile`` (the policy's encoder and UNet; the
whole world model), so that ``--baseline-rev HEAD --compile`` is eager against compiled code of
the same tree. Each probe's first step (the warm-up, which then includes the compilation) is
reported too (the first probe's compiles into an empty cache, the later ones find its kernels),
and the number of steps after which the first compilation has paid for itself.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CAMS = ["agentview", "robot0_eye_in_hand"]
A, P = 7, 9


# ---------------------------------------------------------------------------- probe (one side)
def _loop_autocast(stage: str, amp: bool):
    """The autocast context this tree's training loop of ``stage`` wraps its forward pass in on
    the CPU with ``amp`` on (off: a no-op), whatever that tree's rule was: the policy's loop
    calls ``autocast(device, amp)``; the world model's called ``autocast(device, amp, cpu=True)``
    in the trees where only it could run bfloat16 on the CPU."""
    import contextlib

    import torch

    if not amp:
        return contextlib.nullcontext()
    try:
        from lpstrain.training import autocast
    except ImportError:  # trees before lpstrain.training
        from lpstrain.runs import autocast
    cpu = torch.device("cpu")
    if stage == "world_model":
        try:
            return autocast(cpu, True, cpu=True)
        except TypeError:
            pass
    return autocast(cpu, True)


def _small_policy():
    """The ``small`` diffusion policy of this tree (two cameras, proprio), built from seed 0."""
    import torch

    from lpsdata.stats import Normalizer
    from lpstrain.config import load_config
    from lpstrain.policy.model import DiffusionPolicy

    cfg = load_config(None, ["preset=small"]).policy
    an = Normalizer({"min": [-1.0] * A, "max": [1.0] * A}, "minmax")
    pn = Normalizer({"min": [-1.0] * P, "max": [1.0] * P}, "minmax")
    torch.manual_seed(0)
    return DiffusionPolicy(cfg, CAMS, A, an, P, pn)


def _compiled_policy(policy, compiled: bool):
    """``policy`` with its encoder and UNet under ``torch.compile`` when ``compiled``."""
    import torch

    if compiled:
        policy.encoder = torch.compile(policy.encoder)
        policy.unet = torch.compile(policy.unet)
    return policy


def _policy_step(batch_size: int, amp: bool, compiled: bool = False):
    import numpy as np
    import torch

    policy = _compiled_policy(_small_policy(), compiled)
    policy.train()
    rng = np.random.default_rng(0)
    batch = {f"image_{c}": torch.from_numpy(rng.integers(0, 256, (batch_size, 2, 84, 84, 3), dtype=np.uint8)) for c in CAMS}
    batch["proprio"] = torch.from_numpy(rng.uniform(-1, 1, (batch_size, 2, P)).astype(np.float32))
    batch["action"] = torch.from_numpy(rng.uniform(-1, 1, (batch_size, policy.pred_horizon, A)).astype(np.float32))
    # the training loop's own optimizer, clipping and EMA (lpstrain.policy.train.run_policy)
    from lpstrain.policy.train import ema_decay_at, ema_update

    pc = policy.cfg
    ema = copy.deepcopy(policy).requires_grad_(False).eval()
    opt = torch.optim.AdamW(policy.parameters(), lr=pc.lr, betas=(0.95, 0.999), weight_decay=pc.weight_decay, fused=True)
    step_no = [0]

    def step() -> float:
        gen = torch.Generator().manual_seed(step_no[0])
        with _loop_autocast("policy", amp):
            loss = policy.compute_loss(batch, generator=gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), pc.grad_clip)
        opt.step()
        ema_update(ema, policy, ema_decay_at(step_no[0], pc.ema_decay))
        step_no[0] += 1
        return float(loss.detach())

    return step


def _policy_sample(plans: int, amp: bool, compiled: bool = False):
    """One decision's sampling: ``plans`` plans (DDIM, the preset's steps) for one observation of
    two 84 px cameras, the observation encoded once. Returns a fixed random projection of the
    plans (the numerics check: the same noise, so the same plans up to float rounding)."""
    import numpy as np
    import torch

    policy = _compiled_policy(_small_policy(), compiled).eval()
    rng = np.random.default_rng(0)
    obs = {f"image_{c}": torch.from_numpy(rng.integers(0, 256, (1, 2, 84, 84, 3), dtype=np.uint8)) for c in CAMS}
    obs["proprio"] = torch.from_numpy(rng.uniform(-1, 1, (1, 2, P)).astype(np.float32))
    proj = torch.from_numpy(rng.normal(size=(plans, policy.pred_horizon, A)).astype(np.float32))

    def step() -> float:
        with _loop_autocast("policy", amp):
            x = policy.sample(obs, num_samples=plans, generator=torch.Generator().manual_seed(0))
        return float((x.float() * proj).sum())

    return step


def _world_model_step(batch_size: int, amp: bool, compiled: bool = False):
    import numpy as np
    import torch

    from lpstrain.world_model.config import WorldModelConfig
    from lpstrain.world_model.model import WorldModel

    cfg = WorldModelConfig(image_size=64, deter=256, hidden=256, stoch=16, classes=16, cnn_depth=16, mlp_units=128)
    torch.manual_seed(0)
    model = WorldModel(cfg, A)
    forward = torch.compile(model) if compiled else model
    rng = np.random.default_rng(0)
    T = 16
    base = rng.integers(0, 255, (batch_size, 1, 8, 8, 3)).astype(np.float32)
    img = np.clip(np.repeat(np.repeat(base, 8, 2), 8, 3) + rng.normal(0, 8, (batch_size, T, 64, 64, 3)), 0, 255)
    is_first = np.zeros((batch_size, T), bool)
    is_first[:, 0] = True
    frames = torch.from_numpy(img.astype(np.uint8))
    batch = {
        "image_agentview": frames,
        "image": frames,  # the key of trees whose world model had one camera
        "action": torch.from_numpy(rng.uniform(-1, 1, (batch_size, T, A)).astype(np.float32)),
        "reward": torch.from_numpy((rng.random((batch_size, T)) < 0.05).astype(np.float32)),
        "is_first": torch.from_numpy(is_first),
        "is_terminal": torch.zeros(batch_size, T, dtype=torch.bool),
    }
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, eps=1e-8, fused=True)  # as the training loop's
    step_no = [0]

    def step() -> float:
        torch.manual_seed(step_no[0])  # the RSSM's latent samples
        step_no[0] += 1
        with _loop_autocast("world_model", amp):
            loss, _ = forward(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1000.0)
        opt.step()
        return float(loss.detach())

    return step


PROBES = {"policy": (_policy_step, 64), "world_model": (_world_model_step, 8), "policy_sample": (_policy_sample, 64)}


def probe(stage: str, steps: int, batch_size: int | None, threads: int, amp: bool, compiled: bool = False) -> dict:
    import torch

    torch.set_num_threads(threads)
    make, default_batch = PROBES[stage]
    step = make(batch_size or default_batch, amp, compiled)
    t = time.perf_counter()
    losses = [step()]  # warm-up (and the compilation)
    first = time.perf_counter() - t
    wall, cpu = [], []
    for _ in range(steps):
        c, t = time.process_time(), time.perf_counter()
        losses.append(step())
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    import lpstrain

    return {"wall_s": wall, "cpu_s": cpu, "first_step_s": first, "losses": losses,
            "lpstrain": str(Path(lpstrain.__file__).parent)}


# ---------------------------------------------------------------------------- orchestration
def unpack(rev: str) -> Path:
    """The tree of ``rev`` (its ``lpsdata`` and ``lpstrain``) in a temporary directory."""
    out = Path(tempfile.mkdtemp(prefix=f"lps-{rev[:12]}-"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "lpsdata", "lpstrain"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive, check=True)
    return out


def revisions(baseline_rev: str) -> tuple[str, str, bool]:
    """The full hashes of ``baseline_rev`` and of HEAD, and whether this tree's ``lpsdata`` /
    ``lpstrain`` have uncommitted changes (then the current side is not HEAD)."""
    def git(*cmd: str, check: bool = True) -> str:
        return subprocess.run(["git", "-C", str(ROOT), *cmd], check=check, capture_output=True, text=True).stdout.strip()

    return git("rev-parse", baseline_rev), git("rev-parse", "HEAD", check=False), bool(
        git("status", "--porcelain", "lpsdata", "lpstrain", check=False))


def run_probe(tree: Path, stage: str, args, compiled: bool = False) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS=str(args.threads))
    if compiled:  # a cache of this run's own: its first probe compiles from nothing
        env["TORCHINDUCTOR_CACHE_DIR"] = str(args.compile_cache)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--probe", stage, "--steps", str(args.steps),
           "--threads", str(args.threads)] + (["--batch", str(args.batch)] if args.batch else []) + (
           ["--no-amp"] if args.no_amp else []) + (["--compile"] if compiled else [])
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    res = json.loads(out.strip().splitlines()[-1])
    if Path(res["lpstrain"]).resolve() != (tree / "lpstrain").resolve():
        raise RuntimeError(f"the probe imported lpstrain from {res['lpstrain']}, not from {tree}")
    return res


def _this_tree_cpu_bf16() -> bool:
    """Whether this machine has native bfloat16 kernels, by this tree's own test."""
    sys.path.insert(0, str(ROOT))
    from lpstrain.training import cpu_bf16_supported

    return cpu_bf16_supported()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-rev", default="HEAD", help="the revision to compare against (git rev)")
    ap.add_argument("--stages", default="policy,world_model", help=f"comma list of {', '.join(PROBES)}")
    ap.add_argument("--rounds", type=int, default=4, help="probe processes per side")
    ap.add_argument("--steps", type=int, default=3, help="timed steps per probe")
    ap.add_argument("--batch", type=int, default=None, help="batch size (default: 64 policy windows, 8 sequences)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-amp", action="store_true",
                    help="both sides in float32 (default: each under its own training loop's autocast with amp on)")
    ap.add_argument("--compile", action="store_true",
                    help="this tree's side under torch.compile (see above; with --baseline-rev HEAD: eager against compiled)")
    ap.add_argument("--out", default="benchmarks/results/speedup.json")
    ap.add_argument("--probe", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.probe:
        print(json.dumps(probe(args.probe, args.steps, args.batch, args.threads, not args.no_amp, args.compile)))
        return
    rev, head, dirty = revisions(args.baseline_rev)
    args.compile_cache = Path(tempfile.mkdtemp(prefix="lps-inductor-"))
    sides = {"baseline": unpack(rev), "current": ROOT}
    results = {"baseline_rev": rev, "current_rev": head, "current_uncommitted_changes": dirty,
               "threads": args.threads, "steps_per_probe": args.steps, "rounds": args.rounds,
               "amp": not args.no_amp, "current_compiled": args.compile, "cpu_bf16": _this_tree_cpu_bf16(),
               "machine": platform.machine(), "load_average_start": list(os.getloadavg()), "stages": {}}
    for stage in args.stages.split(","):
        if stage not in PROBES:
            raise SystemExit(f"--stages: unknown stage {stage!r} (valid: {', '.join(PROBES)})")
        runs: dict[str, list[dict]] = {k: [] for k in sides}
        for r in range(args.rounds):
            order = list(sides) if r % 2 == 0 else list(sides)[::-1]
            for side in order:
                runs[side].append(run_probe(sides[side], stage, args, compiled=args.compile and side == "current"))
        row = {}
        for side, rs in runs.items():
            row[f"{side}_step_s"] = statistics.median([t for r in rs for t in r["wall_s"]])
            row[f"{side}_step_cpu_s"] = statistics.median([t for r in rs for t in r["cpu_s"]])
            row[f"{side}_losses"] = rs[0]["losses"]
            row[f"{side}_first_step_s"] = [r["first_step_s"] for r in rs]
        row["ratio"] = round(row["current_step_s"] / row["baseline_step_s"], 3)
        row["cpu_ratio"] = round(row["current_step_cpu_s"] / row["baseline_step_cpu_s"], 3)
        row["max_rel_loss_diff"] = max(abs(a - b) / max(abs(b), 1e-12)
                                       for a, b in zip(row["current_losses"], row["baseline_losses"]))
        if args.compile:
            saved = row["baseline_step_s"] - row["current_step_s"]
            extra = row["current_first_step_s"][0] - row["baseline_first_step_s"][0]
            row["break_even_steps"] = max(0, round(extra / saved)) if saved > 0 else None  # None: never
        results["stages"][stage] = row
        print(json.dumps({stage: {k: v for k, v in row.items() if not k.endswith("losses")}}), flush=True)
    results["load_average_end"] = list(os.getloadavg())
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
