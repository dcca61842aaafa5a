"""``lps wm ...``: inspect a trained world model."""

from __future__ import annotations

import json

import typer

from cli.common import user_errors, wm_app


@wm_app.command("predict")
@user_errors
def predict(
    run: str = typer.Argument(..., help="A world-model run directory (runs/<exp>/finetune) or a checkpoint directory."),
    out: str = typer.Option(None, "--out", "-o", help="Output directory (default: <run>/predict): open_loop.png (truth, imagined and error rows per window) and open_loop.json."),
    context: int = typer.Option(5, "--context", help="Real frames the model filters before imagining."),
    horizon: int = typer.Option(16, "--horizon", help="Imagined steps."),
    episodes: int = typer.Option(None, "--episodes", help="Use only the first N episodes the model did not train on (held out, or past data.target_episodes)."),
    stride: int = typer.Option(None, "--stride", help="Frames between window starts in an episode (default: the horizon)."),
    manifest: str = typer.Option(None, "--manifest", help="Take the target dataset and held-out split from this manifest instead of the run's config."),
    device: str = typer.Option("auto", "--device", help="auto, cpu, cuda or cuda:N."),
) -> None:
    """Open-loop predictions on held-out target episodes: a PNG grid of real vs imagined frames
    and the per-step image MSE / latent cosine similarity as JSON."""
    from lpstrain.config import load_config  # not at the top: start-up time of lps --help
    from lpstrain.world_model.predict import predict_from_run  # not at the top: start-up time of lps --help

    cfg = load_config(manifest) if manifest else None
    rep = predict_from_run(run, out, context=context, horizon=horizon, episodes=episodes, device=device, cfg=cfg, stride=stride)
    typer.echo(json.dumps({k: rep[k] for k in ("mse_mean", "cosine_mean", "episodes")}))
