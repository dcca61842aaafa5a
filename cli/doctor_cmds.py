"""``lps doctor``: verify every committed chunk of a store; repair what can be repaired."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from cli.common import app, fail, resolve_store, store_argument, store_option, user_errors


@app.command("doctor")
@user_errors
def doctor(
    store: Optional[Path] = store_option(required=False),
    store_pos: Optional[Path] = store_argument(),
    repair: bool = typer.Option(False, "--repair", help="Rebuild a damaged episode_ends from the is_first/is_last flags, drop bad flow chunks (marked for `lps flow compute`), truncate torn writes. Lost source data is reported, never made up."),
    as_json: bool = typer.Option(False, "--json", help="Print the report (findings, per-array digests) as JSON."),
) -> None:
    """Check that every committed chunk of every dataset is present and decodes, and that the
    commit record (meta/episode_ends) is sound; each problem names dataset, array and chunk
    file. Exits 1 while a problem remains."""
    from lpsdata.doctor import check_store  # not at the top: zarr and cv2, start-up time

    store = resolve_store(store, store_pos, "doctor")
    report = check_store(store, repair=repair)
    typer.echo(json.dumps(report.to_json(), indent=2) if as_json else report.summary())
    if not report.ok:
        fail(f"{store}: {len(report.unrepaired)} problem(s) remain" + ("" if repair else f"; try `lps doctor --store {store} --repair`"))
