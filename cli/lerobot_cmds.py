"""``lps ingest lerobot`` and ``lps export lerobot``: LeRobotDataset v3 directories in and out."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cli.common import (export_app, image_size_option, ingest_app, parse_image_size, quiet_option, resolve_store, store_argument,
                        store_option, user_errors)


@ingest_app.command("lerobot")
@user_errors
def ingest_lerobot_cmd(
    source: str = typer.Argument(..., help="A LeRobotDataset v3 directory, or a hub repo id (lerobot/pusht) already in the local LeRobot cache ($HF_LEROBOT_HOME, default ~/.cache/huggingface/lerobot); nothing is downloaded."),
    store: Path = store_option("Store to write (created when missing)."),
    dataset: Optional[str] = typer.Option(None, "--dataset", "-d", help="Dataset name inside the store. Default: the LeRobot dataset's directory name."),
    image_size: Optional[str] = image_size_option(None, "Stored image size (default: the existing dataset's, else the videos' own size)."),
    task: Optional[str] = typer.Option(None, "--task", help="Dataset task. Default: the one task all episodes share, else the directory name (each episode keeps its own task as language)."),
    embodiment: Optional[str] = typer.Option(None, "--embodiment", help="Robot name. Default: robot_type of meta/info.json."),
    episodes: Optional[str] = typer.Option(None, "--episodes", help="Comma-separated episode indices to ingest. Default: all."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip episodes that do not read (and say which) and exit 0. Default: ingest the good ones, then exit 1 naming the bad ones."),
    quiet: bool = quiet_option(),
) -> None:
    """Read a LeRobotDataset v3 (parquet frames + mp4 videos) into a store, one atomic episode at a time; re-running resumes."""
    from lpsdata.errors import LpsError  # not at the top: start-up time of lps --help
    from lpsdata.sources.lerobot import LeRobotConfig, ingest_lerobot  # not at the top: start-up time of lps --help

    picked = None
    if episodes:
        try:
            picked = [int(x) for x in episodes.split(",") if x.strip()]
        except ValueError:
            raise LpsError(f"--episodes {episodes!r}: expected comma-separated integers (e.g. 0,1,5)") from None
    cfg = LeRobotConfig(image_size=parse_image_size(image_size) if image_size else None, task=task,
                        embodiment=embodiment, episodes=picked)
    r = ingest_lerobot(source, store, dataset, cfg, progress=not quiet, skip_bad=skip_bad)
    typer.echo(r.summary())


@export_app.command("lerobot")
@user_errors
def export_lerobot_cmd(
    store: Optional[Path] = store_option("Store to read.", required=False),
    store_pos: Optional[Path] = store_argument(),
    dataset: str = typer.Option(..., "--dataset", "-d", help="Dataset to export."),
    out: Path = typer.Option(..., "--out", "-o", help="Directory to write (must not exist unless --overwrite)."),
    vcodec: str = typer.Option("av1", "--vcodec", help="Video codec: av1 (libsvtav1, LeRobot's default) or h264 (libx264, for players without AV1)."),
    crf: int = typer.Option(30, "--crf", help="Constant rate factor of the video encoder (lower: better frames, larger files; LeRobot uses 30)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output directory."),
    quiet: bool = quiet_option(),
) -> None:
    """Write a store dataset as a LeRobotDataset v3 directory (parquet frames, one mp4 per camera, meta/info.json, stats, episodes, tasks)."""
    from lpsdata.export_lerobot import export_lerobot  # not at the top: start-up time of lps --help

    store = resolve_store(store, store_pos, "export lerobot")
    r = export_lerobot(store, dataset, out, vcodec=vcodec, crf=crf, overwrite=overwrite, progress=not quiet)
    files = sum(r["video_files"].values())
    typer.echo(f"{out}: {r['episodes']} episodes, {r['frames']} frames, {len(r['video_files'])} camera(s) in {files} video file(s)")
    for n in r["notes"]:
        typer.echo(f"note: {n}")
