"""Diffusion policy: windows, overfitting, sampling, normalization, the training stage and resume."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from lpsdata.errors import LpsError
from lpsdata.stats import Normalizer, compute_stats
from lpsdata.store import Store
from lpstrain.config import load_config
from lpstrain.data import target_entry
from lpstrain.policy.diffusion import NoiseSchedule, ddim_sample, squared_cosine_betas
from lpstrain.policy.unet import ConditionalUnet1D
from lpstrain.policy.model import DiffusionPolicy
from lpstrain.policy.train import PolicyWindows, build_policy, run_policy
from lpstrain.training import load_checkpoint
from lpsdata.loader import collate
from tests.factories import make_episode, make_spec, make_store

CAMS = ("agentview", "wrist")
LENGTHS = [30, 22, 26]


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture
def store(tmp_path):
    spec = make_spec("ds", cameras=CAMS, image_size=20, action_dim=3, proprio_dim=2)
    path = make_store(tmp_path / "s.zarr", {"ds": (spec, LENGTHS)})
    with Store.open(path, mode="a") as s:
        compute_stats(s["ds"])
    return path


def tiny_cfg(store, tmp_path, *extra):
    return load_config(None, [
        f"store={store}", "data.target=ds", "data.policy_cameras=agentview,wrist", "preset=tiny",
        f"runs_dir={tmp_path / 'runs'}", *extra,
    ])


def test_windows_hold_obs_t_minus_1_t_and_actions_from_t(store, tmp_path):
    cfg = tiny_cfg(store, tmp_path)
    ds = PolicyWindows([target_entry(cfg)], list(CAMS), True, 2, 16, 8)
    raw = Store.open(store)["ds"]
    seen_first = seen_last = False
    for i in range(len(ds)):
        w = ds[i]
        e, s = int(w["episode"]), int(w["start"])
        t = s + 1  # the current step
        length = LENGTHS[e]
        assert w["image_agentview"].shape == (2, 20, 20, 3) and w["action"].shape == (16, 3)
        # make_episode: action[t] = episode * 1000 + t; padding repeats the nearest frame
        expect = e * 1000 + np.clip(np.arange(t, t + 16), 0, length - 1)
        np.testing.assert_array_equal(w["action"][:, 0].numpy(), expect)
        np.testing.assert_array_equal(w["action_is_pad"].numpy(), np.arange(t, t + 16) >= length)
        lo = int(raw.episode_ends[e - 1]) if e else 0
        frames = raw.read("image_wrist", lo, lo + length)
        np.testing.assert_array_equal(w["image_wrist"].numpy(), frames[np.clip([t - 1, t], 0, None)])
        # executed actions of every window are real frames
        assert not w["action_is_pad"][:8].any()
        seen_first |= t == 0 and bool(w["obs_is_pad"][0])
        seen_last |= t == length - 8
    assert seen_first and seen_last


def _fixed_batch(store, tmp_path, n=4):
    cfg = tiny_cfg(store, tmp_path)
    policy, _ = build_policy(cfg)
    ds = PolicyWindows([target_entry(cfg)], list(CAMS), True, 2, 16, 8)
    batch = collate([ds[i] for i in np.linspace(0, len(ds) - 1, n).astype(int)])
    return policy, batch


def _eval_loss(policy, batch):
    with torch.no_grad():
        return float(np.mean([float(policy.compute_loss(batch, torch.Generator().manual_seed(s))) for s in range(8)]))


@pytest.fixture
def smooth_store(tmp_path):
    """Like ``store`` but with varied actions (sines per dimension and episode)."""
    spec = make_spec("ds", cameras=CAMS, image_size=20, action_dim=3, proprio_dim=2)
    with Store.open(tmp_path / "smooth.zarr", mode="a", create=True) as s:
        ds = s.create_dataset(spec)
        for i, n in enumerate(LENGTHS):
            ep = make_episode(spec, n, index=i)
            t = np.arange(n)[:, None]
            ep.action = (np.sin(0.25 * t + 2.0 * np.arange(3)[None] + 1.3 * i) * (5 + i)).astype(np.float32)
            ds.append_episode(ep)
        compute_stats(ds)
    return tmp_path / "smooth.zarr"


def test_tiny_overfits_a_handful_of_windows(smooth_store, tmp_path):
    torch.manual_seed(0)
    policy, batch = _fixed_batch(smooth_store, tmp_path, n=4)
    policy.eval()  # centre crops: the same inputs every step
    obs = {k: batch[k] for k in ("image_agentview", "image_wrist", "proprio")}
    target = policy.normalize_action(batch["action"]).repeat_interleave(4, dim=0)

    def sample_error():
        plans = policy.sample(obs, num_samples=4, generator=torch.Generator().manual_seed(0))
        assert plans.shape == (16, 16, 3)
        return float((policy.normalize_action(plans) - target).abs().mean())

    before, err_before = _eval_loss(policy, batch), sample_error()
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    for step in range(300):
        loss = policy.compute_loss(batch, torch.Generator().manual_seed(step))
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = _eval_loss(policy, batch)
    assert after < before / 8, (before, after)
    # the samples move towards the windows' own actions
    assert sample_error() < 0.75 * err_before


def test_normalizer_round_trip_and_sampling_in_dataset_units(store, tmp_path):
    policy, batch = _fixed_batch(store, tmp_path)
    a = batch["action"]
    z = policy.normalize_action(a)
    assert z.min() >= -1 - 1e-5 and z.max() <= 1 + 1e-5
    torch.testing.assert_close(policy.unnormalize_action(z), a, rtol=0, atol=1e-3)
    # an untrained policy's samples are clipped to [-1, 1] inside: in the dataset's range outside
    plans = policy.sample({k: v[:1] for k, v in batch.items() if k.startswith("image_") or k == "proprio"},
                          num_samples=8, generator=torch.Generator().manual_seed(1))
    lo = torch.tensor(policy.action_normalizer.stats["min"])
    hi = torch.tensor(policy.action_normalizer.stats["max"])
    assert (plans >= lo - 1e-3).all() and (plans <= hi + 1e-3).all()
    assert float(plans.max()) > 100  # units of the store (episode*1000 + t), not [-1, 1]


def test_sample_shapes_seed_reproducibility_and_diversity(store, tmp_path):
    policy, batch = _fixed_batch(store, tmp_path, n=2)
    obs = {k: batch[k] for k in ("image_agentview", "image_wrist", "proprio")}
    one = {k: v[0].numpy() for k, v in obs.items()}  # unbatched numpy, as a rollout passes it
    a = policy.sample(one, num_samples=5, generator=torch.Generator().manual_seed(3))
    b = policy.sample(one, num_samples=5, generator=torch.Generator().manual_seed(3))
    c = policy.sample(one, num_samples=5, generator=torch.Generator().manual_seed(4))
    assert a.shape == (5, 16, 3)
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)
    assert min(float((a[i] - a[j]).abs().max()) for i in range(5) for j in range(i)) > 1e-3  # B samples differ
    assert policy.sample(obs, num_samples=3).shape == (6, 16, 3)
    assert policy.act(one).shape == (policy.action_horizon, 3)
    assert policy.training  # sampling leaves the mode as it found it
    # encode once then repeat == the same noise through the batched loop
    policy.eval()  # centre crops, as sample() uses
    cond = policy.encode_obs(one).detach()
    torch.testing.assert_close(policy.sample_from_cond(cond, 5, torch.Generator().manual_seed(3)), a)


def test_ddim_recovers_a_point_mass_and_schedule_is_squared_cosine():
    betas = squared_cosine_betas(100)
    assert betas.shape == (100,) and float(betas.max()) <= 0.999 and bool((betas[1:] >= betas[:-1]).all())
    sched = NoiseSchedule(100)
    x0 = torch.tensor([0.3, -0.5, 0.8])

    def oracle(x, k, cond):  # the exact epsilon of a point mass at x0
        a = sched.alphas_cumprod[k].reshape(-1, 1, 1)
        return (x - a.sqrt() * x0) / (1 - a).sqrt()

    out = ddim_sample(oracle, sched, torch.zeros(4, 1), (4, 16, 3), 10, torch.Generator().manual_seed(0))
    torch.testing.assert_close(out, x0.expand(4, 16, 3), atol=1e-4, rtol=0)


def test_train_stage_checkpoints_and_resume_reproduces_next_step_loss(store, tmp_path):
    straight = run_policy(tiny_cfg(store, tmp_path, "name=straight", "policy.steps=4"))
    rows = [json.loads(x) for x in (straight / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert (straight / "done").is_file() and (straight / "config.json").is_file()
    ckpt = straight / "checkpoints" / "last"
    stats = json.loads((ckpt / "stats.json").read_text())
    assert stats["action"]["mode"] == "minmax" and len(stats["action"]["stats"]["min"]) == 3
    assert sorted(p.name for p in (straight / "checkpoints").iterdir()) == ["00000002", "00000004", "last"]

    # a run killed after its step-2 checkpoint (copied from the straight one), then resumed
    resumed_dir = tmp_path / "runs" / "resumed" / "policy"
    shutil.copytree(straight, resumed_dir, symlinks=True)
    shutil.rmtree(resumed_dir / "checkpoints" / "00000004")
    (resumed_dir / "checkpoints" / "last").unlink()
    (resumed_dir / "checkpoints" / "last").symlink_to("00000002")
    (resumed_dir / "done").unlink()
    (resumed_dir / "metrics.jsonl").write_text("".join(x + "\n" for x in (straight / "metrics.jsonl").read_text().splitlines()[:2]))
    assert run_policy(tiny_cfg(store, tmp_path, "name=resumed", "policy.steps=4")) == resumed_dir
    rows2 = [json.loads(x) for x in (resumed_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows2] == [1, 2, 3, 4]
    for r1, r2 in zip(rows, rows2):
        assert r1["train/loss"] == pytest.approx(r2["train/loss"], rel=1e-5), (r1, r2)

    policy = load_checkpoint(straight, "policy").model
    assert isinstance(policy, DiffusionPolicy) and not policy.training
    assert (policy.cameras, policy.obs_horizon, policy.pred_horizon, policy.action_dim, policy.uses_proprio) == (
        list(CAMS), 2, 16, 3, True)
    obs = {"image_agentview": np.zeros((2, 20, 20, 3), np.uint8), "image_wrist": np.zeros((2, 20, 20, 3), np.uint8),
           "proprio": np.zeros((2, 2), np.float32)}
    assert policy.sample(obs, num_samples=4).shape == (4, 16, 3)
    # a done stage is reused, not retrained; with other settings it is an error naming them
    assert run_policy(tiny_cfg(store, tmp_path, "name=straight", "policy.steps=4")) == straight
    with pytest.raises(LpsError, match="policy.steps 4 -> 8"):
        run_policy(tiny_cfg(store, tmp_path, "name=straight", "policy.steps=8"))
    assert len((straight / "metrics.jsonl").read_text().splitlines()) == 4


def test_policy_keeps_only_its_newest_checkpoints(store, tmp_path):
    run = run_policy(tiny_cfg(store, tmp_path, "policy.keep_checkpoints=1"))  # 4 steps, one checkpoint every 2
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["00000004", "last"]
    assert load_checkpoint(run, "policy").checkpoint.name == "00000004"


def test_bad_inputs_are_errors_that_name_the_problem(store, tmp_path):
    with pytest.raises(LpsError, match="no camera 'front'"):
        build_policy(tiny_cfg(store, tmp_path, "data.policy_cameras=agentview,front"))
    spec = make_spec("raw", cameras=("agentview",), image_size=16, action_dim=3)
    path = make_store(tmp_path / "nostats.zarr", {"raw": (spec, [20])})
    with pytest.raises(LpsError, match="no statistics for 'action'"):
        build_policy(load_config(None, [f"store={path}", "data.target=raw", "data.policy_cameras=agentview", "preset=tiny"]))
    policy, _ = _fixed_batch(store, tmp_path, n=1)
    with pytest.raises(LpsError, match="'image_wrist'"):
        policy.sample({"image_agentview": np.zeros((2, 20, 20, 3), np.uint8)})


def test_lps_train_stage_policy_cli(store, tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    manifest = tmp_path / "m.yaml"
    manifest.write_text(
        f"name: cli\nstore: {store}\npreset: tiny\nruns_dir: {tmp_path / 'runs'}\n"
        "data:\n  target: ds\n  policy_cameras: [agentview]\n  target_episodes: 2\n"
    )
    res = CliRunner().invoke(app, ["train", "stage=policy", f"manifest={manifest}", "policy.steps=2"])
    assert res.exit_code == 0, res.output
    run = tmp_path / "runs" / "cli" / "policy"
    assert (run / "done").is_file()
    meta = json.loads((run / "checkpoints" / "last" / "meta.json").read_text())
    assert meta["cameras"] == ["agentview"] and meta["train_episodes"] == 2
    bad = CliRunner().invoke(app, ["train", "stage=policy", f"manifest={manifest}", "policy.down_dims=oops"])
    assert bad.exit_code == 1 and "policy.down_dims" in bad.output


@pytest.mark.sim
def test_rollout_in_robosuite_reports_success_and_writes_video(tmp_path):
    from lpsdata.sim import make_env
    from lpstrain.config import PolicyConfig
    from lpstrain.policy.rollout import rollout_policy

    env = make_env("Panda", "Lift", cameras=("agentview",), image_size=32, seed=0, horizon=12)
    try:
        obs = env.reset(seed=0)
        cfg = load_config(None, ["preset=tiny"]).policy
        assert isinstance(cfg, PolicyConfig)
        an = Normalizer({"min": [-1.0] * 7, "max": [1.0] * 7}, "minmax")
        pn = Normalizer({"min": [-2.0] * env.proprio_dim, "max": [2.0] * env.proprio_dim}, "minmax")
        policy = DiffusionPolicy(cfg, ["agentview"], 7, an, env.proprio_dim, pn).eval()
        assert obs["proprio"].shape == (env.proprio_dim,)
        res = rollout_policy(policy, env, episodes=2, seed=0, max_steps=10, video_dir=tmp_path / "v", videos=1)
    finally:
        env.close()
    assert res["success_rate"] == 0.0 and res["successes"] == [False, False]
    assert res["lengths"] == [10, 10] and len(set(res["seeds"])) == 2
    videos = list((tmp_path / "v").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0


@pytest.mark.sim
def test_lps_policy_rollout_rebuilds_the_datasets_env_from_the_checkpoint(tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    spec = make_spec("sim", cameras=("agentview",), image_size=24, action_dim=7, proprio_dim=9)
    spec.provenance = {"env": {"robot": "Panda", "task": "Lift", "cameras": ["agentview"], "image_size": [24, 24],
                               "seed": 0, "horizon": 6, "control_freq": 20}}
    path = make_store(tmp_path / "sim.zarr", {"sim": (spec, [20, 18])})
    with Store.open(path, mode="a") as s:
        compute_stats(s["sim"])
    cfg = load_config(None, [f"store={path}", "data.target=sim", "data.policy_cameras=agentview", "preset=tiny",
                             f"runs_dir={tmp_path / 'runs'}", "policy.steps=1"])
    run = run_policy(cfg)
    out = tmp_path / "rollout.json"
    res = CliRunner().invoke(app, ["policy", "rollout", str(run), "--episodes", "1", "--out", str(out)])
    assert res.exit_code == 0, res.output
    got = json.loads(out.read_text())
    assert got["episodes"] == 1 and got["max_steps"] == 6 and got["lengths"] == [6]
    assert got["robot"] == "Panda" and got["success_rate"] == 0.0


def test_unet_shares_one_condition_row_over_its_samples():
    """Passing each condition once (B plans per observation) equals repeating it B times."""
    torch.manual_seed(0)
    unet = ConditionalUnet1D(action_dim=3, cond_dim=6, down_dims=[16, 32], groups=4).eval()
    x, cond = torch.randn(2 * 5, 16, 3), torch.randn(2, 6)
    k = torch.full((10,), 37)
    with torch.no_grad():
        shared = unet(x, k, cond)
        repeated = unet(x, k, cond.repeat_interleave(5, dim=0))
    torch.testing.assert_close(shared, repeated, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="condition rows"):
        unet(x, k, torch.randn(3, 6))
