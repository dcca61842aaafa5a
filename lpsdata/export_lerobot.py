"""A store dataset out as a LeRobotDataset v3 directory (the layout and the key mapping are
described in :mod:`lpsdata.sources.lerobot`, which reads it back).

What is written:

* ``data/chunk-000/file-000.parquet``: one row per frame: ``action``, ``observation.state``
  (from ``proprio``), ``next.reward``, ``next.done`` (from ``is_terminal``), the dataset's 1-D
  extras (``state``, ...) under their own names, and LeRobot's ``timestamp`` (frame / fps),
  ``frame_index``, ``episode_index``, ``index``, ``task_index``;
* ``videos/observation.images.<cam>/chunk-000/file-000.mp4``: one video per camera, the
  episodes back to back, encoded with PyAV as LeRobot encodes by default: AV1 (libsvtav1),
  yuv420p, a keyframe every 2 frames, crf 30 (``vcodec="h264"``: libx264, for players without
  AV1); frame ``k`` of a file at ``k / fps``;
* ``meta/info.json`` (features, fps, totals, path templates; ``lps``: the store dataset's
  name, task, action kind and provenance, so a round trip keeps them), ``meta/stats.json``
  (LeRobot's statistics: min, max, mean, std, count, q01, q10, q50, q90, q99; images per
  channel in [0, 1], shape (3, 1, 1)), ``meta/tasks.parquet``,
  ``meta/episodes/chunk-000/file-000.parquet`` (LeRobot's columns + per-episode stats +
  the store's ``success``, ``seed`` and ``source_id``).

An episode's task is its ``language``, else the dataset's ``task``. Files roll over at
LeRobot's default sizes (100 MB of frames, 200 MB of video per file, 1000 files per chunk).
Extras of more than one dimension (depth maps) and flow arrays are not exported (reported).

Everything is written into a temporary directory beside ``out`` and renamed at the end: a
failure leaves no partial dataset.
"""

from __future__ import annotations

import json
import os
import shutil
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from tqdm import tqdm

from lpsdata.errors import LpsError
from lpsdata.schema import FLOW_PREFIX, image_key
from lpsdata.store import Store
from lpsdata.sources.lerobot import (
    CHUNKS_SIZE, CODEBASE_VERSION, DATA_FILE_MB, DATA_PATH, DONE_KEY, EPISODES_PATH, IMAGES_PREFIX, INFO_PATH,
    REWARD_KEY, STATE_KEY, STATS_PATH, TASKS_PATH, VIDEO_FILE_MB, VIDEO_PATH, next_file,
)

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
VCODECS = {
    # name -> (PyAV encoder, options); LeRobot's defaults: libsvtav1, g=2, crf=30, preset 12
    "av1": ("libsvtav1", {"g": "2", "preset": "12"}),
    "h264": ("libx264", {"g": "2"}),
}
DEFAULT_CRF = 30


# --------------------------------------------------------------------------- statistics
def _q_name(q: float) -> str:
    return f"q{round(q * 100):02d}"


def lowdim_stats(x: np.ndarray) -> dict[str, list]:
    """LeRobot's statistics of an (N,) or (N, D) array, per dimension (scalars: shape (1,))."""
    x = np.asarray(x, dtype=np.float64)
    x = x[:, None] if x.ndim == 1 else x.reshape(len(x), -1)
    qs = np.quantile(x, QUANTILES, axis=0)
    out = {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
           "std": x.std(0).tolist(), "count": [int(len(x))]}
    out.update({_q_name(q): v.tolist() for q, v in zip(QUANTILES, qs)})
    return out


def pixel_histogram(frames: np.ndarray) -> np.ndarray:
    """(3, 256) counts of each uint8 value per channel of (T, H, W, 3) frames."""
    flat = frames.reshape(-1, 3)
    return np.stack([np.bincount(flat[:, c], minlength=256) for c in range(3)]).astype(np.int64)


def image_stats(hist: np.ndarray, frames: int) -> dict[str, list]:
    """LeRobot's per-channel image statistics in [0, 1], shape (3, 1, 1), from exact pixel
    histograms; ``count`` is the number of frames."""
    v = np.arange(256) / 255.0
    n = hist.sum(1)
    mean = (hist * v).sum(1) / n
    std = np.sqrt(np.maximum((hist * v**2).sum(1) / n - mean**2, 0))
    cum = np.cumsum(hist, 1) / n[:, None]
    nz = hist > 0

    def per_channel(vals: np.ndarray) -> list:
        return [[[float(c)]] for c in vals]

    out = {"min": per_channel(v[nz.argmax(1)]), "max": per_channel(v[255 - nz[:, ::-1].argmax(1)]),
           "mean": per_channel(mean), "std": per_channel(std), "count": [int(frames)]}
    for q in QUANTILES:
        out[_q_name(q)] = per_channel(v[np.argmax(cum >= q, axis=1)])
    return out


