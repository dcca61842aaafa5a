"""ROS bag ingest: every format, resampling and alignment, actions, depth, splits, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lpsdata.errors import LpsError
from lpsdata.sources.rosbag import (
    RosbagConfig,
    camera_name_from_topic,
    estimate_fps,
    ingest_rosbag,
    list_topics,
    parse_episode_split,
    read_bag,
    resample_indices,
)
from lpsdata.store import Store
from tests.media_factories import bare_mcap, colour_frame, frame_colour, write_bag, write_mcap_with_mcap_lib

FRONT, SIDE, WRIST = "/cam_front/image_raw", "/cam_side/image_raw", "/cam_wrist/image_raw/compressed"
JOINTS = "/joint_states"


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bags")
    out = {
        "ros1": write_bag(d / "run.bag", "ros1", depth=True, twist=True),
        "sqlite3": write_bag(d / "run_sqlite3", "ros2", "sqlite3", depth=True),
        "mcap": write_bag(d / "run_mcap", "ros2", "mcap"),
        "other_mcap": write_mcap_with_mcap_lib(d / "other.mcap"),
    }
    out["bare_mcap"] = bare_mcap(out["mcap"])
    return out


def cfg(**kw) -> RosbagConfig:
    kw.setdefault("image_topics", [FRONT, SIDE, WRIST])
    kw.setdefault("action_topic", JOINTS)
    return RosbagConfig(**kw)


# ---------------------------------------------------------------- listing
@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap", "bare_mcap"])
def test_list_topics_types_counts_rates(bags, kind):
    topics = {t.name: t for t in list_topics(bags[kind])}
    assert topics[FRONT].msgtype == "sensor_msgs/msg/Image"
    assert topics[WRIST].msgtype == "sensor_msgs/msg/CompressedImage"
    assert topics[JOINTS].msgtype == "sensor_msgs/msg/JointState"
    assert topics[FRONT].count == 20 and topics[JOINTS].count == 101
    assert topics[FRONT].rate_hz == pytest.approx(10.0, rel=1e-6)
    assert topics[JOINTS].rate_hz == pytest.approx(50.0, rel=1e-6)


def test_list_topics_of_mcap_written_by_other_tools(bags):
    topics = {t.name: t for t in list_topics(bags["other_mcap"])}
    assert set(topics) == {"/camera/color/image_raw", JOINTS}
    assert topics["/camera/color/image_raw"].count == 12


# ---------------------------------------------------------------- every format, contents and alignment
@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap", "bare_mcap"])
def test_ingest_each_format_images_actions_alignment(bags, kind, tmp_path):
    store = tmp_path / "s.zarr"
    rep = ingest_rosbag([bags[kind]], store, "bag", cfg(fps=10.0), embodiment="Panda")
    assert rep.episodes_added == 1 and not rep.skipped
    with Store.open(store) as s:
        ds = s["bag"]
        assert ds.spec.cameras == ["cam_front", "cam_side", "cam_wrist"]
        assert ds.spec.image_size == (84, 84) and ds.spec.fps == 10.0
        assert ds.spec.action_space.names == ["joint0", "joint1", "joint2"]
        assert ds.spec.action_space.kind == "joint_position"
        ep = ds.episode(0)
        info = ds.episode_meta(0)["info"]
    # the compressed topic starts 13 ms late: the common span is 0.013 .. 1.9 s -> 19 ticks
    T = 19
    assert ep["image_cam_front"].shape == (T, 84, 84, 3)
    for k in range(T):
        assert np.array_equal(ep["image_cam_front"][k], colour_frame(k, 10, 84, 84))  # rgb8
        assert np.array_equal(ep["image_cam_side"][k], colour_frame(k, 20, 84, 84))  # bgr8 -> RGB
        assert tuple(ep["image_cam_wrist"][k, 5, 7]) == frame_colour(k, 30)  # PNG CompressedImage
    # tick k is at 0.013 + 0.1 k s; the nearest 50 Hz joint state is at 0.02 + 0.1 k s
    t = 0.02 + 0.1 * np.arange(T)
    np.testing.assert_allclose(ep["action"], np.stack([t, 2 * t, 3 * t], 1), atol=1e-5)
    assert info["start_s"] == pytest.approx(0.013) and info["end_s"] == pytest.approx(1.813)
    assert info["worst_skew_s"][FRONT] == pytest.approx(0.013)
    assert info["worst_skew_s"][WRIST] == pytest.approx(0.0)
    assert info["worst_skew_s"][JOINTS] == pytest.approx(0.007)
    assert info["file"] == str(Path(bags[kind]).resolve())
    assert rep.worst_skew_s == pytest.approx(0.013)


def test_mcap_from_other_tools_reads_with_mcap_library(bags, tmp_path):
    c = RosbagConfig(image_topics=["/camera/color/image_raw"], action_topic=JOINTS)
    r = read_bag(bags["other_mcap"], c)
    (ep,) = r.episodes
    assert r.fps == 10.0 and r.cameras == ["camera_color"] and ep.length == 12
    assert np.array_equal(ep.images["camera_color"][3], colour_frame(3, 40, 84, 84))
    np.testing.assert_allclose(ep.action[:, 1], 2 * 0.1 * np.arange(12), atol=1e-6)
    assert r.action_space.names == ["a", "b"]


@pytest.mark.parametrize("fps,expected", [(5.0, 10), (20.0, 39)])
def test_resampling_rate_decodes_only_picked_frames(bags, fps, expected):
    r = read_bag(bags["sqlite3"], cfg(image_topics=[FRONT], action_topic=None, fps=fps))
    (ep,) = r.episodes
    assert ep.length == expected
    picked = [int(f[0, 0, 0]) // 7 for f in ep.images["cam_front"]]
    period = 1 / fps
    nearest = [int(np.floor(k * period / 0.1 + 0.5 - 1e-9)) for k in range(expected)]
    assert picked == nearest
    assert r.decoded == len(set(picked))  # pass 2 decodes each picked message once
    assert ep.info["worst_skew_s"][FRONT] <= 0.05 + 1e-9


def test_ros2_bag_without_message_definitions_uses_standard_types(bags, tmp_path):
    """Bags recorded before ROS2 Iron store no message definitions (empty table here)."""
    import shutil
    import sqlite3

    old = tmp_path / "old_bag"
    shutil.copytree(bags["sqlite3"], old)
    con = sqlite3.connect(next(old.glob("*.db3")))
    con.execute("DELETE FROM message_definitions")
    con.commit()
    con.close()
    (ep,) = read_bag(old, cfg(image_topics=[FRONT, WRIST])).episodes
    assert ep.length == 19 and np.array_equal(ep.images["cam_front"][4], colour_frame(4, 10, 84, 84))


def test_large_jpeg_decodes_reduced_then_resizes(tmp_path):
    from lpsdata.imaging import jpeg_shrink

    # decoded at the smallest DCT scale that keeps 1.5x the store size (lpsdata.imaging.JPEG_MARGIN)
    assert jpeg_shrink((480, 640, 3), (84, 84)) == 2 and jpeg_shrink((720, 1280, 3), (84, 84)) == 4
    assert jpeg_shrink((100, 100), (84, 84)) == 1 and jpeg_shrink((1080, 1920, 3), (64, 64)) == 8
    bag = write_bag(tmp_path / "jpeg.bag", "ros1", n_frames=5, size=(360, 400), compressed_format="jpeg")
    r = read_bag(bag, cfg(image_topics=[WRIST], action_topic=None))
    frames = r.episodes[0].images["cam_wrist"].astype(int)
    assert frames.shape == (5, 84, 84, 3)
    expected = np.stack([colour_frame(k, 30, 84, 84) for k in range(5)]).astype(int)
    assert np.abs(frames - expected).max() <= 3  # JPEG is lossy on a flat colour by a level or two


def test_default_fps_is_the_first_image_topics_rate(bags):
    r = read_bag(bags["ros1"], cfg(image_topics=[FRONT]))
    assert r.fps == 10.0 and r.episodes[0].length == 20


def test_twist_action_and_depth_store(bags):
    r = read_bag(bags["ros1"], cfg(image_topics=[FRONT, "/cam_front/depth"], action_topic="/cmd_vel",
                                   camera_names=["front", "front_depth"], depth="store"))
    (ep,) = r.episodes
    assert r.action_space.kind == "twist" and r.action_space.dim == 6
    assert r.depth_cameras == ["front_depth"]
    depth = ep.extras["depth_front_depth"]
    assert depth.shape == (20, 84, 84) and depth.dtype == np.uint16
    assert np.array_equal(depth[:, 0, 0], 100 * np.arange(20))
    np.testing.assert_allclose(ep.action[:, 0], 0.1 * np.arange(20), atol=1e-6)
    np.testing.assert_allclose(ep.action[:, 5], -0.1 * np.arange(20), atol=1e-6)


def test_depth_ignored_by_default_with_a_note(bags, tmp_path):
    rep = ingest_rosbag([bags["sqlite3"]], tmp_path / "s.zarr", "d", cfg(image_topics=[FRONT, "/cam_front/depth"]))
    assert any("depth topics ignored" in n for n in rep.notes)
    with Store.open(tmp_path / "s.zarr") as s:
        assert s["d"].spec.cameras == ["cam_front"] and not s["d"].spec.extras


def test_gap_split_makes_episodes(tmp_path):
    bag = write_bag(tmp_path / "gap.bag", "ros1", n_frames=20, gaps=[(12, 1.0)])
    r = read_bag(bag, cfg(image_topics=[FRONT], action_topic=JOINTS, episode_split="gap:0.5"))
    assert [e.length for e in r.episodes] == [12, 8]
    assert r.episodes[1].info["start_s"] == pytest.approx(2.2)
    assert np.array_equal(r.episodes[1].images["cam_front"][0], colour_frame(12, 10, 84, 84))
    assert len({e.source_id for e in r.episodes}) == 2
    one = read_bag(bag, cfg(image_topics=[FRONT], action_topic=None, episode_split="bag"))
    assert len(one.episodes) == 1 and one.episodes[0].length == 30  # the pause is filled with nearest frames
    assert one.worst_skew_s == pytest.approx(0.5)
    assert any("worst skew over one frame period" in n and FRONT in n for n in one.notes)


def test_reingest_is_idempotent_and_store_grows_across_bags(bags, tmp_path):
    store = tmp_path / "s.zarr"
    c = cfg(fps=10.0)
    first = ingest_rosbag([bags["ros1"]], store, "r", c)
    again = ingest_rosbag([bags["ros1"], bags["sqlite3"]], store, "r", cfg(fps=10.0))
    assert first.episodes_added == 1
    assert again.episodes_added == 1 and again.episodes_existing == 1
    with Store.open(store) as s:
        assert s["r"].num_episodes == 2 and s["r"].num_frames == 38
        assert "stats" in s["r"].attrs  # computed at the end of ingest


# ---------------------------------------------------------------- errors
def test_missing_topic_lists_available_and_writes_nothing(bags, tmp_path):
    with pytest.raises(LpsError, match=r"no topic '/nope'.*/cam_front/image_raw \(sensor_msgs/msg/Image, 20 msgs\)"):
        ingest_rosbag([bags["ros1"]], tmp_path / "s.zarr", "r", cfg(image_topics=["/nope"]))
    assert not (tmp_path / "s.zarr").exists()


def test_unsupported_encoding_names_topic_and_encoding(tmp_path):
    bag = write_bag(tmp_path / "yuv.bag", "ros1", n_frames=4, front_encoding="yuv422")
    with pytest.raises(LpsError, match=r"'/cam_front/image_raw'.*unsupported encoding 'yuv422'"):
        read_bag(bag, cfg(image_topics=[FRONT]))


def test_wrong_topic_types_are_errors(bags):
    with pytest.raises(LpsError, match="expected sensor_msgs/msg/Image"):
        read_bag(bags["ros1"], cfg(image_topics=[JOINTS], action_topic=None))
    with pytest.raises(LpsError, match="action topic '/cam_side/image_raw' has type"):
        read_bag(bags["ros1"], cfg(image_topics=[FRONT], action_topic=SIDE))


def test_directory_ingests_good_bags_and_reports_bad_ones(bags, tmp_path):
    d = tmp_path / "bags"
    d.mkdir()
    good = write_bag(d / "a_good.bag", "ros1", n_frames=6)
    (d / "b_empty.bag").write_bytes(b"")
    data = Path(bags["ros1"]).read_bytes()
    (d / "c_truncated.bag").write_bytes(data[: len(data) // 2])
    mcap_data = Path(bags["bare_mcap"]).read_bytes()
    (d / "d_truncated.mcap").write_bytes(mcap_data[: len(mcap_data) // 2])
    write_bag(d / "e_ros2", "ros2", "sqlite3", n_frames=5)
    store = tmp_path / "s.zarr"
    rep = ingest_rosbag([d], store, "r", cfg(image_topics=[FRONT], action_topic=JOINTS), skip_bad=True)
    assert rep.files_ok == [str(good), str(d / "e_ros2")]
    skipped = dict(rep.skipped)
    assert set(skipped) == {str(d / n) for n in ("b_empty.bag", "c_truncated.bag", "d_truncated.mcap")}
    assert "0 bytes" in skipped[str(d / "b_empty.bag")]
    assert "corrupt" in skipped[str(d / "c_truncated.bag")]
    assert "skipped 3 file(s)" in rep.summary()
    with Store.open(store) as s:
        assert s["r"].num_episodes == 2


def test_truncated_sqlite_bag_is_one_clear_error(bags, tmp_path):
    src = Path(bags["sqlite3"])
    dst = tmp_path / "cut"
    dst.mkdir()
    (dst / "metadata.yaml").write_bytes((src / "metadata.yaml").read_bytes())
    db = next(src.glob("*.db3"))
    (dst / db.name).write_bytes(db.read_bytes()[:3000])
    with pytest.raises(LpsError, match=r"cut: .*corrupt"):
        read_bag(dst, cfg(image_topics=[FRONT]))


def test_config_validation():
    with pytest.raises(LpsError, match="at least one --image-topic"):
        RosbagConfig(image_topics=[])
    with pytest.raises(LpsError, match="invalid camera name"):
        RosbagConfig(image_topics=[FRONT], camera_names=["bad name"])
    with pytest.raises(LpsError, match="same camera name twice"):
        RosbagConfig(image_topics=["/a/image_raw", "/a/image_raw/compressed"])
    with pytest.raises(LpsError, match="gap:SECONDS"):
        RosbagConfig(image_topics=[FRONT], episode_split="gap:x")


# ---------------------------------------------------------------- helpers
def test_camera_names_from_topics_are_safe():
    assert camera_name_from_topic("/cam_wrist/image_raw/compressed") == "cam_wrist"
    assert camera_name_from_topic("/camera/color/image_raw") == "camera_color"
    assert camera_name_from_topic("/image_raw") == "image_raw"
    assert camera_name_from_topic("/robot 1/cam:left/image") == "robot_1_cam_left"


def test_resample_nearest_and_split_parse():
    stamps = np.array([0, 100, 200, 300], np.int64)
    idx, skew = resample_indices(stamps, np.array([0, 49, 50, 51, 260, 999], np.int64))
    assert idx.tolist() == [0, 0, 0, 1, 3, 3] and skew.tolist() == [0, 49, 50, 49, 40, 699]
    assert parse_episode_split("bag") is None and parse_episode_split("gap:0.25") == 0.25
    assert estimate_fps(np.arange(10) * 33_366_666) == 30.0


def test_cli_list_ingest_and_one_line_error(bags, tmp_path):
    from cli.main import app

    runner = CliRunner()
    res = runner.invoke(app, ["ingest", "rosbag", str(bags["mcap"]), "--list"])
    assert res.exit_code == 0 and "/cam_wrist/image_raw/compressed" in res.output and "50.00" in res.output
    store = tmp_path / "s.zarr"
    res = runner.invoke(app, ["ingest", "rosbag", str(bags["ros1"]), "--store", str(store), "--dataset", "r",
                              "--image-topic", FRONT, "--image-topic", WRIST, "--camera-names", "front,wrist",
                              "--action-topic", JOINTS, "--image-size", "32x48", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "1 episode(s) added" in res.output
    with Store.open(store) as s:
        assert s["r"].spec.cameras == ["front", "wrist"] and s["r"].spec.image_size == (32, 48)
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    res = runner.invoke(app, ["ingest", "rosbag", str(empty), "--store", str(tmp_path / "t.zarr"), "--dataset", "r",
                              "--image-topic", FRONT])
    assert res.exit_code == 1
    assert res.output.strip().splitlines() == [f"error: {empty}: empty file (0 bytes)"]
    assert not (tmp_path / "t.zarr").exists()


def test_decode_image_encodings_padding_and_depth():
    from types import SimpleNamespace

    import cv2

    from lpsdata.sources.rosbag import COMPRESSED, IMAGE, decode_image

    def img(enc, h, w, data, step, big=0):
        return SimpleNamespace(encoding=enc, height=h, width=w, step=step, is_bigendian=big, data=data)

    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    padded = np.zeros((3, 6), np.uint8)
    padded[:, :4] = gray  # rows padded to a 6-byte step
    kind, out = decode_image(img("mono8", 3, 4, padded.reshape(-1), 6), IMAGE, "t")
    assert kind == "rgb" and out.shape == (3, 4, 3) and np.array_equal(out[..., 1], gray)
    rgba = np.dstack([gray, gray + 1, gray + 2, np.full_like(gray, 255)])
    _, out = decode_image(img("bgra8", 3, 4, rgba.reshape(-1), 16), IMAGE, "t")
    assert np.array_equal(out, rgba[..., 2::-1])
    depth = (np.arange(12, dtype=np.uint16) * 300).reshape(3, 4)
    kind, out = decode_image(img("16UC1", 3, 4, depth.astype(">u2").view(np.uint8).reshape(-1), 8, big=1), IMAGE, "t")
    assert kind == "depth" and np.array_equal(out, depth)
    metres = depth.astype(np.float32) / 1000
    metres[0, 0] = np.nan
    kind, out = decode_image(img("32FC1", 3, 4, metres.view(np.uint8).reshape(-1), 16), IMAGE, "t")
    assert kind == "depth" and out[0, 0] == 0 and np.array_equal(out.reshape(-1)[1:], depth.reshape(-1)[1:])
    ok, png = cv2.imencode(".png", depth)
    msg = SimpleNamespace(format="16UC1; compressedDepth png", data=np.r_[np.zeros(12, np.uint8), png.reshape(-1)])
    kind, out = decode_image(msg, COMPRESSED, "t", size=(6, 8))
    assert kind == "depth" and out.shape == (6, 8) and out[5, 7] == depth[2, 3]
    with pytest.raises(LpsError, match="does not fit 3x4 rgb8"):
        decode_image(img("rgb8", 3, 4, gray.reshape(-1), 12), IMAGE, "t")
    with pytest.raises(LpsError, match="cannot decode compressed frame"):
        decode_image(SimpleNamespace(format="jpeg", data=np.zeros(50, np.uint8)), COMPRESSED, "t")


def test_ingest_derives_size_and_rate_without_changing_the_config(bags, tmp_path):
    """The first bag fixes the rate and the existing dataset the size; the caller's config stays
    as it was given."""
    store = tmp_path / "s.zarr"
    c = cfg(image_topics=[FRONT], action_topic=None)
    ingest_rosbag([bags["ros1"]], store, "r", c, image_size=(24, 32))
    again = cfg(image_topics=[FRONT], action_topic=None)
    ingest_rosbag([bags["sqlite3"]], store, "r", again)  # the dataset's size and rate
    assert c == again == cfg(image_topics=[FRONT], action_topic=None)
    assert c.fps is None and c.image_size == (84, 84)
    with Store.open(store) as s:
        assert s["r"].spec.image_size == (24, 32) and s["r"].spec.fps == 10.0 and s["r"].num_episodes == 2
