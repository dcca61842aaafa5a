"""The whole chain on tiny settings: robosuite demos -> flow -> stats -> pretrain -> policy ->
finetune -> value -> closed-loop eval, and the experiment grid reusing finished stages."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lpsdata.errors import LpsError

pytestmark = pytest.mark.sim


TINY = (
    "name: qs\npreset: tiny\n"
    "data:\n  pretrain: [{dataset: Lift_IIWA}]\n  target: Lift_Panda\n"
    "  policy_cameras: [agentview, robot0_eye_in_hand]\n"
    "eval:\n  methods: [bc, lps]\n  episodes: 1\n  seeds: [0]\n  max_steps: 12\n  num_plans: 4\n  execute_steps: 4\n  videos: 1\n"
)


@pytest.fixture(scope="module")
def quickstart(tmp_path_factory):
    """The quickstart chain (collect two robots, flow, stats, all stages, eval) on tiny settings."""
    from lpstrain.quickstart import QuickstartData, run_quickstart

    root = tmp_path_factory.mktemp("pipeline")
    manifest = root / "tiny.yaml"
    manifest.write_text(TINY)
    lines = []
    ev = run_quickstart(root / "qs", data=QuickstartData(("IIWA",), 1, "Panda", 2, 32), log=lines.append, manifest=manifest)
    return root, ev, lines


def test_quickstart_chain_writes_every_artifact(quickstart):
    from lpstrain.stages import run_stage

    root, ev, lines = quickstart
    from lpsdata.store import Store

    s = Store.open(root / "qs" / "store.zarr")
    assert s.dataset_names == ["Lift_IIWA", "Lift_Panda"]
    assert s["Lift_Panda"].num_episodes == 2 and s["Lift_IIWA"].has("flow_agentview")
    assert "stats" in s["Lift_Panda"].attrs
    runs = root / "qs" / "runs" / "qs"
    for stage in ("pretrain", "policy", "finetune", "value"):
        d = runs / stage
        assert (d / "done").is_file() and (d / "config.json").is_file() and (d / "checkpoints" / "last").exists()
    res = json.loads((ev / "results.json").read_text())
    assert set(res["methods"]) == {"bc", "lps"}
    for m in ("bc", "lps"):
        r = res["methods"][m]["per_seed"]["0"]
        assert r["episodes"] == 1 and 1 <= r["lengths"][0] <= 12
    table = (ev / "results.md").read_text()
    assert "| BC (Diffusion Policy) |" in table and "| LPS |" in table
    assert any("| LPS |" in line for line in lines)  # the table is printed
    assert "cannot tell LPS from BC" in table or "LPS is " in table  # with its paired verdict
    assert res["methods"]["lps"]["vs_bc"]["pairs"] == 1
    assert any(line.startswith("What this shows") and "lift_sim_cpu.yaml" in line for line in lines)
    assert (ev / "success.png").stat().st_size > 1000
    videos = sorted(str(p.relative_to(ev / "videos").parent) for p in (ev / "videos").rglob("episode_000_*.mp4"))
    assert videos == ["bc_seed0", "lps_seed0"]
    # a finished stage is reused, not retrained
    from lpstrain.config import load_config

    cfg = load_config(root / "tiny.yaml", [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={root / 'qs' / 'runs'}"])
    mtime = (runs / "value" / "done").stat().st_mtime
    assert run_stage("value", cfg)[0] == runs / "value" and (runs / "value" / "done").stat().st_mtime == mtime


def test_value_stage_trains_on_several_plans_per_window(tmp_path, quickstart):
    """``value.plans=2``: the value stage samples two plans per expert window from the
    quickstart's policy, and its config and metrics say so."""
    from lpstrain.config import load_config
    from lpstrain.stages import run_stage

    root, _, _ = quickstart
    qs = root / "qs" / "runs" / "qs"
    cfg = load_config(root / "tiny.yaml", [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={tmp_path}", "name=plans2",
                                           f"stage_dirs.policy={qs / 'policy'}", f"stage_dirs.finetune={qs / 'finetune'}",
                                           "value.plans=2"])
    out = run_stage("value", cfg)[0]
    assert out == tmp_path / "plans2" / "value" and (out / "done").is_file()
    assert json.loads((out / "config.json").read_text())["value"]["plans"] == 2
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    last = [r for r in rows if "value/penalty" in r][-1]
    assert last["value/penalty"] <= 0 and -1 <= last["value/cos_sim"] <= 1


