"""Adversarial cases on the data side: races, damaged commit records and chunks, bad source
files, names, paths, a full disk, absurd sizes. Each case checks the one-line error (or the
outcome) and, where data is involved, that the store's checksums (every array, read with zarr
itself) are the same before and after."""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import re
import shutil
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from cli.main import app
from lpsdata.chunks import FrameReader
from lpsdata.doctor import check_store
from lpsdata.errors import LpsError
from lpsdata.schema import MAX_IMAGE_SIZE, MAX_NAME_LEN, Episode, array_dir
from lpsdata.sources.oxe import ingest_oxe
from lpsdata.sources.robosuite import collect_robosuite, ingest_robosuite
from lpsdata.sources.tfrecord import frame_record, masked_crc32c
from lpsdata.sources.video import VideoConfig, ingest_video
from lpsdata.store import Store
from tests import oxe_fixtures as fx
from tests.factories import make_episode, make_spec, make_store
from tests.lpsdata.test_robosuite_io import write_robomimic
from tests.media_factories import write_bag, write_video

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]


def digests(path: Path) -> dict[str, str]:
    """sha256 of every array of every dataset (values as zarr reads them), and the dataset list."""
    out = {}
    for meta in sorted(Path(path, "datasets").glob("*/*/*/zarr.json")):
        key = str(meta.parent.relative_to(path))
        a = zarr.open_array(str(meta.parent), mode="r")
        vals = a[:]
        raw = json.dumps([str(v) for v in vals]).encode() if vals.dtype.kind in "OTU" else vals.tobytes()
        out[key] = hashlib.sha256(raw).hexdigest()[:16]
    return out


def one_line(res) -> str:
    """The error of a CLI run: exit 1, one line, no traceback."""
    assert res.exit_code == 1, res.output
    err = res.output.strip().splitlines()
    assert len(err) >= 1 and err[-1].startswith("error: ") and "Traceback" not in res.output, res.output
    return err[-1]


def two_datasets(path: Path) -> Path:
    """Dataset ``a``: 5 episodes of 11 frames; ``b``: 2 episodes."""
    with Store.open(path, mode="a", create=True) as s:
        for name, lengths in (("a", [11] * 5), ("b", [7, 9])):
            spec = make_spec(name)
            s.create_dataset(spec).append_episodes([make_episode(spec, n, index=i) for i, n in enumerate(lengths)])
    return path


# ----------------------------------------------------------------------- 1. concurrent creators
def _create_and_append(path: str, i: int, barrier, out) -> None:
    try:
        barrier.wait()
        with Store.open(path, mode="a", create=True) as s:
            spec = make_spec(f"d{i}")
            ds = s.create_dataset(spec)
            out.put((i, ds.append_episodes([make_episode(spec, 5, index=k) for k in range(2)])))
    except BaseException as e:  # reported to the parent
        out.put((i, repr(e)))


def test_concurrent_creators_make_one_store_holding_everyones_data(tmp_path):
    # spawn, not fork: a child forked after this process started polars' thread pool can hang
    ctx = mp.get_context("spawn")
    n = 8  # the sweep broke 3 of 8 races
    for trial in range(1):
        path = tmp_path / f"race{trial}.zarr"
        barrier, out = ctx.Barrier(n), ctx.Queue()
        procs = [ctx.Process(target=_create_and_append, args=(str(path), i, barrier, out)) for i in range(n)]
        for p in procs:
            p.start()
        results = dict(out.get(timeout=180) for _ in procs)
        for p in procs:
            p.join(30)
        assert results == {i: 2 for i in range(n)}  # every creator appended its episodes
        with Store.open(path) as s:
            assert s.dataset_names == sorted(f"d{i}" for i in range(n))
            assert all(s[f"d{i}"].num_episodes == 2 for i in range(n)) and len(s.index) == 2 * n
        assert not [p for p in tmp_path.iterdir() if "creating" in p.name]  # no temporary left


