"""The store: round trips, validation, torn writes, kills, idempotent re-ingest, index."""

from __future__ import annotations

import errno
import hashlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import zarr

from lpsdata.errors import LpsError
from lpsdata.schema import array_dir
from lpsdata.store import Store
from tests.factories import make_episode, make_spec, make_store

ROOT = Path(__file__).resolve().parents[2]


def test_round_trip_two_datasets_different_sizes(tmp_path):
    a = make_spec("a", cameras=("agentview", "wrist"), image_size=16, action_dim=7, proprio_dim=3)
    b = make_spec("b", cameras=("front",), image_size=(24, 32), action_dim=2, embodiment="UR5e")
    path = make_store(tmp_path / "s.zarr", {"a": (a, [5, 7]), "b": (b, [4, 4, 6])})
    s = Store.open(path)
    assert s.dataset_names == ["a", "b"]
    da, db = s["a"], s["b"]
    assert (da.num_episodes, da.num_frames) == (2, 12)
    assert (db.num_episodes, db.num_frames) == (3, 14)
    ep = da.episode(1)
    ref = make_episode(a, 7, index=1)
    np.testing.assert_array_equal(ep["image_wrist"], ref.images["wrist"])
    np.testing.assert_array_equal(ep["action"], ref.action)
    np.testing.assert_array_equal(ep["proprio"], ref.proprio)
    assert ep["is_first"].tolist() == [True] + [False] * 6
    assert ep["is_last"].tolist() == [False] * 6 + [True]
    assert db.read("image_front").shape == (14, 24, 32, 3)
    assert db.read("action").shape == (14, 2)
    assert db.spec.embodiment == "UR5e" and db.spec.image_size == (24, 32)
    meta = db.episode_meta(2)
    assert meta == {"source_id": "b-2", "success": True, "seed": 2, "language": "lift the cube", "info": {"made_by": "tests.factories"}}


def test_append_refuses_mismatched_episode_naming_the_key(tmp_path):
    spec = make_spec("a", image_size=16, action_dim=7)
    path = make_store(tmp_path / "s.zarr", {"a": (spec, [5])})
    with Store.open(path, "a") as s:
        ds = s["a"]
        bad = make_episode(make_spec("a", image_size=16, action_dim=6), 5, index=9)
        with pytest.raises(LpsError, match="'action' has shape"):
            ds.append_episode(bad)
        bad = make_episode(spec, 5, index=9)
        bad.images["agentview"] = bad.images["agentview"].astype(np.float32)
        with pytest.raises(LpsError, match="'image_agentview' has dtype float32"):
            ds.append_episode(bad)
        bad = make_episode(spec, 5, index=9)
        bad.images["wrist"] = bad.images["agentview"]
        with pytest.raises(LpsError, match="'image_wrist' is not in the dataset"):
            ds.append_episode(bad)
        bad = make_episode(spec, 5, index=9)
        bad.action[2, 1] = np.nan
        with pytest.raises(LpsError, match="NaN"):
            ds.append_episode(bad)
        assert ds.num_frames == 5 and all(ds.array(k).shape[0] == 5 for k in ds.keys)


def test_create_dataset_checks_compatibility(tmp_path):
    path = make_store(tmp_path / "s.zarr", {"a": (make_spec("a", image_size=16), [3])})
    with Store.open(path, "a") as s:
        with pytest.raises(LpsError, match="image_size"):
            s.create_dataset(make_spec("a", image_size=32))
        assert s.create_dataset(make_spec("a", image_size=16)).num_episodes == 1


def test_reingest_same_source_id_adds_nothing(tmp_path):
    spec = make_spec("a")
    path = make_store(tmp_path / "s.zarr", {"a": (spec, [4, 5])})
    with Store.open(path, "a") as s:
        assert s["a"].append_episode(make_episode(spec, 5, index=1)) is False
        assert s["a"].num_episodes == 2
    with Store.open(path, "a") as s:  # also after reopening
        assert s["a"].append_episode(make_episode(spec, 4, index=0)) is False
        assert s["a"].append_episode(make_episode(spec, 6, index=2)) is True
        assert s["a"].num_frames == 15


