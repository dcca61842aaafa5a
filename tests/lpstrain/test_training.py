"""The training toolkit: checkpoint writing and pruning, step seeds, autocast, and one loader
shape for every stage's checkpoint."""

from __future__ import annotations

import json

import pytest
import torch

from lpsdata.errors import LpsError
from lpsdata.stats import Normalizer
from lpstrain.policy.config import PRESETS as POLICY_PRESETS
from lpstrain.policy.config import PolicyConfig
from lpstrain.policy.model import DiffusionPolicy
from lpstrain.runs import Run
from lpstrain.training import Checkpoints, Loaded, Stream, autocast, cpu_bf16_supported, load_checkpoint, step_seed
from lpstrain.value.model import RobustValue, value_meta
from lpstrain.world_model.config import PRESETS as WM_PRESETS
from lpstrain.world_model.config import WorldModelConfig
from lpstrain.world_model.model import WorldModel, world_model_meta

ACTIONS = {"min": [-1.0, -2.0, 0.0], "max": [1.0, 2.0, 4.0]}


def _checkpoints(run: Run, net: torch.nn.Module, start: int, keep_last: int) -> Checkpoints:
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    return Checkpoints(run, {"net": net}, {"sgd": opt}, start=start, total=5, every=2, keep_last=keep_last,
                       config={"a": 1}, stats={}, meta={"kind": "test"})


def _steps(run: Run) -> list[str]:
    return sorted(p.name for p in run.ckpt_dir.iterdir() if p.name.isdigit())


@pytest.mark.parametrize("keep_last, kept", [(0, ["00000002", "00000004", "00000005"]), (2, ["00000004", "00000005"])])
def test_checkpoints_every_k_steps_and_at_the_end_pruned_to_the_newest(tmp_path, keep_last, kept):
    net = torch.nn.Linear(2, 2)
    run = Run(tmp_path / "run")
    ckpts = _checkpoints(run, net, 0, keep_last)
    for step in range(1, 6):
        ckpts.step_done(step)
    ckpts.final(5)  # step 5 is already written: not again
    assert _steps(run) == kept and run.last_checkpoint().name == "00000005"
    written = (run.ckpt_dir / "00000005" / "model.safetensors").stat().st_mtime_ns

    # a run resumed at its end writes nothing; one resumed without any checkpoint writes its last
    _checkpoints(run, net, 5, keep_last).final(5)
    assert _steps(run) == kept and (run.ckpt_dir / "00000005" / "model.safetensors").stat().st_mtime_ns == written
    fresh = Run(tmp_path / "fresh")
    _checkpoints(fresh, net, 3, keep_last).final(3)
    assert _steps(fresh) == ["00000003"] and fresh.last_checkpoint().name == "00000003"


def test_step_seeds_are_the_streams_runs_were_trained_with():
    # the world model's, the policy's and the value's streams as their runs drew them: a run
    # checkpointed earlier resumes onto the same draws
    assert [step_seed(3, k, Stream.WORLD_MODEL, rank=r) for k, r in ((0, 0), (5, 0), (5, 1))] == [
        1576890651, 323678886, 3784090183]
    assert [step_seed(3, k, Stream.POLICY) for k in (0, 5)] == [1911593179790903443, 8051511506806774937]
    assert [step_seed(3, k, Stream.VALUE) for k in (0, 5)] == [300009, 300014]
    seeds = {step_seed(s, k, stream) for s in (0, 1) for k in range(4) for stream in Stream}
    assert len(seeds) == 2 * 4 * len(Stream)  # no two (seed, step, stream) share a seed
    assert step_seed(3, 5, Stream.POLICY, rank=1) == step_seed(3, 5, Stream.POLICY)  # drawn for the global batch


