"""Videos -> action-free episodes: where a human play video (mp4 / avi / mkv / webm / mov,
any codec OpenCV's FFmpeg decodes, H.264 included) becomes episodes of a store dataset.

A video is decoded once, front to back. Its frame ``i`` is at ``i / source_fps`` (constant
frame rate, what the container declares); the store's time axis is ``k / fps`` and each tick
takes the nearest source frame, so the worst skew is half a source frame. Frames that no tick
takes are only grabbed (demuxed and decoded), never converted or resized.

Long videos are cut into episodes of ``episode_seconds``; a shorter remainder is kept when it
lasts at least ``min_seconds``. Each episode's info holds the file and its time range, and its
``source_id`` (file + time range) makes a re-ingest with the same settings idempotent.

A video is decoded whole before anything is written: a corrupt, truncated (fewer frames than
the container declares) or empty file leaves the store unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lpsdata.errors import LpsError
from lpsdata.imaging import resize_frames
from lpsdata.schema import DatasetSpec, Episode, check_name
from lpsdata.sources import path_and_size
from lpsdata.sources.ingest import (
    IngestReport,
    Reading,
    default_workers,
    ingest_files,
    map_ordered,
)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".webm", ".mov", ".m4v")
TRUNCATION_TOLERANCE = 0.02
"""Fraction of the declared frame count that may be missing before a video counts as truncated
(some containers declare an estimate from duration x rate)."""


def find_videos(path: Path) -> list[Path]:
    """``path`` itself when it is a file, else every video file below it (sorted, recursive)."""
    path = Path(path)
    if not path.exists():
        raise LpsError(f"{path}: no such file or directory")
    if path.is_file():
        return [path]
    found = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES)
    if not found:
        raise LpsError(f"{path}: no videos in this directory (looked for {', '.join(VIDEO_SUFFIXES)})")
    return found


@dataclass
class VideoConfig:
    """How a video becomes episodes (the options of ``lps ingest video``)."""

    fps: float | None = None
    """Stored frame rate; default: the first video's own rate."""
    episode_seconds: float | None = 10.0
    """Length of an episode; None or 0: one episode per video."""
    min_seconds: float = 1.0
    """A remainder shorter than this is dropped (and reported)."""
    image_size: tuple[int, int] = (84, 84)
    camera: str = "video"
    """Store camera name."""
    source_fps: float | None = None
    """Override the rate the container declares (for files that declare none or a wrong one)."""
    workers: int = field(default_factory=default_workers)
    """Threads resizing frames while the main thread decodes (1: no threads)."""

    def __post_init__(self) -> None:
        check_name("camera", self.camera)
        for name, v in (("--fps", self.fps), ("--source-fps", self.source_fps)):
            if v is not None and not (v > 0 and math.isfinite(v)):
                raise LpsError(f"{name} {v}: must be a positive number")
        if self.episode_seconds is not None and self.episode_seconds < 0:
            raise LpsError(f"--episode-seconds {self.episode_seconds}: must be >= 0 (0: one episode per video)")
        if self.min_seconds < 0:
            raise LpsError(f"--min-seconds {self.min_seconds}: must be >= 0")


@dataclass
class VideoEpisodes:
    path: Path
    episodes: list[Episode]
    fps: float
    source_fps: float
    notes: list[str] = field(default_factory=list)
    worst_skew_s: float = 0.0
    decoded: int = 0
    """Source frames decoded."""


def open_video(path: Path):
    """``(cv2.VideoCapture, declared fps, declared frame count)``; :class:`LpsError` naming the
    file when it is empty or cannot be opened."""
    path = Path(path)
    if not path.is_file():
        raise LpsError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise LpsError(f"{path}: empty file (0 bytes)")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise LpsError(f"{path}: cannot open video (corrupt, truncated, or a container/codec FFmpeg does not read)")
    return cap, float(cap.get(cv2.CAP_PROP_FPS) or 0.0), int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)


def source_of_tick(k: int, fps: float, source_fps: float) -> int:
    """Index of the source frame nearest to tick ``k`` (time ``k / fps``); ties go to the
    earlier frame."""
    return max(0, math.ceil(k * source_fps / fps - 0.5 - 1e-9))


