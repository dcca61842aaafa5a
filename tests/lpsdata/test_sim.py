"""The robosuite env factory, the scripted experts and `lps collect robosuite`, in the real
simulator (32 px images, a few episodes)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

from lpsdata.errors import LpsError  # noqa: E402
from lpsdata.store import Store  # noqa: E402

pytestmark = pytest.mark.sim

CAMS = ("agentview", "robot0_eye_in_hand")


@pytest.fixture(scope="module")
def panda_env():
    from lpsdata.sim import make_env

    env = make_env("Panda", "Lift", cameras=CAMS, image_size=32, seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """Two Lift episodes on Panda and two on UR5e (Robotiq 85 gripper), one store."""
    from lpsdata.sources.robosuite import collect_robosuite

    path = tmp_path_factory.mktemp("sim") / "lift.zarr"
    out = {}
    for robot in ("Panda", "UR5e"):
        out[robot] = collect_robosuite(path, task="Lift", robot=robot, episodes=2, cameras=CAMS,
                                       image_size=32, seed=3, progress=False)
    return path, out


def test_observations_use_store_keys_and_upright_images(panda_env):
    obs = panda_env.reset(seed=1)
    assert set(obs) == {"image_agentview", "image_robot0_eye_in_hand", "proprio"}
    for cam in CAMS:
        img = obs[f"image_{cam}"]
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8
    assert obs["proprio"].shape == (9,) and obs["proprio"].dtype == np.float32
    np.testing.assert_allclose(obs["proprio"][:3], panda_env.raw_obs["robot0_eef_pos"], atol=1e-6)
    # Upright: the bright table fills the bottom of agentview (the robot stands at the top),
    # and the dark fingers fill the bottom of the wrist view.
    av = obs["image_agentview"].astype(float).mean(-1)
    assert av[-8:].mean() > av[:8].mean() + 20
    wrist = obs["image_robot0_eye_in_hand"].astype(float).mean(-1)
    assert wrist[-4:].mean() < wrist[:8].mean() - 20


def test_reset_seed_fixes_placement_and_step_contract(panda_env):
    a = panda_env.reset(seed=7)
    cube_a = panda_env.raw.sim.data.body_xpos[panda_env.raw.cube_body_id].copy()
    panda_env.reset(seed=8)
    b = panda_env.reset(seed=7)
    cube_b = panda_env.raw.sim.data.body_xpos[panda_env.raw.cube_body_id].copy()
    np.testing.assert_array_equal(cube_a, cube_b)
    np.testing.assert_array_equal(a["image_agentview"], b["image_agentview"])
    obs, reward, done, info = panda_env.step(np.zeros(7))
    assert isinstance(reward, float) and done is False and info["success"] is False
    with pytest.raises(LpsError, match="action has 3 dims"):
        panda_env.step(np.zeros(3))
    s = panda_env.get_state()
    assert s.dtype == np.float64 and s.shape == (1 + panda_env.raw.sim.model.nq + panda_env.raw.sim.model.nv,)


def test_renders_leave_out_geoms_outside_the_view_with_the_same_pixels():
    """Culling the geoms outside a camera's frustum changes no pixel, along an expert's episode
    (the arm moving through both views), at the evaluation's 84 px; the wrist camera draws
    fewer geoms than the scene has."""
    from lpsdata.experts import make_expert
    from lpsdata.sim import cull_outside_view, make_env

    with make_env("Panda", "Lift", cameras=CAMS, image_size=84, seed=0) as env:
        assert env.cull_geoms and not env._shadows  # on by default; robosuite's lights cast no shadows
        env.reset(seed=2)
        expert = make_expert(env, np.random.default_rng(0))
        expert.reset()
        drawn = []
        for t in range(60):
            env.step(expert.act().astype(np.float32), cameras=[])
            if t % 4:
                continue
            for cam in CAMS:
                env.cull_geoms = False
                full = env.render(cam)
                env.cull_geoms = True
                np.testing.assert_array_equal(env.render(cam), full, err_msg=f"{cam} at step {t}")
            env._renderer.update_scene(env.raw.sim.data._data, camera="robot0_eye_in_hand")
            scene = env._renderer.scene
            drawn.append((cull_outside_view(scene, 1.0), scene.ngeom))
    assert all(kept < n for kept, n in drawn)
    assert np.mean([kept / n for kept, n in drawn]) < 0.7


def test_cull_outside_view_keeps_exactly_the_spheres_that_reach_into_the_frustum(panda_env):
    """Spheres placed around the (averaged) camera: in front, behind, beyond each side plane by
    more or less than their radius, before the near plane; geoms without a radius stay."""
    import mujoco

    from lpsdata.sim import cull_outside_view

    r = panda_env._renderer
    r.update_scene(panda_env.raw.sim.data._data, camera="agentview")
    scene = r.scene
    cam = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
    pos, fwd, up = np.asarray(cam.pos), np.asarray(cam.forward), np.asarray(cam.up)
    right = np.cross(fwd, up)
    near, top = cam.frustum_near, cam.frustum_top
    half = 0.5 * (cam.frustum_top - cam.frustum_bottom)  # square viewport
    d = 2.0
    edge_x, edge_y = half / near * d, top / near * d  # where the right and top planes are at depth d
    # (offset from the camera, radius, kept): a point beyond a side plane by s along the
    # image axis is s * cos(atan(slope)) from the plane
    cos_x, cos_y = 1 / np.sqrt(1 + (half / near) ** 2), 1 / np.sqrt(1 + (top / near) ** 2)
    cases = [
        (d * fwd, 0.1, True),
        (-d * fwd, 0.1, False),  # behind the camera
        (d * fwd + (edge_x + 0.2) * right, 0.2 * cos_x * 1.1, True),  # reaches back across the right plane
        (d * fwd + (edge_x + 0.2) * right, 0.2 * cos_x * 0.9, False),
        (d * fwd - (edge_x + 0.2) * right, 0.2 * cos_x * 0.9, False),  # left
        (d * fwd + (edge_y + 0.3) * up, 0.3 * cos_y * 1.1, True),
        (d * fwd + (edge_y + 0.3) * up, 0.3 * cos_y * 0.9, False),  # top
        (d * fwd - (edge_y + 0.3) * up, 0.3 * cos_y * 0.9, False),  # bottom
        (0.5 * near * fwd, 0.1 * near, False),  # wholly before the near plane
        (-d * fwd, 0.0, True),  # no bounding sphere (a plane): left alone
    ]
    scene.ngeom = len(cases)
    for g, (offset, radius, _) in zip(scene.geoms, cases):
        g.type, g.pos, g.modelrbound = mujoco.mjtGeom.mjGEOM_SPHERE, pos + offset, radius / 1.05
    kept = cull_outside_view(scene, 1.0)
    drawn = [scene.geoms[i].type != mujoco.mjtGeom.mjGEOM_NONE for i in range(len(cases))]
    assert drawn == [k for *_, k in cases]
    assert kept == sum(drawn)


def test_lookahead_tries_actions_and_leaves_the_episode_as_it_was(panda_env):
    """SimEnv.lookahead: actions tried from the current state and undone, MuJoCo's and robosuite's
    own state alike (gripper speed, controller goals, clocks): the episode goes on exactly as a
    twin's that never looked ahead. It reports the task's success within the actions (an
    expert's last actions solve Lift) and the shaped reward where they stop, and with cameras
    the frames the actions would show."""
    from lpsdata.experts import make_expert, run_episode
    from lpsdata.sim import make_env

    twin = make_env("Panda", "Lift", cameras=CAMS, image_size=32, seed=0)
    try:
        rng = np.random.default_rng(0)
        panda_env.reset(seed=5)
        twin.reset(seed=5)
        for t in range(40):
            if t % 8 == 0:
                tried = panda_env.lookahead(rng.uniform(-1, 1, (8, 7)))
                assert tried["success"] is False and tried["steps"] == 8 and 0 <= tried["reward"] < 1
            a = rng.uniform(-1, 1, 7)
            obs, _, _, _ = panda_env.step(a)
            ref, _, _, _ = twin.step(a)
            np.testing.assert_array_equal(panda_env.get_state(), twin.get_state())
            np.testing.assert_array_equal(obs["image_agentview"], ref["image_agentview"])
            np.testing.assert_array_equal(obs["proprio"], ref["proprio"])
        assert panda_env.timestep == twin.timestep == panda_env.raw.timestep == 40
    finally:
        twin.close()
    # an expert's episode, 10 actions before it first succeeds: its next actions solve the task
    run = run_episode(panda_env, make_expert(panda_env, np.random.default_rng(0)), seed=11, record=True)
    start = int(np.argmax(run["success_t"])) + 1 - 10
    assert run["success"] and start > 0
    panda_env.reset(seed=11)
    for a in run["action"][:start]:
        panda_env.step(a)
    before = panda_env.get_state()
    tried = panda_env.lookahead(run["action"][start: start + 16])
    assert tried["success"] is True and tried["steps"] == 10 and not panda_env.success()
    np.testing.assert_array_equal(panda_env.get_state(), before)
    assert panda_env.lookahead(run["action"][start: start + 9])["success"] is False
    with pytest.raises(LpsError, match="action has 3 dims"):
        panda_env.lookahead(np.zeros((2, 3)))
    with pytest.raises(LpsError, match="camera 'frontview' is not rendered"):
        panda_env.lookahead(run["action"][start: start + 2], cameras=["frontview"])
    np.testing.assert_array_equal(panda_env.get_state(), before)
    # with cameras: every action executed, the frame after each, the same success and steps
    actions = run["action"][start: start + 16]
    seen = panda_env.lookahead(actions, cameras=["agentview"])
    assert seen["success"] is True and seen["steps"] == 10 and len(actions) > 10
    assert seen["frames"]["agentview"].shape == (len(actions), 32, 32, 3)
    np.testing.assert_array_equal(panda_env.get_state(), before)
    for k, a in enumerate(run["action"][start: start + 3]):
        obs, _, _, _ = panda_env.step(a)
        np.testing.assert_array_equal(seen["frames"]["agentview"][k], obs["image_agentview"])


def test_experts_are_diverse(panda_env):
    """Two seeds give different paths and lengths (not one memorized trajectory)."""
    from lpsdata.experts import make_expert, run_episode

    runs = [run_episode(panda_env, make_expert(panda_env, np.random.default_rng(s)), seed=11, record=True)
            for s in (0, 1)]
    assert all(r["success"] for r in runs)
    n = min(r["length"] for r in runs)
    assert runs[0]["length"] != runs[1]["length"] or not np.allclose(runs[0]["action"][:n], runs[1]["action"][:n])
    assert np.abs(runs[0]["action"][:n] - runs[1]["action"][:n]).mean() > 0.05


def test_collect_stores_episodes_that_replay(collected):
    from lpsdata.sim import make_env_from_dataset
    from lpsdata.sources.robosuite import replay_actions

    path, results = collected
    with Store.open(path) as s:
        assert s.dataset_names == ["Lift_Panda", "Lift_UR5e"]
        for robot in ("Panda", "UR5e"):
            ds = s[f"Lift_{robot}"]
            assert results[robot]["stored"] == 2 and ds.num_episodes == 2
            spec = ds.spec
            assert spec.embodiment == robot and spec.task == "Lift" and spec.fps == 20
            assert spec.action_space.names == ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]
            assert spec.action_space.kind == "eef_delta"
            assert spec.provenance["env"]["robot"] == robot and spec.provenance["env"]["image_size"] == [32, 32]
            assert len(spec.provenance["proprio_names"]) == spec.proprio_dim
            env = make_env_from_dataset(spec, cameras=())  # the recorded seed: same cube size
            try:
                for i in range(2):
                    ep = ds.episode(i)
                    meta = ds.episode_meta(i)
                    T = len(ep["action"])
                    assert ep["image_agentview"].shape == (T, 32, 32, 3)
                    assert ep["state"].dtype == np.float64 and ep["proprio"].shape == (T, spec.proprio_dim)
                    assert ep["is_first"][0] and ep["is_last"][-1] and ep["is_terminal"][-1] == meta["success"]
                    assert meta["success"] is True and meta["seed"] is not None
                    # Replay the actions from the stored initial state: same states, same success,
                    # and the success flag is the simulator's own check.
                    r = replay_actions(env, ep["state"][0], ep["action"], seed=meta["seed"])
                    np.testing.assert_array_equal(r["states"], ep["state"])  # exact: float32 actions are what ran
                    assert r["success"] == meta["success"] == bool(env.raw._check_success())
                    assert ep["reward"][-1] == 1.0
            finally:
                env.close()


def test_collect_is_deterministic_and_resumes(tmp_path, collected):
    """Collect one episode (as if killed after it), re-run to resume: the result equals the
    uninterrupted two-episode run of the `collected` fixture, frame for frame."""
    from lpsdata.sources.robosuite import collect_robosuite

    full, _ = collected
    a = tmp_path / "a.zarr"
    kw = dict(task="Lift", robot="Panda", cameras=CAMS, image_size=32, seed=3, progress=False)
    collect_robosuite(a, episodes=1, **kw)
    r = collect_robosuite(a, episodes=2, **kw)  # resumes: one more
    assert r["stored"] == 2 and r["attempted"] == 1
    with Store.open(a) as sa, Store.open(full) as sb:
        for i in range(2):
            ea, eb = sa["Lift_Panda"].episode(i), sb["Lift_Panda"].episode(i)
            for key in ("action", "image_agentview", "state", "proprio"):
                np.testing.assert_array_equal(ea[key], eb[key], err_msg=key)
            assert sa["Lift_Panda"].episode_meta(i) == sb["Lift_Panda"].episode_meta(i)
    again = collect_robosuite(a, episodes=2, **kw)  # nothing left to do
    assert again["attempted"] == 0 and again["stored"] == 2


def test_collect_in_processes_stores_the_same_episodes(tmp_path, collected, monkeypatch):
    """Two simulator processes: the same episodes in the same order as one process, frame for
    frame; no episode starts beyond those still to store (here every one succeeds: 2 of 2)."""
    from concurrent.futures import ProcessPoolExecutor

    from lpsdata.sources.robosuite import collect_robosuite

    full, _ = collected
    a = tmp_path / "a.zarr"
    submitted = []
    submit = ProcessPoolExecutor.submit
    monkeypatch.setattr(ProcessPoolExecutor, "submit", lambda self, fn, *args: submitted.append(args) or submit(self, fn, *args))
    r = collect_robosuite(a, task="Lift", robot="Panda", cameras=CAMS, image_size=32, seed=3, episodes=2,
                          progress=False, workers=2)
    assert r["stored"] == 2 and r["attempted"] == 2
    assert submitted == [(0,), (1,)]  # before, 2 per process were in flight: 4 episodes for 2
    with Store.open(a) as sa, Store.open(full) as sb:
        assert sa["Lift_Panda"].num_episodes == 2
        for i in range(2):
            ea, eb = sa["Lift_Panda"].episode(i), sb["Lift_Panda"].episode(i)
            for key in ("action", "image_agentview", "image_robot0_eye_in_hand", "state", "proprio"):
                np.testing.assert_array_equal(ea[key], eb[key], err_msg=key)
            assert sa["Lift_Panda"].episode_meta(i) == sb["Lift_Panda"].episode_meta(i)
    with pytest.raises(LpsError, match="--workers"):
        collect_robosuite(a, task="Lift", robot="Panda", cameras=CAMS, image_size=32, seed=3, episodes=2,
                          progress=False, workers=0)


def test_collect_errors_leave_no_store(tmp_path):
    from lpsdata.sources.robosuite import collect_robosuite

    path = tmp_path / "s.zarr"
    with pytest.raises(LpsError, match="unknown task 'Stack'.*Lift, PickPlaceCan"):
        collect_robosuite(path, task="Stack", robot="Panda", episodes=1, progress=False)
    with pytest.raises(LpsError, match="unknown robot 'R2D2'.*Panda, IIWA, UR5e, Kinova3"):
        collect_robosuite(path, task="Lift", robot="R2D2", episodes=1, progress=False)
    with pytest.raises(LpsError, match="camera 'frontcam' does not exist.*agentview"):
        collect_robosuite(path, task="Lift", robot="Panda", episodes=1, cameras=("frontcam",), progress=False)
    assert not path.exists()


def test_cli_collect_one_line_error(tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    r = CliRunner().invoke(app, ["collect", "robosuite", "--store", str(tmp_path / "s.zarr"), "--robot", "Baxter"])
    assert r.exit_code == 1
    assert "unknown robot 'Baxter'" in r.output and "Traceback" not in r.output


def test_export_with_model_file_round_trips(collected, tmp_path):
    import h5py

    from lpsdata.export import export_robomimic
    from lpsdata.sources.robosuite import ingest_robosuite

    path, _ = collected
    out = tmp_path / "lift_panda.hdf5"
    r = export_robomimic(path, "Lift_Panda", out)
    assert r["demos"] == 2
    with h5py.File(out) as f:
        xml = f["data/demo_0"].attrs["model_file"]
        assert xml.startswith("<mujoco") and "robot0" in xml
        assert f["data/demo_0/states"].dtype == np.float64
    back = tmp_path / "back.zarr"
    ingest_robosuite(out, back, dataset="back", progress=False)
    with Store.open(path) as a, Store.open(back) as b:
        for key in ("image_robot0_eye_in_hand", "action", "state", "proprio", "reward"):
            np.testing.assert_array_equal(a["Lift_Panda"].episode(1)[key], b["back"].episode(1)[key], err_msg=key)
        assert b["back"].spec.provenance["env"]["robot"] == "Panda"