# --------------------------------------------------------------------------- video
class VideoFiles:
    """One camera's mp4 files: episodes appended back to back (frame ``k`` of a file at
    ``k / fps``); a new file starts when the current one reaches ``limit_mb``."""

    def __init__(self, root: Path, key: str, fps: float, size: tuple[int, int], vcodec: str, crf: int, limit_mb: float):
        self.root, self.key, self.size = root, key, size
        self.rate = Fraction(fps).limit_denominator(1001)
        self.codec, options = VCODECS[vcodec]
        self.options = {**options, "crf": str(int(crf))}
        self.limit = limit_mb * 1024 * 1024
        self.chunk = self.file = 0
        self.files = 0
        self._out = self._stream = None
        self._path: Path | None = None
        self._n = self._bytes = 0

    def _open(self) -> None:
        import av

        self._path = self.root / VIDEO_PATH.format(video_key=self.key, chunk_index=self.chunk, file_index=self.file)
        self._path.parent.mkdir(parents=True, exist_ok=True)
        self._out = av.open(str(self._path), "w")
        self._stream = self._out.add_stream(self.codec, rate=self.rate, options=self.options)
        self._stream.pix_fmt = "yuv420p"
        self._stream.height, self._stream.width = self.size
        self._n = self._bytes = 0
        self.files += 1

    def add_episode(self, frames: np.ndarray) -> dict[str, Any]:
        """Encode an episode's (T, H, W, 3) uint8 frames; returns its LeRobot video columns."""
        import av

        if self._out is not None and self._bytes >= self.limit:
            self.close()
            self.chunk, self.file = next_file(self.chunk, self.file)
        if self._out is None:
            self._open()
        start = self._n
        for f in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")
            frame.pts = self._n
            frame.time_base = 1 / self.rate
            for packet in self._stream.encode(frame):
                self._bytes += packet.size
                self._out.mux(packet)
            self._n += 1
        p = f"videos/{self.key}/"
        return {p + "chunk_index": self.chunk, p + "file_index": self.file,
                p + "from_timestamp": float(start / self.rate), p + "to_timestamp": float(self._n / self.rate)}

    def close(self) -> None:
        if self._out is not None:
            for packet in self._stream.encode():
                self._out.mux(packet)
            self._out.close()
            self._out = None

    def info(self) -> dict[str, Any]:
        """The ``info`` of the feature, read back from the first file as LeRobot does."""
        import av

        with av.open(str(self.root / VIDEO_PATH.format(video_key=self.key, chunk_index=0, file_index=0))) as c:
            s = c.streams.video[0]
            return {"video.height": s.height, "video.width": s.width, "video.codec": s.codec_context.codec.canonical_name,
                    "video.pix_fmt": s.pix_fmt, "video.is_depth_map": False, "video.fps": _json_fps(float(self.rate)),
                    "video.channels": 3, "has_audio": len(c.streams.audio) > 0}


def _json_fps(fps: float) -> int | float:
    return int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps


