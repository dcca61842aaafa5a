"""The camera study's table: for each LPS row of a camera grid (``manifests/lift_sim_cpu_camera.yaml``),
what its world model sees, the steering diagnosis of ``steering_choice.py`` (the value's chosen
plan and the world model's own similarity ranking, each as the chosen plan's distance from the
demo over the average plan's: below 1 steers towards the expert), the open-loop prediction of
the target episodes it did not train on (``lps wm predict``), and the closed-loop success on the
grid's dev episodes (what ``lps experiment`` evaluated), with the paired difference from BC: the
BC evaluation of the same policy checkpoint on the same episodes, in whichever row has it.

Run after ``lps experiment MANIFEST``; it trains and evaluates nothing:

    python benchmarks/camera_study.py manifests/lift_sim_cpu_camera.yaml --set 'train_seeds=[2]' \\
        --out benchmarks/results/lift_sim_cpu_camera

The open-loop image error is each model's own view (a wrist image, a whole or cropped agentview
image at the model's size): compare it between rows of the same view only; the latent cosine
compares across views.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from lpstrain.experiment import grid_runs  # noqa: E402
from lpstrain.report import paired_against  # noqa: E402
from lpstrain.training import value_run_name  # noqa: E402
from lpstrain.world_model.predict import predict_from_run  # noqa: E402
from steering_choice import diagnose  # noqa: E402


def closed_loop(eval_dir: Path) -> dict:
    """Each method's dev success (and steps to success) from an evaluation's results.json."""
    f = eval_dir / "results.json"
    if not f.is_file():
        return {}
    doc = json.loads(f.read_text())
    return {m: {"success": r["mean"], "steps_to_success": r.get("steps_to_success"),
                "episodes": doc["episodes_per_seed"] * len(doc["seeds"])} for m, r in doc["methods"].items()}


def episodes_of(eval_dir: Path, method: str) -> dict:
    """``{episode seed: (success, length)}`` of one method's per-seed results, and the policy
    checkpoint it ran."""
    out, policy = {}, None
    for f in sorted((eval_dir / "per_seed").glob(f"{method}_seed*.json")):
        doc = json.loads(f.read_text())
        policy = doc["key"]["checkpoints"]["policy"]  # the policy checkpoint's digest
        r = doc["result"]
        out.update(zip(r["seeds"], zip(r["successes"], r["lengths"])))
    return {"policy": policy, "episodes": out}


def against_bc(lps: dict, bcs: list[dict], label: str) -> dict | None:
    """The paired difference (:func:`lpstrain.report.paired_against`) from the BC evaluation of
    the same policy checkpoint on the same episodes (the grid's rows steer one policy; BC is
    evaluated in one of them)."""
    bc = next((b for b in bcs if b["policy"] == lps["policy"] and set(lps["episodes"]) <= set(b["episodes"])), None)
    if bc is None or not lps["episodes"]:
        return None
    return paired_against(lps["episodes"], {k: bc["episodes"][k] for k in lps["episodes"]}, label)


def view_of(cfg) -> str:
    cams = cfg.data.world_model_cameras()
    parts = []
    for c in cams:
        box = cfg.world_model.crop.get(c)
        parts.append(f"{c} crop {list(box)}" if box else c)
    return " + ".join(parts) + f", {cfg.world_model.image_size} px"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("manifest")
    ap.add_argument("--set", nargs="*", default=[], help="Overrides of the manifest, as given to lps experiment.")
    ap.add_argument("--dataset", default="Lift_Panda", help="The target dataset (the demos steering_choice reads).")
    ap.add_argument("--decisions", type=int, default=12, help="Demo episodes steering_choice samples decisions from.")
    ap.add_argument("--horizon", type=int, default=16, help="Open-loop imagined steps.")
    ap.add_argument("--out", required=True, help="Directory of camera_study.json / .md and the open-loop pictures.")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    runs = grid_runs(args.manifest, args.set)
    bcs = [episodes_of(r.cfg.run_dir("eval"), "bc") for r in runs if "bc" in r.variant.methods]
    for r in runs:
        if "lps" not in r.variant.methods:
            continue
        cfg = r.cfg
        name = r.variant.names.get("lps", cfg.name)
        tag = f"{cfg.name}_seed{r.train_seed}"
        wm_dir, policy_dir, value_dir = cfg.run_dir("finetune"), cfg.run_dir("policy"), cfg.run_dir(value_run_name("lps"))
        row = {"row": name, "experiment": cfg.name, "train_seed": r.train_seed, "view": view_of(cfg),
               "closed_loop": closed_loop(cfg.run_dir("eval")),
               "vs_bc": against_bc(episodes_of(cfg.run_dir("eval"), "lps"), bcs, name)}
        if not (value_dir / "done").is_file():
            row["missing"] = f"{value_dir} is not finished"
            rows.append(row)
            print(f"{name}: not trained yet ({row['missing']})")
            continue
        choice = diagnose(policy_dir, wm_dir, value_dir, cfg.store, args.dataset, episodes=cfg.data.target_episodes or 30,
                          decisions=args.decisions)
        pred = predict_from_run(wm_dir, out / f"{tag}_predict", horizon=args.horizon)
        row.update({
            "value_chosen_over_mean": choice["mean"]["value/chosen_distance_over_mean"],
            "value_corr": choice["mean"]["value/corr_score_distance"],
            "similarity_chosen_over_mean": choice["mean"]["similarity/chosen_distance_over_mean"],
            "gripper_bias": choice["chosen_minus_mean_plan"][-1],
            "decisions": choice["decisions"],
            "open_loop_mse_mean": float(np.mean(pred["mse_per_step"])),
            "open_loop_mse_last": float(pred["mse_per_step"][-1]),
            "open_loop_cosine_mean": float(np.mean(pred["cosine_per_step"])),
            "open_loop_episodes": len(pred["episodes"]),
        })
        rows.append(row)
        print(json.dumps(row))
    (out / "camera_study.json").write_text(json.dumps({"manifest": args.manifest, "set": args.set, "rows": rows}, indent=2))
    lines = [f"## {Path(args.manifest).name}: camera setups on dev episodes", "",
             "| row | world model sees | value: chosen / mean plan distance (corr.) | similarity: chosen / mean | "
             "gripper bias of the choice | open-loop MSE (mean / step 16) | open-loop latent cosine | LPS dev success | "
             "BC dev success | LPS − BC, paired (95% interval, McNemar p) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for w in rows:
        cl = w["closed_loop"]
        lps = f"{100 * cl['lps']['success']:.0f}% ({cl['lps']['episodes']})" if "lps" in cl else "not evaluated"
        bc = f"{100 * cl['bc']['success']:.0f}%" if "bc" in cl else "(the same policy)"
        v = w["vs_bc"]
        vs = (f"{100 * v['diff']:+.0f} [{100 * v['ci_low']:+.0f}, {100 * v['ci_high']:+.0f}], p = {v['mcnemar_p']:.2g} "
              f"({v['pairs']} pairs)") if v else "no paired BC"
        if "missing" in w:
            lines.append(f"| {w['row']} | {w['view']} | {w['missing']} | | | | | {lps} | {bc} | {vs} |")
            continue
        lines.append(f"| {w['row']} | {w['view']} | {w['value_chosen_over_mean']:.2f} ({w['value_corr']:+.2f}) | "
                     f"{w['similarity_chosen_over_mean']:.2f} | {w['gripper_bias']:+.3f} | "
                     f"{w['open_loop_mse_mean']:.4f} / {w['open_loop_mse_last']:.4f} | {w['open_loop_cosine_mean']:.3f} | {lps} | {bc} | {vs} |")
    (out / "camera_study.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
