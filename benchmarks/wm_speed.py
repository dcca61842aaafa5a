"""World-model speed on this machine, side by side with NM512/dreamerv3-torch.

Measures, for each size, one training step (encoder + RSSM + heads + KL + backward +
clip + Adam) at batch ``B x T``, and the time to imagine ``B`` plans of 16 steps. The reference
(``WorldModel._train`` and ``RSSM.imagine_with_action`` of NM512/dreamerv3-torch, unmodified)
runs in the same process at the same sizes, interleaved step by step with ours so that both see
the same machine load; the medians and their ratio are reported, with the loss terms of both
on the same batch.

Sizes: the presets ``tiny``, ``small``, ``paper`` (``paper`` is DreamerV3-small) at batch
``--batch x --seq``, and ``grid``: the world model of ``manifests/lift_sim_cpu.yaml`` at that
manifest's finetuning batch (8 x 16).

The reference is read at run time from ``--reference``: a checkout, or a git directory (files
are taken from its HEAD into a temporary directory). Without it only our numbers are measured.

``--profile`` adds, per size, where one step of ours goes (1 thread, CPU seconds): each forward
phase (image encoder, RSSM observe loop, image decoder, reward/continue heads, and the rest: the
frames' float conversion, the loss terms and the KL), backward, gradient clipping and Adam, and backward split by the kind of op
(from one step under ``torch.profiler``).

    python benchmarks/wm_speed.py --reference /path/to/dreamerv3-torch --presets grid paper --clock cpu
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpstrain.config import load_config  # noqa: E402
from lpstrain.world_model.config import PRESETS, WorldModelConfig  # noqa: E402
from lpstrain.world_model.model import WorldModel  # noqa: E402

ACTION_DIM = 7
GRID_MANIFEST = ROOT / "manifests" / "lift_sim_cpu.yaml"
SIZES = ("tiny", "small", "paper", "grid")
CAMERA_KEY = "image_agentview"  # our batch's frames (image_<camera>; the model's one camera)


def size_of(name: str, batch: int, seq: int) -> tuple[WorldModelConfig, int, int]:
    """(world-model sizes, B, T) of a ``--presets`` name."""
    if name == "grid":
        cfg = load_config(GRID_MANIFEST)
        return cfg.world_model, cfg.finetune.batch_size, cfg.finetune.seq_len
    return WorldModelConfig(**PRESETS[name]["world_model"]), batch, seq


def reference_dir(path: str) -> Path:
    p = Path(path)
    if (p / "models.py").is_file():
        return p
    out = Path(tempfile.mkdtemp(prefix="dreamerv3-ref-"))
    for name in ("models.py", "networks.py", "tools.py", "configs.yaml"):
        text = subprocess.run(["git", f"--git-dir={p}", "show", f"HEAD:{name}"], check=True, capture_output=True).stdout
        (out / name).write_bytes(text)
    return out


def load_reference(path: Path):
    # tools.py imports a TensorBoard writer the world model never uses
    stub = types.ModuleType("torch.utils.tensorboard")
    stub.SummaryWriter = object
    sys.modules.setdefault("torch.utils.tensorboard", stub)
    sys.path.insert(0, str(path))
    import models  # noqa: F401

    # its metrics go to numpy through this helper, which numpy's lack of bfloat16 breaks under
    # CPU autocast (--reference-bf16); casting the logged scalars to float32 changes no math
    models.to_np = lambda x: x.detach().float().cpu().numpy()
    return sys.modules["models"]


def reference_model(models, path: Path, cfg: WorldModelConfig):
    import yaml

    d = yaml.safe_load((path / "configs.yaml").read_text())["defaults"]
    d.update(
        dyn_deter=cfg.deter, dyn_hidden=cfg.hidden, dyn_stoch=cfg.stoch, dyn_discrete=cfg.classes,
        units=cfg.mlp_units, num_actions=ACTION_DIM, device="cpu", precision=32,
        model_lr=1e-4, opt_eps=1e-8, grad_clip=1000.0, weight_decay=0.0, unimix_ratio=cfg.unimix,
        kl_free=cfg.free_bits, dyn_scale=cfg.kl_dyn, rep_scale=cfg.kl_rep,
    )
    d["encoder"] = dict(d["encoder"], cnn_depth=cfg.cnn_depth)
    d["decoder"] = dict(d["decoder"], cnn_depth=cfg.cnn_depth)
    d["reward_head"] = dict(d["reward_head"], layers=cfg.mlp_layers)
    d["cont_head"] = dict(d["cont_head"], layers=cfg.mlp_layers)
    config = types.SimpleNamespace(**d)
    S = cfg.image_size
    box = lambda *shape: types.SimpleNamespace(shape=shape)  # noqa: E731
    obs_space = types.SimpleNamespace(spaces={
        "image": box(S, S, 3), "is_first": box(1), "is_last": box(1), "is_terminal": box(1), "reward": box(1),
    })
    return models.WorldModel(obs_space, None, 0, config)


def make_batch(B: int, T: int, S: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    # smooth images (random images are not what a decoder learns)
    base = rng.integers(0, 255, (B, 1, S // 8, S // 8, 3)).astype(np.float32)
    img = np.repeat(np.repeat(base, 8, 2), 8, 3)
    img = np.clip(img + rng.normal(0, 8, (B, T, S, S, 3)), 0, 255).astype(np.uint8)
    is_first = np.zeros((B, T), bool)
    is_first[:, 0] = True
    return {
        CAMERA_KEY: img,
        "action": rng.uniform(-1, 1, (B, T, ACTION_DIM)).astype(np.float32),
        "reward": (rng.random((B, T)) < 0.05).astype(np.float32),
        "is_first": is_first,
        "is_terminal": np.zeros((B, T), bool),
    }


def _median_after_warmup(ts: list[float]) -> float:
    return statistics.median(ts[1:])


def train_step(model: WorldModel, opt: torch.optim.Optimizer, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """One step of ours, as the training loop does it: loss, backward, clip, Adam."""
    loss, metrics = model(batch)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1000.0)
    opt.step()
    return metrics


def profile_step(cfg: WorldModelConfig, batch: dict[str, torch.Tensor], steps: int) -> dict:
    """Where one training step of ours goes, in CPU seconds of the (only) thread: medians over
    ``steps`` steps of each phase, and backward split by op kind from one profiled step."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = WorldModel(cfg, ACTION_DIM)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, eps=1e-8, fused=True)
    clock = time.thread_time
    spans: dict[str, float] = {}

    def timed(name: str, fn):
        def wrapper(*a, **k):
            t = clock()
            out = fn(*a, **k)
            spans[name] = spans.get(name, 0.0) + clock() - t
            return out
        return wrapper

    # the forward phases, timed where the model calls them (instance attributes shadow methods)
    model.encoder.forward = timed("encoder", model.encoder.forward)
    model.rssm.observe = timed("rssm_observe", model.rssm.observe)
    model.decoder.forward = timed("decoder", model.decoder.forward)
    model.reward_head.forward = timed("heads", model.reward_head.forward)
    model.cont_head.forward = timed("heads", model.cont_head.forward)
    rows = []
    for _ in range(steps + 1):
        spans.clear()
        t0 = clock()
        loss, _ = model(batch)
        t1 = clock()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t2 = clock()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1000.0)
        t3 = clock()
        opt.step()
        t4 = clock()
        row = dict(spans)
        row["loss_kl_rest"] = (t1 - t0) - sum(spans.values())
        row.update(backward=t2 - t1, clip=t3 - t2, adam=t4 - t3, step=t4 - t0)
        rows.append(row)
    out = {k: _median_after_warmup([r[k] for r in rows]) for k in rows[0]}
    out["share"] = {k: round(v / out["step"], 3) for k, v in out.items() if k != "step"}

    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        loss, _ = model(batch)
        loss.backward()
    prefix = "autograd::engine::evaluate_function: "
    nodes = {e.key[len(prefix):]: e.cpu_time_total for e in prof.key_averages() if e.key.startswith(prefix)}
    kinds = {"conv": ("Convolution",), "matmul": ("Mm", "Addmm", "Bmm"), "layer_norm": ("NativeLayerNorm",),
             "silu": ("Silu",)}
    by_kind = {k: 0.0 for k in (*kinds, "other")}
    for name, us in nodes.items():
        kind = next((k for k, pre in kinds.items() if name.startswith(pre)), "other")
        by_kind[kind] += us
    total = sum(by_kind.values()) or 1.0
    out["backward_share_by_op"] = {k: round(v / total, 3) for k, v in by_kind.items()}
    return out


