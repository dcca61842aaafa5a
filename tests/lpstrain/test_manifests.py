"""Every shipped manifest validates, and its grid variants resolve."""

from __future__ import annotations

from pathlib import Path

import pytest

from lpstrain.config import load_config
from lpstrain.evaluate import METHODS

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
        assert set(v.methods) <= set(METHODS)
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


def test_the_levers_grid_reuses_the_table_runs_and_never_its_test_evaluations():
    """lift_sim_cpu_levers.yaml decides on dev episodes: its 30-demo rows steer the policy and
    world model of lift_sim_cpu.yaml's 30-demo row (same settings, its training seed 2), every
    row shares that grid's pretraining, and no evaluation of it lands in the table's."""
    root = MANIFESTS[0].parent
    table = load_config(root / "lift_sim_cpu.yaml")
    row30 = next(load_config(root / "lift_sim_cpu.yaml", v.set) for v in table.grid
                 if "data.target_episodes=30" in v.set and "finetune.from_pretrained=false" not in v.set)
    levers = load_config(root / "lift_sim_cpu_levers.yaml")
    assert set(levers.train_seeds) <= set(table.train_seeds)
    table_evals = {str(load_config(root / "lift_sim_cpu.yaml", v.set).run_dir("eval")) for v in table.grid}
    for v in levers.grid:
        cfg = load_config(root / "lift_sim_cpu_levers.yaml", v.set)
        assert cfg.eval.split == "dev" and str(cfg.run_dir("eval")) not in table_evals
        assert cfg.run_dir("pretrain") == row30.run_dir("pretrain")
        assert (cfg.store, cfg.data.camera, cfg.data.policy_cameras, cfg.world_model, cfg.pretrain, cfg.finetune, cfg.policy) == (
            row30.store, row30.data.camera, row30.data.policy_cameras, row30.world_model, row30.pretrain, row30.finetune,
            row30.policy)
        assert (cfg.value.units, cfg.value.horizon) == (row30.value.units, row30.value.horizon)
        # the longer values are levers: 4000 steps, and the paper's 20000 x 64 from a plan bank
        assert cfg.value.steps == row30.value.steps or "value.steps=4000" in v.set or cfg.value.plan_bank == 8
        if cfg.data.target_episodes == 30:
            assert cfg.run_dir("policy") == row30.run_dir("policy") and cfg.run_dir("finetune") == row30.run_dir("finetune")
    # the 5-demo levers steer the 5-demo row's policy and world model; a row that changes only
    # the planner also scores with its value
    row5 = next(load_config(root / "lift_sim_cpu_levers.yaml", v.set) for v in levers.grid if "name=lift_sim_cpu_5" in v.set)
    levers5 = [load_config(root / "lift_sim_cpu_levers.yaml", v.set) for v in levers.grid
               if "data.target_episodes=5" in v.set and "name=lift_sim_cpu_5" not in v.set]
    assert len(levers5) >= 4
    for cfg in levers5:
        assert cfg.run_dir("policy") == row5.run_dir("policy") and cfg.run_dir("finetune") == row5.run_dir("finetune")
        if cfg.value == row5.value:
            assert cfg.run_dir("value") == row5.run_dir("value") and cfg.eval != row5.eval
        else:
            assert cfg.run_dir("value") != row5.run_dir("value")