def test_torn_write_is_repaired_on_open(tmp_path):
    spec = make_spec("a")
    path = make_store(tmp_path / "s.zarr", {"a": (spec, [4, 5])})
    with Store.open(path, "a") as s:
        ds = s["a"]
        # simulate a crash after the arrays grew but before the commit record
        for key in ds.keys:
            a = ds.array(key)
            a.resize((a.shape[0] + 7, *a.shape[1:]))
        m = ds.group["meta"]["source_id"]
        m.resize((3,))
    reader = Store.open(path)  # readers see only committed episodes
    assert reader["a"].num_frames == 9
    with Store.open(path, "a") as s:
        ds = s["a"]
        assert sorted(s.repaired)[0].startswith("a/data/")
        assert all(ds.array(k).shape[0] == 9 for k in ds.keys)
        assert ds.group["meta"]["source_id"].shape == (2,)
        assert ds.append_episode(make_episode(spec, 3, index=2))
        assert ds.num_frames == 12
        np.testing.assert_array_equal(ds.episode(2)["action"], make_episode(spec, 3, index=2).action)


KILL_SCRIPT = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    sys.path.insert(0, {root!r})
    from lpsdata.store import Store
    from tests.factories import make_episode, make_spec
    spec = make_spec("a", image_size=64)
    with Store.open({path!r}, "a", create=True) as s:
        ds = s.create_dataset(spec)
        for i in range(10_000):
            ds.append_episode(make_episode(spec, 40, index=i))
            print(i, flush=True)
    """
)


@pytest.mark.parametrize("delay", [0.9, 1.7])
def test_sigkill_during_append_leaves_a_valid_store(tmp_path, delay):
    path = tmp_path / "s.zarr"
    root = str(Path(__file__).resolve().parents[2])
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT.format(root=root, path=str(path))], stdout=subprocess.PIPE)
    # wait for the first committed episode, then kill somewhere inside a later append
    assert proc.stdout.readline()
    time.sleep(delay)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    spec = make_spec("a", image_size=64)
    with Store.open(path, "a") as s:
        ds = s["a"]
        n = ds.num_episodes
        assert n >= 1
        assert all(ds.array(k).shape[0] == ds.num_frames for k in ds.keys)
        for i in range(n):  # every committed episode reads back whole
            np.testing.assert_array_equal(ds.episode(i)["action"], make_episode(spec, 40, index=i).action)
        assert ds.append_episode(make_episode(spec, 40, index=n))
        assert not ds.append_episode(make_episode(spec, 40, index=0))
        assert len(s.index) == n + 1


def test_index_parquet_one_row_per_episode(tmp_path):
    path = make_store(tmp_path / "s.zarr", {"a": (make_spec("a"), [3, 4]), "b": (make_spec("b", embodiment="IIWA"), [5])})
    df = pl.read_parquet(path / "index.parquet")
    assert df.select("dataset", "episode", "start", "length").rows() == [("a", 0, 0, 3), ("a", 1, 3, 4), ("b", 0, 0, 5)]
    assert df["embodiment"].to_list() == ["Panda", "Panda", "IIWA"]
    # an index out of step (e.g. deleted) is rebuilt on open for writing
    (path / "index.parquet").unlink()
    Store.open(path, "a").close()
    assert len(pl.read_parquet(path / "index.parquet")) == 3


def test_open_errors(tmp_path):
    with pytest.raises(LpsError, match="no such store"):
        Store.open(tmp_path / "missing.zarr")
    (tmp_path / "plain").mkdir()
    with pytest.raises(LpsError, match="not an lps store"):
        Store.open(tmp_path / "plain")
    import zarr

    zarr.open_group(str(tmp_path / "foreign.zarr"), mode="w")
    with pytest.raises(LpsError, match="lps_format"):
        Store.open(tmp_path / "foreign.zarr")
    path = make_store(tmp_path / "s.zarr")
    with pytest.raises(LpsError, match="no dataset 'nope' \\(datasets: ds\\)"):
        Store.open(path)["nope"]


def test_one_writer_per_dataset(tmp_path):
    path = make_store(tmp_path / "s.zarr")
    with Store.open(path, "a") as s1:
        s1["ds"].append_episode(make_episode(s1["ds"].spec, 3, index=7))
        with Store.open(path, "a") as s2:
            with pytest.raises(LpsError, match="being written by another process"):
                s2["ds"].append_episode(make_episode(s2["ds"].spec, 3, index=8))


def test_append_episodes_batch_commits_all_and_skips_known_ids(tmp_path):
    spec = make_spec("a", image_size=8)
    path = make_store(tmp_path / "s.zarr", {"a": (spec, [4])})
    with Store.open(path, "a") as s:
        ds = s["a"]
        eps = [make_episode(spec, 3 + i, index=i) for i in range(4)]  # index 0 is stored already
        assert ds.append_episodes(eps + [make_episode(spec, 5, index=2)]) == 3
        assert ds.episode_ends.tolist() == [4, 8, 13, 19]
        for i in range(1, 4):
            np.testing.assert_array_equal(ds.episode(i)["action"], eps[i].action)
            assert ds.episode_meta(i)["source_id"] == f"a-{i}"
    df = pl.read_parquet(path / "index.parquet")
    assert df["length"].to_list() == [4, 4, 5, 6] and df["source_id"].to_list() == ["a-0", "a-1", "a-2", "a-3"]


WRITER_SCRIPT = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {root!r})
    from lpsdata.store import Store
    from tests.factories import make_episode, make_spec
    spec = make_spec({name!r}, image_size=16)
    with Store.open({path!r}, "a") as s:
        ds = s.create_dataset(spec)
        for i in range(25):
            ds.append_episode(make_episode(spec, 6, index=i))
    """
)