def measure_training(cfg, batch, np_batch, ref, steps: int, clock, bf16: bool = True, ref_bf16=None) -> dict:
    """Interleave ours (float32), ours (bf16 autocast; a second copy from the same seed) and the
    reference step by step, each training on the same fixed batch (the reference reads the
    frames under its own key, ``image``). ``ref_bf16``: a second reference model, run under the
    same CPU bf16 autocast as ours (its own ``precision`` option autocasts on CUDA only)."""
    ref_batch = {("image" if k == CAMERA_KEY else k): v for k, v in np_batch.items()}
    models = {}
    for name in ("fp32", "bf16") if bf16 else ("fp32",):
        torch.manual_seed(0)
        m = WorldModel(cfg, ACTION_DIM)
        models[name] = (m, torch.optim.Adam(m.parameters(), lr=1e-4, eps=1e-8, fused=True))

    def our_step(name: str):
        model, opt = models[name]
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=name == "bf16"):
            m = train_step(model, opt, batch)
        return {k: round(float(v), 3) for k, v in m.items()}

    def ref_step(model, amp: bool):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            _, _, m = model._train(ref_batch)
        keep = ("model_loss", "image_loss", "reward_loss", "cont_loss", "dyn_loss", "rep_loss", "kl")
        return {k: round(float(np.asarray(m[k], dtype=np.float32)), 3) for k in keep if k in m}

    runs = {f"ours_{name}": (lambda name=name: our_step(name)) for name in models}
    if ref is not None:
        runs["reference"] = lambda: ref_step(ref, False)
    if ref_bf16 is not None:
        runs["reference_bf16"] = lambda: ref_step(ref_bf16, True)
    ref_bf16_error = None
    times = {k: [] for k in runs}
    losses = {k: [] for k in runs}
    for i in range(steps + 1):
        for name, fn in list(runs.items()):
            t = clock()
            try:
                losses[name].append(fn())
            except Exception as e:  # the reference under bf16: recorded, not raised (the answer)
                if name != "reference_bf16":
                    raise
                ref_bf16_error = f"step {i + 1}: {type(e).__name__}: {str(e).splitlines()[0]}"
                del runs[name], times[name], losses[name]
                ref_bf16 = None
                continue
            times[name].append(clock() - t)
    out = {f"step_s_{k}": _median_after_warmup(v) for k, v in times.items()}
    if ref is not None:
        out["ratio_fp32"] = out["step_s_ours_fp32"] / out["step_s_reference"]
        if bf16:
            out["ratio_bf16"] = out["step_s_ours_bf16"] / out["step_s_reference"]
    if ref_bf16 is not None and bf16:
        out["ratio_bf16_both"] = out["step_s_ours_bf16"] / out["step_s_reference_bf16"]
    if ref_bf16_error:
        out["reference_bf16_error"] = ref_bf16_error
    out["losses_first_last"] = {k: [v[0], v[-1]] for k, v in losses.items()}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["tiny", "small", "paper"], choices=SIZES,
                    help="Sizes to measure: presets, or grid (manifests/lift_sim_cpu.yaml at its batch 8 x 16).")
    ap.add_argument("--batch", type=int, default=16, help="Sequences per training batch.")
    ap.add_argument("--seq", type=int, default=32, help="Frames per sequence.")
    ap.add_argument("--steps", type=int, default=4, help="Timed training steps per model (after 1 warm-up).")
    ap.add_argument("--imagine", type=int, nargs="*", default=[64, 256], help="Plan batch sizes to imagine (none: skip).")
    ap.add_argument("--horizon", type=int, default=16, help="Imagination horizon.")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads for the wall-clock measurement.")
    ap.add_argument("--clock", choices=["both", "cpu", "wall"], default="both",
                    help="cpu: CPU seconds of one thread (insensitive to other load); wall: wall-clock at --threads.")
    ap.add_argument("--no-bf16", action="store_true", help="Skip ours under bf16 autocast (slow without native bf16).")
    ap.add_argument("--profile", action="store_true", help="Also report where one step of ours goes (see above).")
    ap.add_argument("--no-train", action="store_true", help="Measure imagination only.")
    ap.add_argument("--reference", default=None, help="NM512/dreamerv3-torch checkout or git directory.")
    ap.add_argument("--reference-bf16", action="store_true",
                    help="Also time the reference under CPU bf16 autocast, as ours trains (ratio_bf16_both); "
                         "if it cannot train under it, the error is recorded (reference_bf16_error).")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "wm_speed.json"), help="JSON results file.")
    args = ap.parse_args()

    ref_path = reference_dir(args.reference) if args.reference else None
    models = load_reference(ref_path) if ref_path else None
    results = {
        "batch": args.batch, "seq": args.seq, "threads": args.threads, "clock": args.clock, "torch": torch.__version__,
        "reference": "NM512/dreamerv3-torch WorldModel._train / RSSM.imagine_with_action" if models else None,
        "note": "wall: median wall-clock seconds at --threads, the three models interleaved step by step; "
                "cpu: median CPU seconds of the (only) thread at 1 thread, insensitive to other load on the machine",
        "load_average_at_start": list(__import__("os").getloadavg()),
        "presets": {},
    }
    modes = [m for m in (("wall", args.threads, time.perf_counter), ("cpu", 1, time.thread_time))
             if args.clock in ("both", m[0])]
    for preset in args.presets:
        cfg, B, T = size_of(preset, args.batch, args.seq)
        torch.manual_seed(0)
        ours = WorldModel(cfg, ACTION_DIM)
        np_batch = make_batch(B, T, cfg.image_size)
        batch = {k: torch.from_numpy(v) for k, v in np_batch.items()}
        ref = reference_model(models, ref_path, cfg) if models else None
        row: dict = {"world_model": dataclasses.asdict(cfg), "batch": B, "seq": T,
                     "params_ours": sum(p.numel() for p in ours.parameters())}
        if ref is not None:
            row["params_reference"] = sum(p.numel() for p in ref.parameters())
        if args.profile:
            row["profile_cpu"] = profile_step(cfg, batch, args.steps)
        if not args.no_train:
            for mode, threads, clock in modes:
                torch.set_num_threads(threads)
                ref_bf16 = reference_model(models, ref_path, cfg) if models and args.reference_bf16 else None
                row[mode] = measure_training(cfg, batch, np_batch, ref, args.steps, clock, not args.no_bf16, ref_bf16)
        # imagination: B plans x horizon steps from a start state, no gradients, float32
        for mode, threads, clock in modes:
            torch.set_num_threads(threads)
            for nb in args.imagine:
                acts = torch.rand(nb, args.horizon, ACTION_DIM) * 2 - 1
                with torch.no_grad():
                    start = ours.initial(nb)
                    rstart = ref.dynamics.initial(nb) if ref is not None else None
                    t_o, t_b, t_r = [], [], []
                    for _ in range(6):
                        t = clock()
                        ours.imagine(start, acts)
                        t_o.append(clock() - t)
                        if not args.no_bf16:
                            t = clock()
                            with torch.autocast("cpu", dtype=torch.bfloat16):
                                ours.imagine(start, acts)
                            t_b.append(clock() - t)
                        if ref is not None:
                            t = clock()
                            ref.dynamics.imagine_with_action(acts, rstart)
                            t_r.append(clock() - t)
                    row[f"imagine_{mode}_B{nb}_s_ours"] = _median_after_warmup(t_o)
                    if t_b:
                        row[f"imagine_{mode}_B{nb}_s_ours_bf16"] = _median_after_warmup(t_b)
                    if ref is not None:
                        row[f"imagine_{mode}_B{nb}_s_reference"] = _median_after_warmup(t_r)
        torch.set_num_threads(args.threads)
        results["presets"][preset] = row
        print(json.dumps({preset: {k: v for k, v in row.items() if k != "world_model"}}, indent=1), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
