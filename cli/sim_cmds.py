"""``lps collect robosuite``, ``lps ingest robosuite`` and ``lps export robomimic``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cli.common import (cameras_option, collect_app, export_app, image_size_option, ingest_app, parse_cameras,
                        parse_image_size, quiet_option, resolve_store, store_argument, store_option, user_errors)

DEFAULT_CAMERAS = "agentview,robot0_eye_in_hand"


@collect_app.command("robosuite")
@user_errors
def collect_robosuite_cmd(
    store: Path = store_option("Store to write (created if missing)."),
    task: str = typer.Option("Lift", "--task", help="Task: Lift, PickPlaceCan, NutAssemblySquare or TwoArmTransport (bimanual; scripted experts: see lpsdata/experts.py)."),
    robot: str = typer.Option("Panda", "--robot", help="Robot: Panda, IIWA, UR5e or Kinova3."),
    episodes: int = typer.Option(100, "--episodes", "-n", help="Episodes to store for this seed (successful ones unless --keep-failed)."),
    dataset: Optional[str] = typer.Option(None, "--dataset", "-d", help="Dataset name in the store (default <task>_<robot>)."),
    cameras: Optional[list[str]] = cameras_option(f"Cameras to render (default {DEFAULT_CAMERAS})."),
    image_size: str = image_size_option("84", "Rendered image size in pixels."),
    seed: int = typer.Option(0, "--seed", help="Base seed: episode i uses a seed derived from (seed, i)."),
    horizon: Optional[int] = typer.Option(None, "--horizon", help="Max steps per episode (default 200 Lift, 400 PickPlaceCan and NutAssemblySquare, 700 TwoArmTransport)."),
    control_freq: int = typer.Option(20, "--control-freq", help="Control frequency in Hz (the stored fps)."),
    keep_failed: bool = typer.Option(False, "--keep-failed", help="Also store episodes where the expert failed."),
    workers: int = typer.Option(1, "--workers", "-j", help="Simulator processes (the simulator is single-threaded: up to one per core). The store is the same for any number."),
    quiet: bool = quiet_option(),
) -> None:
    """Collect scripted expert demos in robosuite (resumable: re-run the same command after a kill).

    Scripted experts: Lift on Panda, IIWA, UR5e, Kinova3; PickPlaceCan and NutAssemblySquare on
    Panda, IIWA, UR5e, Kinova3 (UR5e and Kinova3 with the Robotiq 140 gripper, put on for them);
    TwoArmTransport on Panda, IIWA, UR5e, Kinova3 (the last three with the Panda gripper). The store records the gripper.
    """
    from lpsdata.sources.robosuite import collect_robosuite  # not at the top: start-up time of lps --help

    r = collect_robosuite(
        store, task=task, robot=robot, episodes=episodes, dataset=dataset,
        cameras=parse_cameras(cameras) or DEFAULT_CAMERAS.split(","), image_size=parse_image_size(image_size), seed=seed, horizon=horizon, control_freq=control_freq,
        keep_failed=keep_failed, progress=not quiet, workers=workers,
    )
    typer.echo(
        f"{r['dataset']}: {r['stored']} episodes stored for seed {seed} ({r['successes']}/{r['attempted']} "
        f"attempts successful this run, {r['frames']} new frames, {r['seconds']:.1f} s)"
    )


@ingest_app.command("robosuite")
@user_errors
def ingest_robosuite_cmd(
    file: Path = typer.Argument(..., help="A robomimic-layout HDF5 or a robosuite demo.hdf5."),
    store: Path = store_option("Store to write (created if missing)."),
    dataset: Optional[str] = typer.Option(None, "--dataset", "-d", help="Dataset name (default <task>_<robot>)."),
    cameras: Optional[list[str]] = cameras_option(f"Cameras (default: all in the file; demo.hdf5: {DEFAULT_CAMERAS})."),
    image_size: Optional[str] = image_size_option(None, "Resize to this size (default: the file's; demo.hdf5: 84)."),
    flip: bool = typer.Option(True, "--flip/--no-flip", help="Flip robomimic images (bottom-up OpenGL rows) to top-left origin."),
    model_file: bool = typer.Option(True, "--model-file/--no-model-file", help="demo.hdf5: replay in each demo's recorded MuJoCo model (else the default model of the task)."),
    quiet: bool = quiet_option(),
) -> None:
    """Ingest robomimic-layout demos directly, or robosuite demo.hdf5 by replaying its states."""
    from lpsdata.sources.robosuite import ingest_robosuite  # not at the top: start-up time of lps --help

    r = ingest_robosuite(
        file, store, dataset=dataset, cameras=parse_cameras(cameras),
        image_size=parse_image_size(image_size) if image_size else None, flip=flip, progress=not quiet, use_model_file=model_file,
    )
    typer.echo(r.summary())


@export_app.command("robomimic")
@user_errors
def export_robomimic_cmd(
    store: Optional[Path] = store_option("Store to read.", required=False),
    store_pos: Optional[Path] = store_argument(),
    dataset: str = typer.Option(..., "--dataset", "-d", help="Dataset to export."),
    out: Path = typer.Option(..., "--out", "-o", help="HDF5 file to write (must not exist unless --overwrite)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output file."),
    flip: bool = typer.Option(True, "--flip/--no-flip", help="Write images bottom-up as robosuite renders them (robomimic convention)."),
    model_file: bool = typer.Option(True, "--model-file/--no-model-file", help="Store each demo's MuJoCo XML (needs robosuite; datasets with sim settings only)."),
) -> None:
    """Write a store dataset as a robomimic-layout HDF5 (data/demo_i/{obs, next_obs, actions, rewards, dones, states}, mask/{train, valid}) that robomimic's SequenceDataset loads with its defaults."""
    from lpsdata.export import export_robomimic  # not at the top: start-up time of lps --help

    store = resolve_store(store, store_pos, "export robomimic")
    r = export_robomimic(store, dataset, out, overwrite=overwrite, flip=flip, model_file=model_file)
    typer.echo(f"{out}: {r['demos']} demos ({r['train']} train, {r['valid']} valid), {r['frames']} frames")
    for n in r["notes"]:
        typer.echo(f"note: {n}")
