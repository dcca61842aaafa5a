"""``lps ingest rosbag`` and ``lps ingest video``: ROS bags and human play videos into a store."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cli.common import (CAMERAS_METAVAR, image_size_option, ingest_app, parse_cameras, parse_image_size, progress_option,
                        quiet_option, show_progress, store_option, user_errors)


def _need(store: Optional[Path], dataset: Optional[str]) -> tuple[Path, str]:
    from lpsdata.errors import LpsError  # not at the top: start-up time of lps --help

    missing = [n for n, v in (("--store", store), ("--dataset", dataset)) if not v]
    if missing:
        raise LpsError(f"missing option {' and '.join(missing)}")
    return store, dataset  # type: ignore[return-value]


@ingest_app.command("rosbag")
@user_errors
def rosbag(
    paths: list[Path] = typer.Argument(..., help="ROS1 .bag files, ROS2 bag directories (sqlite3 or mcap), bare .mcap files, or directories holding any of them."),
    store: Optional[Path] = store_option("Store to write (created when missing).", required=False),
    dataset: Optional[str] = typer.Option(None, "--dataset", "-d", help="Dataset name inside the store."),
    image_topic: Optional[list[str]] = typer.Option(None, "--image-topic", help="Image topic (sensor_msgs/Image or CompressedImage); repeat for several cameras."),
    camera_names: Optional[list[str]] = typer.Option(None, "--camera-names", metavar=CAMERAS_METAVAR, help="Store camera names, one per --image-topic (a comma list, or repeat the option). Default: from the topic, without image words (/cam_wrist/image_raw/compressed -> cam_wrist)."),
    action_topic: Optional[str] = typer.Option(None, "--action-topic", help="Action topic: sensor_msgs/JointState, geometry_msgs/Twist(Stamped), Pose(Stamped) or std_msgs/Float*MultiArray."),
    action_field: str = typer.Option("position", "--action-field", help="JointState field used as action: position, velocity or effort."),
    fps: Optional[float] = typer.Option(None, "--fps", help="Stored frame rate (nearest-timestamp resampling). Default: the existing dataset's, else the first image topic's rate."),
    episode_split: str = typer.Option("bag", "--episode-split", help="'bag': one episode per bag; 'gap:SECONDS': a new episode where the first image topic pauses longer than SECONDS."),
    image_size: Optional[str] = image_size_option(None, "Stored image size (default: the existing dataset's, else 84)."),
    depth: str = typer.Option("ignore", "--depth", help="Depth image topics (16UC1, 32FC1): 'ignore' or 'store' (as depth_<camera>, uint16 millimetres)."),
    clock: str = typer.Option("header", "--clock", help="'header': message header stamps (log time where there is none); 'log': bag log times."),
    min_frames: int = typer.Option(2, "--min-frames", help="Drop (and report) episodes shorter than this many frames."),
    embodiment: str = typer.Option("unknown", "--embodiment", help="Robot name stored with the dataset (Panda, UR5e, ...)."),
    task: str = typer.Option("", "--task", help="Task name or description stored with the dataset."),
    list_: bool = typer.Option(False, "--list", help="Print the topics of each bag (type, count, rate) and exit; writes nothing."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip bags that do not read (and say which) and exit 0. Default: ingest the good ones, then exit 1 naming the bad ones."),
    quiet: bool = quiet_option(),
    progress: Optional[bool] = progress_option(),
) -> None:
    """Read ROS bags into a store: images resampled to a fixed rate by nearest timestamp, optional actions aligned the same way."""
    from lpsdata.errors import LpsError  # not at the top: start-up time of lps --help
    from lpsdata.sources.rosbag import RosbagConfig, find_bags, format_topics, ingest_rosbag, list_topics  # not at the top: start-up time of lps --help

    if list_:
        skipped = []
        for p in paths:
            for bag in find_bags(p):
                try:
                    typer.echo(format_topics(bag, list_topics(bag)))
                except LpsError as e:
                    skipped.append(str(e))
        for s in skipped:
            typer.echo(f"skipped: {s}", err=True)
        if skipped and len(skipped) == sum(len(find_bags(p)) for p in paths):
            raise LpsError(skipped[0] if len(skipped) == 1 else f"no bag could be read ({len(skipped)} skipped)")
        if skipped and not skip_bad:
            raise LpsError(f"{len(skipped)} bag(s) could not be read (pass --skip-bad to accept)")
        return
    store_path, name = _need(store, dataset)
    cfg = RosbagConfig(
        image_topics=list(image_topic or []),
        camera_names=parse_cameras(camera_names, "--camera-names"),
        action_topic=action_topic, action_field=action_field, fps=fps, episode_split=episode_split,
        depth=depth, clock=clock, min_frames=min_frames,
    )
    size = parse_image_size(image_size) if image_size else None
    report = ingest_rosbag(paths, store_path, name, cfg, embodiment=embodiment, task=task, image_size=size,
                           progress=show_progress(quiet, progress), skip_bad=skip_bad)
    typer.echo(report.summary())


@ingest_app.command("video")
@user_errors
def video(
    paths: list[Path] = typer.Argument(..., help="Video files (mp4, avi, mkv, webm, mov) or directories searched for them."),
    store: Path = store_option("Store to write (created when missing)."),
    dataset: str = typer.Option(..., "--dataset", "-d", help="Dataset name inside the store."),
    fps: Optional[float] = typer.Option(None, "--fps", help="Stored frame rate (nearest-frame resampling). Default: the existing dataset's, else the first video's rate."),
    episode_seconds: float = typer.Option(10.0, "--episode-seconds", help="Cut videos into episodes of this many seconds; 0: one episode per video."),
    min_seconds: float = typer.Option(1.0, "--min-seconds", help="Keep a shorter last piece only when it lasts at least this long."),
    image_size: Optional[str] = image_size_option(None, "Stored image size (default: the existing dataset's, else 84)."),
    camera_name: str = typer.Option("video", "--camera-name", help="Store camera name of the video frames."),
    source_fps: Optional[float] = typer.Option(None, "--source-fps", help="Frame rate of the files when their container declares none or a wrong one."),
    embodiment: str = typer.Option("human", "--embodiment", help="Embodiment stored with the dataset."),
    task: str = typer.Option("play", "--task", help="Task name or description stored with the dataset."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Skip videos that do not read (and say which) and exit 0. Default: ingest the good ones, then exit 1 naming the bad ones."),
    quiet: bool = quiet_option(),
    progress: Optional[bool] = progress_option(),
) -> None:
    """Read videos (any codec FFmpeg decodes, H.264 included) into an action-free dataset, cut into fixed-length episodes."""
    from lpsdata.sources.video import VideoConfig, ingest_video  # not at the top: start-up time of lps --help

    cfg = VideoConfig(fps=fps, episode_seconds=episode_seconds or None, min_seconds=min_seconds,
                      camera=camera_name, source_fps=source_fps)
    size = parse_image_size(image_size) if image_size else None
    report = ingest_video(paths, store, dataset, cfg, embodiment=embodiment, task=task, image_size=size,
                          progress=show_progress(quiet, progress), skip_bad=skip_bad)
    typer.echo(report.summary())
