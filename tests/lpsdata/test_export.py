"""`lps export robomimic`: a file robomimic's own ``SequenceDataset`` loads with its default
settings (``load_next_obs=True``, ``filter_by_attribute`` train/valid, the stock Lift low-dim
observation keys with ``object``), on episodes the test records in the simulator itself.

robomimic 0.3.0 installs here with ``pip install --no-deps robomimic==0.3.0`` (its declared
dependencies pull torchvision, which pulls another torch); ``SequenceDataset`` and its config
import neither torchvision nor mujoco_py, so nothing is stubbed."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from lpsdata.export import export_robomimic, valid_split
from lpsdata.schema import Episode
from lpsdata.store import Store
from tests.factories import make_episode, make_spec

pytest.importorskip("robosuite")
runner = CliRunner()
LENGTHS = (10, 7, 9)


@pytest.fixture(scope="module")
def lift_store(tmp_path_factory):
    """Three short Lift episodes with random actions; robosuite's own ``object-state`` recorded
    live at every step (what robomimic datasets call ``object``)."""
    from lpsdata.sim import make_env
    from lpsdata.sources.robosuite import sim_dataset_spec

    path = tmp_path_factory.mktemp("robomimic") / "lift.zarr"
    env = make_env("Panda", "Lift", cameras=("agentview",), image_size=16, seed=0)
    live = []
    try:
        spec = sim_dataset_spec(env, "lift", "robosuite")
        with Store.open(path, mode="a", create=True) as s:
            ds = s.create_dataset(spec)
            for i, T in enumerate(LENGTHS):
                rng = np.random.default_rng(i)
                obs = env.reset(seed=i)
                imgs, prop, states, objs, acts = [], [], [], [], []
                for _ in range(T):
                    imgs.append(obs["image_agentview"])
                    prop.append(obs["proprio"])
                    states.append(env.get_state())
                    objs.append(np.asarray(env.raw_obs["object-state"], np.float64))
                    a = rng.uniform(-1, 1, 7).astype(np.float32)
                    obs, _, _, _ = env.step(a)
                    acts.append(a)
                ds.append_episode(Episode(
                    source_id=f"lift-{i}", images={"agentview": np.stack(imgs)}, action=np.stack(acts),
                    proprio=np.stack(prop), extras={"state": np.stack(states)}, success=False, seed=i,
                ))
                live.append(np.stack(objs))
    finally:
        env.close()
    return path, live


def test_valid_split_is_deterministic_and_spread():
    assert valid_split(10) == [9]
    assert valid_split(20) == [9, 19]
    assert valid_split(3) == [2] and valid_split(1) == [] and valid_split(5, 0.0) == []
    assert valid_split(4, 0.5) == [1, 3]
    assert valid_split(100) == valid_split(100) and len(valid_split(100)) == 10


@pytest.mark.sim
def test_export_has_next_obs_masks_and_object(lift_store, tmp_path):
    path, live = lift_store
    out = tmp_path / "lift.hdf5"
    r = runner.invoke(app, ["export", "robomimic", str(path), "--dataset", "lift", "--out", str(out), "--no-model-file"])
    assert r.exit_code == 0, r.output
    assert "3 demos (2 train, 1 valid), 26 frames" in r.output
    with h5py.File(out) as f:
        assert [x.decode() for x in f["mask/train"][:]] == ["demo_0", "demo_1"]
        assert [x.decode() for x in f["mask/valid"][:]] == ["demo_2"]
        for i, T in enumerate(LENGTHS):
            g = f[f"data/demo_{i}"]
            keys = {"agentview_image", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"}
            assert set(g["obs"]) == keys and set(g["next_obs"]) == keys
            # object: recomputed from the stored states = what robosuite observed live
            np.testing.assert_allclose(g["obs/object"][:], live[i], rtol=0, atol=1e-12)
            assert g["obs/object"].shape == (T, 10)
            for k in keys:
                np.testing.assert_array_equal(g["next_obs"][k][: T - 1], g["obs"][k][1:], err_msg=k)
                np.testing.assert_array_equal(g["next_obs"][k][T - 1], g["obs"][k][T - 1], err_msg=k)
            assert g["dones"][-1] == 1 and g.attrs["num_samples"] == T


@pytest.mark.sim
def test_robomimic_sequence_dataset_loads_the_export_with_its_defaults(lift_store, tmp_path):
    pytest.importorskip("robomimic")  # pip install --no-deps robomimic==0.3.0
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.config import config_factory
    from robomimic.utils.dataset import SequenceDataset

    path, live = lift_store
    out = tmp_path / "lift.hdf5"
    export_robomimic(path, "lift", out, model_file=False)
    config = config_factory("bc")  # the stock low-dim observation keys, with "object"
    low_dim = list(config.observation.modalities.obs.low_dim)
    assert "object" in low_dim
    # initialize_obs_utils_with_config would also check the image encoder classes, which live in
    # robomimic.models (torchvision): the modality spec alone is what the dataset needs
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": low_dim, "rgb": ["agentview_image"]}})
    for split, demos in (("train", (0, 1)), ("valid", (2,))):
        ds = SequenceDataset(
            hdf5_path=str(out), obs_keys=low_dim + ["agentview_image"], dataset_keys=config.train.dataset_keys,
            hdf5_cache_mode=config.train.hdf5_cache_mode, filter_by_attribute=split,
        )  # load_next_obs, frame_stack, seq_length, padding: SequenceDataset's own defaults
        assert ds.load_next_obs and len(ds) == sum(LENGTHS[i] for i in demos)
        item = ds[1]
        d = demos[0]
        np.testing.assert_allclose(item["obs"]["object"][0], live[d][1])
        np.testing.assert_allclose(item["next_obs"]["object"][0], live[d][2])
        assert item["obs"]["agentview_image"].shape == (1, 16, 16, 3)  # HWC uint8 until robomimic's process_obs
        assert item["obs"]["agentview_image"].dtype == np.uint8
        assert item["actions"].shape == (1, 7)
    seq = SequenceDataset(hdf5_path=str(out), obs_keys=low_dim, dataset_keys=("actions",), seq_length=10,
                          hdf5_cache_mode="low_dim", filter_by_attribute="train")  # BC-RNN's windows
    assert seq[0]["obs"]["object"].shape == (10, 10)


def test_export_without_states_has_no_object_and_says_so(tmp_path):
    spec = make_spec("plain", proprio_dim=9)
    spec.provenance = {"proprio_names": [f"p{i}" for i in range(9)]}
    store = tmp_path / "s.zarr"
    with Store.open(store, mode="a", create=True) as s:
        ds = s.create_dataset(spec)
        for i in range(2):
            ds.append_episode(make_episode(spec, 5, index=i))
    out = tmp_path / "plain.hdf5"
    r = export_robomimic(store, "plain", out, model_file=False)
    assert r["object"] is False and "no 'object' observation" in r["notes"][0]
    with h5py.File(out) as f:
        assert "object" not in f["data/demo_0/obs"] and set(f["data/demo_0/next_obs"]) == set(f["data/demo_0/obs"])
        assert [x.decode() for x in f["mask/valid"][:]] == ["demo_1"]
    assert not Path(str(out) + ".tmp").exists()


@pytest.mark.sim
def test_states_of_another_model_give_no_object_and_a_note(lift_store, tmp_path):
    path, _ = lift_store
    other = tmp_path / "other.zarr"
    with Store.open(path) as s, Store.open(other, mode="a", create=True) as o:
        spec = s["lift"].spec
        spec.extras = {"state": {"shape": [40], "dtype": "float64"}}  # e.g. an older robosuite's states
        ds = o.create_dataset(spec)
        for i in range(2):
            ep = s["lift"].episode(i)
            ds.append_episode(Episode(
                source_id=f"o{i}", images={"agentview": ep["image_agentview"]}, action=ep["action"], proprio=ep["proprio"],
                extras={"state": np.zeros((len(ep["action"]), 40))},
            ))
    r = export_robomimic(other, "lift", tmp_path / "o.hdf5", model_file=False)
    assert r["object"] is False and "stored states have 40 values" in r["notes"][0]
