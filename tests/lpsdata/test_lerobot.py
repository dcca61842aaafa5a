"""`lps export lerobot` and `lps ingest lerobot`: the LeRobotDataset v3 layout written and read,
the round trip store -> LeRobot -> store, a dataset laid out independently of the exporter,
hub ids through the local cache, and the errors.

LeRobot's own reader is not used here: ``lerobot`` 0.4.4 (the newest for Python 3.11) needs
torch < 2.11, and ``lerobot-dataset`` 0.4.4 imports torchvision at module level (which does not
import beside torch 2.13 CPU), decodes video only through torchcodec or torchvision, and pins
av < 16, packaging < 26 and opencv-python-headless (robosuite needs opencv-python, and both
wheels own ``cv2``). The files are checked against LeRobot's documented layout here;
benchmarks/lerobot_interop.py runs LeRobot's own reader and writer against lps in a separate
venv."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from cli.main import app
from lpsdata.errors import LpsError
from lpsdata.export_lerobot import export_lerobot
from lpsdata.sources.lerobot import ingest_lerobot, next_file, read_tasks
from lpsdata.store import Store
from tests.factories import make_episode, make_spec
from tests.lerobot_factories import psnr, write_lerobot_v3

runner = CliRunner()
LENGTHS = (12, 9, 15)
# Measured on these fixtures (textured 48x64 frames, one pixel of motion per frame), per episode
# and camera: AV1 crf 30 gives 33.4-37.1 dB, H.264 crf 30 gives 27.8-30.8 dB.
PSNR_AV1_DB = 32.0
PSNR_H264_DB = 26.0


def make_source(path: Path) -> Path:
    """Three episodes, two cameras (48x64), proprio, a float64 extra, two task strings."""
    spec = make_spec("ds", cameras=("agentview", "wrist"), image_size=(48, 64), proprio_dim=9)
    spec.extras = {"state": {"shape": [5], "dtype": "float64"}}
    spec.provenance = {"proprio_names": [f"q{i}" for i in range(9)], "note": "kept"}
    with Store.open(path, mode="a", create=True) as s:
        ds = s.create_dataset(spec)
        for i, T in enumerate(LENGTHS):
            ep = make_episode(spec, T, index=i, success=i != 1)
            ep.images["wrist"] = ep.images["wrist"][:, ::-1].copy()  # two different cameras
            ep.extras = {"state": np.random.default_rng(i).normal(size=(T, 5))}
            ep.is_terminal = (np.arange(T) == T - 1) & (i != 1)  # episode 1 ends by time
            ep.language = "" if i == 2 else ("lift the cube" if i == 0 else "lift it higher")
            ds.append_episode(ep)
    return path


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    src = make_source(root / "src.zarr")
    out = root / "lr"
    r = runner.invoke(app, ["export", "lerobot", "--store", str(src), "--dataset", "ds", "--out", str(out), "-q"])
    assert r.exit_code == 0, r.output
    assert "3 episodes, 36 frames, 2 camera(s) in 2 video file(s)" in r.output
    return src, out


def test_export_writes_the_v3_layout(exported):
    import av

    src, out = exported
    for rel in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet",
                "data/chunk-000/file-000.parquet", "videos/observation.images.agentview/chunk-000/file-000.mp4",
                "videos/observation.images.wrist/chunk-000/file-000.mp4"):
        assert (out / rel).is_file(), rel
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20 and isinstance(info["fps"], int)
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 36, 3)
    assert info["splits"] == {"train": "0:3"} and info["robot_type"] == "Panda"
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    f = info["features"]
    assert f["observation.images.agentview"]["dtype"] == "video" and f["observation.images.agentview"]["shape"] == [48, 64, 3]
    vinfo = f["observation.images.wrist"]["info"]
    assert (vinfo["video.codec"], vinfo["video.pix_fmt"], vinfo["video.fps"], vinfo["video.height"]) == ("av1", "yuv420p", 20, 48)
    assert f["observation.state"] == {"dtype": "float32", "shape": [9], "names": [f"q{i}" for i in range(9)]}
    assert f["action"]["shape"] == [7] and f["state"] == {"dtype": "float64", "shape": [5], "names": None}
    assert f["next.reward"]["dtype"] == "float32" and f["next.done"]["dtype"] == "bool"
    assert all(f[k]["shape"] == [1] for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"))

    with Store.open(src) as s:
        ds = s["ds"]
        action, proprio, term = ds.read("action"), ds.read("proprio"), ds.read("is_terminal")
        frames = ds.read("image_agentview")
    data = pl.read_parquet(out / "data/chunk-000/file-000.parquet")
    assert data.schema["action"] == pl.Array(pl.Float32, 7) and data.schema["next.done"] == pl.Boolean
    np.testing.assert_array_equal(data["action"].to_numpy(), action)
    np.testing.assert_array_equal(data["observation.state"].to_numpy(), proprio)
    np.testing.assert_array_equal(data["next.done"].to_numpy(), term)
    np.testing.assert_array_equal(data["index"].to_numpy(), np.arange(36))
    np.testing.assert_array_equal(data["frame_index"].to_numpy()[12:21], np.arange(9))
    np.testing.assert_allclose(data["timestamp"].to_numpy()[12:21], np.arange(9) / 20, rtol=1e-6)

    eps = pl.read_parquet(out / "meta/episodes/chunk-000/file-000.parquet")
    assert eps["length"].to_list() == list(LENGTHS)
    assert eps["dataset_from_index"].to_list() == [0, 12, 21] and eps["dataset_to_index"].to_list() == [12, 21, 36]
    assert eps["videos/observation.images.wrist/from_timestamp"].to_list() == [0.0, 12 / 20, 21 / 20]
    assert eps["tasks"].to_list() == [["lift the cube"], ["lift it higher"], ["Lift"]]  # no language: the task
    assert eps["success"].to_list() == [True, False, True] and eps["source_id"].to_list() == ["ds-0", "ds-1", "ds-2"]
    np.testing.assert_allclose(eps["stats/action/mean"].to_list()[1], action[12:21].mean(0))
    assert read_tasks(out / "meta/tasks.parquet") == {0: "lift the cube", 1: "lift it higher", 2: "Lift"}

    stats = json.loads((out / "meta/stats.json").read_text())
    assert set(stats["action"]) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    np.testing.assert_allclose(stats["action"]["mean"], action.mean(0))
    np.testing.assert_allclose(stats["action"]["q50"], np.quantile(action, 0.5, axis=0))
    img = stats["observation.images.agentview"]
    assert np.asarray(img["mean"]).shape == (3, 1, 1) and img["count"] == [36]
    np.testing.assert_allclose(np.asarray(img["mean"]).ravel(), frames.reshape(-1, 3).mean(0) / 255)
    np.testing.assert_allclose(np.asarray(img["max"]).ravel(), frames.reshape(-1, 3).max(0) / 255)

    with av.open(str(out / "videos/observation.images.agentview/chunk-000/file-000.mp4")) as c:
        stream = c.streams.video[0]
        times = [float(fr.pts * stream.time_base) for fr in c.decode(stream)]
    np.testing.assert_allclose(times, np.arange(36) / 20, atol=1e-9)  # episode e starts at from_timestamp


def test_round_trip_exact_low_dim_and_frames_within_codec_error(exported, tmp_path):
    src, out = exported
    back = tmp_path / "back.zarr"
    r = runner.invoke(app, ["ingest", "lerobot", str(out), "--store", str(back), "--dataset", "back", "-q"])
    assert r.exit_code == 0, r.output
    assert "back: 3 episode(s) added (36 frames), 0 already in the store" in r.output
    with Store.open(src) as a, Store.open(back) as b:
        A, B = a["ds"], b["back"]
        assert (B.spec.embodiment, B.spec.task, B.spec.fps, B.spec.cameras) == ("Panda", "Lift", 20.0, ["agentview", "wrist"])
        assert B.spec.action_space == A.spec.action_space and B.spec.image_size == (48, 64)
        assert B.spec.provenance["note"] == "kept" and B.spec.provenance["proprio_names"] == [f"q{i}" for i in range(9)]
        assert sorted(B.attrs["stats"]) == ["action", "proprio", "reward"]  # computed at the end of ingest
        worst = {}
        for i in range(3):
            ea, eb = A.episode(i), B.episode(i)
            for key in ("action", "proprio", "reward", "is_first", "is_last", "is_terminal", "state"):
                np.testing.assert_array_equal(ea[key], eb[key], err_msg=key)
            for cam in A.spec.cameras:
                worst[cam] = min(worst.get(cam, 99.0), psnr(ea[f"image_{cam}"], eb[f"image_{cam}"]))
            ma, mb = A.episode_meta(i), B.episode_meta(i)
            assert (mb["success"], mb["seed"]) == (ma["success"], ma["seed"])
            assert mb["info"]["lerobot_source_id"] == ma["source_id"]
        assert [B.episode_meta(i)["language"] for i in range(3)] == ["lift the cube", "lift it higher", "Lift"]
    assert min(worst.values()) > PSNR_AV1_DB, worst
    print(f"round-trip PSNR (AV1 crf 30, 48x64): worst episode per camera {worst}")

    again = ingest_lerobot(out, back, "back")  # idempotent: nothing decoded, nothing added
    assert (again.episodes_added, again.episodes_existing) == (0, 3)


def test_h264_export_file_rollover_and_resumed_ingest(tmp_path):
    src = make_source(tmp_path / "src.zarr")
    out = tmp_path / "h264"
    # tiny file limits: every episode rolls over to the next data and video file
    r = export_lerobot(src, "ds", out, vcodec="h264", data_file_mb=1e-4, video_file_mb=1e-4)
    assert r["video_files"] == {"agentview": 3, "wrist": 3}
    assert sorted(p.name for p in (out / "data/chunk-000").iterdir()) == ["file-000.parquet", "file-001.parquet", "file-002.parquet"]
    eps = pl.read_parquet(out / "meta/episodes/chunk-000/file-000.parquet")
    assert eps["data/file_index"].to_list() == [0, 1, 2] and eps["videos/observation.images.wrist/file_index"].to_list() == [0, 1, 2]
    assert eps["videos/observation.images.wrist/from_timestamp"].to_list() == [0.0, 0.0, 0.0]
    info = json.loads((out / "meta/info.json").read_text())
    assert info["features"]["observation.images.agentview"]["info"]["video.codec"] == "h264"
    assert next_file(0, 5) == (0, 6) and next_file(2, 999) == (3, 0)  # 1000 files per chunk
    back = tmp_path / "back.zarr"
    from lpsdata.sources.lerobot import LeRobotConfig

    first = ingest_lerobot(out, back, "b", LeRobotConfig(episodes=[1]))
    assert first.episodes_added == 1
    cfg = LeRobotConfig()
    rest = ingest_lerobot(out, back, "b", cfg)  # resumes: episode 1 is not decoded again
    assert (rest.episodes_added, rest.episodes_existing) == (2, 1)
    assert cfg == LeRobotConfig()  # the dataset's image size was used, not written into the config
    with Store.open(src) as a, Store.open(back) as b:
        order = [int(b["b"].episode_meta(i)["info"]["episode_index"]) for i in range(3)]
        assert order == [1, 0, 2]
        for j, i in enumerate(order):
            np.testing.assert_array_equal(a["ds"].episode(i)["action"], b["b"].episode(j)["action"])
            assert psnr(a["ds"].episode(i)["image_wrist"], b["b"].episode(j)["image_wrist"]) > PSNR_H264_DB


def test_ingest_a_dataset_laid_out_independently(tmp_path):
    """PNG ``image`` feature, H.264 with B-frames, names as {"motors": [...]}, next.success."""
    root = tmp_path / "so100_pick"
    w = write_lerobot_v3(root)
    store = tmp_path / "s.zarr"
    r = ingest_lerobot(root, store)
    assert r.episodes_added == 2 and r.frames_added == 14
    with Store.open(store) as s:
        ds = s["so100_pick"]
        spec = ds.spec
        assert (spec.embodiment, spec.fps, spec.cameras, spec.image_size) == ("so100", 10.0, ["front", "image"], (24, 32))
        assert spec.task == "so100_pick"  # two tasks: the directory name; each episode keeps its own
        assert spec.action_space.names == w["motors"] and spec.provenance["proprio_names"] == w["motors"]
        assert set(spec.extras) == {"next.success", "observation.environment_state"}
        for i, ep in enumerate(w["episodes"]):
            got = ds.episode(i)
            np.testing.assert_array_equal(got["image_image"], ep["side"])  # PNG: lossless
            assert psnr(got["image_front"], ep["front"]) > 25.0
            np.testing.assert_array_equal(got["proprio"], ep["state"])
            np.testing.assert_array_equal(got["action"], ep["action"])
            np.testing.assert_array_equal(got["reward"], ep["reward"])
            np.testing.assert_array_equal(got["is_terminal"], ep["done"])
            np.testing.assert_array_equal(got["observation.environment_state"], ep["env"])
            np.testing.assert_array_equal(got["next.success"], ep["success"])
            meta = ds.episode_meta(i)
            assert meta["language"] == ep["task"] and meta["success"] is True
    from lpsdata.sources.lerobot import LeRobotConfig

    small = ingest_lerobot(root, store, "small", LeRobotConfig(image_size=(12, 16)))
    assert small.episodes_added == 2
    with Store.open(store) as s:
        assert s["small"].read("image_front").shape == (14, 12, 16, 3)


def test_hub_id_resolves_through_the_local_cache_only(tmp_path, monkeypatch):
    home = tmp_path / "hf_lerobot"
    monkeypatch.setenv("HF_LEROBOT_HOME", str(home))
    r = runner.invoke(app, ["ingest", "lerobot", "lerobot/pusht", "--store", str(tmp_path / "s.zarr")])
    assert r.exit_code == 1 and len(r.output.strip().splitlines()) == 1
    assert "lerobot/pusht: no such directory, and not in the local LeRobot cache" in r.output
    assert str(home / "lerobot" / "pusht") in r.output
    write_lerobot_v3(home / "lerobot" / "pusht", lengths=(5,))
    r = runner.invoke(app, ["ingest", "lerobot", "lerobot/pusht", "--store", str(tmp_path / "s.zarr"), "-q"])
    assert r.exit_code == 0, r.output
    with Store.open(tmp_path / "s.zarr") as s:
        assert s["pusht"].num_frames == 5


def test_errors_name_the_file_and_write_nothing(tmp_path, exported):
    _, good = exported
    store = tmp_path / "s.zarr"
    with pytest.raises(LpsError, match="not a LeRobot dataset"):
        ingest_lerobot(tmp_path, store)
    old = tmp_path / "v21"
    shutil.copytree(good, old)
    info = json.loads((old / "meta/info.json").read_text())
    info["codebase_version"] = "v2.1"
    (old / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(LpsError, match=r"codebase_version 'v2.1'.*v3"):
        ingest_lerobot(old, store)

    broken = tmp_path / "broken"
    shutil.copytree(good, broken)
    video = broken / "videos/observation.images.wrist/chunk-000/file-000.mp4"
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    with pytest.raises(LpsError, match="file-000.mp4"):
        ingest_lerobot(broken, store)
    assert not store.exists()  # no episode decoded: nothing was created

    short = tmp_path / "short"
    shutil.copytree(good, short)
    eps = pl.read_parquet(short / "meta/episodes/chunk-000/file-000.parquet")
    eps.with_columns(pl.Series("length", [12, 10, 15])).write_parquet(short / "meta/episodes/chunk-000/file-000.parquet")
    with pytest.raises(LpsError, match=r"1 of 3 episode\(s\) could not be ingested: .*holds 9 frames of episode 1.*--skip-bad"):
        ingest_lerobot(short, store)  # the two good episodes are in, the bad one is an error
    r = ingest_lerobot(short, tmp_path / "skip.zarr", skip_bad=True)
    assert r.episodes_added == 2 and len(r.skipped) == 1
    assert "holds 9 frames of episode 1, meta/episodes says length 10" in r.skipped[0][1]

    r = runner.invoke(app, ["export", "lerobot", "--store", str(store), "--dataset", "short", "--out", str(good)])
    assert r.exit_code == 1 and "exists (pass --overwrite" in r.output
    r = runner.invoke(app, ["export", "lerobot", "--store", str(store), "--dataset", "short", "--out", str(tmp_path / "o"), "--vcodec", "mp4v"])
    assert r.exit_code == 1 and "--vcodec 'mp4v'" in r.output
    odd = tmp_path / "odd.zarr"
    spec = make_spec("odd", image_size=15)
    with Store.open(odd, mode="a", create=True) as s:
        s.create_dataset(spec).append_episode(make_episode(spec, 4))
    with pytest.raises(LpsError, match="15x15 images: yuv420p video needs an even height and width"):
        export_lerobot(odd, "odd", tmp_path / "o")
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o.tmp-*"))


def test_action_free_video_dataset_round_trips(tmp_path):
    spec = make_spec("play", cameras=("video",), image_size=(32, 32), action_dim=None, embodiment="human", source="video")
    src = tmp_path / "s.zarr"
    with Store.open(src, mode="a", create=True) as s:
        ds = s.create_dataset(spec)
        for i in range(2):
            ds.append_episode(make_episode(spec, 8, index=i, success=None))
    out = tmp_path / "play"
    export_lerobot(src, "play", out)
    info = json.loads((out / "meta/info.json").read_text())
    assert "action" not in info["features"] and "observation.state" not in info["features"]
    r = ingest_lerobot(out, tmp_path / "b.zarr", "play")
    assert r.frames_added == 16
    with Store.open(src) as a, Store.open(tmp_path / "b.zarr") as b:
        B = b["play"]
        assert B.spec.action_space is None and B.spec.embodiment == "human" and not B.has("action")
        assert B.episode_meta(0)["success"] is None
        assert psnr(a["play"].read("image_video"), B.read("image_video")) > 30.0
