"""Checkpoints: safetensors + JSON round trip of weights, optimizer and RNG state; last/done."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lpsdata.errors import LpsError
from lpstrain.runs import Run, find_checkpoint, load_state, save_state


def test_checkpoint_round_trip_restores_weights_optimizer_and_rng(tmp_path):
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(3):
        opt.zero_grad()
        net(torch.randn(8, 3)).pow(2).mean().backward()
        opt.step()
    run = Run(tmp_path / "run")
    run.start({"a": 1})
    ckpt = run.save(3, {"net": net}, {"opt": opt}, config={"a": 1}, stats={"action": {"min": [0]}})
    expected_next = torch.randn(2)
    expected_np = np.random.rand()

    net2 = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 1))
    opt2 = torch.optim.Adam(net2.parameters(), lr=1e-2)
    step, _ = Run(tmp_path / "run").restore({"net": net2}, {"opt": opt2})
    assert step == 3
    for a, b in zip(net.parameters(), net2.parameters()):
        assert torch.equal(a, b)
    s1, s2 = opt.state_dict(), opt2.state_dict()
    assert s1["param_groups"] == s2["param_groups"]
    assert all(torch.equal(s1["state"][k]["exp_avg"], s2["state"][k]["exp_avg"]) for k in s1["state"])
    assert torch.equal(torch.randn(2), expected_next)  # torch RNG restored
    assert np.random.rand() == expected_np  # numpy RNG restored
    assert find_checkpoint(tmp_path / "run") == ckpt
    assert find_checkpoint(tmp_path / "run" / "checkpoints" / "3") == ckpt  # the step as typed, unpadded
    with pytest.raises(LpsError, match="checkpoints there: 00000003, last"):
        find_checkpoint(tmp_path / "run" / "checkpoints" / "7")
    assert json.loads((ckpt / "stats.json").read_text()) == {"action": {"min": [0]}}
    assert not list(ckpt.rglob("*.pt")) and not list(ckpt.rglob("*.pkl"))
    run.finish()
    assert run.done


def test_find_checkpoint_names_a_grids_training_seeds(tmp_path):
    """A grid's stage directory holds one run per training seed: the error names them."""
    net = torch.nn.Linear(2, 1)
    run = Run(tmp_path / "grid" / "policy" / "seed0")
    run.start({"a": 1})
    run.save(5, {"net": net}, {}, config={"a": 1})
    assert find_checkpoint(tmp_path / "grid" / "policy" / "seed0").name == "00000005"
    with pytest.raises(LpsError, match=r"one directory per training seed there \(seed0\)"):
        find_checkpoint(tmp_path / "grid" / "policy")


def test_nested_state_round_trip(tmp_path):
    state = {"a": torch.arange(3), "b": [1, 2.5, "x", None, (torch.ones(2), True)], 3: {"c": torch.zeros(1)}}
    save_state(tmp_path / "st", state)
    back = load_state(tmp_path / "st")
    assert torch.equal(back["a"], state["a"]) and back["b"][:4] == [1, 2.5, "x", None]
    assert torch.equal(back["b"][4][0], torch.ones(2)) and back["b"][4][1] is True
    assert torch.equal(back[3]["c"], torch.zeros(1))


def test_last_points_to_newest_complete_checkpoint(tmp_path):
    net = torch.nn.Linear(2, 2)
    run = Run(tmp_path / "r")
    run.save(1, {"net": net})
    run.save(2, {"net": net})
    (run.ckpt_dir / ".tmp-00000003").mkdir()  # a checkpoint killed while being written
    assert run.last_checkpoint().name == "00000002"


def test_a_run_copied_without_its_links_is_an_error_naming_the_link(tmp_path):
    """`cp -r` of a run turns checkpoints/last and checkpoints/selected into copies; the next
    checkpoint or selection names the directory and how to copy a run instead of failing on an
    OS error. A run copied with its links goes on."""
    import shutil

    import pytest

    from lpsdata.errors import LpsError
    from lpstrain.policy.select import point_selected

    net = torch.nn.Linear(2, 2)
    run = Run(tmp_path / "r")
    run.save(1, {"net": net})
    run.save(2, {"net": net})
    point_selected(run.root, 1)
    shutil.copytree(run.root, tmp_path / "kept", symlinks=True)
    shutil.copytree(run.root, tmp_path / "flat")  # links followed: copies
    kept, flat = Run(tmp_path / "kept"), Run(tmp_path / "flat")
    kept.save(3, {"net": net})
    point_selected(kept.root, 2)
    assert (kept.ckpt_dir / "last").resolve().name == "00000003" and (kept.ckpt_dir / "selected").resolve().name == "00000002"
    with pytest.raises(LpsError, match=r"checkpoints/last is a directory, not a link .*cp -a"):
        flat.save(3, {"net": net})
    assert not (flat.ckpt_dir / "00000003").exists()  # nothing written
    with pytest.raises(LpsError, match=r"checkpoints/selected is a directory, not a link"):
        point_selected(flat.root, 2)


def test_checkpoint_digest_follows_contents_not_paths(tmp_path):
    """What an evaluation's cache is keyed by: a copied checkpoint has the same digest; other
    weights or stats change it, its training state does not."""
    import shutil

    import pytest

    from lpsdata.errors import LpsError
    from lpstrain.runs import checkpoint_digest

    net = torch.nn.Linear(2, 2)
    run = Run(tmp_path / "r")
    run.save(1, {"net": net}, stats={"mean": [0.0]})
    ck = run.ckpt_dir / "00000001"
    shutil.copytree(run.root, tmp_path / "copy", symlinks=True)
    copy = tmp_path / "copy" / "checkpoints" / "00000001"
    d = checkpoint_digest(ck)
    assert len(d) == 64 and checkpoint_digest(copy) == d == checkpoint_digest(find_checkpoint(tmp_path / "copy"))
    (copy / "training_state" / "state.json").write_text('{"step": 7}')
    assert checkpoint_digest(copy) == d  # resuming state is not what an evaluation loads
    (copy / "stats.json").write_text('{"mean": [1.0]}')
    assert checkpoint_digest(copy) != d
    with torch.no_grad():
        net.weight += 1
    run.save(2, {"net": net}, stats={"mean": [0.0]})
    assert checkpoint_digest(run.ckpt_dir / "00000002") != d
    with pytest.raises(LpsError, match="no model.safetensors"):
        checkpoint_digest(run.ckpt_dir / "00000001" / "training_state")


def test_a_kept_result_is_read_back_only_under_its_key(tmp_path):
    from lpstrain.runs import cached_result, keep_result

    f = tmp_path / "per_seed" / "bc_seed0.json"
    keep_result(f, {"a": 1}, {"success_rate": 0.5}, {"checkpoints": {"policy": "/somewhere"}})
    assert cached_result(f, {"a": 1}) == {"success_rate": 0.5}
    assert json.loads(f.read_text())["sources"] == {"checkpoints": {"policy": "/somewhere"}}
    assert cached_result(f, {"a": 2}) is None and cached_result(tmp_path / "none.json", {"a": 1}) is None
    f.write_text('{"key": {"a": 1}, "res')  # damaged: computed again, not an error
    assert cached_result(f, {"a": 1}) is None
    assert [p.name for p in f.parent.iterdir()] == ["bc_seed0.json"]  # no temporary left