# ----------------------------------------------------------------------- 2. damaged episode_ends
@pytest.mark.parametrize("damage, says", [
    (lambda e: e.__setitem__(1, 0), "not increasing"),  # the sweep's case: episode_ends[1] = 0
    (lambda e: e.__setitem__(4, 10_000), "per-frame arrays hold 55"),  # past the arrays
    (lambda e: e.__setitem__(2, 30), "no is_last flag"),  # increasing, but not an episode end
])
def test_damaged_episode_ends_is_refused_never_truncated_and_doctor_repairs_it(tmp_path, damage, says):
    path = two_datasets(tmp_path / "s.zarr")
    before = digests(path)
    ends = zarr.open_array(str(path / "datasets/a/meta/episode_ends"), mode="r+")
    damage(ends)
    for mode in ("r", "a"):  # reading it, and writing to another dataset of the store
        with pytest.raises(LpsError, match=rf"dataset 'a': meta/episode_ends is damaged \(.*{says}.*lps doctor .* --repair"):
            s = Store.open(path, mode=mode)
            s["a"].num_episodes
    assert zarr.open_array(str(path / "datasets/a/data/action"), mode="r").shape[0] == 55  # nothing truncated
    msg = one_line(runner.invoke(app, ["info", "--store", str(path)]))
    assert "lps doctor" in msg
    res = runner.invoke(app, ["doctor", "--store", str(path)])
    assert res.exit_code == 1 and "a/meta/episode_ends: damaged commit record" in res.output
    res = runner.invoke(app, ["doctor", "--store", str(path), "--repair"])
    assert res.exit_code == 0, res.output
    assert "rebuilt from the is_first/is_last flags" in res.output
    assert digests(path) == before  # every episode back, bit for bit


def test_torn_write_past_the_commit_is_still_truncated(tmp_path):
    path = two_datasets(tmp_path / "s.zarr")
    before = digests(path)
    g = zarr.open_group(str(path / "datasets/a"), mode="r+")
    for _, a in g["data"].arrays():  # a kill after the arrays grew, before the commit
        a.resize((70, *a.shape[1:]))
    g["meta/episode_ends"].resize((6,))
    with Store.open(path, mode="a") as s:
        assert "a/meta/episode_ends: 6 -> 5" in s.repaired and s["a"].num_frames == 55
    assert digests(path) == before


# ----------------------------------------------------------------------- 3. missing / corrupt chunks
def test_missing_image_chunk_is_an_error_naming_the_file_not_black_frames(tmp_path):
    path = make_store(tmp_path / "s.zarr", {"a": (make_spec("a", image_size=24), [20, 20])})
    chunk = array_dir(path, "a", "image_agentview") / "c" / "1" / "0" / "0" / "0"
    chunk.unlink()
    with Store.open(path) as s:
        with pytest.raises(LpsError, match=rf"{chunk}: missing chunk"):
            s["a"].read("image_agentview")
    with pytest.raises(LpsError, match="missing chunk"):
        FrameReader(chunk.parents[4])[0:40]
    msg = one_line(runner.invoke(app, ["flow", "compute", "--store", str(path), "-q"]))
    assert str(chunk) in msg and "missing chunk" in msg
    res = runner.invoke(app, ["doctor", "--store", str(path)])
    assert res.exit_code == 1 and f"a/data/image_agentview chunk {chunk}: missing chunk (episode(s) 0, 1)" in res.output


def test_bit_flipped_chunk_is_one_line_naming_the_file(tmp_path):
    path = make_store(tmp_path / "s.zarr", {"a": (make_spec("a", image_size=24), [20, 20])})
    chunk = array_dir(path, "a", "image_agentview") / "c" / "0" / "0" / "0" / "0"
    raw = bytearray(chunk.read_bytes())
    raw[20:40] = bytes(20)  # blosc header and start of the payload
    chunk.write_bytes(bytes(raw))
    with Store.open(path) as s:
        with pytest.raises(LpsError, match=rf"{chunk}: corrupt chunk") as e:
            s["a"].episode(0)
    assert "\n" not in str(e.value) and "asyncio" not in str(e.value)
    res = runner.invoke(app, ["doctor", "--store", str(path), "--json"])
    found = json.loads(res.output[: res.output.rindex("}") + 1])["findings"]
    assert [(f["dataset"], f["array"], f["chunk"]) for f in found] == [("a", "data/image_agentview", str(chunk))]