# --------------------------------------------------------------------------- parquet
class _ParquetFiles:
    """Frames parquet files: episodes gathered in memory and written as one file once they
    reach ``limit_mb`` (and at the end)."""

    def __init__(self, root: Path, template: str, limit_mb: float):
        self.root, self.template, self.limit = root, template, limit_mb * 1024 * 1024
        self.chunk = self.file = 0
        self._parts: list[pl.DataFrame] = []
        self._bytes = 0

    def write(self, df: pl.DataFrame) -> tuple[int, int]:
        """Add one episode's rows; returns the (chunk, file) it goes to."""
        if self._parts and self._bytes >= self.limit:
            self.flush()
            self.chunk, self.file = next_file(self.chunk, self.file)
        self._parts.append(df)
        self._bytes += df.estimated_size()
        return self.chunk, self.file

    def flush(self) -> None:
        if self._parts:
            path = self.root / self.template.format(chunk_index=self.chunk, file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            pl.concat(self._parts).write_parquet(path, compression="snappy")
            self._parts, self._bytes = [], 0


def _column(name: str, x: np.ndarray, dtype: str) -> pl.Series:
    """A per-frame array as a parquet column: scalars plain, vectors as fixed-size lists."""
    return pl.Series(name, np.ascontiguousarray(x).astype(dtype))


def write_tasks(path: Path, tasks: list[str]) -> None:
    """``meta/tasks.parquet`` as LeRobot writes it with pandas: the task strings are the
    frame's index (``__index_level_0__`` + pandas metadata), ``task_index`` its one column.
    Written with pyarrow: readers take the pandas metadata from the embedded Arrow schema,
    which polars writes without it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    schema = pa.schema([("task_index", pa.int64()), ("__index_level_0__", pa.string())],
                       metadata={"pandas": json.dumps(pandas_meta)})
    table = pa.table([pa.array(range(len(tasks)), pa.int64()), pa.array(tasks, pa.string())], schema=schema)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


# --------------------------------------------------------------------------- export
def export_lerobot(
    store_path: str | Path,
    dataset: str,
    out: str | Path,
    vcodec: str = "av1",
    crf: int = DEFAULT_CRF,
    overwrite: bool = False,
    progress: bool = False,
    data_file_mb: float = DATA_FILE_MB,
    video_file_mb: float = VIDEO_FILE_MB,
) -> dict[str, Any]:
    """Write dataset ``dataset`` of the store as a LeRobotDataset v3 directory at ``out``.
    ``data_file_mb`` / ``video_file_mb``: where files roll over (LeRobot's defaults).

    Returns ``{"episodes", "frames", "out", "video_files", "notes"}``."""
    out = Path(out)
    if vcodec not in VCODECS:
        raise LpsError(f"--vcodec {vcodec!r}: expected one of {', '.join(VCODECS)}")
    import av

    if VCODECS[vcodec][0] not in av.codecs_available:
        raise LpsError(f"--vcodec {vcodec}: this PyAV ({av.__version__}) has no {VCODECS[vcodec][0]} encoder; try --vcodec h264")
    if not 0 <= int(crf) <= 63:
        raise LpsError(f"--crf {crf}: expected 0..63")
    if out.exists() and not overwrite:
        raise LpsError(f"{out}: exists (pass --overwrite to replace it)")
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    out.parent.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("SVT_LOG", "1")  # libsvtav1 prints its whole configuration otherwise
    with Store.open(store_path, mode="r") as store:
        ds = store[dataset]
        spec = ds.spec
        E = ds.num_episodes
        if E == 0:
            raise LpsError(f"dataset {dataset!r} has no episodes")
        h, w = spec.image_size
        if spec.cameras and (h % 2 or w % 2):
            raise LpsError(f"dataset {dataset!r} has {h}x{w} images: yuv420p video needs an even height and width")
        fps = float(spec.fps)
        notes: list[str] = []
        shapes = spec.array_shapes()
        extras = {}
        for key in spec.extras:
            shape, dtype = shapes[key]
            if len(shape) <= 1 and np.dtype(dtype).kind in "biuf":
                extras[key] = (shape, dtype)
            else:
                notes.append(f"extra array {key!r} {list(shape)} {dtype} is not exported (LeRobot features here are 1-D)")
        flows = [k for k in ds.keys if k.startswith(FLOW_PREFIX)]
        if flows:
            notes.append(f"flow arrays ({', '.join(flows)}) are derived data and not exported")
        prov = spec.provenance or {}

        features: dict[str, dict[str, Any]] = {}
        if spec.action_space is not None:
            features["action"] = {"dtype": "float32", "shape": [spec.action_space.dim], "names": list(spec.action_space.names)}
        if spec.proprio_dim:
            names = prov.get("proprio_names") or []
            if len(names) != spec.proprio_dim:
                names = [f"proprio_{i}" for i in range(spec.proprio_dim)]
            features[STATE_KEY] = {"dtype": "float32", "shape": [spec.proprio_dim], "names": list(names)}
        for cam in spec.cameras:
            features[IMAGES_PREFIX + cam] = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
        for key, (shape, dtype) in extras.items():
            features[key] = {"dtype": str(np.dtype(dtype)), "shape": list(shape) or [1], "names": None}
        features[REWARD_KEY] = {"dtype": "float32", "shape": [1], "names": None}
        features[DONE_KEY] = {"dtype": "bool", "shape": [1], "names": None}
        for key, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                           ("index", "int64"), ("task_index", "int64")):
            features[key] = {"dtype": dtype, "shape": [1], "names": None}

        language = [str(x) for x in ds.meta("language")]
        ep_tasks = [lang or spec.task or dataset for lang in language]
        tasks = list(dict.fromkeys(ep_tasks))
        task_of = {t: i for i, t in enumerate(tasks)}

        frames_total = 0
        episode_rows: list[dict[str, Any]] = []
        lowdim_all: dict[str, list[np.ndarray]] = {}
        hist_all = {cam: np.zeros((3, 256), np.int64) for cam in spec.cameras}
        try:
            data = _ParquetFiles(tmp, DATA_PATH, data_file_mb)
            videos = {cam: VideoFiles(tmp, IMAGES_PREFIX + cam, fps, (h, w), vcodec, crf, video_file_mb) for cam in spec.cameras}
            try:
                for e in tqdm(range(E), desc=f"export {dataset}", unit="ep", disable=not progress):
                    ep = ds.episode(e)
                    meta = ds.episode_meta(e)
                    T = len(ep["reward"])
                    cols: dict[str, np.ndarray] = {}
                    if spec.action_space is not None:
                        cols["action"] = ep["action"].astype(np.float32)
                    if spec.proprio_dim:
                        cols[STATE_KEY] = ep["proprio"].astype(np.float32)
                    for key in extras:
                        cols[key] = ep[key]
                    cols[REWARD_KEY] = ep["reward"].astype(np.float32)
                    cols[DONE_KEY] = ep["is_terminal"].astype(bool)
                    cols["timestamp"] = (np.arange(T) / fps).astype(np.float32)
                    cols["frame_index"] = np.arange(T, dtype=np.int64)
                    cols["episode_index"] = np.full(T, e, np.int64)
                    cols["index"] = np.arange(frames_total, frames_total + T, dtype=np.int64)
                    cols["task_index"] = np.full(T, task_of[ep_tasks[e]], np.int64)
                    chunk, file = data.write(pl.DataFrame([_column(k, v, features[k]["dtype"]) for k, v in cols.items()]))
                    row: dict[str, Any] = {
                        "episode_index": e, "tasks": [ep_tasks[e]], "length": T,
                        "data/chunk_index": chunk, "data/file_index": file,
                        "dataset_from_index": frames_total, "dataset_to_index": frames_total + T,
                    }
                    stats: dict[str, dict[str, list]] = {}
                    for cam in spec.cameras:
                        img = ep[image_key(cam)]
                        row.update(videos[cam].add_episode(img))
                        hist = pixel_histogram(img)
                        hist_all[cam] += hist
                        stats[IMAGES_PREFIX + cam] = image_stats(hist, T)
                    for k, v in cols.items():
                        stats[k] = lowdim_stats(v)
                        lowdim_all.setdefault(k, []).append(v)
                    row["meta/episodes/chunk_index"] = 0
                    row["meta/episodes/file_index"] = 0
                    for feat, st in stats.items():
                        for name, val in st.items():
                            row[f"stats/{feat}/{name}"] = val
                    row["success"] = meta["success"]
                    row["seed"] = meta["seed"]
                    row["source_id"] = meta["source_id"]
                    episode_rows.append(row)
                    frames_total += T
                data.flush()
            finally:
                for v in videos.values():
                    v.close()

            ep_path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
            ep_path.parent.mkdir(parents=True, exist_ok=True)
            schema = {"success": pl.Boolean, "seed": pl.Int64, "source_id": pl.String}
            pl.DataFrame(episode_rows, schema_overrides=schema, infer_schema_length=None).write_parquet(ep_path)
            write_tasks(tmp / TASKS_PATH, tasks)

            stats_all: dict[str, Any] = {}
            for cam in spec.cameras:
                stats_all[IMAGES_PREFIX + cam] = image_stats(hist_all[cam], frames_total)
            for k, parts in lowdim_all.items():
                stats_all[k] = lowdim_stats(np.concatenate(parts))
            (tmp / STATS_PATH).write_text(json.dumps(stats_all, indent=4))

            for cam in spec.cameras:
                features[IMAGES_PREFIX + cam]["info"] = videos[cam].info()
            info = {
                "codebase_version": CODEBASE_VERSION,
                "robot_type": spec.embodiment,
                "total_episodes": E,
                "total_frames": frames_total,
                "total_tasks": len(tasks),
                "chunks_size": CHUNKS_SIZE,
                "data_files_size_in_mb": data_file_mb,
                "video_files_size_in_mb": video_file_mb,
                "fps": _json_fps(fps),
                "splits": {"train": f"0:{E}"},
                "data_path": DATA_PATH,
                "video_path": VIDEO_PATH if spec.cameras else None,
                "features": features,
                "lps": {
                    "dataset": dataset, "source": spec.source, "task": spec.task,
                    "action_kind": None if spec.action_space is None else spec.action_space.kind,
                    "provenance": prov,
                },
            }
            (tmp / INFO_PATH).write_text(json.dumps(info, indent=4, default=_json_default))
            old = None
            if out.exists():
                old = out.with_name(f".{out.name}.old-{os.getpid()}")
                os.replace(out, old)
            os.replace(tmp, out)
            if old is not None:
                shutil.rmtree(old)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp)
    return {"episodes": E, "frames": frames_total, "out": str(out),
            "video_files": {cam: v.files for cam, v in videos.items()}, "notes": notes}


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