def test_value_stage_from_a_plan_bank_trains_and_resumes(tmp_path, quickstart):
    """``value.plan_bank=3``: the windows are imagined once with 3 plans each, the steps draw
    2 of them per window; a run resumed from its middle checkpoint ends with the weights of the
    uninterrupted run (the bank and the draws depend on the seed and the step alone)."""
    import shutil

    from safetensors.torch import load_file

    from lpstrain.config import load_config
    from lpstrain.stages import run_stage

    root, _, _ = quickstart
    qs = root / "qs" / "runs" / "qs"
    args = [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={tmp_path}", f"stage_dirs.policy={qs / 'policy'}",
            f"stage_dirs.finetune={qs / 'finetune'}", "value.plan_bank=3", "value.plans=2"]
    out = run_stage("value", load_config(root / "tiny.yaml", [*args, "name=bank"]))[0]
    assert (out / "done").is_file() and json.loads((out / "config.json").read_text())["value"]["plan_bank"] == 3
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert all(r["value/penalty"] <= 0 and -1 <= r["value/cos_sim"] <= 1 for r in rows)
    # the same run stopped after its step-2 checkpoint, then resumed
    part = tmp_path / "part" / "value"
    shutil.copytree(out, part, symlinks=True)
    (part / "done").unlink()
    shutil.rmtree(part / "checkpoints" / "00000004")
    (part / "checkpoints" / "last").unlink()
    (part / "checkpoints" / "last").symlink_to("00000002")
    (part / "metrics.jsonl").write_text("".join(line + "\n" for line in (out / "metrics.jsonl").read_text().splitlines()[:2]))
    kept = (part / "checkpoints" / "00000002" / "model.safetensors").stat().st_mtime_ns
    assert run_stage("value", load_config(root / "tiny.yaml", [*args, "name=part"]))[0] == part
    assert (part / "checkpoints" / "00000002" / "model.safetensors").stat().st_mtime_ns == kept  # resumed, not redone
    assert (part / "checkpoints" / "last").resolve().name == "00000004" and (part / "done").is_file()
    whole, resumed = (load_file(str(d / "checkpoints" / "last" / "model.safetensors")) for d in (out, part))
    assert set(whole) == set(resumed)
    for k in whole:
        torch.testing.assert_close(resumed[k], whole[k], rtol=0, atol=0)


def test_experiment_grid_reuses_stages_and_writes_one_table(tmp_path, quickstart):
    from lpstrain.experiment import run_experiment

    root, _, _ = quickstart
    runs = tmp_path / "runs"
    qs = root / "qs" / "runs" / "qs"
    reuse = ", ".join(f"stage_dirs.{s}={qs / s}" for s in ("pretrain", "policy", "finetune", "value"))
    m = tmp_path / "grid.yaml"
    m.write_text(
        TINY.replace("name: qs", f"name: e2e\nstore: {root / 'qs' / 'store.zarr'}\nruns_dir: {runs}")
        + "grid:\n"
        f"  - {{label: pre, methods: [bc, lps], set: [{reuse}]}}\n"
        f"  - label: scratch\n    methods: [vanilla]\n    set: [name=e2e_scratch, finetune.from_pretrained=false, stage_dirs.policy={qs}/policy]\n"
    )
    out = run_experiment(m)
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [(r["variant"], r["method"]) for r in rows] == [("pre", "bc"), ("pre", "lps"), ("scratch", "vanilla")]
    assert not (runs / "e2e_scratch" / "pretrain").exists()  # from scratch: no pretraining
    assert not (runs / "e2e_scratch" / "policy").exists()  # the quickstart's policy is reused
    assert not (runs / "e2e" / "pretrain").exists() and (runs / "e2e" / "eval" / "results.json").is_file()
    assert (runs / "e2e_scratch" / "value-vanilla" / "done").is_file()
    assert "scratch: LPS, vanilla value" in (out / "results.md").read_text()


