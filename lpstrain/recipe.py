"""A manifest's ``store_recipe``: build what is missing of its store, so that a table is one
command from a fresh clone.

Steps, in order, each resuming where an earlier run stopped: collect scripted robosuite demos
(:func:`lpsdata.sources.robosuite.collect_robosuite`; a dataset that already holds the episodes
of its seed is not touched), ingest HDF5 files (:func:`lpsdata.sources.robosuite.ingest_robosuite`,
idempotent by demo), compute optical flow (:func:`lpsdata.flow.compute_flow`, skips finished
episodes) and normalization statistics of every dataset whose statistics are missing or older
than its data (:func:`lpsdata.stats.compute_stats`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from lpsdata.errors import LpsError
from lpsdata.flow import compute_flow
from lpsdata.sources.robosuite import collect_robosuite, default_dataset_name, ingest_robosuite
from lpsdata.stats import compute_stats
from lpsdata.store import Store


def stored_collection(store: Path, dataset: str, task: str, robot: str, seed: int) -> int:
    """Episodes of collection seed ``seed`` already in ``dataset`` (0 without a store or dataset)."""
    if not (store / "zarr.json").is_file():
        return 0
    with Store.open(store) as s:
        if dataset not in s:
            return 0
        prefix = f"robosuite-scripted/{task}/{robot}/seed{seed}/"
        return sum(1 for sid in s[dataset].source_ids if sid.startswith(prefix))


def build_store(cfg, log: Callable[[str], None] = print, progress: bool = True) -> dict[str, Any]:
    """Run ``cfg.store_recipe`` against ``cfg.store``. Returns what each step did."""
    recipe = cfg.store_recipe
    if recipe is None:
        raise LpsError(f"{cfg.name}: the manifest has no store_recipe")
    store = Path(cfg.store)
    report: dict[str, Any] = {"collect": [], "ingest": [], "flow": [], "stats": []}
    for i, c in enumerate(recipe.collect):
        if not 0 <= c.seed < 1_000_000:
            raise LpsError(f"store_recipe.collect[{i}].seed: {c.seed} is outside the collection seeds [0, 1000000)")
        name = c.dataset or default_dataset_name(c.task, c.robot)
        have = stored_collection(store, name, c.task, c.robot, c.seed)
        if have >= c.episodes:
            log(f"store: {name} holds its {c.episodes} episodes (seed {c.seed})")
            report["collect"].append({"dataset": name, "stored": 0})
            continue
        log(f"store: collecting {c.episodes - have} {c.task} demos of {c.robot} into {name}")
        r = collect_robosuite(store, task=c.task, robot=c.robot, episodes=c.episodes, dataset=name, cameras=c.cameras,
                              image_size=c.image_size, seed=c.seed, horizon=c.horizon, progress=progress,
                              workers=c.workers)
        report["collect"].append({"dataset": name, "stored": r["stored"] - have})
    for i, g in enumerate(recipe.ingest):
        if not Path(g.path).is_file():
            raise LpsError(f"store_recipe.ingest[{i}].path: {g.path}: no such file")
        r = ingest_robosuite(g.path, store, dataset=g.dataset, cameras=g.cameras, image_size=g.image_size,
                             progress=progress)
        log(f"store: {g.path} -> {r.dataset}: {r.episodes_added} demos added, {r.episodes_existing} already there")
        report["ingest"].append({"dataset": r.dataset, "added": r.episodes_added})
    for f in recipe.flow:
        for t in compute_flow(store, datasets=f.datasets or None, camera=f.camera, method=f.method,
                              params=f.params or None, workers=f.workers, progress=progress):
            if t.episodes_computed:
                log(f"store: flow_{t.camera} of {t.dataset}: {t.episodes_computed} episodes computed")
            report["flow"].append({"dataset": t.dataset, "camera": t.camera, "computed": t.episodes_computed})
    if recipe.stats:
        with Store.open(store, "a") as s:
            for ds in s.datasets():
                if ds.attrs.get("stats") and ds.attrs.get("stats_frames") == ds.num_frames:
                    continue
                compute_stats(ds)
                log(f"store: statistics of {ds.name} ({ds.num_frames} frames)")
                report["stats"].append(ds.name)
    return report
