"""Every training stage under ``torchrun --nproc_per_node 2`` (gloo on the CPU): ``lps train
stage=all`` on tiny settings, ranks that end with identical weights, rank 0 alone writing, the
policy and value trained by 2 ranks as by 1 process on the same global batches, a rank that
dies leaving no ``done``, and the commands that refuse to run under torchrun."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from typer.testing import CliRunner

from lpstrain.config import load_config
from lpstrain.policy.train import run_policy
from lpstrain.value.train import run_value
from tests.lpstrain.wm_fixtures import make_wm_store, write_manifest

ROOT = Path(__file__).resolve().parents[2]
STAGES = ("pretrain", "policy", "finetune", "value")
# The policy in float32: two ranks are checked against one process to float32's precision
# (bfloat16 autocast, amp's meaning on CPUs that have it, rounds the two reductions differently).
ARGS = ["device=cpu", "data.policy_cameras=agentview", "policy.amp=false"]


def torchrun(tmp: Path, *args: str, timeout: int = 240) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "tests.lpstrain.ddp_worker", str(tmp), *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def rows(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    """``lps train stage=all`` on 2 gloo ranks; returns (tmp dir, manifest, result, CPU seconds)."""
    tmp = tmp_path_factory.mktemp("ddp")
    manifest = write_manifest(tmp, make_wm_store(tmp), "ddp")
    cpu0 = _children_cpu()
    res = torchrun(tmp, "stage=all", f"manifest={manifest}", *ARGS)
    return tmp, manifest, res, _children_cpu() - cpu0


def _children_cpu() -> float:
    """CPU seconds used by finished child processes (torchrun and its ranks): the cost of a run,
    unlike its wall time, does not grow when other jobs share the cores."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def test_stage_all_two_ranks_identical_weights_and_one_writer(two_ranks):
    tmp, _, res, cpu_seconds = two_ranks
    assert res.returncode == 0, res.stderr[-3000:]
    assert cpu_seconds < 60, cpu_seconds
    runs = tmp / "runs" / "ddp"
    for stage in STAGES:
        w0 = load_file(str(tmp / f"rank0_{stage}.safetensors"))
        w1 = load_file(str(tmp / f"rank1_{stage}.safetensors"))
        assert set(w0) == set(w1) and w0, stage
        for k in w0:  # DDP: both ranks applied the same averaged gradients
            torch.testing.assert_close(w0[k], w1[k], rtol=0, atol=0, msg=f"{stage} {k}")
        run = runs / stage
        ck = load_file(str(run / "checkpoints" / "last" / "model.safetensors"))
        for k in w0:
            torch.testing.assert_close(ck[k], w0[k], rtol=0, atol=0, msg=f"{stage} {k}")
        # one writer: each step logged once, one event file, no leftover temporary checkpoint
        cfg = load_config(tmp / "ddp.yaml", ARGS)
        assert [r["step"] for r in rows(run)] == list(range(1, getattr(cfg, stage).steps + 1)), stage
        assert len(list(run.glob("events.out.tfevents.*"))) == 1, stage
        assert not [p.name for p in (run / "checkpoints").iterdir() if p.name.startswith(".")], stage
        assert (run / "done").is_file()
    # every stage printed the same header fields once (rank 0)
    headers = [line for line in res.stderr.splitlines() + res.stdout.splitlines() if " parameters | cpu x 2 ranks | data " in line]
    assert [h.split(":")[0] for h in headers] == ["pretrain", "policy", "finetune", "value (lps)"], headers
    assert all("episodes" in h and "frames" in h and "per rank" in h for h in headers)


def test_two_ranks_train_policy_and_value_as_one_process(two_ranks, tmp_path):
    tmp, manifest, res, _ = two_ranks
    assert res.returncode == 0, res.stderr[-3000:]
    torch.set_num_threads(1)
    ddp = tmp / "runs" / "ddp"
    # the same config in one process: the policy from scratch, the value on the 2-rank run's
    # finetuned world model and policy (the world model's latent noise is per rank)
    one = [*ARGS, f"runs_dir={tmp_path}", "name=one"]
    policy = run_policy(load_config(manifest, one))
    value = run_value(load_config(manifest, [*one, f"stage_dirs.policy={ddp / 'policy'}",
                                             f"stage_dirs.finetune={ddp / 'finetune'}"]))
    for stage, run in (("policy", policy), ("value", value)):
        w2 = load_file(str(ddp / stage / "checkpoints" / "last" / "model.safetensors"))
        w1 = load_file(str(run / "checkpoints" / "last" / "model.safetensors"))
        assert set(w1) == set(w2)
        for k in w1:
            if k.endswith("pool.proj.bias"):
                # a bias under the spatial softmax has zero gradient (softmax ignores a shift):
                # Adam scales its float noise up to lr-sized steps, different in any two runs
                continue
            torch.testing.assert_close(w2[k], w1[k], rtol=1e-4, atol=1e-5, msg=f"{stage} {k}")
        r1, r2 = rows(run), rows(ddp / stage)
        assert [r["step"] for r in r1] == [r["step"] for r in r2]
        for a, b in zip(r1, r2):  # rank 0 logs the means over both ranks: the global batch's
            for k in a:
                if k.startswith(("train/", "value/")):
                    assert b[k] == pytest.approx(a[k], rel=1e-4, abs=1e-6), (stage, a["step"], k)
    keys = set(rows(value)[-1])
    assert {"train/loss", "value/cos_sim", "value/penalty", "value/return_expert", "value/return_policy",
            "time/steps_per_s", "time/step_s"} <= keys
    assert {"train/loss", "train/lr", "train/grad_norm", "time/steps_per_s", "time/step_s"} <= set(rows(policy)[-1])


