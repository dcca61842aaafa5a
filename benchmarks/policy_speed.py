"""Diffusion policy speed: train step per preset and DDIM-10 sampling latency for B plans, side by
side with the reference real-stanford/diffusion_policy in the same process.

For each preset (and ``small-resnet18``: the small preset with ResNet-18's trunk, channels
64/128/256/512, two blocks a stage, as the reference's encoder has) it times

* one train step (loss, backward, AdamW step; no EMA on either side) on a batch of ``--batch``
  windows of two 84 px cameras + proprio, To=2, horizon 16;
* DDIM-10 sampling of B plans of one observation (ours encodes it once; we also time feeding B
  copies, the reference's way).

With ``--reference`` (a checkout or a git directory of real-stanford/diffusion_policy, read at
run time, see ``benchmarks/dp_reference.py``) the reference's ``DiffusionUnetImagePolicy`` is
built at the same UNet sizes (down dims and step-embedding width of the preset) and timed
interleaved with ours, call for call, so that both see the same machine load; both losses on
the same batch are reported. The reference needs torchvision, diffusers and einops beside lps::

    python -m venv /tmp/refvenv && /tmp/refvenv/bin/pip install torch==2.14.1 torchvision==0.29.1 \\
        diffusers einops && /tmp/refvenv/bin/pip install -e .
    /tmp/refvenv/bin/python benchmarks/policy_speed.py --reference /path/to/diffusion_policy

(PyPI's torchvision does not import beside the project's torch 2.13 CPU wheel; 2.14.1 with its
torchvision runs on the CPU.) Inputs are synthetic (no store I/O): this measures the models.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.dp_reference import ReferencePolicy, reference_dir  # noqa: E402
from lpsdata.stats import Normalizer  # noqa: E402
from lpstrain.config import load_config  # noqa: E402
from lpstrain.policy.model import DiffusionPolicy  # noqa: E402

CAMS = ["agentview", "robot0_eye_in_hand"]
A, P = 7, 9
VARIANTS = {"small-resnet18": ("small", ["policy.encoder_channels=[64,128,256,512]", "policy.encoder_blocks=2"])}


def make_policy(name: str) -> DiffusionPolicy:
    preset, overrides = VARIANTS.get(name, (name, []))
    cfg = load_config(None, [f"preset={preset}", *overrides]).policy
    cfg.inference_steps = 10
    an = Normalizer({"min": [-1.0] * A, "max": [1.0] * A}, "minmax")
    pn = Normalizer({"min": [-1.0] * P, "max": [1.0] * P}, "minmax")
    return DiffusionPolicy(cfg, CAMS, A, an, P, pn)


def batch(policy: DiffusionPolicy, n: int, size: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    out = {f"image_{c}": torch.from_numpy(rng.integers(0, 256, (n, 2, size, size, 3), dtype=np.uint8)) for c in CAMS}
    out["proprio"] = torch.from_numpy(rng.uniform(-1, 1, size=(n, 2, P)).astype(np.float32))
    out["action"] = torch.from_numpy(rng.uniform(-1, 1, (n, policy.pred_horizon, A)).astype(np.float32))
    return out


def interleaved(fns: dict[str, callable], repeats: int) -> dict[str, dict[str, float]]:
    """Median wall and CPU seconds of each function, called in turn ``repeats`` times after one
    warm-up call each (interleaving gives every function the same machine load)."""
    for fn in fns.values():
        fn()
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            c, t = time.process_time(), time.perf_counter()
            fn()
            wall[k].append(time.perf_counter() - t)
            cpu[k].append(time.process_time() - c)
    return {k: {"wall_s": statistics.median(wall[k]), "cpu_s": statistics.median(cpu[k])} for k in fns}


def train_step_fn(model, opt, loss_of):
    losses: list[float] = []

    def step():
        loss = loss_of()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return step, losses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="tiny,small,small-resnet18",
                    help="comma list of presets (tiny, small, paper) and variants (small-resnet18)")
    ap.add_argument("--batch", type=int, default=64, help="train batch size")
    ap.add_argument("--sizes", default="1,16,64,256", help="numbers of plans B")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats (median)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reference", default=None, help="checkout or git directory of real-stanford/diffusion_policy")
    ap.add_argument("--out", default="benchmarks/results/policy_speed.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    sizes = [int(s) for s in args.sizes.split(",")]
    ref_path = reference_dir(args.reference) if args.reference else None
    results = {"threads": args.threads, "torch": torch.__version__, "machine": platform.machine(),
               "batch": args.batch, "reference": args.reference, "load_average_start": list(os.getloadavg()), "presets": {}}
    for name in args.presets.split(","):
        policy = make_policy(name)
        img = 84 if name != "tiny" else 32
        opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
        b = batch(policy, args.batch, img, rng)
        gen = torch.Generator().manual_seed(0)

        def our_loss():
            policy.train()
            return policy.compute_loss(b, generator=gen)

        ours_step, ours_losses = train_step_fn(policy, opt, our_loss)
        enc = sum(p.numel() for p in policy.encoder.parameters())
        row = {"params_M": round(sum(p.numel() for p in policy.parameters()) / 1e6, 3),
               "unet_params_M": round(sum(p.numel() for p in policy.unet.parameters()) / 1e6, 3),
               "encoder_params_M": round(enc / 1e6, 3), "image_px": img, "crop_px": policy.encoder.crop_size}
        train_fns = {"ours": ours_step}
        ref = None
        if ref_path is not None and name != "tiny":
            ref = ReferencePolicy(ref_path, CAMS, img, policy.encoder.crop_size, P, A, list(policy.cfg.down_dims),
                                  policy.cfg.step_embed_dim, inference_steps=10)
            rb = ref.batch(b)
            ref_opt = torch.optim.AdamW(ref.parameters(), lr=1e-4)
            ref_step, ref_losses = train_step_fn(ref, ref_opt, lambda: ref.compute_loss(rb))
            train_fns["reference"] = ref_step
            row["reference_params_M"] = round(ref.params / 1e6, 3)
            row["reference_unet_params_M"] = round(ref.unet_params / 1e6, 3)
            row["reference_encoder_params_M"] = round(ref.encoder_params / 1e6, 3)
        t = interleaved(train_fns, args.repeats)
        row["train_step_s"], row["train_step_cpu_s"] = t["ours"]["wall_s"], t["ours"]["cpu_s"]
        row["train_losses"] = [round(x, 4) for x in ours_losses]
        if ref is not None:
            row["reference_train_step_s"] = t["reference"]["wall_s"]
            row["reference_train_step_cpu_s"] = t["reference"]["cpu_s"]
            row["reference_train_losses"] = [round(x, 4) for x in ref_losses]
            row["train_ratio_vs_reference"] = round(t["ours"]["wall_s"] / t["reference"]["wall_s"], 3)
        one = {k: v[:1] for k, v in b.items() if k != "action"}
        row["sample_s"], row["sample_reencode_s"], row["reference_sample_s"], row["sample_ratio_vs_reference"] = {}, {}, {}, {}
        policy.eval()
        for n in sizes:
            many = {k: v.expand(n, *v.shape[1:]).contiguous() for k, v in one.items()}
            fns = {"ours": lambda: policy.sample(one, num_samples=n),
                   "ours_reencode": lambda: policy.sample(many, num_samples=1)}
            if ref is not None:
                ref_obs = ref.batch(many)["obs"]
                fns["reference"] = lambda: ref.predict_action(ref_obs)
            with torch.no_grad():
                s = interleaved(fns, args.repeats)
            row["sample_s"][str(n)] = s["ours"]["wall_s"]
            row["sample_reencode_s"][str(n)] = s["ours_reencode"]["wall_s"]
            if ref is not None:
                row["reference_sample_s"][str(n)] = s["reference"]["wall_s"]
                row["sample_ratio_vs_reference"][str(n)] = round(s["ours"]["wall_s"] / s["reference"]["wall_s"], 3)
        row["encode_once_speedup"] = {k: round(row["sample_reencode_s"][k] / v, 2) for k, v in row["sample_s"].items()}
        results["presets"][name] = row
        print(json.dumps({name: row}), flush=True)
    results["load_average_end"] = list(os.getloadavg())
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
