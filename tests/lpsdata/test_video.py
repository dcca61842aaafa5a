"""Video ingest: containers and codecs, resampling, fixed-length episodes, provenance, errors."""

from __future__ import annotations


import numpy as np
import pytest
from typer.testing import CliRunner

from lpsdata.errors import LpsError
from lpsdata.sources.video import VideoConfig, ingest_video, read_video, source_of_tick
from lpsdata.store import Store
from tests.media_factories import video_index, write_h264, write_video


def indices(frames: np.ndarray) -> list[int]:
    return [video_index(f) for f in frames]


@pytest.mark.parametrize("ext", ["mp4", "avi", "mkv", "webm"])
def test_each_container_decodes_every_frame_in_order(tmp_path, ext):
    path = write_video(tmp_path / f"play.{ext}", n_frames=40, fps=20.0)
    r = read_video(path, VideoConfig(episode_seconds=0))
    (ep,) = r.episodes
    assert r.fps == 20.0 and r.decoded == 40
    assert ep.images["video"].shape == (40, 84, 84, 3) and ep.action is None
    assert indices(ep.images["video"]) == list(range(40))


def test_h264_mp4(tmp_path):
    pytest.importorskip("av", reason="PyAV writes the H.264 fixture (OpenCV's wheel cannot encode H.264)")
    path = write_h264(tmp_path / "h264.mp4", n_frames=30, fps=30)
    r = read_video(path, VideoConfig(episode_seconds=0, fps=15.0))
    assert indices(r.episodes[0].images["video"]) == list(range(0, 30, 2))


@pytest.mark.parametrize("fps,expected", [(10.0, list(range(0, 60, 3))), (45.0, [source_of_tick(k, 45.0, 30.0) for k in range(90)])])
def test_resampling_to_store_rate(tmp_path, fps, expected):
    path = write_video(tmp_path / "v.avi", n_frames=60, fps=30.0)
    r = read_video(path, VideoConfig(episode_seconds=0, fps=fps, min_seconds=0))
    got = indices(r.episodes[0].images["video"])
    assert got == [i % 128 for i in expected]
    assert r.worst_skew_s <= 0.5 / 30 + 1e-9
    if fps == 45.0:  # upsampling repeats frames: 3 ticks per 2 source frames
        assert got[:6] == [0, 1, 1, 2, 3, 3]


def test_long_video_cut_into_episodes_with_provenance(tmp_path):
    path = write_video(tmp_path / "long.mkv", n_frames=100, fps=20.0)
    r = read_video(path, VideoConfig(fps=10.0, episode_seconds=2.0, min_seconds=0.5))
    # 50 ticks at 10 fps: 20 + 20 + 10 (1 s >= 0.5 s, kept)
    assert [e.length for e in r.episodes] == [20, 20, 10]
    third = r.episodes[2]
    assert third.info["start_s"] == pytest.approx(4.0) and third.info["end_s"] == pytest.approx(4.9)
    assert third.info["source_frames"] == [80, 98]
    assert third.info["file"] == str(path.resolve())
    assert indices(third.images["video"])[:3] == [80, 82, 84]
    r2 = read_video(path, VideoConfig(fps=10.0, episode_seconds=2.0, min_seconds=1.5))
    assert [e.length for e in r2.episodes] == [20, 20] and "dropped the last 10 frame(s)" in r2.notes[0]