def test_lost_flow_chunk_is_repaired_by_recomputing_it(tmp_path):
    from lpsdata.flow import compute_flow

    path = make_store(tmp_path / "s.zarr", {"a": (make_spec("a", image_size=24), [20, 14, 10])})
    compute_flow(path, camera="agentview", progress=False, workers=1)
    before = digests(path)
    (array_dir(path, "a", "flow_agentview") / "c" / "2" / "0" / "0" / "0").unlink()  # rows 32..47: episodes 1, 2
    report = check_store(path, repair=True)
    assert report.ok and "marked not computed" in report.findings[0].repaired
    with Store.open(path) as s:
        from lpsdata.flow import flow_done

        assert flow_done(s["a"], "agentview").tolist() == [True, False, False]
    compute_flow(path, camera="agentview", progress=False, workers=1)
    assert digests(path) == before


# ----------------------------------------------------------------------- 4. same basename, other file
def test_two_robomimic_files_with_one_name_are_two_sources_and_reruns_resume(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "y").mkdir()
    write_robomimic(tmp_path / "x" / "demo.hdf5", lengths=(6, 9))
    write_robomimic(tmp_path / "y" / "demo.hdf5", lengths=(5, 7))
    store = tmp_path / "s.zarr"
    assert ingest_robosuite(tmp_path / "x" / "demo.hdf5", store, dataset="d", progress=False).episodes_added == 2
    assert ingest_robosuite(tmp_path / "y" / "demo.hdf5", store, dataset="d", progress=False).episodes_added == 2
    before = digests(store)
    shutil.copy(tmp_path / "x" / "demo.hdf5", tmp_path / "moved.hdf5")  # the same file elsewhere
    r = ingest_robosuite(tmp_path / "moved.hdf5", store, dataset="d", progress=False)
    assert (r.episodes_added, r.episodes_existing) == (0, 2)
    assert digests(store) == before
    with Store.open(store) as s:
        assert list(s["d"].episode_lengths) == [6, 9, 5, 7]


def test_older_ids_without_a_digest_are_refused_not_guessed(tmp_path):
    write_robomimic(tmp_path / "demo.hdf5", lengths=(4, 5))
    store = tmp_path / "s.zarr"
    ingest_robosuite(tmp_path / "demo.hdf5", store, dataset="d", progress=False)
    ids = zarr.open_array(str(array_dir(store, "d", "source_id", group="meta")), mode="r+")
    ids[0:1] = np.array(["robomimic:demo.hdf5:demo_0"], dtype=object)  # the id lps wrote before: the file name only
    before = digests(store)
    with pytest.raises(LpsError, match="ingested by an older lps"):
        ingest_robosuite(tmp_path / "demo.hdf5", store, dataset="d", progress=False)
    assert digests(store) == before


# ----------------------------------------------------------------------- 10. robomimic validation
def _spoil(path: Path, how: str) -> None:
    with h5py.File(path, "r+") as f:
        g = f["data/demo_1"]
        if how == "nan_action":
            a = g["actions"][:]
            a[3, 2] = np.nan
            g["actions"][:] = a
        elif how == "inf_action":
            a = g["actions"][:]
            a[0, 0] = np.inf
            g["actions"][:] = a
        elif how == "nan_proprio":
            p = g["obs/robot0_eef_pos"][:]
            p[2, 1] = np.nan
            g["obs/robot0_eef_pos"][:] = p
        elif how == "wrong_proprio":
            del g["obs/robot0_eef_quat"]
            g["obs"].create_dataset("robot0_eef_quat", data=np.zeros((len(g["actions"]), 3)))
        elif how == "rewards_2d":
            T = len(g["actions"])
            del g["rewards"]
            g.create_dataset("rewards", data=np.zeros((T, 2)))
        elif how == "empty_demo":  # every key there, with 0 rows
            for key in list(g.keys()):
                del g[key]
            g.create_dataset("actions", data=np.zeros((0, 7)))
            g.create_dataset("rewards", data=np.zeros(0))
            g.create_dataset("dones", data=np.zeros(0))
            g.create_dataset("states", data=np.zeros((0, 32)))
            obs = g.create_group("obs")
            for cam in ("agentview", "robot0_eye_in_hand"):
                obs.create_dataset(f"{cam}_image", data=np.zeros((0, 16, 16, 3), np.uint8))
            for key, width in (("robot0_eef_pos", 3), ("robot0_eef_quat", 4), ("robot0_gripper_qpos", 2)):
                obs.create_dataset(key, data=np.zeros((0, width)))