def test_two_processes_writing_two_datasets_keep_the_index_whole(tmp_path):
    path = make_store(tmp_path / "s.zarr", {"a": (make_spec("a", image_size=16), [3]), "b": (make_spec("b", image_size=16), [3])})
    root = str(Path(__file__).resolve().parents[2])
    procs = [subprocess.Popen([sys.executable, "-c", WRITER_SCRIPT.format(root=root, name=n, path=str(path))],
                              stderr=subprocess.PIPE, text=True) for n in ("a", "b")]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err[-2000:]
    df = pl.read_parquet(path / "index.parquet")
    assert df.group_by("dataset").len().sort("dataset").rows() == [("a", 25), ("b", 25)]
    with Store.open(path, "a") as s:  # and it is in step: nothing to repair or rebuild
        assert s.repaired == [] and len(s.index) == 50


# ----------------------------------------------------------------------- derived arrays (flow)
def file_digests(path: Path) -> dict[str, str]:
    """sha256 of every file of a store: the bytes, not only the values."""
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.rglob("*")) if p.is_file()}


def test_derived_array_operations_create_write_grow_and_delete(tmp_path):
    spec = make_spec("a", image_size=8)
    path = make_store(tmp_path / "s.zarr", {"a": (spec, [20, 14])})
    rows = np.random.default_rng(0).normal(size=(34, 8, 8, 2)).astype(np.float16)
    with Store.open(path, mode="a") as s:
        ds = s["a"]
        a = ds.create_frame_array("flow_agentview", (8, 8, 2), "float16")
        assert a.shape == (34, 8, 8, 2) and a.chunks == (16, 8, 8, 2)
        flags = ds.create_episode_array("flow_done_agentview", "bool", False)
        assert flags.shape == (2,) and not flags[:].any()
        # created once: asking again returns the array as it is
        assert ds.create_frame_array("flow_agentview", (8, 8, 2), "float16").shape == (34, 8, 8, 2)
        ds.frame_writer("flow_agentview")[0:34] = rows
        ds.frame_writer("flow_done_agentview", group="meta")[0:2] = np.ones(2, bool)
        assert ds.create_episode_array("flow_done_agentview", "bool", False)[:].all()
        ds.append_episode(make_episode(spec, 9, index=2))
        ds.resize_array("flow_agentview", ds.num_frames)
        ds.resize_array("flow_done_agentview", ds.num_episodes, group="meta")
    with Store.open(path) as s:
        ds = s["a"]
        assert ds.array("flow_agentview").shape == (43, 8, 8, 2)
        np.testing.assert_array_equal(ds.read("flow_agentview", 0, 34), rows)
        # the chunk files are zarr's own: zarr reads the same rows, and fill past them
        z = zarr.open_array(str(array_dir(path, "a", "flow_agentview")), mode="r")
        np.testing.assert_array_equal(z[:34], rows)
        assert ds.meta("flow_done_agentview").tolist() == [True, True, False]
    with Store.open(path, mode="a") as s:
        s["a"].delete_array("flow_agentview")
        s["a"].delete_array("flow_done_agentview")
    with Store.open(path) as s:
        assert not s["a"].has("flow_agentview") and "flow_done_agentview" not in s["a"].group["meta"]
        assert s["a"].num_episodes == 3 and s["a"].keys == sorted(spec.array_shapes())