def test_eval_reuses_finished_seeds_and_workers_give_the_same_results(tmp_path, quickstart, monkeypatch):
    import lpstrain.evaluate as ev
    from lpstrain.config import load_config

    root, _, _ = quickstart
    cfg = load_config(root / "tiny.yaml", [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={root / 'qs' / 'runs'}",
                                            "eval.seeds=[0,1]", "eval.videos=0"])
    cfg.eval.workers = 2
    two = ev.evaluate(cfg, tmp_path / "two")
    assert sorted(p.name for p in (tmp_path / "two" / "per_seed").iterdir()) == [
        "bc_seed0.json", "bc_seed1.json", "lps_seed0.json", "lps_seed1.json"]
    cfg.eval.workers = 1
    one = ev.evaluate(cfg, tmp_path / "one")
    assert one["methods"] == two["methods"]  # same episodes in worker processes as in this one

    # finished jobs are reused: nothing runs again, and only a new seed runs
    ran = []

    def fake_job(cfg, method, seed, video_dir, position=None, threads=None, pools=None):
        ran.append((method, seed))
        return {"success_rate": 1.0, "successes": [True], "lengths": [3], "seeds": [0], "episodes": 1}

    monkeypatch.setattr(ev, "run_job", fake_job)
    assert ev.evaluate(cfg, tmp_path / "one")["methods"] == one["methods"] and ran == []
    cfg.eval.seeds = [0, 1, 2]
    res = ev.evaluate(cfg, tmp_path / "one")
    assert ran == [("bc", 2), ("lps", 2)]
    assert res["methods"]["bc"]["per_seed"]["0"] == one["methods"]["bc"]["per_seed"]["0"]
    # a changed setting or a retrained checkpoint makes the old results stale
    ran.clear()
    cfg.eval.num_plans = 2
    ev.evaluate(cfg, tmp_path / "one")
    assert sorted(ran) == [("lps", 0), ("lps", 1), ("lps", 2)]

    # the runs, the store and the results copied elsewhere: nothing runs again (the key holds
    # the checkpoints' contents and the simulator's settings, not where they lie)
    import shutil

    from safetensors.torch import load_file, save_file

    from lpstrain.runs import find_checkpoint

    moved = tmp_path / "moved"
    shutil.copytree(root / "qs", moved, symlinks=True)
    shutil.copytree(tmp_path / "one", moved / "one")
    cfg.store, cfg.runs_dir = str(moved / "store.zarr"), str(moved / "runs")
    ran.clear()
    assert ev.evaluate(cfg, moved / "one")["methods"].keys() == {"bc", "lps"} and ran == []
    # a retrained policy: every method that loads it runs again
    weights = find_checkpoint(cfg.run_dir("policy")) / "model.safetensors"
    assert str(moved) in str(weights)
    w = load_file(str(weights))
    name = sorted(w)[0]
    w[name] = w[name] + 1
    save_file(w, str(weights))
    ev.evaluate(cfg, moved / "one")
    assert sorted(ran) == [(m, s) for m in ("bc", "lps") for s in (0, 1, 2)]
    kept = json.loads((moved / "one" / "per_seed" / "bc_seed0.json").read_text())
    assert kept["sources"]["checkpoints"]["policy"] == str(weights.parent)


