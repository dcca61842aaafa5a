"""``lps train`` and ``lps eval``: ``key=value`` arguments over a manifest."""

from __future__ import annotations

import contextlib

import typer

from cli.common import app, reject_dashed, user_errors

_KV = {"allow_extra_args": True, "ignore_unknown_options": True}

FORCE_HELP = (
    "A run directory whose settings differ from these (its config.json) is moved aside to "
    "<dir>.replaced-<time> (nothing is deleted) and its stage trains again from step 0 in the same "
    "place; stages whose settings match are still resumed or reused. Without it such a run is an "
    "error naming the changed keys."
)


def split_args(args: list[str]) -> tuple[str | None, list[str]]:
    """Take ``manifest=PATH`` out of the key=value list."""
    manifest = None
    rest = []
    for a in args:
        if a.startswith("manifest="):
            manifest = a.split("=", 1)[1]
        else:
            rest.append(a)
    return manifest, rest


def print_config(cfg, as_json: bool = False) -> None:
    """The resolved config as YAML (or JSON), in the manifest's own layout (it loads back as a manifest)."""
    import json

    import yaml

    plain = json.loads(json.dumps(cfg.to_dict()))
    typer.echo(json.dumps(plain, indent=2) if as_json else yaml.safe_dump(plain, sort_keys=False).rstrip())


PRINT_CONFIG_HELP = "Print the resolved manifest (the manifest, the preset and every key=value applied) as YAML and exit."


@app.command("train", context_settings=_KV)
@user_errors
def train(
    args: list[str] = typer.Argument(
        None,
        help="stage=pretrain|policy|select|finetune|value|all, manifest=PATH, then key=value overrides of "
        "the manifest (e.g. finetune.steps=2000 preset=tiny device=cuda).",
    ),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
    show: bool = typer.Option(False, "--print-config", help=PRINT_CONFIG_HELP),
) -> None:
    """Train one stage (or all) of an experiment. Runs resume from their last checkpoint; a
    finished stage is reused. Both need the run's settings unchanged (its config.json): a
    changed setting is an error naming it, unless --force. Device, loader workers, autocast and
    the log / checkpoint intervals may change between sessions of a run."""
    # not at the top: start-up time of lps --help (numpy and yaml through lpsdata/lpstrain.config, torch through lpstrain.runs)
    from lpsdata.errors import LpsError
    from lpstrain.config import load_config
    from lpstrain.runs import replace_changed_runs
    from lpstrain.stages import run_stage

    reject_dashed(args or [], "train")
    manifest, rest = split_args(args or [])
    stage = None
    kv = []
    for a in rest:
        if a.startswith("stage="):
            stage = a.split("=", 1)[1]
        else:
            kv.append(a)
    if stage is None and not show:
        raise LpsError("lps train needs stage=pretrain|policy|select|finetune|value|all")
    cfg = load_config(manifest, kv)
    if show:
        print_config(cfg)
        return
    with replace_changed_runs() if force else contextlib.nullcontext():
        for run_dir in run_stage(stage, cfg):
            typer.echo(f"{run_dir}")


@app.command("eval", context_settings=_KV)
@user_errors
def eval_cmd(
    args: list[str] = typer.Argument(
        None,
        help="manifest=PATH, then key=value overrides (e.g. eval.methods=bc,lps eval.episodes=50 "
        "eval.seeds=0,1,2). The short forms methods=, episodes=, seeds=, num_plans=, workers=, envs=, split= set "
        "the eval.* keys. Methods: bc (the policy alone), lps, vanilla, bootstrap (steered by the value of that "
        "mode), consensus (of num_plans plans the one nearest the others: no world model or value), oracle "
        "(of num_plans plans the one with the best shaped reward when tried in the simulator itself and undone: "
        "perfect foresight of the plan's steps, a diagnostic; it runs with envs=1). "
        "split=dev (the default) or split=test (frozen episodes, for reported tables only). "
        "Finished (method, seed) results are reused; workers=N runs N (method, seed) jobs at a time; envs=N (default 4) runs "
        "each job's episodes in N simulator processes with the policy batched across them (the same episodes "
        "up to float rounding, which long episodes can amplify: keep one N for a table; "
        "a job then takes N + 1 processes, so keep workers * (envs + 1) near what the cores can run).",
    ),
    show: bool = typer.Option(False, "--print-config", help=PRINT_CONFIG_HELP),
) -> None:
    """Closed-loop evaluation in robosuite: success rates per method over seeds of the dev (or
    test) episodes at the task's standard horizon, a results table, a bar plot and rollout
    videos in runs/<experiment>/eval/."""
    # not at the top: start-up time of lps --help (numpy, torch)
    from lpstrain.config import load_config
    from lpstrain.evaluate import evaluate

    reject_dashed(args or [], "eval")
    manifest, rest = split_args(args or [])
    short = {"methods", "episodes", "seeds", "num_plans", "workers", "envs", "split"}
    kv = [f"eval.{a}" if a.split("=", 1)[0] in short else a for a in rest]
    cfg = load_config(manifest, kv)
    if show:
        print_config(cfg)
        return
    evaluate(cfg)
    out = cfg.run_dir("eval")
    typer.echo((out / "results.md").read_text())
    typer.echo(f"artifacts: {out}")


