"""``lps experiment MANIFEST``: a grid of variants (the manifest plus overrides), each trained
(finished stages are reused) and evaluated (finished (method, seed) results are reused),
gathered into one results table with paired statistics.

The protocol (DESIGN.md, "Evaluation protocol"):

1. the manifest's ``store_recipe`` builds whatever its store is missing (:mod:`lpstrain.recipe`);
2. each variant runs once per training seed (``train_seeds``, the manifest's or the variant's).
   A training seed ``k`` has its own policy, finetuned world model and values in
   ``<stage dir>/seed<k>/`` (a variant's ``stage_dirs`` point at the directory above them, so
   a variant that reuses another's policy reuses the policy of the same training seed).
   Pretraining is shared by the training seeds of a variant: the paper pretrains once, and the
   pretrained model is what LPS-sim* transfers, not a per-run choice. It is trained with the
   manifest's ``seed``;
3. the policy's checkpoint is selected on dev episodes (``lps train stage=select``);
4. every method of every training seed is evaluated on the same test episodes (``eval.split``,
   default ``test`` here), so every comparison is paired;
5. :mod:`lpstrain.report` writes the table: mean ± std across training seeds, steps to success,
   and per method against BC of the same row label a paired bootstrap interval and McNemar's p.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lpsdata.errors import LpsError
from lpstrain.config import ExperimentConfig, GridVariant, load_config
from lpstrain.evaluate import evaluate
from lpstrain.recipe import build_store
from lpstrain.report import write_experiment
from lpstrain.stages import stage_function
from lpstrain.training import value_run_name

STEERING = ("lps", "vanilla", "bootstrap")
REPORTED_SPLIT = "test"
"""The evaluation split of an experiment's table where the manifest's ``eval.split`` is unset."""


def stages_for(methods: list[str], from_pretrained: bool) -> list[str]:
    """Training stages a set of methods needs, in order."""
    stages = ["policy", "select"]
    steer = [m for m in methods if m != "bc"]
    if steer:
        stages = (["pretrain"] if from_pretrained else []) + stages + ["finetune"]
        stages += [f"value:{'lps' if m == 'lps' else m}" for m in steer]
    return stages


@dataclass
class SeedRun:
    """One (grid variant, training seed): the config that trains and evaluates it."""

    variant: GridVariant
    index: int
    """Position of the variant in the grid."""
    train_seed: int
    cfg: ExperimentConfig
    pretrain_cfg: ExperimentConfig
    """The variant's shared pretraining (its ``seed`` is the manifest's)."""


def variant_overrides(manifest: str | Path, v: GridVariant, index: int, overrides: list[str]) -> list[str]:
    """A variant's ``key=value`` list: its own, then the command line's (which wins), then the
    compute-matched step count of a from-scratch world model."""
    sets = [*v.set, *overrides]
    if v.compute_matched:
        cfg = load_config(manifest, sets)
        if cfg.finetune.from_pretrained:
            raise LpsError(f"{manifest}: grid[{index}] ({v.label!r}): compute_matched is for a world model trained "
                           "from scratch; set finetune.from_pretrained=false")
        sets.append(f"finetune.steps={cfg.pretrain.steps + cfg.finetune.steps}")
    return sets


def grid_runs(manifest: str | Path, overrides: list[str] | None = None) -> list[SeedRun]:
    """Every (variant, training seed) of a manifest's grid, resolved."""
    overrides = list(overrides or [])
    base = load_config(manifest, overrides)
    if not base.grid:
        raise LpsError(f"{manifest}: the manifest has no `grid` of variants for lps experiment")
    runs = []
    for i, v in enumerate(base.grid):
        sets = variant_overrides(manifest, v, i, overrides)
        vcfg = load_config(manifest, sets)
        seeds = list(v.train_seeds if v.train_seeds is not None else vcfg.train_seeds)
        if len(set(seeds)) != len(seeds):
            raise LpsError(f"{manifest}: grid[{i}] ({v.label!r}): train_seeds repeat a seed: {seeds}")
        for m in v.methods:
            if m not in ("bc", *STEERING):
                raise LpsError(f"{manifest}: grid[{i}] ({v.label!r}): unknown method {m!r} (valid: bc, {', '.join(STEERING)})")
        for k in seeds or [vcfg.seed]:
            cfg = load_config(manifest, sets)
            cfg.eval.methods = list(v.methods)
            if seeds:  # per-seed directories under each stage's own
                cfg.seed = k
                per_seed = ["policy", "finetune", "eval", *(value_run_name(m) for m in STEERING)]
                cfg.stage_dirs = {**cfg.stage_dirs, "pretrain": str(vcfg.run_dir("pretrain")),
                                  **{s: str(vcfg.run_dir(s) / f"seed{k}") for s in per_seed}}
            runs.append(SeedRun(v, i, k, cfg, vcfg))
    return runs


def train_and_evaluate(run: SeedRun) -> dict[str, Any]:
    """The stages of one (variant, training seed) in order, then its test evaluation."""
    cfg = run.cfg
    for stage in stages_for(cfg.eval.methods, cfg.finetune.from_pretrained):
        if stage == "pretrain":
            stage_function("pretrain")(run.pretrain_cfg)
            continue
        if stage.startswith("value:"):
            cfg.value.mode = stage.split(":")[1]
            stage = "value"
        stage_function(stage)(cfg)
    return evaluate(cfg, cfg.run_dir("eval"), default_split=REPORTED_SPLIT)  # finished (method, seed) results are reused


def run_experiment(manifest: str | Path, overrides: list[str] | None = None, log=print) -> Path:
    """Build the store (its recipe), train and evaluate every (variant, training seed) of the
    grid, write the table to ``<runs_dir>/<name>/experiment/``; returns that directory."""
    overrides = list(overrides or [])
    base = load_config(manifest, overrides)
    runs = grid_runs(manifest, overrides)  # every variant resolves before anything runs
    if base.store_recipe is not None:
        build_store(base, log=log)
    evals = [(r, train_and_evaluate(r)) for r in runs]
    out = Path(base.runs_dir) / base.name / "experiment"
    write_experiment(evals, out, manifest=str(manifest), name=base.name, task=base.data.target or "task")
    return out


def report_finished(manifest: str | Path, overrides: list[str] | None = None) -> tuple[Path, list[str]]:
    """The table of the (variant, training seed) runs whose test evaluation has finished, written
    to ``<runs_dir>/<name>/experiment_partial/`` with nothing trained or evaluated (e.g. while the
    grid runs on); ``results.md`` ends with what has not finished. Returns that directory and
    those runs, one line each."""
    overrides = list(overrides or [])
    base = load_config(manifest, overrides)
    evals, missing = [], []
    for r in grid_runs(manifest, overrides):
        f = r.cfg.run_dir("eval") / "results.json"
        res = json.loads(f.read_text()) if f.is_file() else None
        split = r.cfg.eval.split or REPORTED_SPLIT
        if res is not None and res.get("split") == split and set(r.cfg.eval.methods) <= set(res.get("methods", {})):
            evals.append((r, res))
        else:
            missing.append(f"{r.variant.label} ({r.cfg.name}), training seed {r.train_seed}: "
                           f"{', '.join(r.cfg.eval.methods)} not evaluated on {split} episodes yet")
    if not evals:
        raise LpsError(f"{manifest}: no (variant, training seed) of the grid has finished its test evaluation yet")
    out = Path(base.runs_dir) / base.name / "experiment_partial"
    write_experiment(evals, out, manifest=str(manifest), name=base.name, task=base.data.target or "task",
                     not_finished=missing)
    return out, missing