def test_the_pretraining_action_grid_differs_from_the_table_in_the_action_alone():
    """lift_sim_cpu_pretrain_action.yaml (flow / eef / none): its flow rows are lift_sim_cpu.yaml's
    own rows (every stage's run reused), and each eef / none row steers the same policy with
    the same settings but the pretraining action, from a pretraining of its own."""
    root = MANIFESTS[0].parent
    table = {v.set[0]: load_config(root / "lift_sim_cpu.yaml", v.set) for v in load_config(root / "lift_sim_cpu.yaml").grid}
    grid = load_config(root / "lift_sim_cpu_pretrain_action.yaml")
    assert grid.train_seeds == load_config(root / "lift_sim_cpu.yaml").train_seeds
    sources = {}
    for v in grid.grid:
        cfg = load_config(root / "lift_sim_cpu_pretrain_action.yaml", v.set)
        row = table[f"name=lift_sim_cpu_{cfg.data.target_episodes}"]
        sources.setdefault(cfg.data.target_episodes, set()).add(cfg.pretrain.action_source)
        assert cfg.run_dir("policy") == row.run_dir("policy")
        assert (cfg.world_model, cfg.finetune, cfg.value, cfg.eval, cfg.policy, cfg.data.camera) == (
            row.world_model, row.finetune, row.value, row.eval, row.policy, row.data.camera)
        assert cfg.pretrain.steps == row.pretrain.steps and cfg.data.pretrain == row.data.pretrain
        if cfg.pretrain.action_source == "flow":
            assert all(cfg.run_dir(s) == row.run_dir(s) for s in ("pretrain", "finetune", "value", "eval"))
        else:
            assert cfg.run_dir("pretrain") not in (row.run_dir("pretrain"),) and cfg.run_dir("eval") != row.run_dir("eval")
    assert sources == {30: {"flow", "eef", "none"}, 50: {"flow", "eef", "none"}}


def test_every_shared_run_directory_means_one_run_across_all_manifests():
    """A grid shares a stage's run between its rows (``stage_dirs``), and some grids share runs
    of another manifest's grid. Over every (variant, training seed) of every shipped manifest,
    the runs resolved to one directory must agree on that stage's settings (the keys a resumed
    or reused run is checked against): a row of the Can grid pointing at Lift's policies would
    stop that grid at its first reuse."""
    from lpstrain.config import config_differences
    from lpstrain.experiment import grid_runs

    seen: dict[tuple[str, str], tuple[str, dict]] = {}
    clashes = []
    bc_policies, steered_policies = set(), set()
    for path in MANIFESTS:
        cfg = load_config(path)
        if not cfg.grid:
            continue
        # a header that says its store_recipe builds the store has one
        assert cfg.store_recipe is not None or "store_recipe below" not in path.read_text(), path.name
        for run in grid_runs(path):
            (bc_policies if "bc" in run.cfg.eval.methods else steered_policies).add(str(run.cfg.run_dir("policy")))
            for stage, cfg in (("pretrain", run.pretrain_cfg), ("policy", run.cfg), ("finetune", run.cfg)):
                if stage == "pretrain" and not cfg.finetune.from_pretrained:
                    continue
                if stage == "finetune" and set(cfg.eval.methods) == {"bc"}:
                    continue
                where = str(cfg.run_dir(stage))
                resolved = cfg.to_dict()
                if (stage, where) in seen:
                    first, other = seen[(stage, where)]
                    diff = config_differences(other, resolved, stage)
                    if diff:
                        clashes.append(f"{stage} {where}: {first} vs {path.name} ({run.variant.label}): {diff[:2]}")
                else:
                    seen[(stage, where)] = (f"{path.name} ({run.variant.label})", resolved)
    assert not clashes, "\n".join(clashes)
    assert len(seen) > 20
    # a row that steers a shared policy reports against that policy's own BC row
    assert steered_policies <= bc_policies, sorted(steered_policies - bc_policies)