def read_video(path: Path, cfg: VideoConfig, progress: bool = False) -> VideoEpisodes:
    """Decode one video into episodes (nothing is written).

    Episode contract: ``images[cfg.camera]`` (T, H, W, 3) uint8 RGB at ``cfg.image_size``, no
    action; ``info`` = file, episode index, start/end seconds in the video, source frame range,
    source and stored fps.
    """
    path = Path(path)
    cap, declared_fps, declared_n = open_video(path)
    try:
        src_fps = cfg.source_fps or declared_fps
        if not (src_fps > 0 and math.isfinite(src_fps)):
            raise LpsError(f"{path}: the container declares no frame rate; pass --source-fps")
        fps = cfg.fps or (float(round(src_fps)) if abs(src_fps - round(src_fps)) < 0.01 else round(src_fps, 3))
        src_idx: list[int] = []  # source frame of each tick
        decoded = 0

        def retrieved() -> Iterator[tuple[np.ndarray, int]]:
            """Grab every source frame, retrieve (convert) only those a tick takes."""
            nonlocal decoded
            k, i = 0, 0
            nxt = source_of_tick(0, fps, src_fps)
            while cap.grab():
                if nxt == i:
                    ok, bgr = cap.retrieve()
                    if not ok or bgr is None:
                        raise LpsError(f"{path}: cannot decode frame {i} (corrupt video)")
                    repeats = 0
                    while nxt == i:  # one source frame may serve several ticks (upsampling)
                        src_idx.append(i)
                        repeats += 1
                        k += 1
                        nxt = source_of_tick(k, fps, src_fps)
                    yield bgr, repeats
                i += 1
                decoded = i
                bar.update(1)

        def shrink(item: tuple[np.ndarray, int]) -> tuple[np.ndarray, int]:
            bgr, repeats = item
            # resize first, flip channels after: a full-size BGR->RGB copy costs more than the resize
            return np.ascontiguousarray(resize_frames(bgr, cfg.image_size)[..., ::-1]), repeats

        bar = tqdm(total=declared_n or None, desc=f"decode {path.name}", unit="frame", disable=not progress, leave=False)
        frames: list[np.ndarray] = []
        for small, repeats in map_ordered(shrink, retrieved(), cfg.workers):
            frames.extend([small] * repeats)
        bar.close()
    finally:
        cap.release()
    if decoded == 0:
        raise LpsError(f"{path}: no frame could be decoded (corrupt video)")
    if declared_n > 0 and decoded < declared_n - max(1, TRUNCATION_TOLERANCE * declared_n):
        raise LpsError(f"{path}: truncated or corrupt: decoded {decoded} of the {declared_n} frames the container declares")

    n = len(frames)
    per = n if not cfg.episode_seconds else max(1, int(round(cfg.episode_seconds * fps)))
    min_len = max(2, int(math.ceil(cfg.min_seconds * fps - 1e-9)))
    notes: list[str] = []
    episodes = []
    resolved = str(path.resolve())
    identity = path_and_size(path)  # a file recorded later under the same path is another source
    src_idx = np.asarray(src_idx, np.int64)
    for e, a in enumerate(range(0, n, per)):
        b = min(a + per, n)
        if b - a < min_len:
            notes.append(f"dropped the last {b - a} frame(s) ({(b - a) / fps:.2f} s < --min-seconds {cfg.min_seconds})")
            continue
        start_s, end_s = a / fps, (b - 1) / fps
        episodes.append(Episode(
            source_id=f"video:{identity}:{round(start_s * 1000)}-{round(end_s * 1000)}ms",
            aliases=(f"video:{resolved}:{round(start_s * 1000)}-{round(end_s * 1000)}ms",),  # ids before the size was in them
            images={cfg.camera: np.stack(frames[a:b])},
            info={
                "source": "video",
                "file": resolved,
                "episode": e,
                "start_s": start_s,
                "end_s": end_s,
                "source_frames": [int(src_idx[a]), int(src_idx[b - 1])],
                "source_fps": src_fps,
                "fps": fps,
            },
        ))
    if not episodes:
        raise LpsError(f"{path}: shorter ({n / fps:.2f} s) than --min-seconds {cfg.min_seconds}: no episode")
    skew = float(np.max(np.abs(src_idx / src_fps - np.arange(n) / fps)))
    return VideoEpisodes(path=path, episodes=episodes, fps=fps, source_fps=src_fps, notes=notes,
                         worst_skew_s=skew, decoded=decoded)


def read_video_file(
    path: Path, cfg: VideoConfig, dataset: str, embodiment: str = "human", task: str = "play", progress: bool = False
) -> Reading:
    """The reader of one video: its episodes (:func:`read_video`) and the spec of the
    action-free dataset ``dataset`` they make."""
    r = read_video(path, cfg, progress=progress)
    spec = DatasetSpec(
        name=dataset, source="video", embodiment=embodiment, task=task, fps=r.fps,
        cameras=[cfg.camera], image_size=cfg.image_size, action_space=None,
        provenance={"episode_seconds": cfg.episode_seconds, "min_seconds": cfg.min_seconds},
    )
    return Reading(spec, r.episodes, notes=r.notes, worst_skew_s=r.worst_skew_s, decoded=r.decoded)


def ingest_video(
    paths: Sequence[Path],
    store_path: Path,
    dataset: str,
    cfg: VideoConfig,
    embodiment: str = "human",
    task: str = "play",
    image_size: tuple[int, int] | None = None,
    progress: bool = False,
    skip_bad: bool = False,
) -> IngestReport:
    """Ingest video files (or directories of them) into one action-free dataset.

    ``image_size`` / ``cfg.fps`` default to the existing dataset's when there is one (else
    ``cfg.image_size`` and the first video's rate); the first video that reads fixes the rate
    for the others. A video that does not read is an error after the others are ingested, unless
    ``skip_bad``. ``cfg`` is not changed.
    """
    files = [v for p in paths for v in find_videos(Path(p))]

    def read(f: Path, video_cfg: VideoConfig) -> Reading:
        return read_video_file(f, video_cfg, dataset, embodiment, task, progress=progress)

    return ingest_files(files, store_path, dataset, cfg, read, image_size=image_size, skip_bad=skip_bad, progress=progress)
