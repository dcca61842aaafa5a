"""``lps flow compute`` and ``lps flow show``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cli.common import flow_app, quiet_option, store_option, user_errors


@flow_app.command("compute")
@user_errors
def compute(
    store: Path = store_option(),
    dataset: Optional[list[str]] = typer.Option(None, "--dataset", "-d", help="Dataset(s) to process (repeat the option); default: all."),
    camera: Optional[str] = typer.Option(None, "--camera", "-c", help="Camera to process; default: every camera of each dataset."),
    method: str = typer.Option("dis-medium", "--method", "-m", help="Flow method: dis-ultrafast, dis-fast, dis-medium, dis-fine, farneback, tvl1 (needs opencv-contrib-python)."),
    workers: int = typer.Option(1, "--workers", "-w", help="Processes computing flow (this process writes)."),
    dtype: str = typer.Option("float16", "--dtype", help="Stored dtype: float16 (pixels) or int16 (1/64 px units); readers decode either."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Delete flow computed with other settings and recompute it all."),
    param: Optional[list[str]] = typer.Option(
        None, "--param", "-p",
        help="KEY=VALUE parameter of the method (repeat the option), e.g. patch_size=8; every method also takes "
             "still_threshold=T (grey levels) and still_radius=R (px): the still-pixel gate, which zeroes the flow "
             "where no pixel within R px changed by more than T (a fixed camera's static scene; off by default)."),
    quiet: bool = quiet_option(),
) -> None:
    """Compute flow_<camera> for every frame (t -> t+1), resuming where an earlier run stopped.

    Flow is zero at each episode's last frame. Per-episode progress is kept in
    meta/flow_done_<camera>; the method and its parameters in the dataset attrs."""
    from lpsdata.flow import compute_flow, parse_params  # not at the top: start-up time of lps --help

    reports = compute_flow(
        store, datasets=dataset, camera=camera, method=method, workers=workers, dtype=dtype,
        overwrite=overwrite, progress=not quiet, params=parse_params(param or []),
    )
    for r in reports:
        typer.echo(
            f"{r.dataset}/{r.camera}: {r.episodes_computed} episodes ({r.frames_computed} frames) computed, "
            f"{r.episodes_skipped} already done, {r.episodes_total} in all [{method}]"
        )


@flow_app.command("show")
@user_errors
def show(
    store: Path = store_option(),
    dataset: str = typer.Option(..., "--dataset", "-d", help="Dataset name."),
    episode: int = typer.Option(..., "--episode", "-e", help="Episode index (negative counts from the end)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output file: .png/.jpg (frames over their flow) or .mp4/.gif/.avi (a video)."),
    camera: Optional[str] = typer.Option(None, "--camera", "-c", help="Camera; default: the dataset's first camera."),
    method: Optional[str] = typer.Option(None, "--method", "-m", help="Flow method; default: the stored flow, else dis-medium computed on the fly."),
    max_frames: int = typer.Option(8, "--max-frames", help="Columns of a .png (evenly spaced frames)."),
    max_flow: Optional[float] = typer.Option(None, "--max-flow", help="Flow magnitude (px) at full colour; default: the episode's 99th percentile."),
    fps: Optional[float] = typer.Option(None, "--fps", help="Video frame rate; default: the dataset's fps."),
) -> None:
    """Render an episode's frames beside their flow in the Middlebury colour coding, with a legend."""
    from lpsdata import viz  # not at the top: start-up time of lps --help
    from lpsdata.errors import LpsError  # not at the top: start-up time of lps --help
    from lpsdata.flow import episode_frames_and_flow  # not at the top: start-up time of lps --help
    from lpsdata.store import Store  # not at the top: start-up time of lps --help

    suffix = out.suffix.lower()
    if suffix not in viz.IMAGE_SUFFIXES + viz.VIDEO_SUFFIXES:
        raise LpsError(f"{out}: --out must end in one of {', '.join(viz.IMAGE_SUFFIXES + viz.VIDEO_SUFFIXES)}")
    frames, flow, source = episode_frames_and_flow(store, dataset, episode, camera, method)
    with Store.open(store) as s:
        spec = s[dataset].spec
    cam = camera or spec.cameras[0]
    title = f"{dataset} ep {episode} {cam}: {source}"
    if suffix in viz.IMAGE_SUFFIXES:
        viz.write_image(viz.flow_figure(frames, flow, title, max_frames=max_frames, max_flow=max_flow), out)
    else:
        viz.write_video(viz.flow_video_frames(frames, flow, title, max_flow=max_flow), out, fps or spec.fps)
    typer.echo(f"wrote {out} ({len(frames)} frames, flow {source})")
