"""The training stages and the order ``stage=all`` runs them in.

Each stage is a function ``run(cfg: ExperimentConfig) -> Path`` (its run directory) in its own
module; they are imported by name so that ``lps train stage=policy`` does not import the
world model. Under ``torchrun`` every rank runs the same stages in the same order, each one
distributed (:mod:`lpstrain.distributed`); a stage starts after the previous one's ``done``
exists on every rank.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from lpsdata.errors import LpsError

STAGES = {
    "pretrain": "lpstrain.world_model.train:run_pretrain",
    "policy": "lpstrain.policy.train:run_policy",
    "select": "lpstrain.policy.select:run_select",
    "finetune": "lpstrain.world_model.train:run_finetune",
    "value": "lpstrain.value.train:run_value",
}
ORDER = ("pretrain", "policy", "select", "finetune", "value")


def stage_function(name: str):
    if name not in STAGES:
        raise LpsError(f"unknown stage {name!r} (valid: {', '.join([*STAGES, 'all'])})")
    mod, fn = STAGES[name].split(":")
    return getattr(importlib.import_module(mod), fn)


def run_stage(name: str, cfg) -> list[Path]:
    """Run one stage, or all in order for ``all`` (a finished stage is reused; ``select`` picks
    the policy checkpoint the later stages load)."""
    names = ORDER if name == "all" else (name,)
    if name != "all":
        stage_function(name)  # validate the name before anything runs
    out = []
    for n in names:
        if n == "pretrain" and name == "all" and not cfg.finetune.from_pretrained:
            continue  # from-scratch experiments have no pretraining stage
        out.append(stage_function(n)(cfg))
    return out
