"""A LeRobotDataset v3 written the way LeRobot lays it out, independently of lps's exporter:
pyarrow for the parquet files (pandas-style tasks index), PyAV's libx264 with its own default
GOP and B-frames for the video, an ``image`` feature (PNG bytes in the frames parquet), feature
names given as ``{"motors": [...]}`` and extra features LeRobot datasets carry."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tests.factories import textured_image


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img[..., ::-1])
    assert ok
    return buf.tobytes()


def write_lerobot_v3(root: Path, lengths=(8, 6), size=(24, 32), fps=10, tasks=("pick the cube", "push the cube")) -> dict:
    """Write a two-camera dataset (``observation.images.front`` as mp4, ``observation.image`` as
    PNG frames) at ``root``; returns what was written, per episode."""
    import av
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    h, w = size
    motors = ["shoulder", "elbow", "wrist", "gripper"]
    written = []
    rows = {k: [] for k in ("observation.image", "observation.state", "action", "next.reward", "next.done",
                            "next.success", "observation.environment_state", "timestamp", "frame_index",
                            "episode_index", "index", "task_index")}
    video = root / "videos/observation.images.front/chunk-000/file-000.mp4"
    video.parent.mkdir(parents=True)
    out = av.open(str(video), "w")
    stream = out.add_stream("libx264", rate=fps)
    stream.pix_fmt, stream.height, stream.width = "yuv420p", h, w
    k = 0
    episodes = []
    for e, T in enumerate(lengths):
        rng = np.random.default_rng(e)
        base = textured_image(h, w + 2 * T, seed=100 + e)
        front = np.stack([base[:, 2 * t: 2 * t + w] for t in range(T)])
        side = np.stack([textured_image(h, w, seed=200 + 10 * e + t) for t in range(T)])
        ep = {
            "front": front, "side": side,
            "state": rng.normal(size=(T, 4)).astype(np.float32),
            "action": rng.uniform(-1, 1, (T, 4)).astype(np.float32),
            "reward": (np.arange(T) == T - 1).astype(np.float32),
            "done": np.arange(T) == T - 1,
            "success": np.arange(T) >= T - 2,
            "env": rng.normal(size=(T, 3)).astype(np.float32),
            "task": tasks[e % len(tasks)],
        }
        written.append(ep)
        start = k
        for t in range(T):
            frame = av.VideoFrame.from_ndarray(front[t], format="rgb24")
            frame.pts = k
            for p in stream.encode(frame):
                out.mux(p)
            rows["observation.image"].append({"bytes": _png(side[t]), "path": None})
            rows["observation.state"].append(ep["state"][t].tolist())
            rows["action"].append(ep["action"][t].tolist())
            rows["next.reward"].append(float(ep["reward"][t]))
            rows["next.done"].append(bool(ep["done"][t]))
            rows["next.success"].append(bool(ep["success"][t]))
            rows["observation.environment_state"].append(ep["env"][t].tolist())
            rows["timestamp"].append(t / fps)
            rows["frame_index"].append(t)
            rows["episode_index"].append(e)
            rows["index"].append(k)
            rows["task_index"].append(e % len(tasks))
            k += 1
        episodes.append({
            "episode_index": e, "tasks": [ep["task"]], "length": T,
            "data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": start, "dataset_to_index": k,
            "videos/observation.images.front/chunk_index": 0, "videos/observation.images.front/file_index": 0,
            "videos/observation.images.front/from_timestamp": start / fps,
            "videos/observation.images.front/to_timestamp": k / fps,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
        })
    for p in stream.encode():
        out.mux(p)
    out.close()

    img_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    schema = pa.schema([
        ("observation.image", img_type), ("observation.state", pa.list_(pa.float32(), 4)),
        ("action", pa.list_(pa.float32(), 4)), ("next.reward", pa.float32()), ("next.done", pa.bool_()),
        ("next.success", pa.bool_()), ("observation.environment_state", pa.list_(pa.float32(), 3)),
        ("timestamp", pa.float32()), ("frame_index", pa.int64()), ("episode_index", pa.int64()),
        ("index", pa.int64()), ("task_index", pa.int64()),
    ])
    data = root / "data/chunk-000/file-000.parquet"
    data.parent.mkdir(parents=True)
    pq.write_table(pa.table(rows, schema=schema), data)
    meta_ep = root / "meta/episodes/chunk-000/file-000.parquet"
    meta_ep.parent.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(episodes), meta_ep)
    pandas_meta = {"index_columns": ["__index_level_0__"], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
        {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}]}
    tschema = pa.schema([("task_index", pa.int64()), ("__index_level_0__", pa.string())], metadata={"pandas": json.dumps(pandas_meta)})
    pq.write_table(pa.table([list(range(len(tasks))), list(tasks)], schema=tschema), root / "meta/tasks.parquet")

    def vec(n, names=None):
        return {"dtype": "float32", "shape": [n], "names": names}

    features = {
        "observation.images.front": {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                                     "info": {"video.codec": "h264", "video.pix_fmt": "yuv420p", "video.fps": fps}},
        "observation.image": {"dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channels"]},
        "observation.state": vec(4, {"motors": motors}),
        "action": vec(4, {"motors": motors}),
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        "next.success": {"dtype": "bool", "shape": [1], "names": None},
        "observation.environment_state": vec(3),
        **{k: {"dtype": d, "shape": [1], "names": None} for k, d in (
            ("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"), ("index", "int64"),
            ("task_index", "int64"))},
    }
    info = {
        "codebase_version": "v3.0", "robot_type": "so100", "total_episodes": len(lengths), "total_frames": k,
        "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
        "fps": fps, "splits": {"train": f"0:{len(lengths)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features,
    }
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    return {"episodes": written, "motors": motors, "fps": fps}


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio of two uint8 arrays, in dB."""
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))