def test_eval_in_several_simulator_processes_gives_the_same_results(tmp_path, quickstart, monkeypatch):
    """eval.envs=2: the same per-episode results, videos and per_seed cache as eval.envs=1 (the
    cache is reused across the two: its key does not depend on eval.envs)."""
    import lpstrain.evaluate as ev
    from lpstrain.config import load_config

    root, _, _ = quickstart
    cfg = load_config(root / "tiny.yaml", [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={root / 'qs' / 'runs'}",
                                            "eval.episodes=2", "eval.videos=2", "eval.envs=1"])
    one = ev.evaluate(cfg, tmp_path / "one")
    cfg.eval.envs = 2
    started = []

    class CountedPool(ev.EnvPool):
        def __init__(self, make, n):
            started.append(n)
            super().__init__(make, n)

    monkeypatch.setattr(ev, "EnvPool", CountedPool)
    two = ev.evaluate(cfg, tmp_path / "two")
    assert one["methods"] == two["methods"]
    # the jobs (bc and lps at each seed: other scenes, other cameras) ran in turn in one set of
    # simulator processes, rebuilt for each
    assert started == [2] and len(two["methods"]) * len(cfg.eval.seeds) > 1
    for m in ("bc", "lps"):
        assert two["methods"][m]["per_seed"]["0"]["episodes"] == 2
        assert (sorted(p.name.split("_")[1] for p in (tmp_path / "two" / "videos" / f"{m}_seed0").iterdir())
                == sorted(p.name.split("_")[1] for p in (tmp_path / "one" / "videos" / f"{m}_seed0").iterdir())
                == ["000", "001"])
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "one" / "per_seed").iterdir()}
    ev.evaluate(cfg, tmp_path / "one")  # envs=2 reuses what envs=1 wrote
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "one" / "per_seed").iterdir()} == before


def test_policy_selection_rollouts_in_several_simulator_processes_are_the_same(quickstart):
    """The dev rollouts of checkpoint selection with eval.envs=2 are eval.envs=1's episodes."""
    from lpstrain.config import load_config
    from lpstrain.evaluate import split_base_seed
    from lpstrain.policy.select import kept_checkpoints, rollout_checkpoints

    root, _, _ = quickstart
    cfg = load_config(root / "tiny.yaml", [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={root / 'qs' / 'runs'}",
                                            "eval.envs=1"])
    ckpts = [str(c) for _, c in kept_checkpoints(cfg.run_dir("policy"))][-2:]
    base = split_base_seed("dev", 0)
    one = rollout_checkpoints(cfg, ckpts, 2, 10, base)
    cfg.eval.envs = 2
    got = []
    two = rollout_checkpoints(cfg, ckpts, 2, 10, base, on_result=lambda i, r: got.append(i))
    assert len(one) == len(ckpts) and got == list(range(len(ckpts)))
    for a, b in zip(one, two):
        assert (a["successes"], a["lengths"], a["seeds"]) == (b["successes"], b["lengths"], b["seeds"])


def test_eval_command_reuses_the_finished_results(quickstart):
    from typer.testing import CliRunner

    from cli.main import app

    root, ev, _ = quickstart
    cached = sorted(p.name for p in (ev / "per_seed").iterdir())
    assert cached == ["bc_seed0.json", "lps_seed0.json"]
    before = {p.name: p.stat().st_mtime_ns for p in (ev / "per_seed").iterdir()}
    res = CliRunner().invoke(app, ["eval", f"manifest={root / 'tiny.yaml'}", f"store={root / 'qs' / 'store.zarr'}",
                                   f"runs_dir={root / 'qs' / 'runs'}", "methods=bc,lps", "seeds=0", "workers=2"])
    assert res.exit_code == 0, res.output
    assert "| BC (Diffusion Policy) |" in res.output and "| LPS |" in res.output
    assert {p.name: p.stat().st_mtime_ns for p in (ev / "per_seed").iterdir()} == before  # nothing ran again