def test_ingest_directory_idempotent_and_reports_bad_files(tmp_path):
    d = tmp_path / "videos"
    (d / "sub").mkdir(parents=True)
    write_video(d / "a.mp4", n_frames=45, fps=15.0)
    write_video(d / "sub" / "b.webm", n_frames=30, fps=30.0)  # other rate: resampled to 15
    (d / "c_empty.mp4").write_bytes(b"")
    (d / "d_garbage.mkv").write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    good = write_video(tmp_path / "e.avi", n_frames=60, fps=30.0)
    (d / "e_truncated.avi").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    store = tmp_path / "s.zarr"
    rep = ingest_video([d], store, "human", VideoConfig(episode_seconds=1.0), skip_bad=True)
    assert rep.files_ok == [str(d / "a.mp4"), str(d / "sub" / "b.webm")]
    skipped = dict(rep.skipped)
    assert "0 bytes" in skipped[str(d / "c_empty.mp4")]
    assert "cannot open video" in skipped[str(d / "d_garbage.mkv")]
    assert "truncated" in skipped[str(d / "e_truncated.avi")]
    with Store.open(store) as s:
        ds = s["human"]
        assert ds.spec.fps == 15.0 and ds.spec.embodiment == "human" and ds.spec.action_space is None
        assert not ds.has("action")
        assert list(ds.episode_lengths) == [15, 15, 15, 15]
        b = ds.episode(3, ["image_video"])["image_video"]
        assert indices(b) == list(range(0, 30, 2))
        meta = ds.episode_meta(3)
        assert meta["info"]["file"].endswith("b.webm") and meta["info"]["source_fps"] == 30.0
        size = (d / "sub" / "b.webm").stat().st_size
        assert meta["source_id"].endswith(f"b.webm@{size}:0-933ms")  # absolute path and size
    again = ingest_video([d], store, "human", VideoConfig(episode_seconds=1.0), skip_bad=True)
    assert again.episodes_added == 0 and again.episodes_existing == 4


def test_single_bad_file_is_one_error_and_store_unchanged(tmp_path):
    store = tmp_path / "s.zarr"
    ingest_video([write_video(tmp_path / "ok.avi", n_frames=20, fps=20.0)], store, "h", VideoConfig(episode_seconds=0))
    before = sorted(p.relative_to(store) for p in store.rglob("*"))
    cut = tmp_path / "cut.mkv"
    full = write_video(tmp_path / "full.mkv", n_frames=60, fps=20.0).read_bytes()
    cut.write_bytes(full[: len(full) * 2 // 3])
    with pytest.raises(LpsError, match=r"cut.mkv: truncated or corrupt: decoded \d+ of the 60 frames"):
        ingest_video([cut], store, "h", VideoConfig(episode_seconds=0))
    assert sorted(p.relative_to(store) for p in store.rglob("*")) == before
    with Store.open(store) as s:
        assert s["h"].num_episodes == 1


def test_cli_video(tmp_path):
    from cli.main import app

    path = write_video(tmp_path / "p.mp4", n_frames=50, fps=25.0)
    store = tmp_path / "s.zarr"
    res = CliRunner().invoke(app, ["ingest", "video", str(path), "--store", str(store), "--dataset", "play",
                                   "--fps", "5", "--episode-seconds", "1", "--image-size", "32",
                                   "--camera-name", "head", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "2 episode(s) added (10 frames)" in res.output
    with Store.open(store) as s:
        assert s["play"].spec.cameras == ["head"] and s["play"].spec.image_size == (32, 32)
        assert s["play"].spec.source == "video"
    res = CliRunner().invoke(app, ["ingest", "video", str(tmp_path / "missing.mp4"), "--store", str(store), "--dataset", "play"])
    assert res.exit_code == 1 and res.output.strip().startswith("error:") and len(res.output.strip().splitlines()) == 1


def test_ingest_leaves_the_config_unchanged(tmp_path):
    cfg = VideoConfig(episode_seconds=0)
    store = tmp_path / "s.zarr"
    ingest_video([write_video(tmp_path / "a.avi", n_frames=20, fps=20.0)], store, "h", cfg, image_size=(12, 16))
    ingest_video([write_video(tmp_path / "b.avi", n_frames=20, fps=20.0)], store, "h", cfg)
    assert cfg == VideoConfig(episode_seconds=0) and cfg.fps is None
    with Store.open(store) as s:
        assert s["h"].spec.image_size == (12, 16) and s["h"].spec.fps == 20.0 and s["h"].num_episodes == 2
