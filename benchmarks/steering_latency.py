"""Decision latency of LPS (sample B plans + imagine all + score) against the policy's own
sampling of the same B plans, in one run, at the `small` preset sizes (weights random:
latency does not depend on them).

    python benchmarks/steering_latency.py [--plans 16 64 256] [--horizon 16] [--repeats 5]

Reports per B: policy sampling time, steering decision time and their ratio (goal <= 1.5).
With ``--reference`` (a checkout or git directory of real-stanford/diffusion_policy, read at run
time; see ``benchmarks/dp_reference.py`` and ``policy_speed.py`` for the environment it needs)
the reference's own ``predict_action`` of B plans (B copies of the observation, DDIM-10, same
UNet sizes) is timed in the same loop, and the steering decision is reported against it.

``--profile`` adds, per B, where the policy's sampling of the B plans goes (one pass under
``torch.profiler``): the shares of its CPU time in matrix products (``addmm``/``mm``/``bmm``),
convolutions, copies and everything else, and the matrix products' rate (GFLOP/s, from their
shapes) beside the rate of the same core on the product that does most of the arithmetic,
alone, and on a 1024^3 one, timed in the same run: how far the sampling's arithmetic is from
the core's.
"""

from __future__ import annotations

import argparse
import json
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
from lpstrain.steering import Steering  # noqa: E402
from lpstrain.value.model import RobustValue  # noqa: E402
from lpstrain.world_model.model import WorldModel  # noqa: E402


def best_of(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


MATMULS = ("aten::addmm", "aten::mm", "aten::bmm")


def matmul_dims(name: str, shapes: list) -> tuple[int, int, int, int]:
    """(batch, M, K, N) of one matrix-product op from its recorded input shapes."""
    if name == "aten::addmm":  # (bias, (M, K), (K, N))
        (m, k), (_, n) = shapes[1], shapes[2]
        return 1, m, k, n
    if name == "aten::mm":
        (m, k), (_, n) = shapes[0], shapes[1]
        return 1, m, k, n
    (b, m, k), (_, _, n) = shapes[0], shapes[1]  # bmm
    return b, m, k, n


def gemm_rate(m: int, k: int, n: int, repeats: int) -> float:
    """GFLOP/s of this core on one (M, K) x (K, N) float32 product."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    reps = max(1, int(2e9 // (2.0 * m * k * n)))  # about 2 GFLOP per timing
    t = best_of(lambda: [torch.mm(a, b) for _ in range(reps)], repeats)
    return 2.0 * m * k * n * reps / t / 1e9


def profile_sampling(sample, repeats: int) -> dict:
    """Where one call of ``sample`` goes: op-kind shares of the self CPU time and the matrix
    products' rate beside the core's on the one doing the most arithmetic, alone, and on a 1024^3
    product."""
    from torch.profiler import ProfilerActivity, profile

    sample()
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        sample()
    kinds = {"matmul": 0.0, "convolution": 0.0, "copy": 0.0, "other": 0.0}
    flops, largest = 0.0, (0.0, None)
    for e in prof.key_averages(group_by_input_shape=True):
        t = e.self_cpu_time_total / 1e6
        if e.key in MATMULS:
            kinds["matmul"] += t
            b, m, k, n = matmul_dims(e.key, e.input_shapes)
            flops += 2.0 * b * m * k * n * e.count
            if b * m * k * n * e.count > largest[0]:  # the product that does the most arithmetic
                largest = (b * m * k * n * e.count, (b * m, k, n))
        elif "convolution" in e.key:
            kinds["convolution"] += t
        elif e.key in ("aten::copy_", "aten::clone", "aten::contiguous"):
            kinds["copy"] += t
        else:
            kinds["other"] += t
    total = sum(kinds.values())
    out = {f"share_{k}": v / total for k, v in kinds.items()}
    out["profiled_cpu_s"] = total
    out["matmul_gflops"] = flops / kinds["matmul"] / 1e9 if kinds["matmul"] else None
    if largest[1] is not None:
        out["largest_matmul_mkn"] = list(largest[1])
        out["core_gflops_largest_matmul"] = gemm_rate(*largest[1], repeats)
    out["core_gflops_1024"] = gemm_rate(1024, 1024, 1024, repeats)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plans", type=int, nargs="+", default=[16, 64, 256])
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--preset", default="small")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reference", default=None, help="checkout or git directory of real-stanford/diffusion_policy")
    ap.add_argument("--profile", action="store_true", help="Also report where the policy's sampling goes (see above).")
    ap.add_argument("--out", default="benchmarks/results/steering_latency.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = load_config(None, [f"preset={args.preset}"])
    A, P = 7, 9
    cams = ["agentview", "robot0_eye_in_hand"]
    act_norm = Normalizer({"min": [-1.0] * A, "max": [1.0] * A}, "minmax")
    prop_norm = Normalizer({"min": [-1.0] * P, "max": [1.0] * P}, "minmax")
    policy = DiffusionPolicy(cfg.policy, cams, A, act_norm, P, prop_norm).eval()
    wm = WorldModel(cfg.world_model, A, ["agentview"]).eval()
    rv = RobustValue(wm.feature_dim, cfg.value.units, cfg.value.layers).eval()
    size = 84
    rng = np.random.default_rng(0)
    frames = {c: rng.integers(0, 255, (2, size, size, 3), dtype=np.uint8) for c in cams}
    obs = {**{f"image_{c}": f for c, f in frames.items()}, "proprio": rng.normal(size=(2, P)).astype(np.float32)}
    batch = {k: torch.as_tensor(v)[None] for k, v in obs.items()}
    ref = None
    if args.reference:
        ref = ReferencePolicy(reference_dir(args.reference), cams, size, policy.encoder.crop_size, P, A,
                              list(cfg.policy.down_dims), cfg.policy.step_embed_dim, inference_steps=10)
    out = {"preset": args.preset, "horizon": args.horizon, "threads": args.threads, "torch": torch.__version__,
           "policy_inference_steps": cfg.policy.inference_steps, "reference": args.reference, "rows": []}
    for B in args.plans:
        st = Steering(wm, act_norm, policy, rv, num_plans=B, horizon=args.horizon)
        st.observe({c: frames[c][-1] for c in wm.cameras}, None)
        with torch.no_grad():
            t_policy = best_of(lambda: policy.sample(batch, num_samples=B), args.repeats)
            t_steer = best_of(lambda: st.plan(obs), args.repeats)
            plans = policy.sample(batch, num_samples=B)[:, : args.horizon]
            t_score = best_of(lambda: st.score(plans), args.repeats)
            if ref is not None:
                ref_obs = ref.batch({k: v.expand(B, *v.shape[1:]).contiguous() for k, v in batch.items()})["obs"]
                t_ref = best_of(lambda: ref.predict_action(ref_obs), args.repeats)
        row = {"B": B, "policy_sample_s": t_policy, "steering_decision_s": t_steer, "imagine_and_score_s": t_score,
               "ratio_steering_over_sampling": t_steer / t_policy}
        if ref is not None:
            row["reference_sample_s"] = t_ref
            row["ratio_steering_over_reference_sampling"] = t_steer / t_ref
            row["ratio_sampling_over_reference_sampling"] = t_policy / t_ref
        if args.profile:
            with torch.no_grad():
                row["policy_sample_profile"] = profile_sampling(lambda: policy.sample(batch, num_samples=B), args.repeats)
        out["rows"].append(row)
        print(json.dumps(row))
    try:
        out["load_average"] = list(__import__("os").getloadavg())
    except OSError:
        pass
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
