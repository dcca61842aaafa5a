"""Assembles the ``lps`` app. Each command group lives in its own module; library imports
happen inside the commands so that ``lps --help`` is instant (:mod:`cli.common` says what
they cost)."""

from __future__ import annotations

import os

import typer

from cli import common
from cli.common import app, collect_app, export_app, flow_app, ingest_app, wm_app

def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"lps {common.version()}")
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors."),
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version, help="Print the version and exit."),
) -> None:
    common.DEBUG["on"] = debug
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and ctx.invoked_subcommand:  # torchrun (torch imported only then)
        from lpstrain.distributed import refusal  # not at the top: torch, start-up time

        refused = refusal(ctx.invoked_subcommand)
        if refused and os.environ.get("RANK", "0") != "0":
            raise typer.Exit(1)  # rank 0 says why
        if refused:
            common.fail(refused)


app.add_typer(ingest_app, name="ingest")
app.add_typer(collect_app, name="collect")
app.add_typer(export_app, name="export")
app.add_typer(flow_app, name="flow")
app.add_typer(wm_app, name="wm")

# Command modules register themselves on the apps above (or on `app`) when imported.
from cli import store_cmds  # noqa: E402,F401
from cli import media_cmds  # noqa: E402,F401
from cli import oxe_cmds  # noqa: E402,F401
from cli import sim_cmds  # noqa: E402,F401
from cli import flow_cmds  # noqa: E402,F401
from cli import train_cmds  # noqa: E402,F401
from cli import wm_cmds  # noqa: E402,F401
from cli import policy_cmds  # noqa: E402,F401
from cli import lerobot_cmds  # noqa: E402,F401
from cli import doctor_cmds  # noqa: E402,F401



def main() -> None:
    app()


if __name__ == "__main__":
    main()
