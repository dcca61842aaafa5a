"""Every shipped manifest validates, and its grid variants resolve."""

from __future__ import annotations

from pathlib import Path

import pytest

from lpstrain.config import load_config

MANIFESTS = sorted((Path(__file__).resolve().parents[2] / "manifests").glob("*.yaml"))


def test_manifests_exist():
    names = {p.name for p in MANIFESTS}
    assert {"quickstart.yaml", "lift_sim.yaml", "lift_sim_ablation.yaml", "lift_sim_horizon.yaml", "real.yaml", "mix.yaml"} <= names


@pytest.mark.parametrize("path", MANIFESTS, ids=lambda p: p.name)
def test_manifest_and_its_variants_load(path):
    cfg = load_config(path)
    assert cfg.name
    for v in cfg.grid:
        variant = load_config(path, v.set)
        assert set(v.methods) <= {"bc", "lps", "vanilla", "bootstrap"}
        assert variant.data.target == cfg.data.target


def test_paper_manifests_agree_with_the_runs_they_reuse():
    """The ablation and horizon grids reuse the stages of lift_sim.yaml's 50-demo variant, so
    they must describe the same data, camera and world model."""
    root = MANIFESTS[0].parent
    lift = load_config(root / "lift_sim.yaml")
    assert (lift.name, lift.store, lift.data.target) == ("lift_sim", "data/lift_sim.zarr", "Lift_Panda")
    fifty = next(load_config(root / "lift_sim.yaml", v.set) for v in lift.grid if "data.target_episodes=50" in v.set)
    for name in ("lift_sim_ablation.yaml", "lift_sim_horizon.yaml"):
        cfg = load_config(root / name)
        assert cfg.stage_dirs["finetune"] == str(fifty.run_dir("finetune"))
        assert (cfg.store, cfg.data.camera, cfg.data.target_episodes, cfg.data.heldout_episodes) == (
            fifty.store, fifty.data.camera, fifty.data.target_episodes, fifty.data.heldout_episodes)
        assert cfg.world_model == fifty.world_model
