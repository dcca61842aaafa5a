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

``jobs`` > 1 (``lps experiment --jobs N``) runs the grid's independent chains (:func:`run_chains`:
the runs that share a run directory, one after another) in N processes side by side.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from lpsdata.errors import LpsError
from lpstrain.config import ExperimentConfig, GridVariant, load_config
from lpstrain.evaluate import METHODS, STEERING_METHODS, evaluate
from lpstrain.recipe import build_store
from lpstrain.report import write_experiment
from lpstrain.stages import stage_function
from lpstrain.training import value_run_name

REPORTED_SPLIT = "test"
"""The evaluation split of an experiment's table where the manifest's ``eval.split`` is unset."""


def stages_for(methods: list[str], from_pretrained: bool) -> list[str]:
    """Training stages a set of methods needs, in order."""
    stages = ["policy", "select"]
    steer = [m for m in methods if m in STEERING_METHODS]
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
    planned_seeds: tuple[int, ...] = ()
    """Every training seed the grid gives this variant (a table of the runs finished so far
    tells complete rows from partial ones by it)."""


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
            if m not in METHODS:
                raise LpsError(f"{manifest}: grid[{i}] ({v.label!r}): unknown method {m!r} (valid: {', '.join(METHODS)})")
        planned = tuple(seeds or [vcfg.seed])
        for k in planned:
            cfg = load_config(manifest, sets)
            cfg.eval.methods = list(v.methods)
            if seeds:  # per-seed directories under each stage's own
                cfg.seed = k
                per_seed = ["policy", "finetune", "eval", *(value_run_name(m) for m in STEERING_METHODS)]
                cfg.stage_dirs = {**cfg.stage_dirs, "pretrain": str(vcfg.run_dir("pretrain")),
                                  **{s: str(vcfg.run_dir(s) / f"seed{k}") for s in per_seed}}
            runs.append(SeedRun(v, i, k, cfg, vcfg, planned))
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


def run_dirs(run: SeedRun) -> set[str]:
    """The run directories a (variant, training seed) trains or evaluates into, its shared
    pretraining aside."""
    cfg = run.cfg
    return {str(cfg.run_dir(s)) for s in ("policy", "finetune", "eval", *(value_run_name(m) for m in STEERING_METHODS))}