def test_autocast_has_one_meaning_for_every_stage(monkeypatch):
    """``amp``: bfloat16 on CUDA and on CPUs with native bfloat16 kernels, float32 elsewhere or
    when off: the policy's step, the world model's and the value's follow the same rule."""
    import lpstrain.training as training

    cpu = torch.device("cpu")
    x = torch.ones(2, 2)
    with autocast(cpu, False):
        assert (x @ x).dtype == torch.float32
    with autocast(cpu, True):
        assert (x @ x).dtype == (torch.bfloat16 if cpu_bf16_supported() else torch.float32)
    for native, dtype in ((True, torch.bfloat16), (False, torch.float32)):
        monkeypatch.setattr(training, "cpu_bf16_supported", lambda native=native: native)
        with autocast(cpu, True):
            assert (x @ x).dtype == dtype
        assert training.uses_bf16(cpu, True) is native and training.uses_bf16(cpu, False) is False


def _saved(tmp_path, name: str, modules: dict[str, torch.nn.Module], stats: dict, meta: dict):
    run = Run(tmp_path / name)
    return run.save(2, modules, config={"name": name}, stats=stats, meta=meta)


def test_load_checkpoint_returns_one_shape_for_every_stage(tmp_path):
    torch.manual_seed(0)
    norm = Normalizer(ACTIONS)
    policy = DiffusionPolicy(PolicyConfig(**POLICY_PRESETS["tiny"]["policy"]), ["agentview"], 3, norm, 0, None)
    policy.meta = {"dataset": "t"}
    wm = WorldModel(WorldModelConfig(**WM_PRESETS["tiny"]["world_model"]), 3)
    rv = RobustValue(wm.feature_dim, 16, 1, "lps", 0.99, 0.95, 0.02, 1.0)
    norm_stats = {"action_normalizer": norm.to_json()}
    saved = {
        "policy": (policy, _saved(tmp_path, "policy", {"model": policy, "ema": policy}, policy.stats_json(), policy.build_meta())),
        "world_model": (wm, _saved(tmp_path, "finetune", wm.named_modules_for_checkpoint(), norm_stats,
                                   world_model_meta(wm, "finetune", dataset="t"))),
        "value": (rv, _saved(tmp_path, "value", {"value": rv.value, "target": rv.target}, norm_stats,
                             value_meta(rv, 16, 1, context=4))),
    }
    for kind, (model, ckpt) in saved.items():
        loaded = load_checkpoint(ckpt.parent.parent, kind)
        assert isinstance(loaded, Loaded) and type(loaded.model) is type(model) and not loaded.model.training
        assert loaded.checkpoint == ckpt.resolve() and loaded.config == {"name": ckpt.parent.parent.name}
        assert loaded.meta == json.loads((ckpt / "meta.json").read_text())
        assert loaded.stats == json.loads((ckpt / "stats.json").read_text())
        assert loaded.normalizer is not None and loaded.normalizer.center.tolist() == [0.0, 0.0, 2.0]
        want, got = model.state_dict(), loaded.model.state_dict()
        assert set(want) == set(got) and all(torch.equal(want[k], got[k]) for k in want)
    assert load_checkpoint(saved["policy"][1], "policy").meta["dataset"] == "t"
    assert load_checkpoint(saved["value"][1], "value").meta["context"] == 4


def test_load_checkpoint_of_another_kind_is_an_error_naming_it(tmp_path):
    wm = WorldModel(WorldModelConfig(**WM_PRESETS["tiny"]["world_model"]), 3)
    ckpt = _saved(tmp_path, "finetune", wm.named_modules_for_checkpoint(), {"action_normalizer": None},
                  world_model_meta(wm, "finetune"))
    with pytest.raises(LpsError) as e:
        load_checkpoint(tmp_path / "finetune", "policy")
    assert str(e.value) == f"{ckpt.resolve()}: not a diffusion-policy checkpoint (meta.json kind='world_model')"
    with pytest.raises(LpsError, match=r"unknown checkpoint kind 'wm' \(valid: policy, world_model, value\)"):
        load_checkpoint(ckpt, "wm")
    assert load_checkpoint(ckpt, "world_model").normalizer is None  # pretrained on flow only
