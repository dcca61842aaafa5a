"""``lps info`` and ``lps stats``: what a store holds, and its normalization statistics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import typer

from cli.common import app, resolve_store, store_argument, store_option, user_errors

STATS_COLUMNS = ("min", "q01", "mean", "std", "q99", "max")


def format_stats(name: str, frames: int, stats: dict[str, Any], names: dict[str, list[str]] | None = None) -> str:
    """A table of one dataset's statistics: one row per dimension of each key, the columns of
    :data:`STATS_COLUMNS`; ``names``: per key, the names of its dimensions where known."""
    rows = []
    for key, st in stats.items():
        dims = names.get(key) if names else None
        for d in range(len(st["mean"])):
            label = (key if len(st["mean"]) == 1 else f"{key}[{d}]") + (f" {dims[d]}" if dims and d < len(dims) else "")
            rows.append([label] + [f"{st[c][d]:.4g}" for c in STATS_COLUMNS])
    head = ["key"] + list(STATS_COLUMNS)
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return "\n".join([f"{name}: {frames} frames", "  " + line(head), *("  " + line(r) for r in rows)])


@app.command("info")
@user_errors
def info(
    store: Optional[Path] = store_option(required=False),
    store_pos: Optional[Path] = store_argument(),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Datasets, episodes, frames, arrays, sizes on disk and flow coverage of a store."""
    from lpsdata.info import describe_store, format_store  # not at the top: zarr and cv2, start-up time

    d = describe_store(resolve_store(store, store_pos, "info"))
    typer.echo(json.dumps(d, indent=2) if as_json else format_store(d))


@app.command("stats")
@user_errors
def stats(
    store: Optional[Path] = store_option(required=False),
    store_pos: Optional[Path] = store_argument(),
    dataset: Optional[list[str]] = typer.Option(None, "--dataset", "-d", help="Dataset(s) (repeat the option); default: all."),
    as_json: bool = typer.Option(False, "--json", help="Print the statistics as JSON instead of a table."),
) -> None:
    """Compute min/max, mean/std, q01/q99 of every low-dim array (action, proprio, reward), store
    them in the dataset attrs and print them."""
    # not at the top: zarr, start-up time
    from lpsdata.stats import compute_stats
    from lpsdata.store import Store

    path = resolve_store(store, store_pos, "stats")
    out = {}
    with Store.open(path, mode="a") as s:
        names = dataset or s.dataset_names
        targets = [s[n] for n in names]  # every name checked before anything is written
        for ds in targets:
            st = compute_stats(ds)
            if as_json:
                out[ds.name] = st
                continue
            spec = ds.spec
            dims = {"proprio": list(spec.provenance.get("proprio_names") or [])}
            if spec.action_space is not None:
                dims["action"] = list(spec.action_space.names or [])
            typer.echo(format_stats(ds.name, ds.num_frames, st, dims))
    if as_json:
        typer.echo(json.dumps(out, indent=2))