@pytest.mark.parametrize("how, says", [
    ("nan_action", r"data/demo_1/actions' holds NaN or inf \(first at row 3\)"),
    ("inf_action", r"data/demo_1/actions' holds NaN or inf"),
    ("nan_proprio", r"data/demo_1/obs/robot0_eef_pos' holds NaN or inf"),
    ("wrong_proprio", r"data/demo_1/obs/robot0_eef_quat' has shape \(9, 3\), expected \(9, 4\)"),
    ("rewards_2d", r"data/demo_1/rewards' has shape \(9, 2\), expected \(9,\)"),
    ("empty_demo", r"data/demo_1' is an empty demo"),
])
def test_bad_robomimic_demo_is_refused_before_anything_is_written(tmp_path, how, says):
    f = tmp_path / "demo.hdf5"
    write_robomimic(f, lengths=(6, 9))
    _spoil(f, how)
    store = make_store(tmp_path / "s.zarr")
    before = digests(store)
    res = runner.invoke(app, ["ingest", "robosuite", str(f), "--store", str(store), "--dataset", "new", "-q"])
    msg = one_line(res)
    assert str(f) in msg and re.search(says, msg), msg
    assert digests(store) == before  # no dataset 'new', demo_0 not committed
    with Store.open(store) as s:
        assert "new" not in s