def run_chains(runs: list[SeedRun]) -> list[list[SeedRun]]:
    """The runs grouped into chains that share no run directory (a row steering another row's
    policy joins that row's chain, e.g. LPS* and LPS-sim* of one demo count and training seed),
    each chain in grid order, the chains in the order of their first run: chains can run side
    by side, the runs of a chain one after another."""
    parent = list(range(len(runs)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    owner: dict[str, int] = {}
    for i, r in enumerate(runs):
        for d in run_dirs(r):
            if d in owner:
                parent[root(i)] = root(owner[d])
            else:
                owner[d] = i
    chains: dict[int, list[SeedRun]] = {}
    for i, r in enumerate(runs):
        chains.setdefault(root(i), []).append(r)
    return list(chains.values())


def chain_plan(runs: list[SeedRun], jobs: int) -> tuple[list[list[SeedRun]], int, int]:
    """The chains of ``runs``, how many run side by side (``jobs``, at most one per chain) and
    the torch threads of each (the cores split between them; one alone keeps this process's)."""
    import torch

    from lpstrain.policy.rollout import job_threads

    chains = run_chains(runs)
    jobs = min(jobs, len(chains))
    return chains, jobs, job_threads(jobs) or torch.get_num_threads()


def exit_with_parent(poll: float = 2.0) -> threading.Thread:
    """Stop this process (at once, as a kill would: runs resume from their last checkpoint) once
    the process that started it is gone: a killed ``lps experiment --jobs`` must not leave its
    chains training on, holding their runs' locks. Its simulator processes follow (their pipes
    close). Returns the watching thread (a daemon)."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll)
        os._exit(1)

    t = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    t.start()
    return t


def _run_chain(chain: list[SeedRun], log_file: str, threads: int, force: bool) -> list[dict[str, Any]]:
    """One chain in a process of its own (:func:`run_experiment` with ``jobs`` > 1): its output
    (progress bars, the simulator's messages) appended to ``log_file``. Its process stops if
    the experiment's process is killed (:func:`exit_with_parent`, started once per process by
    the pool)."""
    import torch

    from lpstrain.runs import replace_changed_runs

    with open(log_file, "a") as f:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
    torch.set_num_threads(threads)
    with replace_changed_runs() if force else contextlib.nullcontext():
        return [train_and_evaluate(r) for r in chain]


def _describe_chain(chain: list[SeedRun]) -> str:
    return "; ".join(f"{r.variant.label} ({r.cfg.name}) seed {r.train_seed}: {', '.join(r.cfg.eval.methods)}" for r in chain)


def last_line(path: Path) -> str:
    """The last line a log shows (a progress bar's latest state: the text after its last carriage
    return or newline)."""
    with open(path, "rb") as f:
        f.seek(max(0, f.seek(0, 2) - 4096))
        tail = f.read().decode(errors="replace")
    lines = [x.strip() for x in tail.replace("\r", "\n").split("\n") if x.strip()]
    return lines[-1] if lines else ""


def run_chains_side_by_side(runs: list[SeedRun], jobs: int, logs: Path, log=print,
                            status_every: float = 300.0) -> list[dict[str, Any]]:
    """Every run's test evaluation (in ``runs``' order), the shared pretrainings trained first in
    this process, then the chains (:func:`run_chains`) in ``jobs`` processes side by side, each
    with its share of the cores (:func:`lpstrain.policy.rollout.job_threads`) and its output in
    ``logs/chain<k>.log``; every ``status_every`` seconds without a chain finishing, the last
    line of each running chain's log. A chain that fails leaves the others running; the error
    names it."""
    from lpstrain.runs import replacing_changed_runs

    pretrained: set[str] = set()
    for r in runs:  # every LPS-sim* chain needs it: once, before any chain starts
        if "pretrain" in stages_for(r.cfg.eval.methods, r.cfg.finetune.from_pretrained):
            where = str(r.pretrain_cfg.run_dir("pretrain"))
            if where not in pretrained:
                pretrained.add(where)
                stage_function("pretrain")(r.pretrain_cfg)
    chains, jobs, threads = chain_plan(runs, jobs)
    logs.mkdir(parents=True, exist_ok=True)
    log(f"{len(runs)} runs in {len(chains)} chains, {jobs} side by side at {threads} thread(s) each; logs in {logs}/")
    results: dict[int, dict[str, Any]] = {}
    failed: list[str] = []
    force = replacing_changed_runs()  # lps experiment --force holds in the chains' processes too
    with ProcessPoolExecutor(jobs, mp_context=get_context("spawn"), initializer=exit_with_parent) as pool:
        futures, sizes = {}, {}
        for k, chain in enumerate(chains):
            f = logs / f"chain{k}.log"
            sizes[k] = f.stat().st_size if f.is_file() else 0  # a re-run appends to the log
            futures[pool.submit(_run_chain, chain, str(f), threads, force)] = (k, chain, f)
            log(f"chain {k}: {_describe_chain(chain)} (log {f})")
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=status_every, return_when=FIRST_COMPLETED)
            for fut in finished:
                k, chain, f = futures[fut]
                try:
                    for r, res in zip(chain, fut.result()):
                        results[id(r)] = res
                    log(f"chain {k} finished")
                except Exception as e:  # noqa: BLE001 - reported with the chain's log, the others go on
                    failed.append(f"chain {k} ({_describe_chain(chain)}): {e} (log {f})")
                    log(f"chain {k} failed: {e} (log {f})")
            for fut in sorted(pending, key=lambda x: futures[x][0]) if not finished else ():
                k, _, f = futures[fut]
                if f.is_file() and f.stat().st_size > sizes[k]:  # started: its last progress line
                    log(f"chain {k}: {last_line(f)}")
    if failed:
        raise LpsError("some chains of the grid failed (finished runs are kept; re-run to resume):\n  " + "\n  ".join(failed))
    return [results[id(r)] for r in runs]


def select_variants(manifest: str | Path, runs: list[SeedRun], variants: list[int]) -> list[SeedRun]:
    """The runs of the grid variants at positions ``variants`` (from 0, in the manifest's order);
    an error naming the grid's size for a position it does not have."""
    size = len({r.index for r in runs})
    bad = [v for v in variants if not 0 <= v < size]
    if bad:
        raise LpsError(f"{manifest}: --variant {bad[0]}: the grid has {size} variants (positions 0-{size - 1})")
    keep = set(variants)
    return [r for r in runs if r.index in keep]


def run_experiment(manifest: str | Path, overrides: list[str] | None = None, log=print, jobs: int = 1,
                   status_every: float = 300.0, variants: list[int] | None = None) -> Path:
    """Build the store (its recipe), train and evaluate every (variant, training seed) of the
    grid, write the table to ``<runs_dir>/<name>/experiment/``; returns that directory.
    ``jobs`` > 1 runs independent chains of runs side by side (:func:`run_chains_side_by_side`,
    a status line per running chain every ``status_every`` seconds). ``variants`` (positions in
    the grid) trains and evaluates only those; the table is then that of every finished run, as
    :func:`report_finished` writes it (``experiment_partial/``, the unfinished ones listed)."""
    overrides = list(overrides or [])
    if jobs < 1:
        raise LpsError(f"--jobs must be >= 1, got {jobs}")
    base = load_config(manifest, overrides)
    runs = grid_runs(manifest, overrides)  # every variant resolves before anything runs
    if variants:
        runs = select_variants(manifest, runs, variants)
    if base.store_recipe is not None:
        build_store(base, log=log)
    out = Path(base.runs_dir) / base.name / "experiment"
    if jobs == 1:
        evals = [(r, train_and_evaluate(r)) for r in runs]
    else:
        evals = list(zip(runs, run_chains_side_by_side(runs, jobs, out / "logs", log=log, status_every=status_every)))
    if variants:
        return report_finished(manifest, overrides)[0]
    write_experiment(evals, out, manifest=str(manifest), name=base.name, task=base.data.target or "task")
    return out


def report_finished(manifest: str | Path, overrides: list[str] | None = None) -> tuple[Path, list[str]]:
    """The table of the (variant, training seed) runs whose test evaluation has finished, written
    to ``<runs_dir>/<name>/experiment_partial/`` with nothing trained or evaluated (e.g. while the
    grid runs on); ``results.md`` ends with what has not finished. Returns that directory and
    those runs, one line each."""
    overrides = list(overrides or [])
    base = load_config(manifest, overrides)
    evals, missing, splits = [], [], set()
    for r in grid_runs(manifest, overrides):
        f = r.cfg.run_dir("eval") / "results.json"
        res = json.loads(f.read_text()) if f.is_file() else None
        split = r.cfg.eval.split or REPORTED_SPLIT
        splits.add(split)
        if res is not None and res.get("split") == split and set(r.cfg.eval.methods) <= set(res.get("methods", {})):
            evals.append((r, res))
        else:
            missing.append(f"{r.variant.label} ({r.cfg.name}), training seed {r.train_seed}: "
                           f"{', '.join(r.cfg.eval.methods)} not evaluated on {split} episodes yet")
    if not evals:
        raise LpsError(f"{manifest}: no (variant, training seed) of the grid has finished its evaluation on "
                       f"{' / '.join(sorted(splits))} episodes yet")
    out = Path(base.runs_dir) / base.name / "experiment_partial"
    write_experiment(evals, out, manifest=str(manifest), name=base.name, task=base.data.target or "task",
                     not_finished=missing)
    return out, missing