def test_store_operations_refused_write_nothing(tmp_path):
    path = make_store(tmp_path / "s.zarr", {"a": (make_spec("a", image_size=8), [20, 14])})
    with Store.open(path, mode="a") as s:
        s["a"].create_frame_array("flow_agentview", (8, 8, 2), "float16")
    before = file_digests(path)

    def operations(ds):
        return [
            lambda: ds.create_frame_array("flow_wrist", (8, 8, 2), "float16"),
            lambda: ds.create_episode_array("flow_done_agentview", "bool", False),
            lambda: ds.resize_array("flow_agentview", 99),
            lambda: ds.frame_writer("flow_agentview"),
            lambda: ds.delete_array("flow_agentview"),
            lambda: ds.rebuild_episode_ends(),
        ]

    with Store.open(path) as s:
        for op in operations(s["a"]):
            with pytest.raises(LpsError, match="store is open read-only"):
                op()
    with Store.open(path, mode="a") as s1, Store.open(path, mode="a") as s2:
        s1["a"].frame_writer("flow_agentview")  # s1 is the dataset's writer now
        for op in operations(s2["a"]):
            with pytest.raises(LpsError, match="dataset 'a' is being written by another process"):
                op()
        with pytest.raises(LpsError, match=r"dataset 'a' has no array data/flow_wrist"):
            s1["a"].resize_array("flow_wrist", 5)
        with pytest.raises(LpsError, match=r"dataset 'a' has no array meta/flow_done_agentview"):
            s1["a"].frame_writer("flow_done_agentview", group="meta")
    assert file_digests(path) == before


FAILED_WRITE = textwrap.dedent("""
    import resource, signal, sys
    import numpy as np
    from lpsdata.store import Store
    path, limit = sys.argv[1], int(sys.argv[2])
    rows = np.load(sys.argv[3])
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG, like ENOSPC
    with Store.open(path, mode="a") as s:
        w = s["a"].frame_writer("flow_agentview")
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        try:
            w[0:32] = rows
        except OSError as e:
            print(e.errno)
            sys.exit(3)
""")


def test_failed_frame_write_leaves_each_chunk_as_it_was_or_whole(tmp_path):
    """A write of two chunks that fails on the second (a full disk): the first is replaced whole,
    the second keeps its old rows, and no temporary file is left."""
    path = make_store(tmp_path / "s.zarr", {"a": (make_spec("a", image_size=8), [20, 14])})
    old = np.ones((34, 8, 8, 2), np.float16)
    with Store.open(path, mode="a") as s:
        s["a"].create_frame_array("flow_agentview", (8, 8, 2), "float16")
        s["a"].frame_writer("flow_agentview")[0:34] = old
    new = np.concatenate([np.zeros((16, 8, 8, 2)), np.random.default_rng(0).normal(size=(16, 8, 8, 2))]).astype(np.float16)
    np.save(tmp_path / "rows.npy", new)
    chunks = array_dir(path, "a", "flow_agentview") / "c"
    assert (chunks / "1/0/0/0").stat().st_size < 1_000  # ones compress well; the noise chunk does not fit
    res = subprocess.run([sys.executable, "-c", FAILED_WRITE, str(path), "1000", str(tmp_path / "rows.npy")],
                         check=False, cwd=ROOT, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert res.returncode == 3 and res.stdout.strip() == str(errno.EFBIG), res.stderr
    assert not list(path.rglob("*.tmp"))
    with Store.open(path) as s:
        got = s["a"].read("flow_agentview", 0, 34)
    np.testing.assert_array_equal(got[:16], new[:16])  # chunk 0: the new rows, whole
    np.testing.assert_array_equal(got[16:], old[16:])  # chunk 1 and 2: as they were