# ----------------------------------------------------------------------- 9. one bad file among good ones
def test_one_bad_video_among_good_ones_exits_1_unless_skip_bad(tmp_path):
    d = tmp_path / "videos"
    d.mkdir()
    write_video(d / "a.avi", n_frames=20, fps=20.0)
    (d / "b.mp4").write_bytes(np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    store = tmp_path / "s.zarr"
    base = ["ingest", "video", str(d), "--store", str(store), "--dataset", "v", "--episode-seconds", "0", "--no-progress"]
    msg = one_line(runner.invoke(app, base))
    assert "1 of 2 file(s) could not be ingested" in msg and "b.mp4" in msg and "--skip-bad" in msg
    before = digests(store)  # the good file is in: a re-run resumes
    res = runner.invoke(app, base + ["--skip-bad"])
    assert res.exit_code == 0 and "skipped 1 file(s)" in res.output and "b.mp4" in res.output
    assert "0 episode(s) added" in res.output and digests(store) == before


def test_one_bad_bag_among_good_ones_exits_1_unless_skip_bad(tmp_path):
    d = tmp_path / "bags"
    d.mkdir()
    write_bag(d / "a.bag", "ros1", n_frames=6)
    (d / "b.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    store = tmp_path / "s.zarr"
    base = ["ingest", "rosbag", str(d), "--store", str(store), "--dataset", "r", "--image-topic", "/cam_front/image_raw",
            "--no-progress"]  # the factory's front camera
    msg = one_line(runner.invoke(app, base))
    assert "b.mcap" in msg and "--skip-bad" in msg
    res = runner.invoke(app, base + ["--skip-bad"])
    assert res.exit_code == 0 and "skipped 1 file(s)" in res.output, res.output


# ----------------------------------------------------------------------- 11-13. names and paths
@pytest.mark.parametrize("name, says", [
    ("index", "reserved"),
    ("x" * 252, f"252 characters, at most {MAX_NAME_LEN}"),
    ("y" * 300, "300 characters"),
])
def test_reserved_and_overlong_dataset_names_are_one_line(tmp_path, name, says):
    video = write_video(tmp_path / "a.avi", n_frames=10, fps=10.0)
    res = runner.invoke(app, ["ingest", "video", str(video), "--store", str(tmp_path / "s.zarr"), "--dataset", name,
                              "--no-progress"])
    assert says in one_line(res)
    assert not (tmp_path / "s.zarr").exists()


def test_store_under_a_regular_file_is_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    video = write_video(tmp_path / "a.avi", n_frames=10, fps=10.0)
    res = runner.invoke(app, ["ingest", "video", str(video), "--store", str(tmp_path / "file" / "s.zarr"),
                              "--dataset", "v", "--no-progress"])
    assert "is a file, not a directory" in one_line(res)
    with pytest.raises(LpsError, match="is a file"):
        Store.open(tmp_path / "file" / "deeper" / "s.zarr", mode="a", create=True)


def test_overlong_camera_name_is_refused(tmp_path):
    with pytest.raises(LpsError, match="camera name"):  # flow_done_<camera> would pass 255 bytes
        make_spec("a", cameras=("c" * 250,))


# ----------------------------------------------------------------------- 16. disk full
FULL_DISK = textwrap.dedent("""
    import resource, signal, sys
    from lpsdata.errors import LpsError
    from lpsdata.store import Store
    from tests.factories import make_episode, make_spec
    path, limit, size = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG, like ENOSPC
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    try:
        with Store.open(path, mode="a") as s:
            spec = s["a"].spec
            s["a"].append_episode(make_episode(spec, 40, index=999))
    except LpsError as e:
        print(e)
        sys.exit(3)
""")


@pytest.mark.parametrize("image_size, limit, says", [
    (48, 20_000, "while appending to dataset 'a'"),  # a 48 px chunk is 110 kB: the frames do not fit
    (2, 4_096, "cannot write index.parquet"),  # the frames fit, the 7 kB index does not
])
def test_full_disk_is_one_line_and_leaves_no_temporary(tmp_path, image_size, limit, says):
    spec = make_spec("a", image_size=image_size, action_dim=1)
    path = tmp_path / "s.zarr"
    with Store.open(path, mode="a", create=True) as s:
        s.create_dataset(spec).append_episodes([make_episode(spec, 1, index=i) for i in range(400 if image_size == 2 else 3)])
    before = digests(path)
    res = subprocess.run([sys.executable, "-c", FULL_DISK, str(path), str(limit), str(image_size)], cwd=ROOT,
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert res.returncode == 3, res.stderr
    assert says in res.stdout and len(res.stdout.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert not list(path.rglob("*.tmp"))
    with Store.open(path, mode="a") as s:  # the store stays valid; a torn append is truncated
        n = s["a"].num_episodes
    if image_size == 48:
        assert n == 3 and digests(path) == before
    else:  # the episode was committed, only the index failed: it is rebuilt on open
        assert n == 401 and len(Store.open(path).index) == 401


# ----------------------------------------------------------------------- 17. OXE records
@pytest.fixture(scope="module")
def fractal(tmp_path_factory):
    root = tmp_path_factory.mktemp("oxe")
    feats = fx.fractal_features()
    return feats, [fx.fractal_episode(feats, n, i)[0] for i, n in enumerate([4, 5])], root


def test_oxe_record_with_absurd_length_field_is_one_line(tmp_path, fractal):
    feats, recs, root = fractal
    d = fx.write_tfds_dataset(root / "huge", "fractal20220817_data", feats, recs, [2])
    shard = next(d.glob("*.tfrecord-*"))
    raw = shard.read_bytes()
    second = len(frame_record(recs[0]))
    length = struct.pack("<Q", 2**40)
    shard.write_bytes(raw[:second] + length + struct.pack("<I", masked_crc32c(length)) + raw[second + 12 :])
    with pytest.raises(LpsError, match=rf"{shard}: record 1 .*says 1099511627776 data bytes"):
        ingest_oxe(d, tmp_path / "s.zarr", progress=False)
    with Store.open(tmp_path / "s.zarr") as s:  # the good record before it is committed, whole
        assert [s[n].num_episodes for n in s.dataset_names] == [1]


def test_empty_oxe_record_is_one_line_naming_shard_and_record(tmp_path, fractal):
    feats, recs, root = fractal
    d = fx.write_tfds_dataset(root / "empty", "fractal20220817_data", feats, [recs[0], b""], [2])
    shard = next(d.glob("*.tfrecord-*"))
    msg = one_line(runner.invoke(app, ["ingest", "oxe", "--data-dir", str(d), "--store", str(tmp_path / "s.zarr"),
                                       "--no-progress"]))
    assert f"{shard}: record 1: empty record" in msg


# ----------------------------------------------------------------------- 18. absurd image size
def test_absurd_image_size_is_refused_before_any_work(tmp_path, fractal):
    video = write_video(tmp_path / "a.avi", n_frames=10, fps=10.0)
    msg = one_line(runner.invoke(app, ["ingest", "video", str(video), "--store", str(tmp_path / "s.zarr"),
                                       "--dataset", "v", "--image-size", "100000", "--no-progress"]))
    assert f"from 1 to {MAX_IMAGE_SIZE} pixels" in msg
    feats, recs, root = fractal
    d = fx.write_tfds_dataset(root / "size", "fractal20220817_data", feats, recs, [2])
    with pytest.raises(LpsError, match="from 1 to 1024"):
        ingest_oxe(d, tmp_path / "s.zarr", image_size=100000, progress=False)
    with pytest.raises(LpsError, match="from 1 to 1024"):
        collect_robosuite(tmp_path / "s.zarr", image_size=100000, progress=False)
    with pytest.raises(LpsError, match="from 1 to 1024"):
        ingest_robosuite(tmp_path / "nope.hdf5", tmp_path / "s.zarr", image_size=5000)
    assert not (tmp_path / "s.zarr").exists()


# ----------------------------------------------------------------------- 19. resume keeps the index
def test_reopened_store_extends_the_index_it_read_instead_of_rebuilding(tmp_path):
    spec = make_spec("a", image_size=4, action_dim=1)
    path = make_store(tmp_path / "s.zarr", {"b": (make_spec("b", image_size=4), [3, 3])})
    with Store.open(path, mode="a") as s:
        s.create_dataset(spec).append_episodes([make_episode(spec, 2, index=k) for k in range(30)])
    with Store.open(path, mode="a") as s:
        assert s._index is not None and len(s._index["a"]) == 30  # read from index.parquet
        s["a"].append_episodes([make_episode(spec, 2, index=100 + k) for k in range(5)])
        rows = s.index
    fresh = Store.open(path)
    assert rows.equals(fresh.index) and len(rows) == 37
    assert fresh.index.filter(fresh.index["dataset"] == "a")["episode"].to_list() == list(range(35))


# ----------------------------------------------------------------------- beyond the sweep
def test_file_replaced_under_the_same_path_is_a_new_source(tmp_path):
    video = write_video(tmp_path / "a.avi", n_frames=20, fps=20.0)
    store = tmp_path / "s.zarr"
    cfg = dict(cfg=VideoConfig(episode_seconds=0))
    assert ingest_video([video], store, "v", **cfg).episodes_added == 1
    assert ingest_video([video], store, "v", **cfg).episodes_existing == 1  # same file: resumes
    write_video(video, n_frames=20, fps=20.0, size=(64, 80))  # another recording: same name, place and length
    assert ingest_video([video], store, "v", **cfg).episodes_added == 1


def test_ids_of_older_lps_still_resume(tmp_path):
    video = write_video(tmp_path / "a.avi", n_frames=20, fps=20.0)
    store = tmp_path / "s.zarr"
    assert ingest_video([video], store, "v", VideoConfig(episode_seconds=0)).episodes_added == 1
    with Store.open(store) as s:
        ep_meta = s["v"].episode_meta(0)
    # the episode as older lps stored it: the same id without the size
    alias = ep_meta["source_id"].replace(f"@{video.stat().st_size}", "")
    spec = Store.open(store)["v"].spec
    old = make_store(tmp_path / "old.zarr", {"v": (spec, [])})
    with Store.open(old, "a") as s:
        s["v"].append_episode(Episode(source_id=alias, images={"video": np.zeros((20, 84, 84, 3), np.uint8)}))
    rep = ingest_video([video], old, "v", VideoConfig(episode_seconds=0))
    assert (rep.episodes_added, rep.episodes_existing) == (0, 1)


def test_corrupt_meta_chunk_is_reported_by_doctor(tmp_path):
    path = two_datasets(tmp_path / "s.zarr")
    chunk = array_dir(path, "b", "source_id", group="meta") / "c" / "0"
    chunk.unlink()
    res = runner.invoke(app, ["doctor", "--store", str(path)])
    assert res.exit_code == 1 and f"b/meta/source_id chunk {chunk}: missing chunk" in res.output


def test_doctor_on_a_healthy_store_and_on_a_non_store(tmp_path):
    path = two_datasets(tmp_path / "s.zarr")
    res = runner.invoke(app, ["doctor", "--store", str(path)])
    assert res.exit_code == 0 and "ok: 2 dataset(s)" in res.output
    assert "no such store" in one_line(runner.invoke(app, ["doctor", "--store", str(tmp_path / "missing.zarr")]))


def test_damaged_array_metadata_is_one_line(tmp_path):
    path = two_datasets(tmp_path / "s.zarr")
    (path / "datasets/a/data/action/zarr.json").write_text('{"zarr_format": 3, "node_ty')
    msg = one_line(runner.invoke(app, ["info", "--store", str(path)]))
    assert "datasets/a/data/action" in msg or "dataset 'a'" in msg
