"""The paper's Table I from our experiment results: the four Robomimic tasks (Lift, Can,
Square, Transport) at 30 and 50 target demos, one row per method, the average over the tasks
that have results beside the paper's average.

    python -m lpstrain.paper_table [--results Lift=runs/lift_sim_cpu/experiment/results.json ...]
                                   [--out benchmarks/results/paper_table.md]

Each results file is what ``lps experiment`` writes (``experiment.json``: ``rows`` of
``{"variant": "30 demos", "label": "30 demos: LPS-sim*", "mean", "std", ...}``). A task without
a file is shown as ``-`` and left out of the average, which then says how many tasks it covers.
Under the table: each task's file, its evaluation split, how many of its runs had not finished
and how its values were trained (one setting across the tasks makes the average one method).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from lpsdata.errors import LpsError

TASKS = ("Lift", "Can", "Square", "Transport")
DEMOS = ("30 demos", "50 demos")
# Table I of the paper: success (%) averaged over the four tasks, at 30 / 50 target demos. Its
# per-task numbers are not reproduced here.
PAPER_AVERAGE = {"BC": (33.2, 57.3), "LPS-sim*": (35.9, 62.4), "LPS-mix*": (35.5, 63.4)}
# The 2-core grids' results files (`lps experiment manifests/<task>_sim_cpu.yaml`); Lift's is
# the protocol's finished grid, regenerated on one machine with the LPS* rows (the report of
# `lps experiment manifests/lift_sim_cpu.yaml`), not the retracted grid before the protocol
# (lift_sim_cpu_experiment.json: one training run per row, BC not converged, a 120-step cap).
DEFAULT_RESULTS = {
    "Lift": "benchmarks/results/lift_sim_cpu_protocol/regenerated/table/results.json",
    "Can": "benchmarks/results/can_sim_cpu_experiment.json",
    "Square": "benchmarks/results/square_sim_cpu_experiment.json",
    "Transport": "benchmarks/results/transport_sim_cpu_experiment.json",
}
METHOD_NAMES = {"BC (Diffusion Policy)": "BC"}


def read_results(path: str | Path) -> tuple[dict[tuple[str, str], float], dict[str, Any]]:
    """One experiment results file, read once: its ``{(method, demos): success %}`` and where
    they come from (the file, its evaluation split, None where it was written before the
    protocol recorded one, how many (variant, training seed) runs had not finished and, per
    cell, how many training seeds it averages and whether that is fewer than the grid plans:
    ``partial``, read from the row's ``planned_train_seeds``, or from the file's unfinished runs
    where rows do not record it)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        rows = doc["rows"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise LpsError(f"{path}: not an experiment results file with 'rows' ({e})") from None
    out, seeds, partial = {}, {}, {}
    unfinished = bool(doc.get("not_finished"))
    for r in rows:
        try:
            variant, label, mean = r["variant"], r["label"], float(r["mean"])
        except (KeyError, TypeError, ValueError):
            raise LpsError(f"{path}: a row lacks 'variant', 'label' or 'mean': {r}") from None
        method = label.split(": ", 1)[1] if label.startswith(f"{variant}: ") else label
        key = (METHOD_NAMES.get(method, method), variant)
        out[key] = 100.0 * mean
        seeds[key] = len(r.get("train_seeds") or [])
        planned = r.get("planned_train_seeds")
        partial[key] = unfinished if planned is None else seeds[key] < len(planned)
    values = sorted({value_budget(r["value"].get("settings")) for r in rows if isinstance(r.get("value"), dict)})
    return out, {"file": str(path), "split": doc.get("split"), "not_finished": len(doc.get("not_finished") or []),
                 "values": values, "seeds": seeds, "partial": partial}


def value_budget(settings: dict[str, Any] | None) -> str:
    """How a row's value was trained, in words (``"20000 steps x 64 windows from a plan bank of 8"``);
    results written before rows recorded it say so."""
    if not settings:
        return "settings not recorded in the file"
    bank = f" from a plan bank of {settings['plan_bank']}" if settings.get("plan_bank") else ", fresh plans"
    return f"{settings['steps']} steps x {settings['batch_size']} windows{bank}"


def gather(results: dict[str, str | Path | None]) -> dict[str, Any]:
    """``{task: results file or None}`` -> ``{"methods", "cells": {method: {demos: {task: %}}},
    "average": {method: {demos: (%, tasks)}}}`` (missing files count as no result)."""
    read = {t: read_results(p) for t, p in results.items() if p is not None and Path(p).exists()}
    per_task = {t: rows for t, (rows, _) in read.items()}
    methods: list[str] = []
    for rows in per_task.values():
        for m, _ in rows:
            if m not in methods:
                methods.append(m)
    cells = {m: {d: {t: rows[(m, d)] for t, rows in per_task.items() if (m, d) in rows} for d in DEMOS} for m in methods}
    average = {m: {d: (sum(v.values()) / len(v), len(v)) if v else None for d, v in cells[m].items()} for m in methods}
    sources = {t: src for t, (_, src) in read.items()}
    return {"tasks": list(results), "methods": methods, "cells": cells, "average": average, "sources": sources}


def markdown(table: dict[str, Any]) -> str:
    """The gathered table in the paper's layout, our average next to the paper's."""
    tasks = table["tasks"]
    head = ["Method"] + [f"{t} {d.split()[0]}" for d in DEMOS for t in tasks] + [
        f"avg {d.split()[0]}" for d in DEMOS] + [f"paper avg {d.split()[0]}" for d in DEMOS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    sources = table.get("sources", {})

    def partial(m: str, d: str, t: str) -> bool:  # the cell holds fewer training seeds than its grid plans
        return bool(sources.get(t, {}).get("partial", {}).get((m, d)))

    def cell(m: str, d: str, t: str, cells: dict[str, dict[str, float]]) -> str:
        if t not in cells[d]:
            return "-"
        if not partial(m, d, t):
            return f"{cells[d][t]:.1f}"
        k = sources[t].get("seeds", {}).get((m, d), 0)
        return f"{cells[d][t]:.1f} (partial: {k} training seed{'s' if k != 1 else ''})"

    for m in list(table["methods"]) + [p for p in PAPER_AVERAGE if p not in table["methods"]]:
        cells = table["cells"].get(m, {d: {} for d in DEMOS})
        row = [m] + [cell(m, d, t, cells) for d in DEMOS for t in tasks]
        for d in DEMOS:
            a = table["average"].get(m, {}).get(d)
            notes = [] if a is None or a[1] == len(tasks) else [f"{a[1]}/{len(tasks)} tasks"]
            if a is not None and any(partial(m, d, t) for t in cells[d]):
                notes.append("partial")
            row.append("-" if a is None else f"{a[0]:.1f}" + (f" ({', '.join(notes)})" if notes else ""))
        paper = PAPER_AVERAGE.get(m)
        row += [f"{v:.1f}" for v in paper] if paper else ["-", "-"]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    for t in tasks:
        src = table.get("sources", {}).get(t)
        if src is None:
            lines.append(f"- {t}: no results yet")
            continue
        split = f"{src['split']} episodes" if src["split"] else "no split recorded (before the evaluation protocol)"
        left = f"; partial: {src['not_finished']} (variant, training seed) runs not finished" if src["not_finished"] else ""
        values = f"; value: {' / '.join(src['values'])}" if src.get("values") else ""
        lines.append(f"- {t}: `{src['file']}` ({split}{left}{values})")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", nargs="*", default=[], metavar="TASK=FILE",
                   help=f"results file per task (default: {', '.join(f'{k}={v}' for k, v in DEFAULT_RESULTS.items())})")
    p.add_argument("--out", default=None, help="write the markdown table here (default: stdout only)")
    args = p.parse_args(argv)
    results: dict[str, str | None] = dict(DEFAULT_RESULTS)
    for item in args.results:
        task, sep, path = item.partition("=")
        if not sep or task not in TASKS:
            raise SystemExit(f"--results {item!r}: expected TASK=FILE with TASK one of {', '.join(TASKS)}")
        results[task] = path
    text = markdown(gather(results))
    print(text, end="")
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
