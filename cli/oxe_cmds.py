"""``lps ingest oxe``: an Open X-Embodiment (RLDS / TFDS) dataset directory into a store."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cli.common import (ingest_app, image_size_option, parse_image_size, parse_renames, progress_option, quiet_option,
                        show_progress, store_option, user_errors)


@ingest_app.command("oxe")
@user_errors
def ingest_oxe_cmd(
    data_dir: Path = typer.Option(
        ..., "--data-dir", help="TFDS dataset version directory (<name>/<version>/ with dataset_info.json, "
        "features.json and the .tfrecord or .array_record shards)."
    ),
    store: Path = store_option("Store to write into (created when it does not exist)."),
    dataset: Optional[str] = typer.Option(
        None, "--dataset", "-d", help="Name of the dataset in the store (default: the TFDS name; bridge_dataset -> bridge)."
    ),
    episodes: Optional[int] = typer.Option(
        None, "--episodes", help="Keep at most N episodes (those already in the store count: a re-run resumes)."
    ),
    min_len: int = typer.Option(1, "--min-len", help="Skip episodes shorter than L steps."),
    max_len: Optional[int] = typer.Option(None, "--max-len", help="Skip episodes longer than L steps."),
    image_size: str = image_size_option("84", "Stored image size in pixels."),
    split: str = typer.Option("train", "--split", help="TFDS split to read."),
    standardize: Optional[str] = typer.Option(
        None, "--standardize", help="Use this dataset's standardization (fractal20220817_data, kuka, bridge, "
        "taco_play, language_table) instead of the one named in dataset_info.json."
    ),
    image_key: Optional[str] = typer.Option(
        None, "--image-key", help="Generic layout: step key of the primary camera (e.g. observation/image)."
    ),
    wrist_key: Optional[str] = typer.Option(None, "--wrist-key", help="Generic layout: step key of a wrist camera."),
    action_key: Optional[list[str]] = typer.Option(
        None, "--action-key", help="Generic layout: step key(s) of the action, concatenated in order (repeatable); "
        "stored raw."
    ),
    language_key: Optional[str] = typer.Option(
        None, "--language-key", help="Generic layout: step key of the language instruction."
    ),
    fps: Optional[float] = typer.Option(None, "--fps", help="Generic layout: frame rate of the dataset."),
    embodiment: Optional[str] = typer.Option(None, "--embodiment", help="Generic layout: robot name."),
    camera_name: Optional[list[str]] = typer.Option(
        None, "--camera-name", metavar="CAMERA=NAME[,...]",
        help="Rename store cameras, CAMERA=NAME (cameras: primary, wrist; a comma list, or repeat the option), "
        "e.g. primary=agentview to share the camera name of the other datasets of a mixture."
    ),
    reader: str = typer.Option(
        "python", "--reader", help="Shard reader: python (no TensorFlow needed) or tensorflow (when installed)."
    ),
    quiet: bool = quiet_option(),
    progress: Optional[bool] = progress_option(),
) -> None:
    """Stream an OXE dataset shard by shard (CRC-checked, one episode in memory), standardize
    its keys (7-dim end-effector delta + gripper where the dataset allows), resize the cameras
    and append each episode atomically. Re-running resumes where it stopped."""
    from lpsdata.sources.oxe import ingest_oxe  # not at the top: start-up time of lps --help

    renames = parse_renames(camera_name)
    r = ingest_oxe(
        data_dir, store, dataset, split=split, episodes=episodes, min_len=min_len, max_len=max_len,
        image_size=parse_image_size(image_size), standardize=standardize, image_key=image_key, wrist_key=wrist_key,
        action_keys=action_key or None, language_key=language_key, fps=fps, embodiment=embodiment,
        camera_names=renames or None, reader=reader, progress=show_progress(quiet, progress),
    )
    typer.echo(r.summary())
