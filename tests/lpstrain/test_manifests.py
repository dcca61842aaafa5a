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


@pytest.mark.parametrize("name, base, demos", [("lift_sim_ablation.yaml", "lift_sim.yaml", 50),
                                              ("lift_sim_horizon.yaml", "lift_sim.yaml", 50),
                                              ("lift_sim_cpu_ablation.yaml", "lift_sim_cpu.yaml", 30)])
def test_grids_agree_with_the_runs_they_reuse(name, base, demos):
    """The ablation and horizon grids reuse the stages of a variant of another manifest's grid,
    so they must describe the same data, camera and world model (and, where they reuse its
    evaluations, the same evaluation settings)."""
    root = MANIFESTS[0].parent
    lift = load_config(root / "lift_sim.yaml")
    assert (lift.name, lift.store, lift.data.target) == ("lift_sim", "data/lift_sim.zarr", "Lift_Panda")
    grid = load_config(root / base).grid
    variant = next(load_config(root / base, v.set) for v in grid
                   if f"data.target_episodes={demos}" in v.set and "finetune.from_pretrained=false" not in v.set)
    cfg = load_config(root / name)
    assert cfg.stage_dirs["finetune"] == str(variant.run_dir("finetune"))
    assert cfg.stage_dirs["pretrain"] == str(variant.run_dir("pretrain"))
    assert (cfg.store, cfg.data.camera, cfg.data.target_episodes, cfg.data.heldout_episodes) == (
        variant.store, variant.data.camera, variant.data.target_episodes, variant.data.heldout_episodes)
    assert cfg.world_model == variant.world_model and cfg.value == variant.value
    # the reused policy runs are selected with the same settings, per training seed
    assert cfg.policy == variant.policy
    assert set(cfg.train_seeds) <= set(variant.train_seeds)
    if "eval" in cfg.stage_dirs:
        assert cfg.stage_dirs["eval"] == str(variant.run_dir("eval")) and cfg.eval == variant.eval