def test_a_rank_dying_mid_stage_leaves_no_done_and_the_run_resumes(two_ranks):
    tmp, manifest, res, _ = two_ranks
    assert res.returncode == 0, res.stderr[-3000:]
    args = ["stage=policy", f"manifest={manifest}", *ARGS, "name=crash", "policy.steps=6"]
    crash = torchrun(tmp, "--crash-at", "4", *args)
    assert crash.returncode != 0 and "rank 1 dies at step 4" in crash.stderr
    run = tmp / "runs" / "crash" / "policy"
    assert not (run / "done").exists()
    # rank 0 finished step 3 (it needed rank 1's gradients of step 3), so its step-2 checkpoint is whole
    assert (run / "checkpoints" / "last").resolve().name == "00000002"
    # resumed in one process: the batches of a step do not depend on the number of ranks
    torch.set_num_threads(1)
    assert run_policy(load_config(manifest, [*ARGS, "name=crash", "policy.steps=6"])) == run
    assert (run / "done").is_file()
    assert [r["step"] for r in rows(run)] == [1, 2, 3, 4, 5, 6]  # rows after step 2 of the dead run dropped
    assert len(list(run.glob("events.out.tfevents.*"))) == 2  # one per process
    ea = EventAccumulator(str(run))
    ea.Reload()  # TensorBoard purges the dead run's steps >= 3: each step once
    assert [e.step for e in ea.Scalars("train/loss")] == [1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize("argv", [["eval", "manifest=m.yaml"], ["experiment", "m.yaml"],
                                  ["ingest", "robosuite", "demo.hdf5", "--store", "s.zarr"], ["quickstart"]])
def test_commands_that_cannot_run_distributed_refuse_in_one_line(argv):
    from cli.main import app

    res = CliRunner().invoke(app, argv, env={"WORLD_SIZE": "2", "RANK": "0"})
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and f"`lps {argv[0]}` cannot run under torchrun" in lines[0], res.output
    quiet = CliRunner().invoke(app, argv, env={"WORLD_SIZE": "2", "RANK": "1"})
    assert quiet.exit_code == 1 and quiet.output == ""  # rank 0 alone says why


def test_two_ranks_train_a_value_from_a_plan_bank_as_one_process(two_ranks, tmp_path):
    """``value.plan_bank``: each rank builds the same bank and takes its block of every step's
    draw, so two ranks end with the weights of one process on the same global batches."""
    tmp, manifest, res, _ = two_ranks
    assert res.returncode == 0, res.stderr[-3000:]
    ddp = tmp / "runs" / "ddp"
    bank = [*ARGS, "value.plan_bank=2", f"stage_dirs.policy={ddp / 'policy'}", f"stage_dirs.finetune={ddp / 'finetune'}"]
    two = torchrun(tmp_path, "stage=value", f"manifest={manifest}", *bank, f"runs_dir={tmp_path / 'runs'}", "name=two")
    assert two.returncode == 0, two.stderr[-3000:]
    assert "of a bank of 2" in two.stderr + two.stdout
    torch.set_num_threads(1)
    one = run_value(load_config(manifest, [*bank, f"runs_dir={tmp_path / 'runs'}", "name=one"]))
    w1 = load_file(str(one / "checkpoints" / "last" / "model.safetensors"))
    w2 = load_file(str(tmp_path / "runs" / "two" / "value" / "checkpoints" / "last" / "model.safetensors"))
    assert set(w1) == set(w2) and w1
    for k in w1:
        torch.testing.assert_close(w2[k], w1[k], rtol=1e-4, atol=1e-5, msg=k)
    r1, r2 = rows(one), rows(tmp_path / "runs" / "two" / "value")
    assert [r["step"] for r in r1] == [r["step"] for r in r2]
    for a, b in zip(r1, r2):
        assert b["train/loss"] == pytest.approx(a["train/loss"], rel=1e-4, abs=1e-6)