def test_the_can_value_grid_steers_the_can_table_runs_on_dev_episodes_only():
    """can_sim_cpu_value.yaml decided the value's budget on dev episodes: each row steers the
    pretraining and world model of can_sim_cpu.yaml's 30-demo row and the 6000-step policy that
    row trained before its policy budget was chosen (moved to runs/can_sim_cpu_30_steps6000/);
    its first row has that policy's value (the paper's budget from a plan bank), the second the
    500-step value the grid first trained, and no run or evaluation lands in the table's."""
    root = MANIFESTS[0].parent
    table = load_config(root / "can_sim_cpu.yaml")
    row30 = next(load_config(root / "can_sim_cpu.yaml", v.set) for v in table.grid
                 if "data.target_episodes=30" in v.set and "finetune.from_pretrained=false" not in v.set)
    table_runs = {str(load_config(root / "can_sim_cpu.yaml", v.set).run_dir(s)) for v in table.grid
                  for s in ("policy", "value", "eval")}
    grid = load_config(root / "can_sim_cpu_value.yaml")
    assert set(grid.train_seeds) <= set(table.train_seeds)
    rows = [load_config(root / "can_sim_cpu_value.yaml", v.set) for v in grid.grid]
    for cfg in rows:
        assert cfg.eval.split == "dev"
        assert not {str(cfg.run_dir(s)) for s in ("policy", "value", "eval")} & table_runs
        assert all(cfg.run_dir(s) == row30.run_dir(s) for s in ("pretrain", "finetune"))
        assert cfg.run_dir("policy") == Path("runs/can_sim_cpu_30_steps6000/policy")
        assert (cfg.store, cfg.data, cfg.world_model, cfg.pretrain, cfg.finetune) == (
            row30.store, row30.data, row30.world_model, row30.pretrain, row30.finetune)
        assert (cfg.policy.steps, cfg.policy.ckpt_every, row30.policy.steps) == (6000, 1000, 30000)
        assert {k: v for k, v in vars(cfg.policy).items() if k not in ("steps", "ckpt_every")} == {
            k: v for k, v in vars(row30.policy).items() if k not in ("steps", "ckpt_every")}
        assert {k: v for k, v in vars(cfg.eval).items() if k != "split"} == {
            k: v for k, v in vars(row30.eval).items() if k != "split"}
    assert rows[0].run_dir("value") == Path("runs/can_sim_cpu_30_steps6000/value") and rows[0].value == row30.value
    assert (row30.value.plan_bank, row30.value.steps, row30.value.batch_size) == (8, 20000, 64)
    assert rows[1].run_dir("value") != rows[0].run_dir("value")
    assert (rows[1].value.plan_bank, rows[1].value.steps, rows[1].value.batch_size) == (0, 500, 16)
    assert (rows[1].value.units, rows[1].value.horizon, rows[1].value.mode) == (row30.value.units, row30.value.horizon, "lps")


def test_the_can_consensus_grid_evaluates_the_can_table_runs_on_dev_episodes_only():
    """can_sim_cpu_consensus.yaml: the 30-demo row of can_sim_cpu.yaml (its pretraining, policies,
    world models and values, the same settings and training seeds), evaluated with BC, consensus,
    LPS-sim* and the oracle on dev episodes, in an evaluation directory of its own."""
    root = MANIFESTS[0].parent
    table = load_config(root / "can_sim_cpu.yaml")
    row30 = next(load_config(root / "can_sim_cpu.yaml", v.set) for v in table.grid
                 if "data.target_episodes=30" in v.set and "finetune.from_pretrained=false" not in v.set)
    table_evals = {str(load_config(root / "can_sim_cpu.yaml", v.set).run_dir("eval")) for v in table.grid}
    grid = load_config(root / "can_sim_cpu_consensus.yaml")
    assert grid.train_seeds == table.train_seeds
    (variant,) = grid.grid
    assert variant.methods == ["bc", "consensus", "lps", "oracle"]
    cfg = load_config(root / "can_sim_cpu_consensus.yaml", variant.set)
    assert cfg.eval.split == "dev" and row30.eval.split == "test"
    assert str(cfg.run_dir("eval")) not in table_evals
    assert all(cfg.run_dir(s) == row30.run_dir(s) for s in ("pretrain", "policy", "finetune", "value"))
    assert (cfg.store, cfg.data, cfg.world_model, cfg.pretrain, cfg.finetune, cfg.policy, cfg.value) == (
        row30.store, row30.data, row30.world_model, row30.pretrain, row30.finetune, row30.policy, row30.value)
    assert {k: v for k, v in vars(cfg.eval).items() if k != "split"} == {
        k: v for k, v in vars(row30.eval).items() if k != "split"}


