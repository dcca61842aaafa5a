"""``lps experiment MANIFEST``: a grid of variants (the manifest plus overrides), each trained
(finished stages are reused) and evaluated (finished (method, seed) results are reused),
gathered into one results table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from lpsdata.errors import LpsError
from lpstrain.config import load_config
from lpstrain.report import LABELS, plot_rows, results_table


def stages_for(methods: list[str], from_pretrained: bool) -> list[str]:
    """Training stages a set of methods needs, in order."""
    stages = ["policy"]
    steer = [m for m in methods if m != "bc"]
    if steer:
        stages = (["pretrain"] if from_pretrained else []) + stages + ["finetune"]
        stages += [f"value:{'lps' if m == 'lps' else m}" for m in steer]
    return stages


def run_variant(cfg) -> dict[str, Any]:
    from lpstrain.evaluate import evaluate
    from lpstrain.stages import stage_function

    for stage in stages_for(cfg.eval.methods, cfg.finetune.from_pretrained):
        if stage.startswith("value:"):
            cfg.value.mode = stage.split(":")[1]
            stage = "value"
        stage_function(stage)(cfg)
    return evaluate(cfg, cfg.run_dir("eval"))  # finished (method, seed) results are reused


def run_experiment(manifest: str | Path, overrides: list[str] | None = None) -> Path:
    overrides = list(overrides or [])
    base = load_config(manifest, overrides)
    if not base.grid:
        raise LpsError(f"{manifest}: the manifest has no `grid` of variants for lps experiment")
    rows = []
    for v in base.grid:
        cfg = load_config(manifest, [*v.set, *overrides])  # the command line wins over the variant
        cfg.eval.methods = list(v.methods)
        res = run_variant(cfg)
        for method in v.methods:
            r = res["methods"][method]
            rows.append({"label": f"{v.label}: {v.names.get(method, LABELS.get(method, method))}", "method": method,
                         "mean": r["mean"], "std": r["std"], "episodes": res["episodes_per_seed"], "seeds": len(res["seeds"]),
                         "variant": v.label, "experiment": cfg.name})
    out = Path(base.runs_dir) / base.name / "experiment"
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"manifest": str(manifest), "rows": rows}, indent=2))
    task = base.data.target or "task"
    (out / "results.md").write_text(f"## {base.name}\n\n" + results_table(rows, task))
    plot_rows(rows, out / "success.png", base.name)
    return out
