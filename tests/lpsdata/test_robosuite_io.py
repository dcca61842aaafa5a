"""`lps ingest robosuite` (robomimic layout and robosuite demo.hdf5) and `lps export robomimic`,
on files the tests write themselves."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from lpsdata.errors import LpsError
from lpsdata.schema import ActionSpace, DatasetSpec
from lpsdata.store import Store
from tests.factories import make_episode, textured_image

pytest.importorskip("robosuite")


def write_robomimic(path: Path, lengths=(6, 9), size=16, cams=("agentview", "robot0_eye_in_hand"),
                    robot="Panda", states=True) -> dict:
    """A robomimic-layout file; images are stored bottom-up as robosuite renders them.
    Returns the upright images and actions written, per demo."""
    written = {}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({
            "env_name": "Lift", "type": 1,
            "env_kwargs": {"robots": [robot], "control_freq": 20, "reward_shaping": False, "camera_names": list(cams)},
        })
        total = 0
        for d, T in enumerate(lengths):
            g = data.create_group(f"demo_{d}")
            obs = g.create_group("obs")
            rng = np.random.default_rng(d)
            upright = {}
            for c, cam in enumerate(cams):
                base = textured_image(size, size + T, seed=10 * d + c)
                up = np.stack([base[:, t : t + size] for t in range(T)])
                upright[cam] = up
                obs.create_dataset(f"{cam}_image", data=up[:, ::-1])
            obs.create_dataset("robot0_eef_pos", data=rng.normal(size=(T, 3)))
            obs.create_dataset("robot0_eef_quat", data=rng.normal(size=(T, 4)))
            obs.create_dataset("robot0_gripper_qpos", data=rng.normal(size=(T, 2)))
            actions = rng.uniform(-1, 1, (T, 7))
            g.create_dataset("actions", data=actions)
            rewards = np.zeros(T)
            rewards[-1] = 1.0
            g.create_dataset("rewards", data=rewards)
            dones = np.zeros(T, np.int64)
            dones[-1] = 1
            g.create_dataset("dones", data=dones)
            if states:
                g.create_dataset("states", data=rng.normal(size=(T, 32)))
            g.attrs["num_samples"] = T
            total += T
            written[f"demo_{d}"] = {"images": upright, "actions": actions}
        data.attrs["total"] = total
    return written


def test_ingest_robomimic_layout(tmp_path):
    from lpsdata.sources.robosuite import ingest_robosuite

    f = tmp_path / "low.hdf5"
    written = write_robomimic(f)
    store = tmp_path / "s.zarr"
    r = ingest_robosuite(f, store, progress=False)
    assert (r.dataset, r.episodes_added, r.episodes_existing, r.frames_added) == ("Lift_Panda", 2, 0, 15)
    with Store.open(store) as s:
        ds = s["Lift_Panda"]
        assert ds.spec.source == "robomimic" and ds.spec.cameras == ["agentview", "robot0_eye_in_hand"]
        assert ds.spec.image_size == (16, 16) and ds.spec.proprio_dim == 9
        assert ds.spec.provenance["env"]["robot"] == "Panda" and ds.spec.provenance["layout"] == "robomimic"
        for i, d in enumerate(("demo_0", "demo_1")):
            ep = ds.episode(i)
            np.testing.assert_array_equal(ep["image_agentview"], written[d]["images"]["agentview"])  # flipped upright
            np.testing.assert_allclose(ep["action"], written[d]["actions"].astype(np.float32))
            assert ep["state"].shape == (len(ep["action"]), 32) and ep["state"].dtype == np.float64
            assert ds.episode_meta(i)["success"] is True and ep["is_terminal"][-1]
    again = ingest_robosuite(f, store, progress=False)  # idempotent
    assert again.episodes_added == 0 and again.episodes_existing == 2
    r2 = ingest_robosuite(f, store, dataset="small", cameras=["agentview"], image_size=8, progress=False)
    with Store.open(store) as s:
        assert s["small"].spec.image_size == (8, 8) and s["small"].keys.count("image_agentview") == 1
    assert r2.episodes_added == 2


def test_ingest_errors_name_the_key_and_leave_store_unchanged(tmp_path):
    from lpsdata.sources.robosuite import ingest_robosuite

    store = tmp_path / "s.zarr"
    bad = tmp_path / "bad.hdf5"
    write_robomimic(bad)
    with h5py.File(bad, "a") as f:
        del f["data/demo_1/actions"]
    with pytest.raises(LpsError, match=r"missing key 'data/demo_1/actions'"):
        ingest_robosuite(bad, store, progress=False)
    assert not store.exists()  # the first demo was fine, yet nothing was written

    cam = tmp_path / "cam.hdf5"
    write_robomimic(cam, cams=("agentview",))
    with pytest.raises(LpsError, match="camera 'birdview' is not in the file.*agentview"):
        ingest_robosuite(cam, store, cameras=["birdview"], progress=False)

    foreign = tmp_path / "foreign.hdf5"
    with h5py.File(foreign, "w") as f:
        f.create_dataset("images", data=np.zeros((2, 4, 4, 3), np.uint8))
    with pytest.raises(LpsError, match="missing key 'data'"):
        ingest_robosuite(foreign, store, progress=False)

    truncated = tmp_path / "trunc.hdf5"
    write_robomimic(truncated, lengths=(40,), size=32)
    raw = truncated.read_bytes()
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(LpsError, match="trunc.hdf5"):
        ingest_robosuite(truncated, store, progress=False)

    with pytest.raises(LpsError, match="no such file"):
        ingest_robosuite(tmp_path / "nope.hdf5", store, progress=False)
    assert not store.exists()


def _robomimic_spec(name="exp") -> DatasetSpec:
    from lpsdata.sim import ACTION_NAMES, proprio_names

    return DatasetSpec(
        name=name, source="robosuite", embodiment="Panda", task="Lift", fps=20.0,
        cameras=["agentview"], image_size=(16, 16), action_space=ActionSpace(7, list(ACTION_NAMES), "eef_delta"),
        proprio_dim=9, extras={"state": {"shape": [32], "dtype": "float64"}},
        provenance={"proprio_names": proprio_names(2)},
    )


def test_export_ingest_round_trip(tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    spec = _robomimic_spec()
    src = tmp_path / "src.zarr"
    with Store.open(src, mode="a", create=True) as s:
        ds = s.create_dataset(spec)
        for i, T in enumerate((7, 5)):
            ep = make_episode(spec, T, index=i)
            ep.extras = {"state": np.random.default_rng(i).normal(size=(T, 32))}
            ep.action = np.random.default_rng(i).uniform(-1, 1, (T, 7)).astype(np.float32)
            ep.is_terminal = np.arange(T) == T - 1
            ds.append_episode(ep)
    out = tmp_path / "exp.hdf5"
    runner = CliRunner()
    r = runner.invoke(app, ["export", "robomimic", "--store", str(src), "--dataset", "exp", "--out", str(out), "--no-model-file"])
    assert r.exit_code == 0, r.output
    with h5py.File(out) as f:
        assert sorted(f["data"].keys()) == ["demo_0", "demo_1"]
        assert set(f["data/demo_0"].keys()) == {"obs", "next_obs", "actions", "rewards", "dones", "states"}
        assert sorted(f["mask"].keys()) == ["train", "valid"]
        assert f["data/demo_0/obs/agentview_image"].shape == (7, 16, 16, 3)
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == "Lift"
    r = runner.invoke(app, ["export", "robomimic", "--store", str(src), "--dataset", "exp", "--out", str(out), "--no-model-file"])
    assert r.exit_code == 1 and "exists" in r.output
    back = tmp_path / "back.zarr"
    r = runner.invoke(app, ["ingest", "robosuite", str(out), "--store", str(back), "--dataset", "back", "-q"])
    assert r.exit_code == 0, r.output
    with Store.open(src) as a, Store.open(back) as b:
        for i in range(2):
            ea, eb = a["exp"].episode(i), b["back"].episode(i)
            for key in ("image_agentview", "action", "reward", "proprio", "state", "is_terminal"):
                np.testing.assert_array_equal(ea[key], eb[key], err_msg=key)
        assert b["back"].spec.embodiment == "Panda"


@pytest.mark.sim
def test_ingest_robosuite_demo_hdf5_replays_states(tmp_path):
    """A demo.hdf5 written by robosuite's own DataCollectionWrapper and gather script."""
    from robosuite.scripts.collect_human_demonstrations import gather_demonstrations_as_hdf5
    from robosuite.wrappers import DataCollectionWrapper

    from lpsdata.experts import make_expert
    from lpsdata.sim import make_env
    from lpsdata.sources.robosuite import ingest_robosuite

    # seed 7: a cube size other than the default model's, so the recorded model_file matters
    env = make_env("Panda", "Lift", cameras=("agentview",), image_size=32, seed=7)
    raw_dir = tmp_path / "raw"
    wrapped = DataCollectionWrapper(env.raw, str(raw_dir))
    wrapped.reset()
    expert = make_expert(env, np.random.default_rng(0))
    expert.reset()
    actions, seen = [], []
    while not expert.done and len(actions) < 200:
        a = expert.act()
        seen.append(env.observe()["image_agentview"])  # what the recording env shows at t
        wrapped.step(a)
        actions.append(a)
    assert env.success()
    wrapped.close()
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    gather_demonstrations_as_hdf5(str(raw_dir), str(out_dir), json.dumps({"robots": "Panda", "control_freq": 20}))
    demo = out_dir / "demo.hdf5"
    with h5py.File(demo) as f:
        states = f["data/demo_1/states"][:]
    env.close()
    store = tmp_path / "s.zarr"
    r = ingest_robosuite(demo, store, cameras=["agentview"], image_size=32, progress=False)
    assert r.episodes_added == 1
    with Store.open(store) as s:
        ds = s["Lift_Panda"]
        assert ds.spec.provenance["layout"] == "demo.hdf5"
        ep = ds.episode(0)
        T = len(actions)
        assert ep["image_agentview"].shape == (T, 32, 32, 3) and ep["image_agentview"].std() > 5
        np.testing.assert_allclose(ep["action"], np.asarray(actions, np.float32), atol=1e-6)
        np.testing.assert_array_equal(ep["state"], states)
        np.testing.assert_array_equal(ep["image_agentview"], np.stack(seen))  # same model, same frames
        assert ds.episode_meta(0)["success"] is True and ep["reward"][-1] == 1.0
        assert ds.spec.provenance["env"]["robot"] == "Panda"