def test_the_quickstart_value_grid_steers_the_quickstarts_own_runs_on_dev_episodes():
    """quickstart_value.yaml compares value budgets on the quickstart's dev episodes: its first
    row is the configuration `lps quickstart` trains (store and runs where the quickstart puts
    them), the others steer the quickstart's policy and world model with shorter values (and one
    from a larger plan bank), and
    its store_recipe collects what the quickstart collects."""
    from lpstrain.quickstart import QuickstartData

    root = MANIFESTS[0].parent
    quick = load_config(root / "quickstart.yaml", ["store=runs/quickstart/store.zarr", "runs_dir=runs/quickstart/runs"])
    grid = load_config(root / "quickstart_value.yaml")
    rows = [load_config(root / "quickstart_value.yaml", v.set) for v in grid.grid]
    assert rows[0].to_dict() | {"eval": None, "grid": None, "store_recipe": None} == (
        quick.to_dict() | {"eval": None, "grid": None, "store_recipe": None})
    assert (quick.value.plan_bank, quick.value.steps, quick.value.batch_size) == (8, 20000, 64)
    for cfg in rows:
        assert cfg.eval.split == "dev"
        assert {k: v for k, v in vars(cfg.eval).items() if k != "split"} == {
            k: v for k, v in vars(quick.eval).items() if k != "split"}
        assert all(cfg.run_dir(s) == quick.run_dir(s) for s in ("pretrain", "policy", "finetune"))
        assert (cfg.world_model, cfg.pretrain, cfg.finetune, cfg.policy, cfg.data) == (
            quick.world_model, quick.pretrain, quick.finetune, quick.policy, quick.data)
        assert (cfg.value.units, cfg.value.horizon, cfg.value.mode) == (quick.value.units, quick.value.horizon, "lps")
    assert rows[0].run_dir("value") == quick.run_dir("value")
    assert len({str(cfg.run_dir("value")) for cfg in rows}) == len(rows)
    assert [(cfg.value.plan_bank, cfg.value.steps) for cfg in rows[1:]] == [
        (8, 15000), (8, 10000), (8, 4000), (8, 2000), (0, 300), (32, 20000)]
    data = QuickstartData()
    collected = {(c.robot, c.episodes, c.image_size, tuple(c.cameras), c.seed) for c in grid.store_recipe.collect}
    assert collected == {(r, n, data.image_size, data.cameras, quick.seed) for r, n in
                         [*[(r, data.pretrain_episodes) for r in data.pretrain_robots], (data.target_robot, data.target_episodes)]}
    assert [f.camera for f in grid.store_recipe.flow] == [quick.data.camera]


def test_the_lift_value20000_grid_differs_from_the_lift_tables_in_the_value_alone():
    """lift_sim_cpu_value20000.yaml steers the policies and world models of lift_sim_cpu.yaml
    (BC / LPS* / LPS-sim*) and of lift_sim_cpu_pretrain_action.yaml (eef, none) with the value
    the Can grid trains; every other setting is theirs, and its values and evaluations are its
    own, so neither table's runs are touched."""
    from lpstrain.experiment import variant_overrides

    root = MANIFESTS[0].parent
    can = load_config(root / "can_sim_cpu.yaml")
    sources = {}
    for name in ("lift_sim_cpu.yaml", "lift_sim_cpu_pretrain_action.yaml"):
        for i, v in enumerate(load_config(root / name).grid):
            if set(v.methods) != {"bc"}:
                cfg = load_config(root / name, variant_overrides(root / name, v, i, []))
                sources[(cfg.data.target_episodes, cfg.finetune.from_pretrained, cfg.pretrain.action_source)] = cfg
    path = root / "lift_sim_cpu_value20000.yaml"
    grid = load_config(path)
    assert grid.train_seeds == load_config(root / "lift_sim_cpu.yaml").train_seeds
    seen = set()
    for i, v in enumerate(grid.grid):
        cfg = load_config(path, variant_overrides(path, v, i, []))
        key = (cfg.data.target_episodes, cfg.finetune.from_pretrained, cfg.pretrain.action_source)
        src = sources[key]
        seen.add(key)
        assert cfg.value == can.value and (cfg.value.plan_bank, cfg.value.steps, cfg.value.batch_size) == (8, 20000, 64)
        assert cfg.to_dict() | {"name": None, "value": None, "stage_dirs": None, "grid": None} == (
            src.to_dict() | {"name": None, "value": None, "stage_dirs": None, "grid": None})
        for stage in ("policy", "finetune") + (("pretrain",) if cfg.finetune.from_pretrained else ()):
            assert cfg.run_dir(stage) == src.run_dir(stage), (v.set, stage)
        for stage in ("value", "eval"):
            assert cfg.run_dir(stage) != src.run_dir(stage) and str(cfg.run_dir(stage)).endswith(f"_value20000/{stage}")
    assert seen == set(sources)
