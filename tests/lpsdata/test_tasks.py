"""The paper's four Robomimic tasks in the env factory: PickPlaceCan, NutAssemblySquare and the
bimanual TwoArmTransport beside Lift (real simulator, 16 px images, a few steps), their scripted
experts, and the 14-D bimanual action through the store, the loader and the robomimic export."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("robosuite")

from lpsdata.errors import LpsError  # noqa: E402
from lpsdata.store import Store  # noqa: E402

pytestmark = pytest.mark.sim

TRANSPORT_CAMS = ("agentview", "shouldercamera0", "shouldercamera1", "robot0_eye_in_hand", "robot1_eye_in_hand")


@pytest.fixture(scope="module")
def transport_env():
    from lpsdata.sim import make_env

    env = make_env("Panda", "TwoArmTransport", cameras=("robot0_eye_in_hand", "robot1_eye_in_hand"),
                   image_size=16, seed=0, horizon=20)
    yield env
    env.close()


@pytest.mark.parametrize("task", ["PickPlaceCan", "NutAssemblySquare"])
def test_single_arm_tasks_build_and_step_with_cameras(task):
    from lpsdata.sim import ACTION_NAMES, DEFAULT_HORIZON, EVAL_HORIZON, make_env

    with make_env("Panda", task, cameras=("agentview", "robot0_eye_in_hand"), image_size=16, seed=0) as env:
        assert env.arms == 1 and env.action_dim == 7 and env.action_names == ACTION_NAMES
        assert env.horizon == DEFAULT_HORIZON[task] and EVAL_HORIZON[task] == 400
        obs = env.reset(seed=2)
        obs, reward, done, info = env.step(np.zeros(7))
        for cam in ("agentview", "robot0_eye_in_hand"):
            assert obs[f"image_{cam}"].shape == (16, 16, 3) and obs[f"image_{cam}"].dtype == np.uint8
        assert obs["proprio"].shape == (env.proprio_dim,) == (9,)
        assert info["success"] is False and done is False


def test_transport_is_two_opposed_arms_with_a_14d_action(transport_env):
    from lpsdata.sim import EVAL_HORIZON, action_names, proprio_names

    env = transport_env
    assert env.arms == 2 and env.action_dim == 14 and EVAL_HORIZON["TwoArmTransport"] == 700
    assert env.raw.env_configuration == "opposed" and [r.name for r in env.raw.robots] == ["Panda", "Panda"]
    names = env.action_names
    assert names == action_names(2) and len(names) == 14
    assert names[:7] == [f"robot0_{n}" for n in ("dx", "dy", "dz", "dax", "day", "daz", "gripper")]
    assert names[7:] == [f"robot1_{n}" for n in ("dx", "dy", "dz", "dax", "day", "daz", "gripper")]
    assert env.proprio_names == proprio_names(2, 2) and env.proprio_dim == 18
    obs = env.reset(seed=1)
    assert set(obs) == {"image_robot0_eye_in_hand", "image_robot1_eye_in_hand", "proprio"}
    # proprio is arm 0's block then arm 1's
    np.testing.assert_allclose(obs["proprio"][:3], env.raw_obs["robot0_eef_pos"], atol=1e-6)
    np.testing.assert_allclose(obs["proprio"][9:12], env.raw_obs["robot1_eef_pos"], atol=1e-6)
    # Arm 1's dz moves arm 1 (and not arm 0): the action's second half is arm 1's.
    z0, z1 = env.raw_obs["robot0_eef_pos"][2], env.raw_obs["robot1_eef_pos"][2]
    a = np.zeros(14)
    a[9] = 1.0
    for _ in range(5):
        env.step(a)
    assert env.raw_obs["robot1_eef_pos"][2] > z1 + 0.03 and abs(env.raw_obs["robot0_eef_pos"][2] - z0) < 0.01
    with pytest.raises(LpsError, match="action has 7 dims, TwoArmTransport/Panda takes 14"):
        env.step(np.zeros(7))


def test_transport_cameras_exist_and_render():
    from lpsdata.sim import make_env

    with make_env("Panda", "TwoArmTransport", cameras=TRANSPORT_CAMS, image_size=16, seed=0) as env:
        obs = env.reset(seed=0)
        for cam in TRANSPORT_CAMS:
            img = obs[f"image_{cam}"]
            assert img.shape == (16, 16, 3) and img.std() > 1.0  # a scene, not a blank frame
    with pytest.raises(LpsError, match="camera 'robot2_eye_in_hand' does not exist.*shouldercamera0"):
        make_env("Panda", "TwoArmTransport", cameras=("robot2_eye_in_hand",), image_size=16)


@pytest.mark.slow
def test_square_expert_succeeds_on_a_fixed_seed():
    from lpsdata.experts import make_expert, run_episode
    from lpsdata.sim import episode_seed, make_env

    with make_env("Panda", "NutAssemblySquare", cameras=()) as env:
        s = episode_seed(0, 0)
        r = run_episode(env, make_expert(env, np.random.default_rng([s, 1])), s, record=True)
        assert r["success"] and r["action"].shape == (r["length"], 7) and r["length"] < env.horizon
        assert r["success_t"][-1] and not r["success_t"][0]


@pytest.mark.slow
def test_can_expert_succeeds_on_a_fixed_seed():
    from lpsdata.experts import make_expert, run_episode
    from lpsdata.sim import episode_seed, make_env

    with make_env("Panda", "PickPlaceCan", cameras=()) as env:
        s = episode_seed(0, 0)
        r = run_episode(env, make_expert(env, np.random.default_rng([s, 1])), s)
        assert r["success"] and r["length"] < env.horizon


@pytest.mark.slow
def test_can_expert_on_ur5e_grasps_with_the_robotiq_140():
    """UR5e's own Robotiq 85 cannot close on the can: its expert needs the Robotiq 140, which the
    env records (and a dataset's env is rebuilt with), and an env with the robot's own gripper
    is refused by name."""
    from types import SimpleNamespace

    from lpsdata.experts import expert_gripper, make_expert, run_episode
    from lpsdata.sim import episode_seed, make_env, make_env_from_dataset

    assert expert_gripper("PickPlaceCan", "UR5e") == "Robotiq140Gripper" and expert_gripper("Lift", "UR5e") is None
    with make_env("UR5e", "PickPlaceCan", cameras=()) as env:
        assert env.gripper == "Robotiq85Gripper"
        with pytest.raises(LpsError, match="grasps with Robotiq140Gripper, this env has Robotiq85Gripper"):
            make_expert(env)
    with make_env("UR5e", "PickPlaceCan", cameras=(), gripper="Robotiq140Gripper") as env:
        assert env.gripper == env.settings["gripper"] == "Robotiq140Gripper"
        s = episode_seed(0, 0)
        r = run_episode(env, make_expert(env, np.random.default_rng([s, 1])), s)
        assert r["success"] and r["length"] < env.horizon
        spec = SimpleNamespace(name="PickPlaceCan_UR5e", provenance={"env": env.settings})
    with make_env_from_dataset(spec, cameras=()) as again:
        assert again.gripper == "Robotiq140Gripper"
    with pytest.raises(LpsError, match="unknown gripper 'Robotiq99Gripper': robosuite's grippers are .*Robotiq140Gripper"):
        make_env("UR5e", "PickPlaceCan", cameras=(), gripper="Robotiq99Gripper")


def test_missing_experts_are_one_line_errors(tmp_path, monkeypatch):
    """Every (task, robot) pair has an expert; a pair without one (the table without Kinova3's
    Transport) is an error naming the robots that have one, with nothing written."""
    import lpsdata.sources.robosuite as rs
    from lpsdata.experts import EXPERT_TASKS

    assert all(set(robots) == {"Panda", "IIWA", "UR5e", "Kinova3"} for robots in EXPERT_TASKS.values())
    monkeypatch.setitem(rs.EXPERT_TASKS, "TwoArmTransport", ("Panda", "IIWA", "UR5e"))
    with pytest.raises(LpsError, match="no scripted expert for TwoArmTransport/Kinova3: robots with one are Panda, IIWA, UR5e"):
        rs.collect_robosuite(tmp_path / "s.zarr", task="TwoArmTransport", robot="Kinova3", episodes=1, progress=False)
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.parametrize("robot,steps", [("Panda", 110), ("IIWA", 145), ("UR5e", 110), ("Kinova3", 110)])
def test_transport_expert_lifts_the_lid_and_the_trash_at_once(robot, steps):
    """The first steps of a Transport episode (the IIWA is slower): arm 0 has the lid off the
    start bin and arm 1 the trash out of the target bin's floor, both driven by one 14-D action
    (no cameras: the expert reads privileged poses). IIWA, UR5e and Kinova3 arms carry the Panda
    gripper their expert needs."""
    from lpsdata.experts import expert_gripper, make_expert
    from lpsdata.sim import episode_seed, make_env

    env = make_env(robot, "TwoArmTransport", cameras=(), seed=0, horizon=700, gripper=expert_gripper("TwoArmTransport", robot))
    s = episode_seed(0, 0)
    expert = make_expert(env, np.random.default_rng([s, 1]))
    env.reset(s)
    expert.reset()
    tr = env.raw.transport
    lid0, trash0 = tr.lid_handle_pos[2], tr.trash_pos[2]
    eef1 = env.raw_obs["robot1_eef_pos"].copy()
    for _ in range(steps):
        a = expert.act()
        assert a.shape == (14,) and np.all(np.abs(a) <= 1.0)
        env.step(a)
    assert tr.lid_handle_pos[2] > lid0 + 0.04  # lifted off the bin
    assert tr.trash_pos[2] > trash0 + 0.015  # off the bin's floor
    # each arm moved to its own object: arm 1 went to the trash bin's side of the table
    assert np.linalg.norm(env.raw_obs["robot1_eef_pos"][:2] - tr.trash_pos[:2]) < 0.03
    assert np.linalg.norm(env.raw_obs["robot1_eef_pos"] - eef1) > 0.1
    assert not env.success() and not expert.done
    env.close()


def _transport_store(env, path, episodes=2, T=6):
    """Episodes of random 14-D actions recorded in the Transport env (a few steps: faster than the expert)."""
    from lpsdata.schema import Episode
    from lpsdata.sources.robosuite import sim_dataset_spec

    spec = sim_dataset_spec(env, "TwoArmTransport_Panda", "robosuite", collector="random")
    rng = np.random.default_rng(0)
    with Store.open(path, mode="a", create=True) as store:
        ds = store.create_dataset(spec)
        for i in range(episodes):
            obs = env.reset(seed=i)
            frames, states, actions = [], [], []
            for _ in range(T):
                a = rng.uniform(-1, 1, 14).astype(np.float32)
                frames.append(obs)
                states.append(env.get_state())
                obs, _, _, _ = env.step(a)
                actions.append(a)
            ds.append_episode(Episode(
                source_id=f"random/{i}", action=np.stack(actions), reward=np.zeros(T, np.float32),
                images={c: np.stack([f[f"image_{c}"] for f in frames]) for c in env.cameras},
                is_terminal=np.zeros(T, bool), proprio=np.stack([f["proprio"] for f in frames]),
                extras={"state": np.stack(states)}, success=False, seed=i,
            ))
    return spec


def test_bimanual_action_round_trips_store_loader_stats_export(transport_env, tmp_path):
    import h5py

    from lpsdata.export import export_robomimic
    from lpsdata.loader import MixtureEntry, WindowDataset
    from lpsdata.sources.robosuite import ingest_robosuite
    from lpsdata.stats import compute_stats

    path = tmp_path / "transport.zarr"
    _transport_store(transport_env, path)
    with Store.open(path, mode="a") as store:
        ds = store["TwoArmTransport_Panda"]
        assert ds.spec.action_space.dim == 14 and ds.spec.action_space.names == transport_env.action_names
        assert ds.spec.proprio_dim == 18 and ds.spec.provenance["env"]["arms"] == 2
        stats = compute_stats(ds)
        assert len(stats["action"]["min"]) == 14 and len(stats["proprio"]["min"]) == 18
        stored = ds.episode(1)
    windows = WindowDataset([MixtureEntry(str(path), "TwoArmTransport_Panda")],
                            ["action", "proprio", "image_robot1_eye_in_hand"], window=4)
    w = windows[len(windows) - 1]  # the last window: frames 2..5 of episode 1
    assert w["action"].shape == (4, 14) and w["proprio"].shape == (4, 18)
    np.testing.assert_array_equal(w["action"], stored["action"][2:6])

    out = tmp_path / "transport.hdf5"
    export_robomimic(path, "TwoArmTransport_Panda", out)
    with h5py.File(out) as f:
        args = json.loads(f["data"].attrs["env_args"])
        assert args["env_kwargs"]["robots"] == ["Panda", "Panda"]
        assert args["env_kwargs"]["env_configuration"] == "opposed"
        g = f["data/demo_1"]
        assert g["actions"].shape == (6, 14)
        np.testing.assert_array_equal(g["obs/robot1_eef_pos"][:], stored["proprio"][:, 9:12].astype(np.float64))
    back = tmp_path / "back.zarr"
    ingest_robosuite(out, back, dataset="back", progress=False)
    with Store.open(back) as b:
        spec = b["back"].spec
        assert spec.action_space.names == transport_env.action_names and spec.proprio_dim == 18
        again = b["back"].episode(1)
        for key in ("action", "proprio", "state", "image_robot0_eye_in_hand", "image_robot1_eye_in_hand"):
            np.testing.assert_array_equal(again[key], stored[key], err_msg=key)


@pytest.mark.slow
def test_the_gripper_goes_with_the_demos_through_the_store_and_robomimic(tmp_path):
    """A Can demo collected on UR5e (with the Robotiq 140 its expert needs) records its gripper;
    the robomimic export names it as robosuite.make's ``gripper_types`` and ingesting the file
    back keeps it, so every env rebuilt from either dataset has that gripper."""
    import h5py

    from lpsdata.export import export_robomimic
    from lpsdata.sim import make_env_from_dataset
    from lpsdata.sources.robosuite import collect_robosuite, ingest_robosuite

    path = tmp_path / "can.zarr"
    r = collect_robosuite(path, task="PickPlaceCan", robot="UR5e", episodes=1, cameras=("agentview",), image_size=16,
                          progress=False)
    assert r["stored"] == 1
    with Store.open(path) as s:
        spec = s["PickPlaceCan_UR5e"].spec
    assert spec.provenance["env"]["gripper"] == "Robotiq140Gripper"
    out = tmp_path / "can.hdf5"
    export_robomimic(path, "PickPlaceCan_UR5e", out)
    with h5py.File(out) as f:
        assert json.loads(f["data"].attrs["env_args"])["env_kwargs"]["gripper_types"] == "Robotiq140Gripper"
    ingest_robosuite(out, tmp_path / "back.zarr", dataset="back", progress=False)
    with Store.open(tmp_path / "back.zarr") as b:
        back = b["back"].spec
    assert back.provenance["env"]["gripper"] == "Robotiq140Gripper"
    for sp in (spec, back):
        with make_env_from_dataset(sp, cameras=()) as env:
            assert env.gripper == "Robotiq140Gripper"