def test_a_world_model_of_two_cameras_steers(tmp_path, quickstart):
    """data.extra_cameras through every stage after pretraining: the quickstart's agentview
    pretraining finetuned with the wrist camera beside it, its value trained on both cameras'
    windows, and the steering evaluation rendering and filtering both."""
    import lpstrain.evaluate as ev
    from lpstrain.config import load_config
    from lpstrain.stages import run_stage
    from lpstrain.training import load_checkpoint

    root, _, _ = quickstart
    qs = root / "qs" / "runs" / "qs"
    cfg = load_config(root / "tiny.yaml", [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={tmp_path / 'runs'}",
                                            "name=two_cams", "data.extra_cameras=[robot0_eye_in_hand]",
                                            f"stage_dirs.pretrain={qs / 'pretrain'}", f"stage_dirs.policy={qs / 'policy'}",
                                            "eval.methods=[lps]", "eval.videos=0"])
    for stage in ("finetune", "value"):
        run_stage(stage, cfg)
    wm = load_checkpoint(cfg.run_dir("finetune"), "world_model").model
    assert wm.cameras == ("agentview", "robot0_eye_in_hand")
    res = ev.evaluate(cfg, tmp_path / "eval")
    r = res["methods"]["lps"]["per_seed"]["0"]
    assert r["episodes"] == 1 and 1 <= r["lengths"][0] <= 12


def test_consensus_evaluates_from_the_policy_alone(tmp_path, quickstart):
    """eval.methods=[consensus]: an experiment with a policy and no world model or value
    evaluates; its results depend on the policy and on num_plans / execute_steps, not on the
    value's planner settings; eval.envs=2 gives eval.envs=1's episodes."""
    import lpstrain.evaluate as ev
    from lpstrain.config import load_config
    from lpstrain.experiment import stages_for

    assert stages_for(["bc", "consensus"], True) == ["policy", "select"]
    assert stages_for(["consensus", "lps"], True) == ["pretrain", "policy", "select", "finetune", "value:lps"]
    root, _, _ = quickstart
    qs = root / "qs" / "runs" / "qs"
    cfg = load_config(root / "tiny.yaml", [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={tmp_path / 'runs'}",
                                            "name=consensus", f"stage_dirs.policy={qs / 'policy'}",
                                            "eval.methods=[bc,consensus]", "eval.episodes=2", "eval.videos=1", "eval.envs=1"])
    assert not cfg.run_dir("finetune").exists() and not cfg.run_dir("value").exists()
    one = ev.evaluate(cfg, tmp_path / "one")
    r = one["methods"]["consensus"]["per_seed"]["0"]
    assert r["episodes"] == 2 and all(1 <= n <= 12 for n in r["lengths"])
    kept = json.loads((tmp_path / "one" / "per_seed" / "consensus_seed0.json").read_text())
    assert set(kept["key"]["checkpoints"]) == {"policy"}
    assert kept["key"]["settings"]["num_plans"] == 4 and "weighting" not in kept["key"]["settings"]
    assert len(list((tmp_path / "one" / "videos" / "consensus_seed0").glob("*.mp4"))) == 1
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "one" / "per_seed").iterdir()}
    cfg.eval.weighting, cfg.eval.filter = "mean", "episode"  # read by the value's steering only
    assert ev.evaluate(cfg, tmp_path / "one")["methods"] == one["methods"]
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "one" / "per_seed").iterdir()} == before
    cfg.eval.envs = 2
    assert ev.evaluate(cfg, tmp_path / "two")["methods"] == one["methods"]
    # each kept result records how many simulator processes made it
    assert kept["sources"]["envs"] == 1
    assert json.loads((tmp_path / "two" / "per_seed" / "consensus_seed0.json").read_text())["sources"]["envs"] == 2