@app.command("experiment", context_settings=_KV)
@user_errors
def experiment(
    manifest: str = typer.Argument(..., help="Manifest with a `grid` of variants (e.g. manifests/lift_sim.yaml)."),
    args: list[str] = typer.Argument(None, help="key=value overrides applied to every variant."),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
    finished: bool = typer.Option(False, "--finished", help="Train and evaluate nothing: write the table of the (variant, training seed) runs whose test evaluation has finished to runs/<experiment>/experiment_partial/ (e.g. while the grid runs on), listing what has not."),
    jobs: int = typer.Option(1, "--jobs", "-j", help="Chains of runs trained and evaluated side by side, each in its own process with its share of the cores (runs sharing a policy or world model, e.g. LPS* and LPS-sim* of one demo count and training seed, form one chain and run one after another; the shared pretraining trains first). Each chain's output goes to runs/<experiment>/experiment/logs/chain<k>.log. The table is the same as with one job."),
    variant: list[int] = typer.Option(None, "--variant", help="Train and evaluate only this grid variant (its position in the manifest's grid, from 0; repeat for several), e.g. the 50-demo rows first. The table is then that of every finished run, written to runs/<experiment>/experiment_partial/ as --finished writes it."),
) -> None:
    """Run a grid of variants under the evaluation protocol and write one results table to
    runs/<experiment>/experiment/: build what the store is missing (the manifest's store_recipe),
    train each (variant, training seed) (finished stages are reused when their settings are
    unchanged, see `lps train --help`), choose the policy checkpoint on dev episodes, evaluate on
    the test episodes, and report mean ± std over training seeds with paired statistics against BC."""
    # not at the top: start-up time of lps --help (torch)
    from lpsdata.errors import LpsError
    from lpstrain.experiment import report_finished, run_experiment
    from lpstrain.runs import replace_changed_runs

    reject_dashed(args or [], "experiment")
    if finished and variant:
        raise LpsError("--finished trains nothing: --variant has no effect with it (the table lists every finished run)")
    if finished:
        out, _ = report_finished(manifest, list(args or []))
        typer.echo((out / "results.md").read_text())
        typer.echo(f"artifacts: {out}")
        return
    with replace_changed_runs() if force else contextlib.nullcontext():
        out = run_experiment(manifest, list(args or []), jobs=jobs, variants=list(variant or []))
    typer.echo((out / "results.md").read_text())
    typer.echo(f"artifacts: {out}")


@app.command("quickstart", context_settings=_KV)
@user_errors
def quickstart(
    out: str = typer.Option("runs/quickstart", "--out", help="Directory for the store, runs and results."),
    args: list[str] = typer.Argument(None, help="key=value overrides of manifests/quickstart.yaml (e.g. device=cuda)."),
) -> None:
    """The whole chain on a small embedded default: collect multi-robot Lift demos in robosuite,
    compute flow, train all stages, evaluate BC vs LPS on 30 paired dev episodes, print the table.
    About 10-17 minutes on 2 idle CPU cores, with or without native bfloat16; re-running
    resumes."""
    from lpstrain.quickstart import run_quickstart  # not at the top: torch, start-up time

    reject_dashed(args or [], "quickstart")
    typer.echo("lps quickstart: collect demos, flow, pretrain, policy, finetune, value, evaluation.")
    typer.echo("This takes about 10-17 minutes on 2 idle CPU cores (more on a busy machine, less with a GPU). "
               "Re-running resumes.")
    run_quickstart(out, list(args or []), log=typer.echo)


config_app = typer.Typer(help="Experiment configs: the resolved manifest.", no_args_is_help=True)
app.add_typer(config_app, name="config")


@config_app.command("show", context_settings=_KV)
@user_errors
def config_show(
    args: list[str] = typer.Argument(None, help="manifest=PATH, then key=value overrides, as lps train takes them."),
    as_json: bool = typer.Option(False, "--json", help="JSON instead of YAML."),
) -> None:
    """Print the resolved config (manifest, preset and overrides applied; what every run writes
    to config.json) and exit. `lps train ... --print-config` prints the same."""
    from lpstrain.config import load_config  # not at the top: numpy and yaml, start-up time

    reject_dashed(args or [], "config show")
    manifest, rest = split_args(args or [])
    print_config(load_config(manifest, [a for a in rest if not a.startswith("stage=")]), as_json)
