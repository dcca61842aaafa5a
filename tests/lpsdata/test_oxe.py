"""OXE ingest: tiny TFDS datasets in the real layout (real feature specs, .tfrecord framing,
array_record), written without TensorFlow, ingested into a store and read back."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from lpsdata.errors import LpsError
from lpsdata.imaging import resize_frames
from lpsdata.sources import oxe
from lpsdata.sources.oxe import ingest_oxe, open_tfds_dir
from lpsdata.sources.tfrecord import frame_record, iter_tfrecord, write_tfrecord
from lpsdata.store import Store
from tests import oxe_fixtures as fx

FRACTAL_LENGTHS = [6, 9, 4, 12, 7]


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """Every fixture dataset once per module: ``{name: (version dir, [originals per episode])}``."""
    root = tmp_path_factory.mktemp("oxe_src")
    out = {}

    def build(name, make, lengths, shards, file_format="tfrecord", dir_name=None):
        feats = fx.FEATURES[name]()
        made = [make(feats, n, i) for i, n in enumerate(lengths)]
        d = fx.write_tfds_dataset(
            root / file_format, dir_name or name, feats, [m[0] for m in made], shards,
            file_format=file_format, description=f"{name} fixture",
        )
        out[dir_name or name] = (d, [m[1] for m in made])

    build("fractal20220817_data", fx.fractal_episode, FRACTAL_LENGTHS, [3, 2])
    build("taco_play", fx.taco_episode, [5, 8, 6], [2, 1])
    build("language_table", fx.language_table_episode, [4, 6], [2], file_format="array_record")
    build("bridge", fx.bridge_episode, [5, 4], [1, 1])
    build("kuka", fx.kuka_episode, [3, 5], [2])
    return out


def _image_close(stored: np.ndarray, original: np.ndarray, size=(84, 84)) -> float:
    """Mean absolute difference to the original resized the same way (JPEG adds a little)."""
    return float(np.abs(stored.astype(np.int16) - resize_frames(original, size).astype(np.int16)).mean())


# ------------------------------------------------------------------------ record framing
def test_tfrecord_framing_roundtrip_and_every_corruption(tmp_path):
    recs = [b"alpha", b"", b"x" * 1000]
    p = tmp_path / "a.tfrecord-00000-of-00001"
    write_tfrecord(p, recs)
    assert [r for _, r in iter_tfrecord(p)] == recs
    raw = p.read_bytes()
    assert raw[: len(frame_record(b"alpha"))] == frame_record(b"alpha")

    second = len(frame_record(b"alpha"))  # offset of record 1
    for pos, what in [(second + 12 + 0, "length"), (len(raw) - 10, "data"), (second + 2, "length")]:
        bad = bytearray(raw)
        bad[pos] ^= 0x01
        p.write_bytes(bytes(bad))
        with pytest.raises(LpsError, match="CRC mismatch") as e:
            list(iter_tfrecord(p))
        assert str(p) in str(e.value) and "record" in str(e.value)
    # a flipped data byte of record 2 is reported with its index
    bad = bytearray(raw)
    bad[len(raw) - 10] ^= 0x80
    p.write_bytes(bytes(bad))
    with pytest.raises(LpsError, match="record 2"):
        list(iter_tfrecord(p))
    for cut in (len(raw) - 3, len(raw) - 500, second + 5):
        p.write_bytes(raw[:cut])
        with pytest.raises(LpsError, match="truncated"):
            list(iter_tfrecord(p))


# ------------------------------------------------------------------------ per dataset
def test_fractal_ingest_counts_lengths_actions_language_images(sources, tmp_path):
    d, originals = sources["fractal20220817_data"]
    src = open_tfds_dir(d)
    assert src.name == "fractal20220817_data" and src.num_episodes == 5 and len(src.shards) == 2
    r = ingest_oxe(d, tmp_path / "s.zarr", progress=False)
    assert (r.episodes_added, r.frames_added, r.episodes_existing) == (5, sum(FRACTAL_LENGTHS), 0)
    with Store.open(tmp_path / "s.zarr") as s:
        ds = s["fractal20220817_data"]
        assert ds.num_episodes == 5 and list(ds.episode_lengths) == FRACTAL_LENGTHS
        spec = ds.spec
        assert spec.source == "oxe" and spec.embodiment == "google_robot" and spec.fps == 3.0
        assert spec.cameras == ["primary"] and spec.image_size == (84, 84)
        assert spec.action_space.kind == "eef_delta" and spec.action_space.names == oxe.EEF_ACTION_NAMES
        assert spec.provenance["tfds_version"] == "0.1.0" and spec.provenance["image_keys"] == {"primary": "observation/image"}
        assert ds.attrs["stats_frames"] == sum(FRACTAL_LENGTHS)  # statistics computed at the end
        np.testing.assert_allclose(ds.attrs["stats"]["action"]["max"][:3], [0.04, 0.11, 0.01], atol=1e-6)
        for i, n in enumerate(FRACTAL_LENGTHS):
            ep = ds.episode(i)
            o = originals[i]
            np.testing.assert_allclose(ep["action"][:, :3], o["action/world_vector"], atol=1e-7)
            np.testing.assert_allclose(ep["action"][:, 3:6], o["action/rotation_delta"], atol=1e-7)
            # gripper closes (+1 command) at t=2: open (1) before, closed (0) from then on
            expect = np.where(np.arange(n) < min(2, n - 1), 1.0, 0.0)
            np.testing.assert_array_equal(ep["action"][:, 6], expect)
            assert ep["image_primary"].shape == (n, 84, 84, 3)
            assert _image_close(ep["image_primary"], o["image"]) < 2.0
            assert ep["is_first"][0] and not ep["is_first"][1:].any()
            assert ep["is_last"][-1] and not ep["is_last"][:-1].any()
            np.testing.assert_array_equal(ep["is_terminal"], np.arange(n) == n - 1)
            np.testing.assert_array_equal(ep["reward"], (np.arange(n) == n - 1).astype(np.float32))
            meta = ds.episode_meta(i)
            assert meta["language"] == "pick coke can"
            shard = 0 if i < 3 else 1
            assert meta["source_id"] == f"fractal20220817_data/train/fractal20220817_data-train.tfrecord-0000{shard}-of-00002#{i % 3}"
        # frames move one pixel per step: consecutive stored frames differ, episodes differ
        ep0 = ds.episode(0, ["image_primary"])["image_primary"]
        assert not np.array_equal(ep0[0], ep0[1])


def test_taco_play_two_cameras_and_gripper_convention(sources, tmp_path):
    d, originals = sources["taco_play"]
    ingest_oxe(d, tmp_path / "s.zarr", image_size=32, progress=False)
    with Store.open(tmp_path / "s.zarr") as s:
        ds = s["taco_play"]
        assert ds.spec.cameras == ["primary", "wrist"] and ds.spec.embodiment == "franka"
        assert list(ds.episode_lengths) == [5, 8, 6]
        for i, n in enumerate([5, 8, 6]):
            ep = ds.episode(i)
            o = originals[i]
            np.testing.assert_allclose(ep["action"][:, :6], o["action/rel_actions_world"][:, :6], atol=1e-7)
            # -1 (open) -> 1, +1 (close) -> 0
            np.testing.assert_array_equal(ep["action"][:, 6], np.where(np.arange(n) < n // 2, 1.0, 0.0))
            assert _image_close(ep["image_primary"], o["static"], (32, 32)) < 2.0
            assert _image_close(ep["image_wrist"], o["wrist"], (32, 32)) < 2.0
            assert ds.episode_meta(i)["language"] == "open the drawer"


def test_language_table_from_array_record(sources, tmp_path):
    d, originals = sources["language_table"]
    assert open_tfds_dir(d).file_format == "array_record"
    r = ingest_oxe(d, tmp_path / "s.zarr", progress=False)
    assert r.episodes_added == 2
    with Store.open(tmp_path / "s.zarr") as s:
        ds = s["language_table"]
        assert list(ds.episode_lengths) == [4, 6] and ds.spec.embodiment == "xarm"
        ep = ds.episode(1)
        np.testing.assert_allclose(ep["action"][:, :2], originals[1]["action"], atol=1e-7)
        np.testing.assert_array_equal(ep["action"][:, 2:6], 0.0)
        np.testing.assert_array_equal(ep["action"][:, 6], 1.0)  # always open
        assert ds.episode_meta(1)["language"] == "push the red star to the blue cube"
        assert ds.episode_meta(1)["info"]["episode_id"] == "ep1"
        assert _image_close(ep["image_primary"], originals[1]["rgb"]) < 2.0


def test_bridge_binarized_gripper_and_step_language(sources, tmp_path):
    d, originals = sources["bridge"]
    ingest_oxe(d, tmp_path / "s.zarr", progress=False)
    with Store.open(tmp_path / "s.zarr") as s:
        ds = s["bridge"]
        assert ds.spec.embodiment == "widowx" and ds.spec.provenance["image_keys"] == {"primary": "observation/image_0"}
        ep = ds.episode(0)
        np.testing.assert_allclose(ep["action"][:, :6], originals[0]["action"][:, :6], atol=1e-7)
        # 1, 1, 0.5 (moving towards closed), 0, 0 -> 1, 1, 0, 0, 0
        np.testing.assert_array_equal(ep["action"][:, 6], [1, 1, 0, 0, 0])
        assert ds.episode_meta(0)["language"] == "put the spoon in the pot"
        assert ds.episode_meta(1)["info"]["file_path"] == "raw/bridge/traj1"


def test_bridge_first_oxe_copy_layout(tmp_path):
    feats = fx.bridge_oxe_copy_features()
    made = [fx.bridge_oxe_copy_episode(feats, 4, i) for i in range(2)]
    d = fx.write_tfds_dataset(tmp_path / "src", "bridge", feats, [m[0] for m in made])
    ingest_oxe(d, tmp_path / "s.zarr", progress=False)
    with Store.open(tmp_path / "s.zarr") as s:
        ds = s["bridge"]
        assert ds.spec.provenance["image_keys"] == {"primary": "observation/image"}
        ep = ds.episode(1)
        np.testing.assert_allclose(ep["action"][:, :3], made[1][1]["action/world_vector"], atol=1e-7)
        np.testing.assert_allclose(ep["action"][:, 3:6], made[1][1]["action/rotation_delta"], atol=1e-7)
        np.testing.assert_array_equal(ep["action"][:, 6], [0, 1, 0, 0])
        assert ds.episode_meta(1)["language"] == "close the microwave"
        assert _image_close(ep["image_primary"], made[1][1]["image"]) < 2.0


def test_kuka_success_and_no_language(sources, tmp_path):
    d, originals = sources["kuka"]
    ingest_oxe(d, tmp_path / "s.zarr", progress=False)
    with Store.open(tmp_path / "s.zarr") as s:
        ds = s["kuka"]
        ep = ds.episode(1)
        np.testing.assert_allclose(ep["action"][:, :3], originals[1]["action/world_vector"], atol=1e-7)
        np.testing.assert_array_equal(ep["action"][:, 6], 1.0)  # never commanded: open
        assert ds.episode_meta(1)["success"] is True and ds.episode_meta(1)["language"] == ""
        assert _image_close(ep["image_primary"], originals[1]["image"]) < 2.0


# ------------------------------------------------------------------------ filters, resume
def test_length_filters_episode_cap_and_resume(sources, tmp_path):
    d, _ = sources["fractal20220817_data"]
    store = tmp_path / "s.zarr"
    r = ingest_oxe(d, store, min_len=6, max_len=10, progress=False)  # lengths 6 9 4 12 7
    assert r.episodes_added == 3 and r.dropped == {"shorter than 6 steps": 1, "longer than 10 steps": 1}
    with Store.open(store) as s:
        assert list(s["fractal20220817_data"].episode_lengths) == [6, 9, 7]
    r = ingest_oxe(d, store, min_len=6, max_len=10, progress=False)  # idempotent re-run
    assert (r.episodes_added, r.episodes_existing) == (0, 3)

    store2 = tmp_path / "capped.zarr"
    r = ingest_oxe(d, store2, dataset="rt1", episodes=2, progress=False)
    assert r.episodes_added == 2 and r.decoded == sum(FRACTAL_LENGTHS[:2])  # stops reading after the cap
    r = ingest_oxe(d, store2, dataset="rt1", episodes=4, progress=False)  # resumes
    assert (r.episodes_added, r.episodes_existing) == (2, 2)
    with Store.open(store2) as s:
        assert list(s["rt1"].episode_lengths) == FRACTAL_LENGTHS[:4]


# ------------------------------------------------------------------------ errors
def _copy(d: Path, tmp_path: Path) -> Path:
    dst = tmp_path / d.parent.name / d.name
    shutil.copytree(d, dst)
    return dst


def test_flipped_byte_names_file_and_record_and_leaves_no_half_episode(sources, tmp_path):
    d = _copy(sources["fractal20220817_data"][0], tmp_path)
    shard = sorted(d.glob("*.tfrecord-*"))[0]
    raw = bytearray(shard.read_bytes())
    first_len = int.from_bytes(raw[:8], "little") + 16
    raw[first_len + 40] ^= 0x04  # a data byte of record 1
    shard.write_bytes(bytes(raw))
    store = tmp_path / "s.zarr"
    with pytest.raises(LpsError) as e:
        ingest_oxe(d, store, progress=False)
    msg = str(e.value)
    assert shard.name in msg and "record 1" in msg and "CRC mismatch" in msg
    with Store.open(store) as s:  # read-only: sees exactly what is on disk, no repair
        ds = s["fractal20220817_data"]
        assert ds.num_episodes == 1 and ds.num_frames == FRACTAL_LENGTHS[0]
        for key in ds.keys:
            assert ds.array(key).shape[0] == FRACTAL_LENGTHS[0], key


def test_truncated_shard_mid_record_and_at_record_boundary(sources, tmp_path):
    d = _copy(sources["fractal20220817_data"][0], tmp_path)
    shard = sorted(d.glob("*.tfrecord-*"))[1]
    raw = shard.read_bytes()
    shard.write_bytes(raw[: len(raw) - 100])
    with pytest.raises(LpsError, match=r"record 1 .*truncated"):
        ingest_oxe(d, tmp_path / "a.zarr", progress=False)
    first_len = int.from_bytes(raw[:8], "little") + 16
    shard.write_bytes(raw[:first_len])  # a whole record is missing
    with pytest.raises(LpsError, match="truncated shard: 1 records, dataset_info.json says 2"):
        ingest_oxe(d, tmp_path / "b.zarr", progress=False)


def test_not_a_tfds_directory(sources, tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(LpsError, match="not a TFDS dataset directory"):
        ingest_oxe(tmp_path / "empty", tmp_path / "s.zarr", progress=False)
    parent = sources["taco_play"][0].parent  # <name>/ instead of <name>/<version>/
    with pytest.raises(LpsError, match="did you mean .*0.1.0"):
        open_tfds_dir(parent)
    with pytest.raises(LpsError, match="no such directory"):
        open_tfds_dir(tmp_path / "missing")
    assert not (tmp_path / "s.zarr").exists()  # nothing written for a bad source


def test_unknown_layout_lists_keys_and_generic_fallback(sources, tmp_path):
    feats = fx.fractal_features()
    rec, orig = fx.fractal_episode(feats, 5, 0)
    d = fx.write_tfds_dataset(tmp_path / "src", "my_robot_data", feats, [rec])
    with pytest.raises(LpsError) as e:
        ingest_oxe(d, tmp_path / "s.zarr", progress=False)
    assert "no standardization" in str(e.value) and "observation/image Image[256, 320, 3]" in str(e.value)
    assert "action/world_vector Tensor[3] float32" in str(e.value)
    r = ingest_oxe(
        d, tmp_path / "s.zarr", image_key="observation/image",
        action_keys=["action/world_vector", "action/gripper_closedness_action"], progress=False,
    )
    assert r.episodes_added == 1
    with Store.open(tmp_path / "s.zarr") as s:
        ds = s["my_robot_data"]
        assert ds.spec.action_space.kind == "raw" and ds.spec.provenance["standardization"] == "generic"
        assert ds.spec.action_space.names == [f"action/world_vector[{i}]" for i in range(3)] + ["action/gripper_closedness_action"]
        np.testing.assert_allclose(ds.read("action")[:, :3], orig["action/world_vector"], atol=1e-7)
        assert ds.episode_meta(0)["language"] == "pick coke can"
    with pytest.raises(LpsError, match="not a step key"):
        ingest_oxe(d, tmp_path / "t.zarr", image_key="observation/image", action_keys=["action/nope"], progress=False)
    with pytest.raises(LpsError, match="is not an 8-bit image"):
        ingest_oxe(d, tmp_path / "t.zarr", image_key="action/world_vector", action_keys=["action/world_vector"], progress=False)
    # a known standardization applied to a dataset with other keys names the missing key
    with pytest.raises(LpsError, match="rgb_static"):
        ingest_oxe(d, tmp_path / "t.zarr", standardize="taco_play", progress=False)


def test_tensorflow_reader_needs_tensorflow(sources, tmp_path):
    pytest.importorskip("tensorflow_datasets")
    try:
        import tensorflow  # noqa: F401
    except ImportError:
        with pytest.raises(LpsError, match="needs TensorFlow"):
            ingest_oxe(sources["kuka"][0], tmp_path / "s.zarr", reader="tensorflow", progress=False)
    else:  # with TensorFlow installed both readers give the same store
        r = ingest_oxe(sources["kuka"][0], tmp_path / "s.zarr", reader="tensorflow", progress=False)
        assert r.episodes_added == 2


def test_gripper_helpers():
    np.testing.assert_array_equal(oxe.rel_to_abs_gripper(np.array([0, 0, 1, 0, -1, 0])), [1, 1, 0, 0, 1, 1])
    np.testing.assert_array_equal(oxe.rel_to_abs_gripper(np.array([0, -1, 0, 1])), [0, 1, 1, 0])
    np.testing.assert_array_equal(oxe.rel_to_abs_gripper(np.zeros(3)), [1, 1, 1])
    np.testing.assert_array_equal(oxe.binarize_gripper(np.array([1, 0.6, 0.3, 0, 0.5, 1])), [1, 0, 0, 0, 1, 1])
    assert oxe.decode_language_table_instruction(np.array([104, 105, 0, 0])) == "hi"


# ------------------------------------------------------------------------ CLI
def test_cli_ingest_oxe_and_one_line_errors(sources, tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    runner = CliRunner()
    d, _ = sources["taco_play"]
    res = runner.invoke(app, ["ingest", "oxe", "--data-dir", str(d), "--store", str(tmp_path / "s.zarr"),
                              "--min-len", "6", "--image-size", "16", "--camera-name", "primary=agentview",
                              "--camera-name", "wrist=robot0_eye_in_hand", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "taco_play: 2 episode(s) added" in res.output and "dropped 1 episode(s) shorter than 6 steps" in res.output
    with Store.open(tmp_path / "s.zarr") as s:
        ds = s["taco_play"]
        assert ds.spec.image_size == (16, 16) and ds.spec.cameras == ["agentview", "robot0_eye_in_hand"]
        assert ds.read("image_robot0_eye_in_hand").shape == (14, 16, 16, 3)
    res = runner.invoke(app, ["ingest", "oxe", "--data-dir", str(d), "--store", str(tmp_path / "u.zarr"),
                              "--camera-name", "front=agentview"])
    assert res.exit_code == 1 and "cannot rename camera 'front'" in res.output
    res = runner.invoke(app, ["ingest", "oxe", "--data-dir", str(tmp_path), "--store", str(tmp_path / "t.zarr")])
    assert res.exit_code == 1
    assert "not a TFDS dataset directory" in res.output and "Traceback" not in res.output


def test_manifests_name_ingestable_oxe_datasets_and_valid_options():
    """The -real / -mix manifests use the store names the ingest gives, and the ingest
    commands documented in their header use options that exist."""
    import inspect
    import re

    import yaml

    from cli.oxe_cmds import ingest_oxe_cmd

    root = Path(__file__).resolve().parents[2] / "manifests"
    options = {p.default.param_decls[0] for p in inspect.signature(ingest_oxe_cmd).parameters.values()}
    for name in ("real", "mix"):
        text = (root / f"{name}.yaml").read_text()
        cfg = yaml.safe_load(text)
        assert set(cfg) == {"name", "store", "preset", "data"}
        oxe_names = [e["dataset"] for e in cfg["data"]["pretrain"] if oxe.find_layout(e["dataset"])]
        assert sorted(oxe_names) == ["bridge", "fractal20220817_data", "kuka", "taco_play"]
        command = re.search(r"lps ingest oxe(.*?)\n#\s+done", text, re.S).group(1)
        used = set(re.findall(r"(--[a-z-]+)", command))
        assert used and used <= options, used - options


def test_column_decoding_equals_tfds_per_step_decoding(sources):
    """The vectorized decode gives exactly what tfds' public per-step decode gives."""
    for name in ("fractal20220817_data", "taco_play", "language_table", "bridge", "kuka"):
        d, _ = sources[name]
        src = open_tfds_dir(d)
        layout = oxe.find_layout(src.name)
        fast = oxe.Decoder(src, oxe.resolve_cameras(src, layout), (32, 32))
        slow = oxe.Decoder(src, oxe.resolve_cameras(src, layout), (32, 32), fast=False)
        raw = next(oxe.iter_records(src))
        a, b = fast.decode(raw.record, "x"), slow.decode(raw.record, "x")
        assert fast.fast, name  # no silent fallback
        assert a.length == b.length and set(a.steps) == set(b.steps), name
        for key in b.steps:
            va, vb = a.steps[key], b.steps[key]
            if isinstance(vb, list):
                assert list(va) == vb, (name, key)
            else:
                assert va.dtype == vb.dtype and va.shape == vb.shape, (name, key, va.dtype, vb.dtype, va.shape, vb.shape)
                np.testing.assert_array_equal(va, vb, err_msg=f"{name} {key}")
        assert set(a.episode) == set(b.episode), name
        for key in b.episode:
            assert np.asarray(a.episode[key]).tolist() == np.asarray(b.episode[key]).tolist(), (name, key)
