"""``lps quickstart``: the whole chain on a small embedded default, for a newcomer.

1. collect scripted Lift demos in robosuite on two pretraining robots and on the Panda target;
2. compute optical flow and normalization statistics;
3. train all four stages (``manifests/quickstart.yaml``: small models, short budgets);
4. evaluate BC against LPS in closed loop and print the table.

Everything lands in ``--out`` (default ``runs/quickstart``); re-running resumes every step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from lpsdata.errors import LpsError
from lpsdata.flow import compute_flow
from lpsdata.sources.ingest import default_workers
from lpsdata.sources.robosuite import collect_robosuite
from lpsdata.stats import compute_stats
from lpsdata.store import Store
from lpstrain.config import load_config
from lpstrain.evaluate import evaluate
from lpstrain.stages import run_stage

MANIFEST = Path(__file__).resolve().parents[1] / "manifests" / "quickstart.yaml"


@dataclass
class QuickstartData:
    """The data the quickstart collects."""

    pretrain_robots: tuple[str, ...] = ("IIWA", "UR5e")
    pretrain_episodes: int = 12
    target_robot: str = "Panda"
    target_episodes: int = 30
    image_size: int = 64
    cameras: tuple[str, ...] = ("agentview", "robot0_eye_in_hand")


def run_quickstart(out: str | Path = "runs/quickstart", overrides: list[str] | None = None,
                   data: QuickstartData | None = None, log=print, manifest: str | Path = MANIFEST) -> Path:
    """Run the chain; returns the evaluation directory. ``manifest`` defaults to the shipped
    ``manifests/quickstart.yaml`` (its data section must name the collected datasets)."""
    manifest = Path(manifest)
    if not manifest.is_file():
        raise LpsError(f"{manifest}: the quickstart manifest is missing from this installation")
    data = data or QuickstartData()
    out = Path(out)
    store = out / "store.zarr"
    cfg = load_config(manifest, [f"store={store}", f"runs_dir={out / 'runs'}", *(overrides or [])])
    t0 = time.time()

    log(f"[1/4] collecting scripted Lift demos into {store}")
    for robot, n in [*[(r, data.pretrain_episodes) for r in data.pretrain_robots], (data.target_robot, data.target_episodes)]:
        r = collect_robosuite(store, task="Lift", robot=robot, episodes=n, cameras=list(data.cameras),
                              image_size=data.image_size, seed=cfg.seed, progress=True, workers=default_workers())
        log(f"      {r['dataset']}: {r['stored']} episodes")

    log("[2/4] optical flow and statistics")
    compute_flow(store, camera=cfg.data.camera, progress=True)
    with Store.open(store, "a") as s:
        for ds in s.datasets():
            compute_stats(ds)

    log("[3/4] training pretrain -> policy -> finetune -> value")
    run_stage("all", cfg)

    log("[4/4] closed-loop evaluation: " + ", ".join(cfg.eval.methods))
    evaluate(cfg)
    ev = cfg.run_dir("eval")
    log((ev / "results.md").read_text())
    log(f"What this shows: the whole chain runs and what a small budget gives ({cfg.eval.episodes} x {len(cfg.eval.seeds)} "
        f"dev episodes per method, a {cfg.world_model.image_size} px world model of deter {cfg.world_model.deter}, "
        f"{cfg.policy.steps} policy steps). It is not the paper's comparison: BC here has not converged and there is "
        "one training seed. The protocol's table (BC converged on dev episodes, 3 training seeds, 150 paired test "
        "episodes per row) is `lps experiment manifests/lift_sim_cpu.yaml` (hours on 2 CPU cores).")
    log(f"done in {(time.time() - t0) / 60:.1f} min. Artifacts:")
    log(f"  store:        {store}   (lps info --store {store})")
    log(f"  runs:         {out / 'runs' / cfg.name}/<stage>/ (config.json, metrics.jsonl + TensorBoard events, checkpoints/)")
    log(f"  results:      {ev / 'results.md'}, {ev / 'results.json'}, {ev / 'success.png'}")
    log(f"  videos:       {ev / 'videos'}")
    return ev
