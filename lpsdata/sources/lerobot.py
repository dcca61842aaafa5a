"""LeRobotDataset v3 -> episodes: where a LeRobot dataset directory (or a hub repo id found in
the local LeRobot cache) becomes episodes of a store dataset. The writer is
:mod:`lpsdata.export_lerobot`; the layout both follow is described here once.

Layout of a LeRobotDataset v3 (``codebase_version`` ``v3.0``)::

    meta/info.json                          fps, robot_type, features, totals, path templates
    meta/stats.json                         {feature: {min, max, mean, std, count, q01..q99}}
    meta/tasks.parquet                      task string (the pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet  one row per episode: length, tasks,
                                            dataset_from_index/to_index, data/{chunk,file}_index,
                                            videos/<key>/{chunk_index, file_index,
                                            from_timestamp, to_timestamp}, stats/<feature>/<stat>
    data/chunk-000/file-000.parquet         one row per frame: the non-video features +
                                            timestamp, frame_index, episode_index, index, task_index
    videos/<key>/chunk-000/file-000.mp4     one video per camera; episodes back to back, episode
                                            e's frame t at ``from_timestamp + timestamp[t]``

Files roll over (``file-001``, ...) at ``data_files_size_in_mb`` / ``video_files_size_in_mb``;
after ``chunks_size`` files the chunk index moves on.

Keys, LeRobot <-> store:

=============================  ==============================================================
``observation.images.<cam>``   ``image_<cam>`` (video or image feature; other ``observation.<x>``
                               image features become camera ``<x>``)
``observation.state``          ``proprio``
``action``                     ``action`` (names from the feature's ``names``)
``next.reward``                ``reward``
``next.done``                  ``is_terminal``: the episode ended by success or failure after
                               this step (a time limit is not done); ``is_first`` / ``is_last``
                               come from the episode bounds
task (``task_index``)          the episode's ``language``; the dataset's ``task`` when all
                               episodes share one task
``next.success`` (if any)      kept as an extra; its last frame is the episode's success
other numeric features         extras of the same name (1-D or scalar, any numeric dtype)
=============================  ==============================================================

Ingest follows the store's rules: each episode is decoded whole and appended atomically, by
the source id ``lerobot:<dataset root>:<episode_index>`` (a re-run skips stored episodes
without decoding them), and normalization stats are computed at the end.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np
import polars as pl

from lpsdata.errors import LpsError
from lpsdata.imaging import resize_frames
from lpsdata.schema import ActionSpace, DatasetSpec, Episode, check_name
from lpsdata.sources.ingest import IngestReport, Reading, existing_spec, ingest

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
CHUNKS_SIZE = 1000
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
IMAGES_PREFIX = "observation.images."
STATE_KEY = "observation.state"
REWARD_KEY = "next.reward"
DONE_KEY = "next.done"
_REPO_ID_RE = re.compile(r"^[A-Za-z0-9][\w.\-]*/[\w.\-]+$")


def next_file(chunk_index: int, file_index: int, chunks_size: int = CHUNKS_SIZE) -> tuple[int, int]:
    """The (chunk, file) indices after these: ``chunks_size`` files per chunk."""
    return (chunk_index + 1, 0) if file_index == chunks_size - 1 else (chunk_index, file_index + 1)


def camera_of(key: str) -> str:
    """Store camera name of a LeRobot image/video feature key."""
    for prefix in (IMAGES_PREFIX, "observation."):
        if key.startswith(prefix):
            return key[len(prefix):]
    return key


def lerobot_home() -> Path:
    """Where LeRobot caches hub datasets: ``$HF_LEROBOT_HOME``, else ``$HF_HOME/lerobot``,
    else ``~/.cache/huggingface/lerobot`` (LeRobot's own rule)."""
    if os.environ.get("HF_LEROBOT_HOME"):
        return Path(os.environ["HF_LEROBOT_HOME"]).expanduser()
    hf_home = os.environ.get("HF_HOME") or "~/.cache/huggingface"
    return Path(hf_home).expanduser() / "lerobot"


def resolve_dataset(source: str | Path) -> Path:
    """A LeRobot dataset root: ``source`` itself when it is a directory, else a hub repo id
    (``lerobot/pusht``) looked up in the local LeRobot cache only (nothing is downloaded)."""
    path = Path(source).expanduser()
    if path.is_dir():
        return path
    text = str(source)
    if path.exists():
        raise LpsError(f"{path}: not a directory (a LeRobot dataset is a directory with meta/info.json)")
    if _REPO_ID_RE.match(text):
        cached = lerobot_home() / text
        if cached.is_dir():
            return cached
        raise LpsError(
            f"{text}: no such directory, and not in the local LeRobot cache ({cached} does not exist); "
            "datasets are not downloaded here: pass a local directory or set HF_LEROBOT_HOME"
        )
    raise LpsError(f"{text}: no such directory (expected a LeRobot dataset directory or a hub repo id like lerobot/pusht)")


# --------------------------------------------------------------------------- metadata
@dataclass
class LeRobotMeta:
    """What ``meta/`` says about a LeRobot v3 dataset, checked on load."""

    root: Path
    info: dict[str, Any]
    episodes: list[dict[str, Any]]
    """One dict per episode, ordered by ``episode_index``."""
    tasks: dict[int, str]
    """task_index -> task string."""

    @property
    def fps(self) -> float:
        return float(self.info["fps"])

    @property
    def features(self) -> dict[str, dict[str, Any]]:
        return self.info["features"]

    @property
    def camera_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") in ("video", "image")]

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    def data_file(self, ep: dict[str, Any]) -> Path:
        return self.root / self.info.get("data_path", DATA_PATH).format(
            chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"]))

    def video_file(self, ep: dict[str, Any], key: str) -> Path:
        return self.root / (self.info.get("video_path") or VIDEO_PATH).format(
            video_key=key, chunk_index=int(ep[f"videos/{key}/chunk_index"]),
            file_index=int(ep[f"videos/{key}/file_index"]))


def _read_parquet(path: Path) -> pl.DataFrame:
    try:
        return pl.read_parquet(path)
    except Exception as e:  # polars raises ComputeError/OSError of several kinds
        raise LpsError(f"{path}: cannot be read as parquet ({e})") from None


def read_tasks(path: Path) -> dict[int, str]:
    """``meta/tasks.parquet``: the task strings are the pandas index (LeRobot writes the frame
    ``DataFrame({"task_index": ...}, index=tasks)``); a ``task`` column is read as well."""
    df = _read_parquet(path)
    cols = df.columns
    if "task_index" not in cols:
        raise LpsError(f"{path}: missing column 'task_index' (columns: {cols})")
    text_col = "task" if "task" in cols else None
    if text_col is None:
        meta = pl.read_parquet_metadata(path).get("pandas")
        index_cols = json.loads(meta).get("index_columns", []) if meta else []
        named = [c for c in index_cols if isinstance(c, str) and c in cols]
        text_col = named[0] if named else next((c for c in cols if c.startswith("__index_level_")), None)
    if text_col is None:
        raise LpsError(f"{path}: no task strings (neither a 'task' column nor a pandas index)")
    return {int(i): str(t) for i, t in zip(df["task_index"].to_list(), df[text_col].to_list())}


def read_meta(root: Path) -> LeRobotMeta:
    """Load and check ``meta/`` of a LeRobot v3 dataset; :class:`LpsError` naming the file and
    key on anything missing."""
    root = Path(root)
    info_path = root / INFO_PATH
    if not info_path.is_file():
        raise LpsError(f"{root}: not a LeRobot dataset (no {INFO_PATH})")
    try:
        info = json.loads(info_path.read_text())
    except ValueError as e:
        raise LpsError(f"{info_path}: not JSON ({e})") from None
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise LpsError(
            f"{info_path}: codebase_version {version or 'missing'!r}; only the LeRobotDataset v3 layout "
            "is read (convert older datasets with LeRobot's convert_dataset_v21_to_v30)"
        )
    for key in ("fps", "features"):
        if key not in info:
            raise LpsError(f"{info_path}: missing key {key!r}")
    fps = float(info["fps"])
    if not (fps > 0 and math.isfinite(fps)):
        raise LpsError(f"{info_path}: fps {info['fps']!r} is not a positive number")
    files = sorted((root / EPISODES_DIR).glob("*/*.parquet"))
    if not files:
        raise LpsError(f"{root}: no episode metadata ({EPISODES_DIR}/chunk-*/file-*.parquet)")
    rows: list[dict[str, Any]] = []
    for f in files:
        df = _read_parquet(f)
        rows += df.select([c for c in df.columns if not c.startswith("stats/")]).to_dicts()
    need = ["episode_index", "length", "dataset_from_index", "dataset_to_index", "data/chunk_index", "data/file_index"]
    for k in [k for k, ft in info["features"].items() if ft.get("dtype") == "video"]:
        need += [f"videos/{k}/{c}" for c in ("chunk_index", "file_index", "from_timestamp")]
    for key in need:
        if rows and key not in rows[0]:
            raise LpsError(f"{files[0]}: missing column {key!r}")
    rows.sort(key=lambda r: int(r["episode_index"]))
    tasks_path = root / TASKS_PATH
    tasks = read_tasks(tasks_path) if tasks_path.is_file() else {}
    return LeRobotMeta(root=root, info=info, episodes=rows, tasks=tasks)


# --------------------------------------------------------------------------- frames
def _column_array(df: pl.DataFrame, key: str, shape: Sequence[int], where: str) -> np.ndarray:
    """A parquet column as an (N, *shape) numpy array (scalars, fixed-size or variable lists)."""
    col = df[key]
    n = len(col)
    while isinstance(col.dtype, (pl.List, pl.Array)):
        col = col.explode() if isinstance(col.dtype, pl.List) else col.arr.explode()
    if col.null_count():
        raise LpsError(f"{where}: column {key!r} has missing values")
    arr = col.to_numpy()
    want = int(np.prod(shape)) if len(shape) else 1
    if arr.size != n * want:
        raise LpsError(f"{where}: column {key!r} holds {arr.size / max(n, 1):g} values per frame, info.json says shape {list(shape)}")
    tail = tuple(int(s) for s in shape)
    return arr.reshape((n,) if tail in ((), (1,)) else (n, *tail))


def _decode_image_column(df: pl.DataFrame, key: str, where: str) -> np.ndarray:
    """An ``image`` feature (PNG/JPEG bytes in a struct column) as (N, H, W, 3) uint8 RGB."""
    out = []
    for i, v in enumerate(df[key].to_list()):
        data = v.get("bytes") if isinstance(v, dict) else v
        if not data:
            raise LpsError(f"{where}: frame {i} of {key!r} holds no image bytes")
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise LpsError(f"{where}: frame {i} of {key!r} is not a decodable image")
        out.append(img[..., ::-1])
    return np.stack(out)


def decode_video_range(path: Path, times: np.ndarray, fps: float) -> tuple[np.ndarray, float]:
    """The frames of the video at ``path`` nearest to ``times`` (seconds), decoded with PyAV
    from the keyframe before ``times[0]``. Returns ``(frames (T, H, W, 3) uint8 RGB, worst
    skew in s)``; a time with no frame within half a frame period is an error."""
    if not path.is_file():
        raise LpsError(f"{path}: video file missing")
    half = 0.5 / fps
    lo, hi = float(times[0]) - half, float(times[-1]) + half
    stamps: list[float] = []
    frames: list[np.ndarray] = []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            tb = stream.time_base
            if lo > 0:
                container.seek(max(0, int(lo / tb)), stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                t = float(frame.pts * tb)
                if t < lo:
                    continue
                if t > hi:
                    break
                stamps.append(t)
                frames.append(frame.to_ndarray(format="rgb24"))
    except av.error.FFmpegError as e:
        raise LpsError(f"{path}: cannot decode video ({e})") from None
    if not frames:
        raise LpsError(f"{path}: no frame between {times[0]:.3f} s and {times[-1]:.3f} s (truncated video?)")
    stamps_a = np.asarray(stamps)
    order = np.argsort(stamps_a)
    stamps_a = stamps_a[order]
    pos = np.clip(np.searchsorted(stamps_a, times), 1, len(stamps_a) - 1) if len(stamps_a) > 1 else np.zeros(len(times), int)
    if len(stamps_a) > 1:
        left_closer = np.abs(times - stamps_a[pos - 1]) <= np.abs(times - stamps_a[pos])
        pos = np.where(left_closer, pos - 1, pos)
    skew = np.abs(stamps_a[pos] - times)
    if skew.max() > half:
        bad = int(np.argmax(skew))
        raise LpsError(f"{path}: no frame near {times[bad]:.4f} s (nearest {stamps_a[pos[bad]]:.4f} s): video and data out of sync")
    return np.stack([frames[order[p]] for p in pos]), float(skew.max())


# --------------------------------------------------------------------------- ingest
@dataclass
class LeRobotConfig:
    """How a LeRobot dataset becomes a store dataset (the options of ``lps ingest lerobot``)."""

    image_size: tuple[int, int] | None = None
    """Stored image size; default: the existing dataset's, else the videos' own size."""
    task: str | None = None
    """Dataset task; default: the one task all episodes share, else the dataset directory name."""
    embodiment: str | None = None
    """Default: ``robot_type`` of info.json (``unknown`` when it has none)."""
    episodes: list[int] | None = None
    """Episode indices to ingest; default: all."""


def _features_plan(meta: LeRobotMeta) -> dict[str, Any]:
    """Which feature becomes which store array; an error names the feature that cannot."""
    where = meta.root / INFO_PATH
    plan: dict[str, Any] = {"cameras": {}, "extras": {}, "action": None, "state": None, "reward": None, "done": None,
                            "notes": []}
    for key, ft in meta.features.items():
        dtype, shape = ft.get("dtype"), [int(s) for s in ft.get("shape", [])]
        if dtype in ("video", "image"):
            cam = check_name("camera", camera_of(key))
            if cam in plan["cameras"].values():
                raise LpsError(f"{where}: features {key!r} and another map to the same camera {cam!r}")
            plan["cameras"][key] = cam
        elif key in DEFAULT_FEATURES:
            continue
        elif key == "action":
            plan["action"] = key
        elif key == STATE_KEY:
            plan["state"] = key
        elif key == REWARD_KEY:
            plan["reward"] = key
        elif key == DONE_KEY:
            plan["done"] = key
        else:
            if len(shape) > 1 or dtype not in ("float32", "float64", "int64", "int32", "int16", "int8", "uint8", "bool"):
                plan["notes"].append(f"feature {key!r} ({dtype} {shape}) is not stored")
                continue
            name = check_name("extra array", key)
            plan["extras"][key] = {"shape": [] if shape in ([], [1]) else shape, "dtype": dtype, "name": name}
    if not plan["cameras"] and plan["action"] is None:
        raise LpsError(f"{where}: neither image/video features nor 'action': nothing a store dataset can hold")
    return plan


def _names(ft: dict[str, Any], dim: int, prefix: str) -> list[str]:
    names = ft.get("names")
    if isinstance(names, dict):  # {"motors": [...]} / {"axes": [...]}
        names = next(iter(names.values()), None)
    if isinstance(names, list) and len(names) == dim and all(isinstance(n, str) for n in names):
        return list(names)
    return [f"{prefix}{i}" for i in range(dim)]


def lerobot_spec(meta: LeRobotMeta, dataset: str, cfg: LeRobotConfig, plan: dict[str, Any]) -> DatasetSpec:
    """The :class:`DatasetSpec` of a LeRobot dataset ingested with ``cfg``."""
    where = meta.root / INFO_PATH
    feats = meta.features
    sizes = {key: tuple(int(s) for s in feats[key]["shape"][:2]) for key in plan["cameras"]}
    for key, ft in ((k, feats[k]) for k in plan["cameras"]):
        names = ft.get("names") or []
        if list(names[:1]) == ["channels"] or (len(ft["shape"]) == 3 and ft["shape"][0] == 3 and ft["shape"][2] != 3):
            sizes[key] = tuple(int(s) for s in ft["shape"][1:3])  # (C, H, W) shape
    if cfg.image_size is None and len(set(sizes.values())) > 1:
        raise LpsError(f"{where}: cameras have different sizes ({sizes}); pass --image-size")
    size = cfg.image_size or next(iter(sizes.values()), (0, 0))
    action_space = None
    if plan["action"]:
        dim = int(np.prod(feats["action"]["shape"]))
        kind = (meta.info.get("lps") or {}).get("action_kind") or "raw"
        action_space = ActionSpace(dim, _names(feats["action"], dim, "a"), kind)
    proprio_dim = int(np.prod(feats[plan["state"]]["shape"])) if plan["state"] else 0
    extras = {e["name"]: {"shape": e["shape"], "dtype": e["dtype"]} for e in plan["extras"].values()}
    task_names = sorted(set(meta.tasks.values()))
    lps = meta.info.get("lps") or {}  # written by lps export lerobot: the store dataset's own fields
    task = cfg.task or lps.get("task") or (task_names[0] if len(task_names) == 1 else meta.root.name)
    provenance = dict(lps["provenance"]) if isinstance(lps.get("provenance"), dict) else {}
    provenance["lerobot"] = {"root": str(meta.root.resolve()), "codebase_version": meta.info.get("codebase_version")}
    if plan["state"]:
        provenance["proprio_names"] = _names(feats[plan["state"]], proprio_dim, "proprio_")
    return DatasetSpec(
        name=dataset, source="lerobot", embodiment=cfg.embodiment or str(meta.info.get("robot_type") or "unknown"),
        task=task, fps=float(meta.fps), cameras=list(plan["cameras"].values()), image_size=tuple(size),
        action_space=action_space, proprio_dim=proprio_dim, extras=extras, provenance=provenance,
    )


def lerobot_source_id(root: Path, episode_index: int) -> str:
    """The store source id of episode ``episode_index`` of the LeRobot dataset at ``root``."""
    return f"lerobot:{root.resolve()}:{episode_index}"


class _DataFiles:
    """The data parquet files of a dataset, one held in memory at a time (episodes are read in
    order, so each file is read once)."""

    def __init__(self) -> None:
        self.path: Path | None = None
        self.df: pl.DataFrame | None = None

    def rows(self, path: Path, episode_index: int) -> pl.DataFrame:
        if path != self.path:
            if not path.is_file():
                raise LpsError(f"{path}: data file missing")
            self.df, self.path = _read_parquet(path), path
            for col in ("episode_index", "frame_index", "timestamp"):
                if col not in self.df.columns:
                    raise LpsError(f"{path}: missing column {col!r}")
        return self.df.filter(pl.col("episode_index") == episode_index).sort("frame_index")


def read_episode(meta: LeRobotMeta, ep: dict[str, Any], plan: dict[str, Any], spec: DatasetSpec,
                 data_files: _DataFiles) -> tuple[Episode, float, int]:
    """One LeRobot episode as a store :class:`Episode`; returns ``(episode, worst video skew s,
    frames decoded)``. Everything is read and checked before the caller writes anything."""
    e = int(ep["episode_index"])
    path = meta.data_file(ep)
    rows = data_files.rows(path, e)
    T = rows.height
    if T == 0:
        raise LpsError(f"{path}: no rows of episode {e}")
    if int(ep["length"]) != T:
        raise LpsError(f"{path}: holds {T} frames of episode {e}, meta/episodes says length {ep['length']}")
    frame_index = rows["frame_index"].to_numpy()
    if not np.array_equal(frame_index, np.arange(T)):
        raise LpsError(f"{path}: frame_index of episode {e} is not 0..{T - 1}")
    timestamps = _column_array(rows, "timestamp", [], f"{path}").astype(np.float64)
    feats = meta.features
    images: dict[str, np.ndarray] = {}
    skew, decoded = 0.0, 0
    for key, cam in plan["cameras"].items():
        if feats[key]["dtype"] == "video":
            video = meta.video_file(ep, key)
            frames, s = decode_video_range(video, float(ep[f"videos/{key}/from_timestamp"]) + timestamps, meta.fps)
            skew = max(skew, s)
        else:
            frames = _decode_image_column(rows, key, str(path))
        decoded += len(frames)
        images[cam] = resize_frames(frames, spec.image_size)
    action = None
    if plan["action"]:
        action = _column_array(rows, "action", feats["action"]["shape"], str(path)).astype(np.float32).reshape(T, -1)
    proprio = None
    if plan["state"]:
        proprio = _column_array(rows, plan["state"], feats[plan["state"]]["shape"], str(path)).astype(np.float32).reshape(T, -1)
    reward = _column_array(rows, REWARD_KEY, [], str(path)).astype(np.float32) if plan["reward"] else None
    terminal = _column_array(rows, DONE_KEY, [], str(path)).astype(bool) if plan["done"] else None
    extras = {}
    for key, x in plan["extras"].items():
        arr = _column_array(rows, key, x["shape"], str(path)).astype(x["dtype"])
        extras[x["name"]] = arr
    task_index = rows["task_index"].to_numpy() if "task_index" in rows.columns else np.zeros(0, int)
    tasks = [meta.tasks.get(int(i), "") for i in dict.fromkeys(task_index.tolist())]
    language = tasks[0] if tasks else (list(ep.get("tasks") or [""])[0])
    success = ep.get("success")
    if success is None and "next.success" in extras:  # LeRobot's per-frame success flag
        success = bool(extras["next.success"][-1])
    seed = ep.get("seed")
    info = {"source": "lerobot", "root": str(meta.root.resolve()), "episode_index": e}
    if len(tasks) > 1:
        info["tasks"] = tasks
    if ep.get("source_id"):
        info["lerobot_source_id"] = str(ep["source_id"])
    episode = Episode(
        source_id=lerobot_source_id(meta.root, e), images=images, action=action, reward=reward,
        is_terminal=terminal, proprio=proprio, extras=extras,
        success=None if success is None else bool(success),
        language=language, seed=None if seed is None or int(seed) < 0 else int(seed), info=info,
    )
    return episode, skew, decoded


def ingest_lerobot(
    source: str | Path,
    store_path: str | Path,
    dataset: str | None = None,
    cfg: LeRobotConfig | None = None,
    progress: bool = False,
    skip_bad: bool = False,
) -> IngestReport:
    """Ingest a LeRobotDataset v3 (a directory, or a hub repo id in the local LeRobot cache)
    into dataset ``dataset`` (default: the dataset directory's name) of the store.

    One episode at a time: decoded whole (PyAV for videos), checked, appended atomically; an
    episode that fails is skipped, and an error names it after the others are ingested unless
    ``skip_bad``. Idempotent by ``lerobot:<root>:<episode>``."""
    cfg = cfg or LeRobotConfig()
    root = resolve_dataset(source)
    meta = read_meta(root)
    name = check_name("dataset", dataset or re.sub(r"[^A-Za-z0-9_.\-]", "_", root.resolve().name).lstrip("._-") or "lerobot")
    old = existing_spec(Path(store_path), name)
    if cfg.image_size is None and old is not None:
        cfg = replace(cfg, image_size=tuple(old.image_size))  # a later ingest matches the dataset
    plan = _features_plan(meta)
    spec = lerobot_spec(meta, name, cfg, plan)
    episodes = meta.episodes
    if cfg.episodes is not None:
        have = {int(ep["episode_index"]) for ep in episodes}
        missing = sorted(set(cfg.episodes) - have)
        if missing:
            raise LpsError(f"{root}: episode {missing[0]} does not exist (episodes {min(have)}..{max(have)})")
        episodes = [ep for ep in episodes if int(ep["episode_index"]) in set(cfg.episodes)]
    # each unit of work is one episode, named <root>/episode_NNNNNN in the report's messages
    by_unit = {root / f"episode_{int(ep['episode_index']):06d}": ep for ep in episodes}
    data_files = _DataFiles()

    def read(unit: Path, stored: frozenset[str]) -> Reading:
        sid = lerobot_source_id(meta.root, int(by_unit[unit]["episode_index"]))
        if sid in stored:
            return Reading(spec, [sid])  # not decoded again
        try:
            ep, skew, decoded = read_episode(meta, by_unit[unit], plan, spec, data_files)
        except LpsError as e:
            raise LpsError(f"{unit}: {e}") from None
        return Reading(spec, [ep], worst_skew_s=skew, decoded=decoded)

    report = ingest(store_path, name, list(by_unit), read, unit="episode", skip_bad=skip_bad, progress=progress)
    report.notes = plan["notes"] + report.notes
    return report
