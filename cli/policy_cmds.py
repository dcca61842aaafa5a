"""``lps policy rollout``: run a trained diffusion policy alone in robosuite (the BC baseline)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from cli.common import app, user_errors

policy_app = typer.Typer(help="Diffusion policy tools: closed-loop rollouts of the BC baseline.", no_args_is_help=True)
app.add_typer(policy_app, name="policy")


@policy_app.command("rollout")
@user_errors
def rollout(
    run: Path = typer.Argument(..., help="Policy run directory (runs/<exp>/policy) or a checkpoint directory."),
    episodes: int = typer.Option(50, "--episodes", "-n", help="Episodes to roll out."),
    seed: int = typer.Option(
        1000, "--seed",
        help="Base seed; episode i is reset with a seed derived from (seed, i). Scripted collection uses 0 by "
        "default: a different seed keeps evaluation off the demos' initial states.",
    ),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="Steps per episode (default: the dataset's env horizon)."),
    video_dir: Optional[Path] = typer.Option(None, "--video-dir", help="Write mp4s of the first episodes here."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write the result as JSON here."),
    device: str = typer.Option("auto", "--device", help="auto, cpu, cuda or cuda:N."),
    threads: Optional[int] = typer.Option(None, "--threads", help="torch CPU threads (default: torch's choice)."),
) -> None:
    """Roll the policy out in the simulator its dataset was collected in; print the success rate."""
    if threads:
        import torch

        torch.set_num_threads(threads)
    from lpstrain.policy.rollout import rollout_run  # not at the top: torch, start-up time

    res = rollout_run(run, episodes, seed=seed, max_steps=max_steps, video_dir=video_dir, out=out, device=device)
    summary = {k: res[k] for k in ("success_rate", "episodes", "task", "robot", "max_steps", "train_episodes")}
    typer.echo(json.dumps(summary))
