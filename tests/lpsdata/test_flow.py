"""Flow methods against known motion, the compute stage (resume, growth, settings), flow show."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from cli.main import app
from lpsdata import viz
from lpsdata.errors import LpsError
from lpsdata.flow import (
    METHODS,
    compute_flow,
    decode_flow,
    encode_flow,
    episode_flow,
    flow_done,
    get_method,
    method_names,
    read_flow,
    require_flow_done,
    resize_flow,
)
from lpsdata.loader import MixtureEntry, WindowDataset
from lpsdata.store import Store
from tests.factories import make_episode, make_spec, make_store, natural_image

ROOT = Path(__file__).resolve().parents[2]
# tvl1 joins wherever OpenCV's contrib module is installed (elsewhere test_method_errors checks
# its one-line error)
FAST_METHODS = ["dis-ultrafast", "dis-fast", "dis-medium", "dis-fine", "farneback"] + (
    ["tvl1"] if METHODS["tvl1"].available() is None else []
)


def moved_pair(size: int, affine: np.ndarray, seed: int = 0, pad: int = 24):
    """Two frames of one larger image: the second is the first moved by ``affine`` (2x3, frame-1
    pixel -> frame-2 pixel). Both are sampled the same way; returns (f1, f2, exact flow)."""
    big = natural_image(size + 2 * pad, size + 2 * pad, seed)
    to_big = np.array([[1, 0, pad], [0, 1, pad], [0, 0, 1.0]])
    M = np.vstack([affine, [0, 0, 1]])
    flags = cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP
    f1 = cv2.warpAffine(big, to_big[:2], (size, size), flags=flags)
    f2 = cv2.warpAffine(big, (to_big @ np.linalg.inv(M))[:2], (size, size), flags=flags)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    X = np.stack([xx, yy, np.ones_like(xx)], -1)
    return f1, f2, (X @ affine.T - X[..., :2]).astype(np.float32)


def similarity(size: int, deg: float, scale: float, tx: float, ty: float) -> np.ndarray:
    c = size / 2
    th = np.deg2rad(deg)
    A = np.array([[scale * np.cos(th), -scale * np.sin(th), 0], [scale * np.sin(th), scale * np.cos(th), 0]])
    A[:, 2] = np.array([c, c]) - A[:, :2] @ [c, c] + [tx, ty]
    return A


# End-point error bounds (px) for ~3 px of motion at 64 px (rotation 2 deg, scale 2%, subpixel
# shift), away from a 6 px border where content enters. Measured: dis-fast 0.03, farneback 0.07,
# dis-ultrafast 0.08, dis-medium 0.10 (benchmarks/flow_accuracy.py has the full table). The bound
# is ~2.5x the measurement, well under the 0.5 px at which a flow field starts to point wrong
# locally, and under 10% of the motion: a sign or axis mix-up gives an EPE of ~3-6 px.
EPE_BOUND = {"dis-ultrafast": 0.25, "dis-fast": 0.2, "dis-medium": 0.25, "dis-fine": 0.2, "farneback": 0.25, "tvl1": 0.25}


@pytest.mark.parametrize("method", FAST_METHODS)
def test_known_motion_direction_and_epe(method):
    fn = get_method(method)
    A = similarity(64, deg=2.0, scale=1.02, tx=2.3, ty=-1.4)
    f1, f2, gt = moved_pair(64, A, seed=3)
    flow = fn(f1, f2)
    assert flow.shape == (64, 64, 2) and flow.dtype == np.float32
    b = 6
    err = np.linalg.norm(flow - gt, axis=-1)[b:-b, b:-b]
    assert err.mean() < EPE_BOUND[method], err.mean()
    # direction: mean vector and per-pixel angles agree with the truth
    m, g = flow[b:-b, b:-b].reshape(-1, 2).mean(0), gt[b:-b, b:-b].reshape(-1, 2).mean(0)
    assert m @ g / (np.linalg.norm(m) * np.linalg.norm(g)) > 0.99
    assert np.sign(m[0]) == 1 and np.sign(m[1]) == -1  # right and up
    cos = (flow * gt).sum(-1) / (np.linalg.norm(flow, axis=-1) * np.linalg.norm(gt, axis=-1) + 1e-9)
    assert np.median(cos[b:-b, b:-b]) > 0.99


@pytest.mark.parametrize("method", FAST_METHODS)
def test_constant_image_gives_zero_flow(method):
    fn = get_method(method)
    c = np.full((48, 48, 3), 97, np.uint8)
    assert np.abs(fn(c, c)).max() < 1e-3
    img = natural_image(48, 48, 1)
    same = np.abs(fn(img, img))  # identical textured frames: no motion (Farneback wobbles at corners)
    assert same.mean() < 0.01 and same.max() < 0.25


def test_episode_flow_contract_and_gray_input():
    frames = np.stack([np.roll(natural_image(40, 40, 2), t, axis=1) for t in range(5)])
    out = episode_flow(frames, "dis-medium")
    assert out.shape == (5, 40, 40, 2) and out.dtype == np.float32
    assert np.all(out[-1] == 0)
    assert abs(np.median(out[:-1, 8:-8, 8:-8, 0]) - 1.0) < 0.1  # rolled right by 1 px per frame
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames])
    # by name, a fresh OpenCV object per episode: the result depends on the frames only
    np.testing.assert_array_equal(episode_flow(gray, "dis-medium"), out)
    np.testing.assert_array_equal(episode_flow(frames, get_method("dis-medium")), out)


def test_method_errors():
    with pytest.raises(LpsError, match="unknown flow method 'nope'"):
        get_method("nope")
    with pytest.raises(LpsError, match="no parameter"):
        get_method("farneback", bogus=1)
    if not hasattr(cv2, "optflow"):
        with pytest.raises(LpsError, match="opencv-contrib-python"):
            get_method("tvl1")
    with pytest.raises(LpsError, match="too small"):
        get_method("dis-medium")(np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.uint8))
    assert {"dis-ultrafast", "dis-fast", "dis-medium", "dis-fine", "farneback", "tvl1"} <= set(method_names())


@pytest.mark.parametrize("dtype,bound", [("float16", 2.0**-11 * 40), ("int16", 1 / 128 + 1e-6)])
def test_quantization_error_is_bounded(dtype, bound):
    flow = np.random.default_rng(0).uniform(-40, 40, (6, 16, 16, 2)).astype(np.float32)
    raw = encode_flow(flow, dtype)
    assert raw.dtype == np.dtype(dtype)
    scale = 1.0 if dtype == "float16" else 1 / 64
    back = decode_flow(raw, {"dtype": dtype, "scale": scale})
    assert back.dtype == np.float32
    assert np.abs(back - flow).max() <= bound


def test_resize_flow_rescales_vectors():
    flow = np.zeros((3, 84, 126, 2), np.float32)
    flow[..., 0], flow[..., 1] = 6.3, -4.2  # a uniform motion in 84x126 px
    small = resize_flow(flow, (64, 64))
    assert small.shape == (3, 64, 64, 2)
    np.testing.assert_allclose(small[..., 0], 6.3 * 64 / 126, rtol=1e-5)
    np.testing.assert_allclose(small[..., 1], -4.2 * 64 / 84, rtol=1e-5)
    np.testing.assert_allclose(resize_flow(flow[0], (168, 252))[..., 0], 12.6, rtol=1e-5)


# ---------------------------------------------------------------------------------- the stage
def _flow_arrays(path: Path) -> dict[str, np.ndarray]:
    with Store.open(path) as s:
        return {f"{ds.name}/{k}": ds.read(k) for ds in s.datasets() for k in ds.keys if k.startswith("flow_")}


def test_compute_writes_flow_records_settings_and_skips_done(tmp_path, capsys):
    spec = make_spec("ds", cameras=("agentview", "wrist"), image_size=24)
    path = make_store(tmp_path / "s.zarr", {"ds": (spec, [7, 5, 9])})
    reps = compute_flow(path, progress=False)
    assert [(r.camera, r.episodes_computed, r.frames_computed) for r in reps] == [("agentview", 3, 21), ("wrist", 3, 21)]
    with Store.open(path) as s:
        ds = s["ds"]
        attrs = ds.attrs["flow"]["agentview"]
        assert attrs["method"] == "dis-medium" and attrs["dtype"] == "float16" and attrs["params"]["finest_scale"] == 1
        assert ds.array("flow_agentview").dtype == np.float16
        assert flow_done(ds, "agentview").all() and flow_done(ds, "wrist").all()
        for i in range(ds.num_episodes):
            start, stop = ds.episode_bounds(i)
            f = read_flow(ds, "agentview", start, stop)
            expect = episode_flow(ds.read("image_agentview", start, stop), "dis-medium")
            np.testing.assert_allclose(f, expect, atol=2.0**-11 * np.abs(expect).max() + 1e-6)
            assert np.all(f[-1] == 0)
            # factory frames slide left by one pixel per frame
            assert abs(np.median(f[:-1, 6:-6, 6:-6, 0]) + 1.0) < 0.15
    again = compute_flow(path, progress=False)
    assert all(r.episodes_computed == 0 and r.episodes_skipped == 3 for r in again)
    capsys.readouterr()
    compute_flow(path, progress=True)  # nothing to compute: no empty progress bar
    assert "flow dis-medium" not in capsys.readouterr().err
    # whole flow is only read: it does not take the dataset's lock, which another experiment
    # checking the same store may hold at that moment
    with Store.open(path, "a") as other:
        other["ds"].set_attrs(note="held")
        held = compute_flow(path, progress=False)
        assert all(r.episodes_computed == 0 and r.episodes_skipped == 3 for r in held)
    with Store.open(path, "a") as other:
        other["ds"].append_episode(make_episode(spec, 4, index=3))
        with pytest.raises(LpsError, match="dataset 'ds' is being written by another process"):
            compute_flow(path, progress=False)  # now there is an episode to compute


def test_dataset_growth_computes_only_new_episodes(tmp_path):
    spec = make_spec("ds", image_size=20)
    path = make_store(tmp_path / "s.zarr", {"ds": (spec, [6, 8])})
    compute_flow(path, progress=False)
    with Store.open(path, mode="a") as s:
        for i in (2, 3):
            s["ds"].append_episode(make_episode(spec, 5 + i, index=i))
    rep = compute_flow(path, progress=False)[0]
    assert (rep.episodes_computed, rep.episodes_skipped, rep.frames_computed) == (2, 2, 15)
    fresh = make_store(tmp_path / "fresh.zarr", {"ds": (spec, [6, 8, 7, 8])})
    compute_flow(fresh, progress=False)
    a, b = _flow_arrays(path), _flow_arrays(fresh)
    assert a["ds/flow_agentview"].shape == (29, 20, 20, 2)
    np.testing.assert_array_equal(a["ds/flow_agentview"], b["ds/flow_agentview"])


def test_other_method_needs_overwrite_and_int16_reads_as_pixels(tmp_path):
    path = make_store(tmp_path / "s.zarr", {"ds": (make_spec("ds", image_size=20), [6, 5])})
    compute_flow(path, progress=False)
    with pytest.raises(LpsError, match="--overwrite"):
        compute_flow(path, method="farneback", progress=False)
    with pytest.raises(LpsError, match="--overwrite"):
        compute_flow(path, dtype="int16", progress=False)
    rep = compute_flow(path, method="farneback", dtype="int16", overwrite=True, progress=False)[0]
    assert rep.episodes_computed == 2
    with Store.open(path) as s:
        ds = s["ds"]
        assert ds.attrs["flow"]["agentview"]["method"] == "farneback"
        assert ds.array("flow_agentview").dtype == np.int16
        f = read_flow(ds, "agentview", 0, 6)
        expect = episode_flow(ds.read("image_agentview", 0, 6), "farneback")
        assert np.abs(f - expect).max() <= 1 / 128 + 1e-6


def test_read_flow_refuses_uncomputed_episodes(tmp_path):
    spec = make_spec("ds", image_size=20)
    path = make_store(tmp_path / "s.zarr", {"ds": (spec, [6, 5])})
    compute_flow(path, progress=False)
    with Store.open(path, mode="a") as s:
        s["ds"].append_episode(make_episode(spec, 4, index=2))
    with Store.open(path) as s:
        ds = s["ds"]
        assert read_flow(ds, "agentview", 0, 11).shape == (11, 20, 20, 2)
        with pytest.raises(LpsError, match=r"episode\(s\) \[2\]"):
            read_flow(ds, "agentview", 8, 13)


def test_half_written_episode_is_recomputed(tmp_path):
    """Rows written but the flag not set (a kill between the two) must not count as done."""
    path = make_store(tmp_path / "s.zarr", {"ds": (make_spec("ds", image_size=20), [6, 7, 5])})
    ref = make_store(tmp_path / "ref.zarr", {"ds": (make_spec("ds", image_size=20), [6, 7, 5])})
    compute_flow(ref, progress=False)
    compute_flow(path, progress=False)
    with Store.open(path, mode="a") as s:
        ds = s["ds"]
        ds.array("flow_agentview")[6:10] = 99.0  # a torn episode 1
        ds.group["meta/flow_done_agentview"][1] = False
    rep = compute_flow(path, progress=False)[0]
    assert (rep.episodes_computed, rep.episodes_skipped) == (1, 2)
    np.testing.assert_array_equal(_flow_arrays(path)["ds/flow_agentview"], _flow_arrays(ref)["ds/flow_agentview"])


def test_sigkill_mid_run_resumes_to_identical_arrays(tmp_path):
    spec = make_spec("ds", image_size=64)
    lengths = [30] * 30
    path = make_store(tmp_path / "s.zarr", {"ds": (spec, lengths)})
    ref = tmp_path / "ref.zarr"
    shutil.copytree(path, ref)
    compute_flow(ref, method="farneback", progress=False)

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "cli.main", "flow", "compute", "--store", str(path), "-m", "farneback", "-q"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    flags_path = path / "datasets/ds/meta/flow_done_agentview"
    n_done, deadline = 0, time.time() + 60
    try:
        while time.time() < deadline and proc.poll() is None:
            if (flags_path / "zarr.json").exists():
                try:
                    n_done = int(np.asarray(zarr.open_array(zarr.storage.LocalStore(flags_path, read_only=True))[:]).sum())
                except Exception:  # caught between a chunk's rename and its metadata: poll again
                    n_done = 0
                if n_done >= 3:
                    break
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    with Store.open(path) as s:
        done = flow_done(s["ds"], "agentview")
    assert 3 <= done.sum() < len(lengths), "the kill did not land mid-run"

    rep = compute_flow(path, method="farneback", progress=False)[0]
    assert rep.episodes_skipped == done.sum() and rep.episodes_computed == len(lengths) - done.sum()
    a, b = _flow_arrays(path), _flow_arrays(ref)
    np.testing.assert_array_equal(a["ds/flow_agentview"], b["ds/flow_agentview"])
    with Store.open(path) as s:
        assert flow_done(s["ds"], "agentview").all()


def test_two_workers_give_the_same_arrays(tmp_path):
    spec = make_spec("ds", image_size=24)
    one = make_store(tmp_path / "one.zarr", {"ds": (spec, [6, 9, 4, 7])})
    two = make_store(tmp_path / "two.zarr", {"ds": (spec, [6, 9, 4, 7])})
    compute_flow(one, workers=1, progress=False)
    compute_flow(two, workers=2, progress=False)
    np.testing.assert_array_equal(_flow_arrays(one)["ds/flow_agentview"], _flow_arrays(two)["ds/flow_agentview"])


# ---------------------------------------------------------------------------------- CLI
@pytest.fixture
def cli_store(tmp_path):
    return make_store(
        tmp_path / "s.zarr",
        {
            "ds": (make_spec("ds", cameras=("agentview", "wrist"), image_size=24), [6, 5]),
            "noimg": (make_spec("noimg", cameras=(), image_size=24), [4]),
        },
    )


@pytest.mark.parametrize(
    "args,message",
    [
        (["--dataset", "noimg"], "dataset 'noimg' has no images"),
        (["--dataset", "ds", "--camera", "top"], "dataset 'ds' has no camera 'top' (cameras: agentview, wrist)"),
        (["--dataset", "ds", "--method", "raft9"], "unknown flow method 'raft9'"),
        (["--dataset", "missing"], "no dataset 'missing'"),
    ],
)
def test_cli_errors_are_one_line_and_write_nothing(cli_store, args, message):
    r = CliRunner().invoke(app, ["flow", "compute", "--store", str(cli_store), "-q", *args])
    assert r.exit_code == 1
    out = r.output.strip()
    assert out.count("\n") == 0 and message in out, out
    with Store.open(cli_store) as s:
        assert not any(k.startswith("flow_") for k in s["ds"].keys)


def test_cli_compute_then_show_png_and_mp4(cli_store, tmp_path):
    r = CliRunner().invoke(app, ["flow", "compute", "--store", str(cli_store), "-d", "ds", "-c", "wrist", "-q"])
    assert r.exit_code == 0, r.output
    assert "ds/wrist: 2 episodes (11 frames) computed" in r.output
    png, mp4 = tmp_path / "out/f.png", tmp_path / "f.mp4"
    r = CliRunner().invoke(app, ["flow", "show", "--store", str(cli_store), "-d", "ds", "-e", "0", "-c", "wrist", "--out", str(png)])
    assert r.exit_code == 0 and "stored dis-medium" in r.output, r.output
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 2 * 24 and img.shape[1] > 6 * 24
    # agentview has no stored flow: computed on the fly, nothing written
    r = CliRunner().invoke(app, ["flow", "show", "--store", str(cli_store), "-d", "ds", "-e", "1", "--out", str(mp4)])
    assert r.exit_code == 0 and "computed dis-medium" in r.output, r.output
    cap = cv2.VideoCapture(str(mp4))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5
    cap.release()
    r = CliRunner().invoke(app, ["flow", "show", "--store", str(cli_store), "-d", "ds", "-e", "0", "--out", str(tmp_path / "x.txt")])
    assert r.exit_code == 1 and "--out must end in" in r.output


# ---------------------------------------------------------------------------------- viz
def test_color_wheel_coding():
    zero = viz.flow_to_color(np.zeros((2, 2, 2)), max_flow=1.0)
    assert np.all(zero == 255)  # no motion is white
    dirs = np.array([[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]])
    right, down, left, up = viz.flow_to_color(dirs, max_flow=1.0)[0].astype(int)
    assert right[0] == 255 and right[1] < 60  # red
    assert down[0] > 200 and down[1] > 150 and down[2] < 30  # orange-yellow
    assert left[2] == 255 and left[0] < 30  # cyan-blue
    assert up[2] == 255 and 50 < up[0] < 150 and up[1] < 30  # blue-violet
    half = viz.flow_to_color(np.array([[[0.5, 0.0]]]), max_flow=1.0)[0, 0]
    assert half[0] == 255 and 100 < half[1] < 200  # half length: half saturation
    legend = viz.flow_legend(96, max_flow=2.5)
    assert legend.shape[1] == 96 and legend.shape[0] > 96 and legend.dtype == np.uint8


def test_write_video_mp4_gif_and_bad_suffix(tmp_path):
    frames = np.stack([np.full((33, 47, 3), 10 * t, np.uint8) for t in range(6)])  # odd sizes
    mp4 = viz.write_video(frames, tmp_path / "v.mp4", fps=5)
    cap = cv2.VideoCapture(str(mp4))
    ok, first = cap.read()
    assert ok and first.shape == (34, 48, 3) and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    cap.release()
    from PIL import Image

    gif = viz.write_video(frames, tmp_path / "v.gif", fps=5)
    assert Image.open(gif).n_frames == 6
    with pytest.raises(LpsError, match="must end in"):
        viz.write_video(frames, tmp_path / "v.webm", fps=5)
    assert not list(tmp_path.glob(".*tmp*"))


def hinted_command(error: LpsError) -> list[str]:
    """The ``lps ...`` command an error tells the user to run, as argv without ``lps``."""
    m = re.search(r"run `(lps [^`]+)`", str(error))
    assert m, str(error)
    argv = shlex.split(m.group(1))
    assert argv[:3] == ["lps", "flow", "compute"]
    return argv[1:]


def test_missing_flow_errors_name_a_command_that_computes_it(tmp_path):
    """Every check for missing flow (the flow stage's reads, the loader; the world model calls the
    same check) names one command, and that command runs and makes the check pass."""
    spec = make_spec("ds", cameras=("agentview", "wrist"), image_size=20)
    path = make_store(tmp_path / "my store.zarr", {"ds": (spec, [6, 5])})  # a path the shell must quote
    entry = MixtureEntry(str(path), "ds")
    errors = []
    with Store.open(path) as s:
        for check in (lambda: require_flow_done(s["ds"], "agentview"), lambda: read_flow(s["ds"], "agentview")):
            with pytest.raises(LpsError) as e:
                check()
            errors.append(e.value)
    with pytest.raises(LpsError, match="has no array 'flow_agentview'") as e:
        WindowDataset([entry], ["flow_agentview"], window=4)
    errors.append(e.value)
    commands = [hinted_command(e) for e in errors]
    assert commands[0] == ["flow", "compute", "--store", str(path), "--dataset", "ds", "--camera", "agentview"]
    assert all(c == commands[0] for c in commands)
    res = CliRunner().invoke(app, [*commands[0], "-q"])
    assert res.exit_code == 0 and "ds/agentview: 2 episodes (11 frames) computed" in res.output, res.output
    with Store.open(path) as s:
        require_flow_done(s["ds"], "agentview")
        assert read_flow(s["ds"], "agentview").shape == (11, 20, 20, 2)
    assert len(WindowDataset([entry], ["flow_agentview"], window=4)) > 0

    with Store.open(path, mode="a") as s:  # the dataset grows: its new episode has no flow yet
        s["ds"].append_episode(make_episode(spec, 7, index=2))
    with pytest.raises(LpsError, match=r"not computed for 1 of 3 episodes \(episode\(s\) \[2\]\)") as e:
        WindowDataset([entry], ["flow_agentview"], window=4)
    assert hinted_command(e.value) == commands[0]
    res = CliRunner().invoke(app, [*commands[0], "-q"])
    assert res.exit_code == 0 and "1 episodes (7 frames) computed, 2 already done" in res.output, res.output
    assert len(WindowDataset([entry], ["flow_agentview"], window=4)) > 0
    with Store.open(path) as s:  # episodes are checked as asked, and must exist
        require_flow_done(s["ds"], "agentview", [0, 2])
        with pytest.raises(LpsError, match="dataset 'ds' has 3 episodes; episode 3 does not exist"):
            require_flow_done(s["ds"], "agentview", [3])
        with pytest.raises(LpsError, match="camera 'wrist'"):
            require_flow_done(s["ds"], "wrist", [])