def test_the_oracle_tries_every_plan_in_the_episodes_own_simulator(tmp_path, quickstart, monkeypatch):
    """eval.methods=[oracle]: from the policy alone; each decision tries eval.num_plans plans'
    eval.execute_steps actions in the episode's simulator (SimEnv.lookahead) before executing
    one; it runs in one simulator whatever eval.envs says, and its results depend on the policy
    and on num_plans / execute_steps only."""
    import math

    import lpstrain.evaluate as ev
    from lpsdata.sim import SimEnv
    from lpstrain.config import load_config
    from lpstrain.experiment import stages_for

    assert stages_for(["bc", "oracle"], True) == ["policy", "select"]
    root, _, _ = quickstart
    qs = root / "qs" / "runs" / "qs"
    cfg = load_config(root / "tiny.yaml", [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={tmp_path / 'runs'}",
                                            "name=oracle", f"stage_dirs.policy={qs / 'policy'}",
                                            "eval.methods=[oracle]", "eval.episodes=2", "eval.videos=0", "eval.envs=2"])
    tried = []
    lookahead = SimEnv.lookahead
    monkeypatch.setattr(SimEnv, "lookahead", lambda self, actions: tried.append(len(actions)) or lookahead(self, actions))
    res = ev.evaluate(cfg, tmp_path / "one")
    r = res["methods"]["oracle"]["per_seed"]["0"]
    assert r["episodes"] == 2 and all(1 <= n <= 12 for n in r["lengths"])
    decisions = sum(math.ceil(n / cfg.eval.execute_steps) for n in r["lengths"])
    assert len(tried) == cfg.eval.num_plans * decisions and set(tried) == {cfg.eval.execute_steps}
    kept = json.loads((tmp_path / "one" / "per_seed" / "oracle_seed0.json").read_text())
    assert set(kept["key"]["checkpoints"]) == {"policy"} and "weighting" not in kept["key"]["settings"]
    assert kept["sources"]["envs"] == 1  # eval.envs=2 asked for, one simulator used
    with pytest.raises(LpsError, match="eval.envs=1"):
        ev.batch_planner("oracle", cfg, None, "cpu")


def test_steering_regret_scores_lps_own_episodes_without_changing_them(tmp_path, quickstart):
    """benchmarks/steering_regret.py: LPS episodes with every decision's plans also tried in the
    simulator are `lps eval eval.envs=1`'s episodes, step for step (the lookahead undoes itself);
    each decision keeps the value's, the simulator's and consensus's score of every plan, and
    with --observed-value the value's on the frames each plan produced."""
    import copy
    import math

    import lpstrain.evaluate as ev
    from benchmarks.steering_regret import diagnose
    from lpstrain.config import load_config

    root, _, _ = quickstart
    qs = root / "qs" / "runs" / "qs"
    cfg = load_config(root / "tiny.yaml", [f"store={root / 'qs' / 'store.zarr'}", f"runs_dir={tmp_path / 'runs'}",
                                            "name=regret", *(f"stage_dirs.{s}={qs / s}" for s in ("policy", "finetune", "value")),
                                            "eval.methods=[lps]", "eval.episodes=2", "eval.videos=0", "eval.envs=1"])
    res = diagnose(copy.deepcopy(cfg), train_seed=0, episodes=2, eval_seed=0, split="dev")
    ref = ev.evaluate(cfg, tmp_path / "eval")["methods"]["lps"]["per_seed"]["0"]
    assert res["successes"] == ref["successes"] and res["lengths"] == ref["lengths"]
    assert len(res["decisions"]) == sum(math.ceil(n / cfg.eval.execute_steps) for n in res["lengths"])
    assert all(len(d[k]) == cfg.eval.num_plans for d in res["decisions"] for k in ("value", "lookahead", "consensus"))
    assert res["summary"]["decisions"] == len(res["decisions"]) and 0 <= res["summary"]["value"]["agree"] <= 1
    # the same tries rendering the world model's camera: the same episodes and simulator scores
    # and the value also on the states filtered from each plan's frames
    seen = diagnose(copy.deepcopy(cfg), train_seed=0, episodes=2, eval_seed=0, split="dev", observed_value=True)
    assert seen["successes"] == res["successes"] and seen["lengths"] == res["lengths"]
    # (the renders' mj_forward moves the tried physics at float rounding only)
    np.testing.assert_allclose([d["lookahead"] for d in seen["decisions"]], [d["lookahead"] for d in res["decisions"]],
                               rtol=1e-6, atol=1e-9)
    assert [d["value"] for d in seen["decisions"]] == [d["value"] for d in res["decisions"]]
    assert all(len(d["value_observed"]) == cfg.eval.num_plans for d in seen["decisions"])
    assert seen["summary"]["value_observed"]["agree"] is not None
    assert -1 <= (seen["summary"]["imagined_vs_observed"]["spearman"] or 0) <= 1
