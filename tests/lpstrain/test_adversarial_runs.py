"""Adversarial cases of the run side: locks, settings kept with a run, damaged checkpoints,
names that lead out of ``runs_dir``, out-of-range settings. Each is a one-line error that names
the key or the file, or a warning and a safe resume; never a traceback, a silent reuse or a
``done`` marker for an untrained model.

A finished 4-step tiny policy run (checkpoints at steps 2 and 4) is trained once per module and
copied into each test that damages or resumes one."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file
from typer.testing import CliRunner

from cli.main import app
from lpsdata.errors import LpsError
from lpsdata.stats import compute_stats
from lpsdata.store import Store
from lpstrain.config import config_differences, load_config
from lpstrain.policy.train import run_policy
from lpstrain.runs import Run, read_weights, replace_changed_runs
from lpstrain.training import load_checkpoint
from tests.factories import make_spec, make_store

ROOT = Path(__file__).resolve().parents[2]
MANIFESTS = ROOT / "manifests"


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    spec = make_spec("ds", cameras=("agentview",), image_size=16, action_dim=3, proprio_dim=2)
    path = make_store(tmp_path_factory.mktemp("adv_store") / "s.zarr", {"ds": (spec, [20, 18, 22])})
    with Store.open(path, mode="a") as s:
        compute_stats(s["ds"])
    return path


def args(store, runs, *extra) -> list[str]:
    return [f"store={store}", "data.target=ds", "data.policy_cameras=agentview", "preset=tiny", f"runs_dir={runs}", *extra]


def tiny(store, runs, *extra):
    return load_config(None, args(store, runs, *extra))


@pytest.fixture(scope="module")
def trained(store, tmp_path_factory):
    """A finished tiny policy run: checkpoints 00000002, 00000004, last -> 00000004, done."""
    runs = tmp_path_factory.mktemp("adv_runs")
    d = run_policy(tiny(store, runs, "name=base"))
    assert sorted(p.name for p in (d / "checkpoints").iterdir()) == ["00000002", "00000004", "last"]
    return d


def copy_run(trained, runs: Path, name: str, done: bool = True, last: str = "00000004") -> Path:
    d = runs / name / "policy"
    shutil.copytree(trained, d, symlinks=True)
    (d / "lock").unlink(missing_ok=True)
    if not done:
        (d / "done").unlink()
        (d / "checkpoints" / "last").unlink()
        (d / "checkpoints" / "last").symlink_to(last)
    return d


def one_line_error(res) -> str:
    """The CLI failed with exit 1 and one line on stderr; that line."""
    assert res.exit_code == 1, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in res.output, res.output
    return errors[0]


def invoke(*argv):
    return CliRunner().invoke(app, list(argv))


# ---------------------------------------------------------------------------- ranges (#14)
@pytest.mark.parametrize("override, key", [
    ("policy.steps=0", "policy.steps"), ("policy.steps=-5", "policy.steps"),
    ("pretrain.steps=0", "pretrain.steps"), ("finetune.steps=-1", "finetune.steps"), ("value.steps=0", "value.steps"),
    ("policy.batch_size=0", "policy.batch_size"), ("finetune.batch_size=0", "finetune.batch_size"),
    ("value.batch_size=-2", "value.batch_size"),
    ("policy.lr=nan", "policy.lr"), ("policy.lr=-1", "policy.lr"), ("policy.lr=0", "policy.lr"),
    ("pretrain.lr=inf", "pretrain.lr"), ("value.lr=nan", "value.lr"),
    ("policy.ckpt_every=0", "policy.ckpt_every"), ("finetune.ckpt_every=0", "finetune.ckpt_every"),
    ("value.ckpt_every=0", "value.ckpt_every"), ("policy.log_every=0", "policy.log_every"),
    ("pretrain.seq_len=0", "pretrain.seq_len"), ("pretrain.grad_clip=0", "pretrain.grad_clip"),
    ("finetune.keep_checkpoints=-1", "finetune.keep_checkpoints"),
    ("policy.crop=0", "policy.crop"), ("policy.crop=1.5", "policy.crop"), ("policy.ema_decay=2", "policy.ema_decay"),
    ("policy.down_dims=[]", "policy.down_dims"), ("policy.encoder_channels=[8,0]", "policy.encoder_channels[1]"),
    ("policy.pred_horizon=0", "policy.pred_horizon"), ("policy.inference_steps=0", "policy.inference_steps"),
    ("policy.warmup_steps=-1", "policy.warmup_steps"), ("policy.encoder_blocks=0", "policy.encoder_blocks"),
    ("value.gamma=1.5", "value.gamma"), ("value.lam=-0.1", "value.lam"), ("value.target_tau=0", "value.target_tau"),
    ("value.horizon=0", "value.horizon"),
    ("world_model.deter=0", "world_model.deter"), ("world_model.unimix=1", "world_model.unimix"),
    ("world_model.action_dim=-7", "world_model.action_dim"), ("world_model.free_bits=nan", "world_model.free_bits"),
    ("eval.episodes=0", "eval.episodes"), ("eval.num_plans=0", "eval.num_plans"), ("eval.seeds=[0,-1]", "eval.seeds[1]"),
    ("eval.workers=0", "eval.workers"), ("eval.score_discount=0", "eval.score_discount"),
    ("data.heldout_episodes=-1", "data.heldout_episodes"), ("data.target_episodes=0", "data.target_episodes"),
    ("data.num_workers=-1", "data.num_workers"),
])
def test_out_of_range_settings_are_errors_naming_the_key_at_load_time(override, key):
    with pytest.raises(LpsError) as e:
        load_config(None, ["preset=tiny", override])
    msg = str(e.value)
    assert msg.startswith(f"command line: {key}: must ") and "\n" not in msg, msg


def test_out_of_range_in_a_manifest_names_the_file(tmp_path):
    m = tmp_path / "m.yaml"
    m.write_text("preset: tiny\npolicy:\n  lr: .nan\ndata:\n  pretrain:\n    - {dataset: a, weight: 0}\n")
    with pytest.raises(LpsError, match=r"m\.yaml: (policy\.lr|data\.pretrain\[0\]\.weight): must"):
        load_config(m)
    m.write_text("preset: tiny\ndata:\n  pretrain:\n    - {dataset: a, weight: -1}\n")
    with pytest.raises(LpsError, match=r"m\.yaml: data\.pretrain\[0\]\.weight: must be > 0, got -1"):
        load_config(m)


def test_every_shipped_manifest_and_preset_is_in_range():
    for preset in ("tiny", "small", "paper"):
        load_config(None, [f"preset={preset}"])
    for m in sorted(MANIFESTS.glob("*.yaml")):
        cfg = load_config(m)
        for v in cfg.grid:
            load_config(m, v.set)


def test_train_with_zero_steps_fails_before_anything_is_written(store, tmp_path):
    for bad in ("policy.steps=0", "policy.steps=-5", "policy.batch_size=0", "policy.lr=nan", "policy.lr=-1",
                "policy.ckpt_every=0"):
        res = invoke("train", "stage=policy", *args(store, tmp_path / "runs", "name=zero", bad))
        assert bad.split("=")[0] in one_line_error(res)
    assert not (tmp_path / "runs").exists()  # no run directory, no done marker


# ---------------------------------------------------------------------------- names and paths (#8)
@pytest.mark.parametrize("name", ["../../x", "../x", "a/b", "/abs", "..", ".", "", " ", "a\\b", "x" * 256])
def test_run_names_cannot_leave_runs_dir_or_overflow_a_file_name(name):
    with pytest.raises(LpsError) as e:
        load_config(None, ["preset=tiny", f"name={name}"])
    assert str(e.value).startswith("command line: name: "), str(e.value)


def test_train_name_escape_writes_nothing_outside_runs_dir(store, tmp_path):
    runs = tmp_path / "a" / "runs"
    res = invoke("train", "stage=policy", *args(store, runs, "name=../../x"))
    assert "name" in one_line_error(res)
    assert not (tmp_path / "x").exists() and not runs.exists()


@pytest.mark.parametrize("override, key", [
    (f"runs_dir=/tmp/{'r' * 300}", "runs_dir"), (f"store=/tmp/{'s' * 256}.zarr", "store"),
    (f"stage_dirs.policy=/tmp/{'p' * 300}/policy", "stage_dirs.policy"), ("stage_dirs.policy=", "stage_dirs.policy"),
    (f"data.target_store={'t' * 300}", "data.target_store"), (f"finetune.pretrained_run={'p' * 300}", "finetune.pretrained_run"),
    (f"runs_dir={'/deep' * 900}", "runs_dir"),
])
def test_path_settings_too_long_for_the_file_system_are_errors(override, key):
    with pytest.raises(LpsError, match=rf"^command line: {key.replace('.', '[.]')}: "):
        load_config(None, ["preset=tiny", override])


def test_long_but_legal_names_still_work():
    cfg = load_config(None, ["preset=tiny", f"name={'n' * 255}", f"runs_dir=/tmp/{'r' * 255}"])
    assert cfg.run_dir("policy").parent.name == "n" * 255


# ---------------------------------------------------------------------------- settings kept with the run (#5)
def test_changed_setting_on_a_finished_run_is_an_error_naming_it(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base")
    before = (d / "config.json").read_bytes()
    with pytest.raises(LpsError, match=r"policy\.lr 0\.0001 -> 0\.001"):
        run_policy(tiny(store, tmp_path / "runs", "name=base", "policy.lr=1e-3"))
    with pytest.raises(LpsError, match=r"policy\.down_dims \[16, 32\] -> \[16, 64\].*--force"):
        run_policy(tiny(store, tmp_path / "runs", "name=base", "policy.down_dims=16,64"))
    res = invoke("train", "stage=policy", *args(store, tmp_path / "runs", "name=base", "seed=3", "data.target_episodes=2"))
    line = one_line_error(res)
    assert "seed 0 -> 3" in line and "data.target_episodes (unset) -> 2" in line
    assert (d / "config.json").read_bytes() == before


def test_changed_setting_on_a_resumed_run_is_an_error_and_config_json_is_kept(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base", done=False, last="00000002")
    before = (d / "config.json").read_bytes()
    metrics = (d / "metrics.jsonl").read_bytes()
    with pytest.raises(LpsError, match=r"policy\.batch_size 4 -> 2"):
        run_policy(tiny(store, tmp_path / "runs", "name=base", "policy.batch_size=2"))
    assert (d / "config.json").read_bytes() == before and (d / "metrics.jsonl").read_bytes() == metrics
    assert not (d / "done").exists()


def test_settings_that_do_not_change_the_run_may_differ(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base")
    before = (d / "config.json").read_bytes()
    done = (d / "done").stat().st_mtime_ns
    same = ["device=cpu", "data.num_workers=1", "policy.log_every=3", "policy.ckpt_every=5", "policy.amp=false",
            "eval.episodes=7", "eval.methods=bc", "eval.seeds=4,5", "eval.workers=2", "world_model.deter=64",
            "value.steps=9", "finetune.lr=0.5"]
    # another experiment name reusing the run through stage_dirs, as lps experiment grids do
    cfg = tiny(store, tmp_path / "runs", "name=other", f"stage_dirs.policy={d}", *same)
    assert run_policy(cfg) == d
    assert (d / "done").stat().st_mtime_ns == done and (d / "config.json").read_bytes() == before


def test_resume_with_run_independent_settings_keeps_config_json(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base", done=False, last="00000002")
    (d / "metrics.jsonl").write_text("".join(x + "\n" for x in (trained / "metrics.jsonl").read_text().splitlines()[:2]))
    before = (d / "config.json").read_bytes()
    assert run_policy(tiny(store, tmp_path / "runs", "name=base", "policy.log_every=2", "device=cpu")) == d
    assert (d / "done").is_file() and (d / "config.json").read_bytes() == before  # never rewritten
    steps = [json.loads(x)["step"] for x in (d / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 4]  # resumed after step 2, logging every second step


def test_force_moves_the_changed_run_aside_and_trains_again(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base")
    old_config = json.loads((d / "config.json").read_text())
    res = invoke("train", "stage=policy", "--force", *args(store, tmp_path / "runs", "name=base", "policy.lr=1e-3"))
    assert res.exit_code == 0, res.output
    aside = [p for p in d.parent.iterdir() if p.name.startswith("policy.replaced-")]
    assert len(aside) == 1 and json.loads((aside[0] / "config.json").read_text()) == old_config
    assert (aside[0] / "checkpoints" / "00000004" / "model.safetensors").is_file()  # nothing lost
    assert "policy.lr 0.0001 -> 0.001" in res.output and str(aside[0]) in res.output
    assert json.loads((d / "config.json").read_text())["policy"]["lr"] == 1e-3 and (d / "done").is_file()
    assert [json.loads(x)["step"] for x in (d / "metrics.jsonl").read_text().splitlines()] == [1, 2, 3, 4]
    # --force leaves a matching run alone
    mtime = (d / "done").stat().st_mtime_ns
    res = invoke("train", "stage=policy", "--force", *args(store, tmp_path / "runs", "name=base", "policy.lr=1e-3"))
    assert res.exit_code == 0 and (d / "done").stat().st_mtime_ns == mtime
    assert len([p for p in d.parent.iterdir() if p.name.startswith("policy.replaced-")]) == 1


def test_replace_changed_runs_in_the_api(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base", done=False, last="00000002")
    changed = tiny(store, tmp_path / "runs", "name=base", "policy.steps=6").to_dict()
    with replace_changed_runs():
        Run(d, config=changed, stage="policy")
    assert not d.exists() and len(list(d.parent.glob("policy.replaced-*"))) == 1
    copy_run(trained, tmp_path / "runs", "base")
    with pytest.raises(LpsError, match=r"policy\.steps 4 -> 6"):  # outside the block: an error again
        Run(d, config=changed, stage="policy")


def _cfg_dict(*extra):
    return load_config(None, ["preset=tiny", "data.target=t", *extra]).to_dict()


@pytest.mark.parametrize("stage, override, reported", [
    ("pretrain", "world_model.deter=64", True),  # the case: a new deter on a finished world model
    ("pretrain", "data.target_episodes=30", False),  # grid variants share one pretrained model
    ("pretrain", "policy.steps=9", False),
    ("pretrain", "pretrain.action_source=eef", True),
    ("policy", "world_model.deter=64", False),
    ("policy", "data.camera=wrist", False),
    ("policy", "data.policy_cameras=agentview", True),
    ("finetune", "pretrain.steps=9", True),  # from the pretrained run: its settings are the finetune's
    ("finetune", "policy.steps=9", False),
    ("value", "policy.steps=9", True),  # a value trained on another policy
    ("value", "finetune.lr=0.5", True),
    ("value", "pretrain.steps=9", True),
    ("value", "eval.num_plans=3", False),
    ("value", "eval.execute_steps=3", False),
    ("value-vanilla", "value.units=3", True),
])
def test_stage_settings_cover_upstream_stages_and_nothing_else(stage, override, reported):
    diffs = config_differences(_cfg_dict(), _cfg_dict(override), stage)
    assert bool(diffs) == reported, diffs
    if reported:
        assert any(k == override.split("=")[0] for k, _, _ in diffs)


def test_a_tuple_setting_equals_its_json_round_trip():
    """config.json holds a tuple field (world_model.crop's boxes) as a list: a resumed run made
    with the same crop is the same run, another crop is a difference."""
    import json

    crop = "world_model.crop.agentview=[0.1,0.2,0.6,0.6]"
    saved = json.loads(json.dumps(_cfg_dict(crop)))
    assert config_differences(saved, _cfg_dict(crop), "pretrain") == []
    assert config_differences(saved, _cfg_dict("world_model.crop.agentview=[0.0,0.2,0.6,0.6]"), "pretrain")


def test_from_scratch_finetune_ignores_the_pretrain_settings():
    old = _cfg_dict("finetune.from_pretrained=false")
    assert config_differences(old, _cfg_dict("finetune.from_pretrained=false", "pretrain.steps=9"), "finetune") == []
    assert config_differences(old, _cfg_dict("pretrain.steps=9"), "finetune")[0][0] == "finetune.from_pretrained"


def test_shipped_manifests_reuse_runs_whose_settings_match():
    """The ablation and horizon manifests reuse the stages of a lift_sim grid variant: each
    reused stage's settings must equal the variant's, or the comparison would refuse them."""
    for name, base, demos in [("lift_sim_ablation.yaml", "lift_sim.yaml", 50), ("lift_sim_horizon.yaml", "lift_sim.yaml", 50),
                              ("lift_sim_cpu_ablation.yaml", "lift_sim_cpu.yaml", 30)]:
        grid = load_config(MANIFESTS / base).grid
        variant = next(load_config(MANIFESTS / base, v.set) for v in grid
                       if f"data.target_episodes={demos}" in v.set and "finetune.from_pretrained=false" not in v.set)
        cfg = load_config(MANIFESTS / name)
        for v in cfg.grid or [None]:
            c = load_config(MANIFESTS / name, v.set) if v else cfg
            for stage in ("pretrain", "policy", "finetune", "value"):
                assert c.run_dir(stage) == variant.run_dir(stage), (name, stage)
                assert config_differences(variant.to_dict(), c.to_dict(), stage) == [], (name, stage)
        # the scratch variant shares the policy of the same demo count
        scratch = next(load_config(MANIFESTS / base, v.set) for v in grid
                       if f"data.target_episodes={demos}" in v.set and "finetune.from_pretrained=false" in v.set)
        assert scratch.run_dir("policy") == variant.run_dir("policy")
        assert config_differences(variant.to_dict(), scratch.to_dict(), "policy") == []


def test_damaged_config_json_is_an_error_naming_it(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base")
    (d / "config.json").write_text('{"name": "ba')
    with pytest.raises(LpsError, match=r"config\.json: damaged JSON file"):
        run_policy(tiny(store, tmp_path / "runs", "name=base"))


# ---------------------------------------------------------------------------- the run lock (#6)
HOLD = ("import json, sys, time\nfrom pathlib import Path\nfrom lpstrain.runs import Run\n"
        "d = Path(sys.argv[1])\ncfg = json.loads((d / 'config.json').read_text()) if (d / 'config.json').is_file() else {'a': 1}\n"
        "Run(d).start(cfg)\nprint('locked', flush=True)\ntime.sleep(120)\n")


def hold_lock(d: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(d)], stdout=subprocess.PIPE, env=env)
    assert p.stdout.readline().strip() == b"locked"
    return p


def test_second_trainer_on_one_run_dir_is_refused_naming_the_holder(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base", done=False, last="00000002")
    metrics = (d / "metrics.jsonl").read_bytes()
    p = hold_lock(d)
    try:
        with pytest.raises(LpsError, match=rf"in use by process {p.pid} "):
            run_policy(tiny(store, tmp_path / "runs", "name=base"))
        line = one_line_error(invoke("train", "stage=policy", *args(store, tmp_path / "runs", "name=base")))
        assert f"process {p.pid}" in line and str(d) in line
        assert (d / "metrics.jsonl").read_bytes() == metrics and not (d / "done").exists()  # nothing logged
        with pytest.raises(LpsError, match="in use"), replace_changed_runs():  # --force never moves a live run
            Run(d, config=tiny(store, tmp_path / "runs", "name=base", "policy.steps=6").to_dict(), stage="policy")
        assert (d / "config.json").is_file()
    finally:
        p.kill()
        p.wait()
    # the holder died without finishing: its lock (a file still naming it) is taken over
    assert (d / "lock").read_text().strip() == str(p.pid)
    assert run_policy(tiny(store, tmp_path / "runs", "name=base")) == d and (d / "done").is_file()
    assert (d / "lock").read_text().strip() == str(os.getpid())


def test_a_stage_rerun_in_the_same_process_takes_its_own_lock(tmp_path):
    Run(tmp_path / "r").start({"a": 1})  # a stage that failed part-way, never finished
    run = Run(tmp_path / "r")
    run.start({"a": 1})
    run.finish()
    p = hold_lock(tmp_path / "r")  # finished: the lock is free for another process
    p.kill()
    p.wait()


def test_a_fresh_run_dir_with_other_settings_is_refused_by_start(tmp_path):
    Run(tmp_path / "r").start({"a": 1, "b": [1]})
    with pytest.raises(LpsError, match=r"b \[1\] -> \[2\]"):
        Run(tmp_path / "r").start({"a": 1, "b": [2]})
    assert json.loads((tmp_path / "r" / "config.json").read_text()) == {"a": 1, "b": [1]}


# ---------------------------------------------------------------------------- checkpoints (#7, #15)
def _nan_weights(path: Path) -> None:
    w = load_file(str(path))
    key = next(k for k in sorted(w) if k.startswith("ema.") and w[k].is_floating_point() and w[k].numel() > 1)
    w[key][0] = float("nan")
    save_file(w, str(path))


@pytest.mark.parametrize("damage, message", [
    ("empty", "the checkpoint file is empty"),
    ("truncated", "damaged checkpoint file"),
    ("garbage", "damaged checkpoint file"),
    ("nan", "non-finite value"),
    ("shape", "does not fit this model"),
])
def test_damaged_weights_are_one_line_errors_naming_the_file(store, tmp_path, trained, damage, message):
    d = copy_run(trained, tmp_path / "runs", "base")
    f = (d / "checkpoints" / "00000004" / "model.safetensors")
    data = f.read_bytes()
    if damage == "empty":
        f.write_bytes(b"")
    elif damage == "truncated":
        f.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        f.write_bytes(os.urandom(len(data)))
    elif damage == "nan":
        _nan_weights(f)
    else:
        w = load_file(str(f))
        key = next(k for k in sorted(w) if k.startswith("ema.") and w[k].ndim == 2)
        w[key] = torch.zeros(w[key].shape[0] + 1, w[key].shape[1])
        save_file(w, str(f))
    with pytest.raises(LpsError) as e:
        load_checkpoint(d, "policy")
    assert str(f.resolve()) in str(e.value) and message in str(e.value) and "\n" not in str(e.value)
    # the rollout command stops at the load, before any simulator: one line, exit 1
    line = one_line_error(invoke("policy", "rollout", str(d), "--episodes", "1", "--device", "cpu"))
    assert message in line and "model.safetensors" in line


def test_nan_weights_never_evaluate(store, tmp_path, trained):
    """The issue's "BC 0.0 +- 0.0, exit 0": a policy with NaN weights is refused where any
    evaluation loads it (evaluate -> run_job -> load_checkpoint; job_key reads the same file)."""
    from lpstrain.evaluate import run_job

    d = copy_run(trained, tmp_path / "runs", "base")
    _nan_weights(d / "checkpoints" / "00000004" / "model.safetensors")
    with pytest.raises(LpsError, match="non-finite"):
        run_job(tiny(store, tmp_path / "runs", "name=base", "device=cpu"), "bc", 0, None)


def test_load_weights_refuses_inf_anywhere_in_the_file(tmp_path):
    save_file({"net.weight": torch.tensor([[1.0, float("inf")]]), "net.bias": torch.zeros(1)}, str(tmp_path / "m.safetensors"))
    with pytest.raises(LpsError, match=r"m\.safetensors: 1 non-finite value\(s\) in net\.weight"):
        read_weights(tmp_path / "m.safetensors")


@pytest.mark.parametrize("damage", ["weights", "optimizer", "rng", "state"])
def test_resume_falls_back_to_the_last_good_checkpoint_with_a_warning(store, tmp_path, trained, capfd, damage):
    d = copy_run(trained, tmp_path / "runs", "base", done=False, last="00000004")
    (d / "metrics.jsonl").write_text("".join(x + "\n" for x in (trained / "metrics.jsonl").read_text().splitlines()[:2]))
    ck = d / "checkpoints" / "00000004"
    target = {"weights": ck / "model.safetensors", "optimizer": ck / "training_state" / "optimizer_adamw.safetensors",
              "rng": ck / "training_state" / "rng.json", "state": ck / "training_state" / "state.json"}[damage]
    target.write_bytes(target.read_bytes()[:10])
    assert run_policy(tiny(store, tmp_path / "runs", "name=base")) == d
    err = capfd.readouterr().err
    assert "warning: cannot resume from checkpoint 00000004" in err and target.name in err
    assert "resuming" in err and "from checkpoint 00000002" in err
    steps = [json.loads(x)["step"] for x in (d / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4] and (d / "done").is_file()
    # resumed exactly: the new step-4 checkpoint equals the uninterrupted run's
    a = read_weights(trained / "checkpoints" / "00000004" / "model.safetensors")
    b = read_weights(d / "checkpoints" / "00000004" / "model.safetensors")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)


def test_resume_with_every_checkpoint_damaged_is_an_error(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base", done=False)
    for step in ("00000002", "00000004"):
        (d / "checkpoints" / step / "model.safetensors").write_bytes(b"")
    line = one_line_error(invoke("train", "stage=policy", *args(store, tmp_path / "runs", "name=base")))
    assert "no checkpoint can be resumed" in line and "model.safetensors" in line
    assert not (d / "done").exists()


def test_damaged_checkpoint_json_is_an_error_naming_it(store, tmp_path, trained):
    d = copy_run(trained, tmp_path / "runs", "base")
    meta = d / "checkpoints" / "00000004" / "meta.json"
    meta.write_text(meta.read_text()[:15])
    with pytest.raises(LpsError, match=r"meta\.json: damaged JSON file"):
        load_checkpoint(d, "policy")


def test_checkpoint_files_have_the_permissions_of_the_other_files(trained):
    umask = os.umask(0)
    os.umask(umask)
    ck = trained / "checkpoints" / "00000004"
    expected = 0o666 & ~umask
    assert (ck / "meta.json").stat().st_mode & 0o777 == expected
    for f in [ck / "model.safetensors", *sorted((ck / "training_state").glob("*.safetensors"))]:
        assert f.stat().st_mode & 0o777 == expected, f


def test_checkpoints_under_a_umask_of_0022_are_0644(tmp_path):
    old = os.umask(0o022)
    try:
        Run(tmp_path / "r").save(1, {"net": torch.nn.Linear(2, 2)})
    finally:
        os.umask(old)
    assert (tmp_path / "r" / "checkpoints" / "00000001" / "model.safetensors").stat().st_mode & 0o777 == 0o644


def test_done_is_written_whole(tmp_path):
    run = Run(tmp_path / "r")
    run.start({"a": 1})
    run.finish()
    assert "finished" in json.loads((tmp_path / "r" / "done").read_text())
    assert not (tmp_path / "r" / "done.tmp").exists()


def test_resume_with_a_dangling_last_link_uses_the_newest_checkpoint(store, tmp_path, trained, capfd):
    d = copy_run(trained, tmp_path / "runs", "base", done=False)
    (d / "metrics.jsonl").write_text("".join(x + "\n" for x in (trained / "metrics.jsonl").read_text().splitlines()[:2]))
    shutil.rmtree(d / "checkpoints" / "00000004")  # `last` now points nowhere
    (d / "checkpoints" / "00000003").mkdir()  # an emptied checkpoint directory is passed over, with a warning
    assert run_policy(tiny(store, tmp_path / "runs", "name=base")) == d
    assert "cannot resume from checkpoint 00000003" in capfd.readouterr().err
    assert [json.loads(x)["step"] for x in (d / "metrics.jsonl").read_text().splitlines()] == [1, 2, 3, 4]


def test_a_run_directory_that_is_a_file_is_a_one_line_error(store, tmp_path):
    (tmp_path / "runs" / "f").mkdir(parents=True)
    (tmp_path / "runs" / "f" / "policy").write_text("not a directory")
    line = one_line_error(invoke("train", "stage=policy", *args(store, tmp_path / "runs", "name=f")))
    assert "policy: the run directory is a file" in line


def test_field_errors_survive_a_process_boundary():
    import pickle

    from lpstrain.ranges import FieldError

    e = pickle.loads(pickle.dumps(FieldError("steps", "must be > 0, got 0")))
    assert (e.field, str(e)) == ("steps", "steps: must be > 0, got 0")


def test_a_setting_added_since_a_run_counts_with_its_default():
    """A run made before a field existed was made with the field's default behaviour: reused
    by a config that keeps the default, refused by one that changes it."""
    old = _cfg_dict()
    del old["value"]["plan_bank"]
    assert config_differences(old, _cfg_dict(), "value") == []
    assert config_differences(old, _cfg_dict("value.plan_bank=4"), "value") == [("value.plan_bank", 0, 4)]
    # a field since removed is not compared
    gone = _cfg_dict()
    gone["value"]["retired_field"] = 3
    assert config_differences(gone, _cfg_dict(), "value") == []


def test_an_empty_mapping_against_entries_is_a_difference():
    """world_model.crop {} (no crop) in the old run against a box in the new config, and back."""
    box = "world_model.crop.agentview=[0.1,0.2,0.6,0.6]"
    assert config_differences(_cfg_dict(), _cfg_dict(box), "pretrain") == [
        ("world_model.crop.agentview", {}, [0.1, 0.2, 0.6, 0.6])]
    assert [k for k, _, _ in config_differences(_cfg_dict(box), _cfg_dict(), "pretrain")] == ["world_model.crop.agentview"]
