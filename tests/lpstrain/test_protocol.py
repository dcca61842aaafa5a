"""The evaluation protocol: paired statistics, disjoint episode streams, training seeds, the
policy's checkpoint selection on dev episodes, compute-matched LPS*, the store recipe and the
experiment report (DESIGN.md, "Evaluation protocol")."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from lpsdata.errors import LpsError
from lpstrain.config import load_config
from lpstrain.significance import binom_cdf_half, mcnemar_exact, mean_std, paired_bootstrap, steps_to_success
from tests.factories import make_spec, make_store

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "manifests" / "lift_protocol_tiny.yaml"


# ---------------------------------------------------------------------------- statistics
def test_mcnemar_exact_matches_hand_computed_cases():
    # 3 A-only, 0 B-only: P(X <= 0 | n=3) = 1/8, two-sided 1/4
    r = mcnemar_exact([1, 1, 1, 0, 1], [0, 0, 0, 0, 1])
    assert (r["a_only"], r["b_only"], r["both"], r["neither"]) == (3, 0, 1, 1)
    assert r["p"] == pytest.approx(0.25)
    # 5 vs 1: P(X <= 1 | n=6) = (1 + 6) / 64, two-sided 14/64
    assert mcnemar_exact([1] * 5 + [0], [0] * 5 + [1])["p"] == pytest.approx(14 / 64)
    # symmetric or no discordant pairs: p = 1 (capped)
    assert mcnemar_exact([1, 0], [0, 1])["p"] == 1.0
    assert mcnemar_exact([1, 0, 1], [1, 0, 1])["p"] == 1.0
    # the 30-demo numbers: 36 LPS-only vs 26 BC-only over 150 pairs
    a = [1] * 36 + [0] * 26 + [1] * 20 + [0] * 68
    b = [0] * 36 + [1] * 26 + [1] * 20 + [0] * 68
    p = mcnemar_exact(a, b)["p"]
    assert p == pytest.approx(2 * sum(math.comb(62, i) for i in range(27)) / 2**62)
    assert 0.2 < p < 0.3  # "p ~ 0.25"
    assert binom_cdf_half(0, 1) == 0.5 and binom_cdf_half(2, 2) == 1.0 and binom_cdf_half(-1, 4) == 0.0
    with pytest.raises(LpsError, match="same length"):
        mcnemar_exact([1, 0], [1])


def test_paired_bootstrap_hand_computed_interval_and_seeding():
    # differences (1, 0, 0, 0): a resampled mean is Binomial(4, 1/4) / 4. P(0) = 81/256 > 2.5%
    # gives the low end 0; P(<= 0.5) = 243/256 < 97.5% <= P(<= 0.75) gives the high end 0.75
    r = paired_bootstrap([1, 0, 0, 0], [0, 0, 0, 0], resamples=20000, seed=3)
    assert r["diff"] == 0.25 and r["low"] == 0.0 and r["high"] == 0.75
    # every pair the same difference: a degenerate interval at it
    r = paired_bootstrap([1, 1, 1], [0, 0, 0])
    assert (r["diff"], r["low"], r["high"]) == (1.0, 1.0, 1.0)
    a = np.random.default_rng(0).random(60) < 0.5
    b = np.random.default_rng(1).random(60) < 0.4
    assert paired_bootstrap(a, b, seed=7) == paired_bootstrap(a, b, seed=7)
    r = paired_bootstrap(a, b, seed=7)
    assert r["low"] <= r["diff"] <= r["high"] and r["diff"] == pytest.approx(a.mean() - b.mean())
    with pytest.raises(LpsError, match="no episodes"):
        paired_bootstrap([], [])


def test_steps_to_success_against_bc_count_only_the_episodes_both_solve():
    from lpstrain.report import paired_against
    from lpstrain.significance import bootstrap_mean

    bc = {(0, 0): (True, 100), (0, 1): (True, 80), (0, 2): (False, 400), (0, 3): (True, 60)}
    m = {(0, 0): (True, 70), (0, 1): (True, 60), (0, 2): (True, 50), (0, 3): (False, 400)}
    st = paired_against(m, bc, "m")["steps_both_solved"]
    # episodes 0 and 1: 70 - 100 and 60 - 80; the method's quick success on 2, which BC failed, does not count
    assert (st["episodes"], st["diff"], st["median_diff"]) == (2, -25.0, -25.0)
    assert -30.0 <= st["ci_low"] <= -25.0 <= st["ci_high"] <= -20.0
    assert paired_against({(0, 0): (True, 10)}, {(0, 0): (False, 400)}, "m")["steps_both_solved"] is None
    r = bootstrap_mean([3.0, 3.0])
    assert (r["diff"], r["low"], r["high"]) == (3.0, 3.0, 3.0)
    with pytest.raises(LpsError, match="non-empty"):
        bootstrap_mean([])


def test_mean_std_and_steps_to_success():
    assert mean_std([0.2, 0.4, 0.6]) == pytest.approx((0.4, math.sqrt(0.08 / 3)))
    s = steps_to_success([True, False, True, True], [10, 400, 30, 50])
    assert s == {"mean": 30.0, "median": 30.0, "n": 3}
    assert steps_to_success([False], [400]) == {"mean": None, "median": None, "n": 0}


# ---------------------------------------------------------------------------- episode streams
def test_dev_test_and_collection_streams_are_disjoint():
    from lpsdata.sim import episode_seed
    from lpstrain.evaluate import SEEDS_PER_STREAM, SPLIT_SEED_BASE, split_base_seed

    def resets(bases, n):
        return {episode_seed(b, i) for b in bases for i in range(n)}

    # collection: the base seeds the manifests and the quickstart use, as many episodes as a
    # collection of 100 demos may try (3 * 100 + 10); evaluation: more than the grids run
    collection = resets(range(3), 310)
    retired = resets([1_000_000 + s for s in range(3)], 50)  # the evaluations before the protocol
    dev = resets([split_base_seed("dev", s) for s in range(3)], 100)
    test = resets([split_base_seed("test", s) for s in range(3)], 100)
    streams = [collection, retired, dev, test]
    assert [len(s) for s in streams] == [930, 150, 300, 300]  # no collision inside a stream either
    for i in range(len(streams)):
        for j in range(i + 1, len(streams)):
            assert not streams[i] & streams[j], (i, j)
    # base seed ranges: collection [0, 1e6), retired [1e6, 2e6), dev [2e6, 3e6), test [3e6, 4e6)
    assert SPLIT_SEED_BASE == {"dev": 2 * SEEDS_PER_STREAM, "test": 3 * SEEDS_PER_STREAM}
    with pytest.raises(LpsError, match="outside"):
        split_base_seed("test", SEEDS_PER_STREAM)
    with pytest.raises(LpsError, match="unknown split"):
        split_base_seed("train", 0)


def test_eval_horizon_defaults_to_the_task_standard(tmp_path):
    from lpsdata.sim import EVAL_HORIZON
    from lpstrain.evaluate import resolve_eval

    store = make_store(tmp_path / "s.zarr", {"Lift_Panda": (make_spec("Lift_Panda", task="Lift"), [5]),
                                              "Odd": (make_spec("Odd", task="Stack"), [5])})
    cfg = load_config(None, [f"store={store}", "data.target=Lift_Panda", "eval.seeds=[0,1]"])
    got = resolve_eval(cfg)
    assert (got.eval.max_steps, got.eval.split) == (EVAL_HORIZON["Lift"], "dev") == (400, "dev")
    assert cfg.eval.max_steps is None and cfg.eval.split is None  # the caller's config is untouched
    assert resolve_eval(cfg, "test").eval.split == "test"
    cfg.eval.max_steps = 50
    assert resolve_eval(cfg).eval.max_steps == 50
    cfg.eval.max_steps, cfg.data.target = None, "Odd"
    with pytest.raises(LpsError, match="no standard horizon for task 'Stack'"):
        resolve_eval(cfg)
    with pytest.raises(LpsError, match="eval.split"):
        load_config(None, ["eval.split=train"])


# ---------------------------------------------------------------------------- training seeds
def _grid_manifest(tmp_path: Path, extra: str = "") -> Path:
    m = tmp_path / "grid.yaml"
    m.write_text(
        "name: g\npreset: tiny\nseed: 5\ntrain_seeds: [0, 1, 2]\n"
        "data: {pretrain: [{dataset: A}], target: T}\n"
        "grid:\n"
        "  - {label: d30, set: [name=g30, stage_dirs.pretrain=runs/g/pretrain], methods: [bc, lps]}\n"
        "  - {label: d30, set: [name=g30s, finetune.from_pretrained=false, stage_dirs.policy=runs/g30/policy],"
        " compute_matched: true, methods: [lps]}\n" + extra)
    return m


def test_training_seeds_share_pretraining_and_pair_policies(tmp_path):
    from lpstrain.experiment import grid_runs

    runs = grid_runs(_grid_manifest(tmp_path))
    assert [(r.variant.label, r.index, r.train_seed) for r in runs] == [("d30", i, k) for i in (0, 1) for k in (0, 1, 2)]
    for r in runs:
        k = r.train_seed
        assert r.cfg.seed == k and r.pretrain_cfg.seed == 5  # pretraining keeps the manifest's seed
        assert r.cfg.run_dir("pretrain") == r.pretrain_cfg.run_dir("pretrain")
        name = "g30" if r.index == 0 else "g30s"
        for stage in ("finetune", "value", "value-vanilla", "eval"):
            assert r.cfg.run_dir(stage) == Path(f"runs/{name}/{stage}/seed{k}")
        assert r.cfg.run_dir("policy") == Path(f"runs/g30/policy/seed{k}")  # LPS* steers seed k's policy
    assert {r.cfg.run_dir("pretrain") for r in runs[:3]} == {Path("runs/g/pretrain")}  # one pretraining
    # compute-matched: the scratch world model gets pretrain + finetune steps (tiny: 4 + 4)
    assert [r.cfg.finetune.steps for r in runs] == [4, 4, 4, 8, 8, 8]
    # the command line's step counts are what is matched
    runs = grid_runs(_grid_manifest(tmp_path), ["finetune.steps=3", "pretrain.steps=10"])
    assert [r.cfg.finetune.steps for r in runs] == [3, 3, 3, 13, 13, 13]


def test_training_seed_options_and_errors(tmp_path):
    from lpstrain.experiment import grid_runs

    # a variant's own seeds; without any, the old single-run layout
    m = _grid_manifest(tmp_path, "  - {label: one, set: [name=one], train_seeds: [4], methods: [bc]}\n")
    last = grid_runs(m)[-1]
    assert (last.train_seed, last.cfg.seed, last.cfg.run_dir("policy")) == (4, 4, Path("runs/one/policy/seed4"))
    m2 = tmp_path / "plain.yaml"
    m2.write_text("name: p\npreset: tiny\nseed: 3\ndata: {target: T}\ngrid: [{label: x, methods: [bc]}]\n")
    (r,) = grid_runs(m2)
    assert (r.train_seed, r.cfg.seed, r.cfg.run_dir("policy")) == (3, 3, Path("runs/p/policy"))
    bad = _grid_manifest(tmp_path).read_text().replace("finetune.from_pretrained=false, ", "")
    m.write_text(bad)
    with pytest.raises(LpsError, match=r"grid\[1\] \('d30'\): compute_matched is for a world model trained from scratch"):
        grid_runs(m)
    m.write_text(_grid_manifest(tmp_path).read_text().replace("train_seeds: [0, 1, 2]", "train_seeds: [0, 0]"))
    with pytest.raises(LpsError, match="repeat a seed"):
        grid_runs(m)
    m.write_text(_grid_manifest(tmp_path).read_text().replace("methods: [bc, lps]", "methods: [bc, dreamer]"))
    with pytest.raises(LpsError, match="unknown method 'dreamer'"):
        grid_runs(m)


@pytest.mark.parametrize("name", ["lift_sim_cpu.yaml", "lift_sim.yaml"])
def test_shipped_lift_grids_follow_the_protocol(name):
    from lpstrain.experiment import grid_runs

    path = ROOT / "manifests" / name
    runs = grid_runs(path)
    labels = {r.variant.label for r in runs}
    assert labels == {"30 demos", "50 demos"}
    for label in labels:
        row = [r for r in runs if r.variant.label == label]
        for r in row:
            c = r.cfg
            assert sorted({x.train_seed for x in row}) == [0, 1, 2]
            assert c.eval.split == "test" and c.eval.max_steps is None  # lpsdata.sim.EVAL_HORIZON
            assert c.eval.episodes * len(c.eval.seeds) >= 50
            assert c.policy.select == "best_dev" and c.policy.select_episodes >= 1
            assert c.policy.steps // c.policy.ckpt_every >= 2  # checkpoints to choose from
            # every method of a row meets the same test episodes
            assert (c.eval.split, c.eval.seeds, c.eval.episodes) == (row[0].cfg.eval.split, row[0].cfg.eval.seeds,
                                                                  row[0].cfg.eval.episodes)
        pre = {r.train_seed: r for r in row if r.cfg.finetune.from_pretrained}
        scratch = [r for r in row if not r.cfg.finetune.from_pretrained]
        assert scratch and len(pre) == 3
        for s in scratch:
            p = pre[s.train_seed]
            assert s.variant.compute_matched
            assert s.cfg.finetune.steps == p.cfg.pretrain.steps + p.cfg.finetune.steps  # compute-matched LPS*
            assert s.cfg.run_dir("policy") == p.cfg.run_dir("policy")  # LPS* steers the same policy
    assert len({str(r.cfg.run_dir("pretrain")) for r in runs if r.cfg.finetune.from_pretrained}) == 1
    # the store recipe makes every dataset the grid reads, and the flow its world model needs
    cfg = load_config(path)
    made = {c.dataset or f"{c.task}_{c.robot}" for c in cfg.store_recipe.collect}
    assert made >= {m.dataset for m in cfg.data.pretrain} | {cfg.data.target}
    assert any(f.camera == cfg.data.camera for f in cfg.store_recipe.flow) and cfg.store_recipe.stats
    panda = next(c for c in cfg.store_recipe.collect if c.robot == "Panda")
    assert panda.episodes >= max(r.cfg.data.target_episodes for r in runs)
    assert "Cost on two idle CPU cores" in path.read_text() or name == "lift_sim.yaml"


# ---------------------------------------------------------------------------- policy selection
def test_choose_takes_the_best_dev_checkpoint_later_on_ties():
    from lpstrain.policy.select import choose

    pts = [{"step": s, "success_rate": r} for s, r in [(1000, 0.2), (2000, 0.5), (3000, 0.3), (4000, 0.5), (5000, 0.4)]]
    assert choose(pts, "best_dev") == 4000
    assert choose(pts, "last") == 5000
    with pytest.raises(LpsError, match="no checkpoints"):
        choose([], "last")


def test_selected_checkpoint_is_what_a_run_directory_loads(tmp_path):
    import torch

    from lpstrain.policy.select import kept_checkpoints, point_selected, train_loss_at
    from lpstrain.runs import Run, find_checkpoint

    run = Run(tmp_path / "policy")
    run.start({})
    lin = torch.nn.Linear(2, 2)
    for step in (2, 4, 6):
        run.log(step - 1, {"train/loss": float(step)})
        run.log(step, {"train/loss": float(step) + 1})
        run.save(step, {"model": lin})
    assert [s for s, _ in kept_checkpoints(run.root)] == [2, 4, 6]
    assert find_checkpoint(run.root).name == "00000006"  # no selection yet: last
    point_selected(run.root, 4)
    assert find_checkpoint(run.root).name == "00000004"
    assert run.last_checkpoint().name == "00000006"  # training still resumes from the last one
    assert train_loss_at([json.loads(x) for x in (run.root / "metrics.jsonl").read_text().splitlines()], 2, 4) == 4.5
    with pytest.raises(LpsError, match="no such checkpoint"):
        point_selected(run.root, 5)


def test_best_dev_needs_dev_episodes(tmp_path):
    from lpstrain.policy.select import run_select
    from lpstrain.runs import Run

    run = Run(tmp_path / "runs" / "x" / "policy")
    run.start({})
    run.finish()
    cfg = load_config(None, [f"runs_dir={tmp_path / 'runs'}", "name=x", "policy.select=best_dev"])
    with pytest.raises(LpsError, match="select_episodes >= 1"):
        run_select(cfg)


# ---------------------------------------------------------------------------- report
def _eval_result(successes: dict[int, list[bool]], split: str = "test") -> dict:
    per = {str(s): {"success_rate": float(np.mean(v)), "successes": v, "lengths": [40 if x else 400 for x in v],
                    "seeds": [1000 * s + i for i in range(len(v))], "episodes": len(v)} for s, v in successes.items()}
    return per, {"split": split, "max_steps": 400}


def test_experiment_report_statistics(tmp_path):
    from lpstrain.experiment import grid_runs
    from lpstrain.report import write_experiment
    from lpstrain.significance import mcnemar_exact, paired_bootstrap

    m = _grid_manifest(tmp_path)
    runs = [r for r in grid_runs(m, [f"runs_dir={tmp_path}"])]
    rng = np.random.default_rng(0)
    outcomes = {}  # (index, method, train seed) -> {eval seed: successes}
    evals = []
    for r in runs:
        res = {"methods": {}, "split": "test", "max_steps": 400}
        for method in r.variant.methods:
            p = {"bc": 0.3, "lps": 0.6}[method] - (0.2 if r.index == 1 else 0)
            o = {s: [bool(x) for x in rng.random(5) < p] for s in (0, 1)}
            outcomes[r.index, method, r.train_seed] = o
            res["methods"][method] = {"per_seed": _eval_result(o)[0]}
        evals.append((r, res))
    # a value run's logged diagnostics (prefixed) and an older run's unprefixed ones
    v0 = Path(runs[0].cfg.run_dir("value"))
    v0.mkdir(parents=True)
    (v0 / "metrics.jsonl").write_text(json.dumps({"step": 1, "value/cos_sim": 0.5, "value/penalty": -0.1}) + "\n"
                                      + json.dumps({"step": 2, "value/cos_sim": 0.9, "value/penalty": -0.02}) + "\n")
    v1 = Path(runs[1].cfg.run_dir("value"))
    v1.mkdir(parents=True)
    (v1 / "metrics.jsonl").write_text(json.dumps({"step": 2, "penalty": -0.04, "return_expert": 1.5}) + "\n")
    rows = write_experiment(evals, tmp_path / "exp", manifest=str(m), name="g", task="Lift_Panda")
    assert [(r["variant"], r["method"], r["split"]) for r in rows] == [("d30", "bc", "test"), ("d30", "lps", "test"),
                                                                       ("d30", "lps", "test")]
    bc, lps, lps_s = rows
    rates = [np.mean(outcomes[0, "bc", k][0] + outcomes[0, "bc", k][1]) for k in (0, 1, 2)]
    assert bc["mean"] == pytest.approx(np.mean(rates)) and bc["std"] == pytest.approx(np.std(rates))
    assert bc["episodes"] == 10 and bc["seeds"] == 3 and bc["train_seeds"] == [0, 1, 2]
    for row, idx in ((lps, 0), (lps_s, 1)):
        a = [x for k in (0, 1, 2) for s in (0, 1) for x in outcomes[idx, "lps", k][s]]
        b = [x for k in (0, 1, 2) for s in (0, 1) for x in outcomes[0, "bc", k][s]]
        c = row["vs_bc"]
        assert c["pairs"] == 30 and c["mcnemar_p"] == mcnemar_exact(a, b)["p"]
        boot = paired_bootstrap(a, b, resamples=10000, seed=0)
        assert (c["diff"], c["ci_low"], c["ci_high"]) == (boot["diff"], boot["low"], boot["high"])
    # the second steered row of the group against the first, paired over the same 30 episodes
    a = [x for k in (0, 1, 2) for s in (0, 1) for x in outcomes[1, "lps", k][s]]
    b = [x for k in (0, 1, 2) for s in (0, 1) for x in outcomes[0, "lps", k][s]]
    (c,) = lps_s["vs_rows"]
    assert "vs_rows" not in lps and "vs_rows" not in bc and c["other"] == lps["label"] and c["pairs"] == 30
    boot = paired_bootstrap(a, b, resamples=10000, seed=0)
    assert (c["diff"], c["ci_low"], c["ci_high"], c["mcnemar_p"]) == (boot["diff"], boot["low"], boot["high"],
                                                                     mcnemar_exact(a, b)["p"])
    assert lps["value"]["per_train_seed"]["0"] == {"value/cos_sim": 0.9, "value/penalty": -0.02}
    assert lps["value"]["per_train_seed"]["1"] == {"value/penalty": -0.04, "value/return_expert": 1.5}
    assert lps["value"]["mean"]["value/penalty"] == pytest.approx(-0.03)
    vc = runs[0].cfg.value  # how the row's value was trained (the four-task table names it)
    assert lps["value"]["settings"] == {"steps": vc.steps, "batch_size": vc.batch_size, "plan_bank": vc.plan_bank,
                                        "units": vc.units, "layers": vc.layers}
    md = (tmp_path / "exp" / "results.md").read_text()
    assert "test episodes (horizon 400)" in md and "McNemar" in md and "value/cos_sim" in md
    assert f"| {lps_s['label']} | {lps['label']} | {100 * c['diff']:+.1f} |" in md
    assert f"| d30: LPS | {100 * lps['mean']:.1f} ± {100 * lps['std']:.1f} |" in md
    doc = json.loads((tmp_path / "exp" / "results.json").read_text())
    assert doc["split"] == "test" and doc["rows"][1]["vs_bc"]["bc_row"] == "d30: BC (Diffusion Policy)"
    assert (tmp_path / "exp" / "success.png").stat().st_size > 1000
    # methods evaluated on other episodes than BC cannot be paired
    evals[3][1]["methods"]["lps"]["per_seed"]["0"]["seeds"][0] += 1
    with pytest.raises(LpsError, match="not evaluated on the same episodes"):
        write_experiment(evals, tmp_path / "exp2", manifest=str(m), name="g", task="Lift_Panda")
    evals[3][1]["methods"]["lps"]["per_seed"]["0"]["seeds"][0] -= 1
    # a table of the runs finished so far: a row with fewer training seeds than its BC is paired
    # with BC on the seeds both have, and says so; a finished table refuses that
    part = [(r, res) for r, res in evals if r.index == 0 or r.train_seed == 0]
    with pytest.raises(LpsError, match="not evaluated on the same episodes"):
        write_experiment(part, tmp_path / "exp3", manifest=str(m), name="g", task="Lift_Panda")
    rows = write_experiment(part, tmp_path / "exp3", manifest=str(m), name="g", task="Lift_Panda",
                            not_finished=["d30 (lps_s), training seed 1", "d30 (lps_s), training seed 2"])
    c = rows[2]["vs_bc"]
    a = outcomes[1, "lps", 0][0] + outcomes[1, "lps", 0][1]
    b = outcomes[0, "bc", 0][0] + outcomes[0, "bc", 0][1]
    assert rows[2]["train_seeds"] == [0] and c["pairs"] == 10 and c["only_train_seeds"] == [0]
    # each row records the training seeds its grid plans, so a reader tells a complete row from a partial one
    assert rows[1]["train_seeds"] == rows[1]["planned_train_seeds"] == rows[2]["planned_train_seeds"] == [0, 1, 2]
    assert c["mcnemar_p"] == mcnemar_exact(a, b)["p"]
    assert rows[1]["vs_bc"]["pairs"] == 30 and "only_train_seeds" not in rows[1]["vs_bc"]
    md = (tmp_path / "exp3" / "results.md").read_text()
    assert rows[2]["vs_rows"][0]["pairs"] == 10  # against the first steered row on training seed 0
    assert "on training seeds 0 only" in md and "Not finished yet" in md


def test_eval_results_pair_each_method_with_bc_and_say_what_they_show(tmp_path):
    from lpstrain.report import write_results
    from lpstrain.significance import mcnemar_exact, paired_bootstrap

    bc = {0: [True, False, False, False, False], 1: [False, True, False, False, False]}
    lps = {0: [True, True, True, False, True], 1: [True, True, True, True, False]}  # 7 LPS-only, 0 BC-only
    same = {0: list(bc[0]), 1: list(bc[1])}
    results = {"experiment": "e", "task": "Lift", "robot": "Panda", "split": "dev", "max_steps": 400, "train_seed": 0,
               "episodes_per_seed": 5, "seeds": [0, 1], "methods": {}}
    for name, o in (("bc", bc), ("lps", lps), ("vanilla", same)):
        per, _ = _eval_result(o, "dev")
        rates = [per[str(k)]["success_rate"] for k in (0, 1)]
        results["methods"][name] = {"per_seed": per, "mean": float(np.mean(rates)), "std": float(np.std(rates))}
    doc = write_results(results, tmp_path)
    assert "vs_bc" not in results["methods"]["lps"]  # the caller's dict is left as it was
    c = doc["methods"]["lps"]["vs_bc"]
    a, b = lps[0] + lps[1], bc[0] + bc[1]
    boot = paired_bootstrap(a, b, resamples=10000, seed=0)
    assert c["pairs"] == 10 and (c["method_only"], c["bc_only"]) == (6, 0)
    assert c["mcnemar_p"] == mcnemar_exact(a, b)["p"] and (c["ci_low"], c["ci_high"]) == (boot["low"], boot["high"])
    assert "vs_bc" not in doc["methods"]["bc"] and doc["methods"]["vanilla"]["vs_bc"]["diff"] == 0
    assert json.loads((tmp_path / "results.json").read_text())["methods"]["lps"]["vs_bc"] == c
    md = (tmp_path / "results.md").read_text()
    assert "### Against BC, paired over all dev episodes" in md
    assert "steps to success − BC, episodes both solve" in md and c["steps_both_solved"]["episodes"] == 2  # 40 vs 40
    assert c["steps_both_solved"]["diff"] == 0.0
    assert f"- LPS is above BC on these 10 paired episodes: the 95% paired interval of the difference, " \
           f"[{100 * boot['low']:+.1f}, {100 * boot['high']:+.1f}] points, excludes 0" in md
    assert "- These 10 paired episodes cannot tell LPS, vanilla value from BC" in md
    # results of other episodes are not paired, and the table says so
    results["methods"]["vanilla"]["per_seed"]["1"]["seeds"][0] += 1
    doc = write_results(results, tmp_path / "other")
    assert "vs_bc" not in doc["methods"]["vanilla"] and "vs_bc" in doc["methods"]["lps"]
    assert "LPS, vanilla value and BC were not evaluated on the same episodes" in (tmp_path / "other" / "results.md").read_text()
    # without BC there is nothing to pair with
    del results["methods"]["bc"]
    doc = write_results(results, tmp_path / "nobc")
    assert "vs_bc" not in doc["methods"]["lps"] and "Against BC" not in (tmp_path / "nobc" / "results.md").read_text()


# ---------------------------------------------------------------------------- one command (sim)
@pytest.fixture(scope="module")
def tiny_experiment(tmp_path_factory):
    """``lps experiment`` of the shipped tiny protocol manifest (one variant) from an empty directory."""
    import os

    from lpstrain.experiment import run_experiment

    root = tmp_path_factory.mktemp("protocol")
    doc = yaml.safe_load(TINY.read_text())
    doc["grid"] = doc["grid"][:1]
    manifest = root / "tiny.yaml"
    manifest.write_text(yaml.safe_dump(doc))
    cwd = os.getcwd()
    os.chdir(root)  # the manifest's relative store and run paths land here
    try:
        lines: list[str] = []
        out = root / run_experiment(manifest, log=lines.append)
    finally:
        os.chdir(cwd)
    return root, manifest, out, lines


@pytest.mark.sim
def test_tiny_protocol_experiment_from_nothing(tiny_experiment):
    from lpsdata.sim import episode_seed
    from lpsdata.store import Store
    from lpstrain.evaluate import split_base_seed

    root, _, out, lines = tiny_experiment
    with Store.open(root / "data" / "lift_protocol_tiny.zarr") as s:  # built from the recipe
        assert s.dataset_names == ["Lift_IIWA", "Lift_Panda"] and s["Lift_Panda"].num_episodes == 2
        assert s["Lift_Panda"].spec.image_size == (32, 32) and s["Lift_IIWA"].has("flow_robot0_eye_in_hand")
        assert all(s[n].attrs["stats_frames"] == s[n].num_frames for n in s.dataset_names)
    assert any("collecting 2 Lift demos of Panda" in x for x in lines)
    runs = root / "runs"
    assert (runs / "lift_protocol_tiny" / "pretrain" / "done").is_file()  # one shared pretraining
    assert not (runs / "lift_protocol_tiny_2" / "pretrain").exists()
    for k in (0, 1):
        pol = runs / "lift_protocol_tiny_2" / "policy" / f"seed{k}"
        curve = json.loads((pol / "selection" / "curve.json").read_text())
        assert curve["split"] == "dev" and curve["select"] == "best_dev" and [p["step"] for p in curve["points"]] == [2, 4]
        assert all(p["train_loss"] is not None for p in curve["points"])
        assert (pol / "selection" / "curve.png").stat().st_size > 1000
        assert (pol / "checkpoints" / "selected").resolve().name == f"{curve['selected_step']:08d}"
        assert json.loads((pol / "config.json").read_text())["seed"] == k
        meta = json.loads((runs / "lift_protocol_tiny_2" / "value" / f"seed{k}" / "checkpoints" / "last" / "meta.json").read_text())
        assert Path(meta["policy"]).name == f"{curve['selected_step']:08d}"  # the value steers the selected policy
        res = json.loads((runs / "lift_protocol_tiny_2" / "eval" / f"seed{k}" / "results.json").read_text())
        assert (res["split"], res["max_steps"], res["train_seed"]) == ("test", 12, k)
        # the same test episodes for every method and training seed
        for m in ("bc", "lps"):
            assert res["methods"][m]["per_seed"]["0"]["seeds"] == [episode_seed(split_base_seed("test", 0), 0)]
    doc = json.loads((out / "results.json").read_text())
    assert doc["split"] == "test" and [r["method"] for r in doc["rows"]] == ["bc", "lps"]
    assert doc["rows"][1]["vs_bc"]["pairs"] == 2 and doc["rows"][0]["train_seeds"] == [0, 1]
    assert "test episodes" in (out / "results.md").read_text()
    assert (out / "success.png").is_file() and (out / "policy_curves.png").is_file()


@pytest.mark.sim
def test_tiny_protocol_experiment_rerun_builds_and_trains_nothing(tiny_experiment):
    import os

    from lpstrain.experiment import run_experiment
    from lpstrain.recipe import build_store

    root, manifest, out, _ = tiny_experiment
    per_seed = sorted((root / "runs").rglob("per_seed/*.json")) + sorted((root / "runs").rglob("selection/step_*.json"))
    before = {p: p.stat().st_mtime_ns for p in per_seed}
    cwd = os.getcwd()
    os.chdir(root)
    try:
        report = build_store(load_config(manifest), log=lambda _: None, progress=False)
        assert [c["stored"] for c in report["collect"]] == [0, 0]
        assert all(f["computed"] == 0 for f in report["flow"]) and report["stats"] == []
        lines: list[str] = []
        run_experiment(manifest, log=lines.append)
    finally:
        os.chdir(cwd)
    assert not any("collecting" in x for x in lines)
    assert {p: p.stat().st_mtime_ns for p in per_seed} == before  # no episode ran again


@pytest.mark.sim
def test_finished_runs_table_while_a_grid_runs_on(tiny_experiment, tmp_path):
    """`lps experiment --finished`: the table of the training seeds whose test evaluation is
    done, nothing trained or evaluated, the unfinished ones listed; an error when none is done."""
    import os
    import shutil

    from lpstrain.experiment import report_finished

    root, manifest, _, _ = tiny_experiment
    shutil.copytree(root / "runs", tmp_path / "runs")
    (tmp_path / "runs" / "lift_protocol_tiny_2" / "eval" / "seed1" / "results.json").unlink()
    before = sorted((tmp_path / "runs").rglob("*"))
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        out, missing = report_finished(manifest)
        doc = json.loads((out / "results.json").read_text())
        assert out.name == "experiment_partial"
        assert [r["method"] for r in doc["rows"]] == ["bc", "lps"] and doc["rows"][0]["train_seeds"] == [0]
        assert doc["rows"][0]["planned_train_seeds"] == [0, 1]
        assert len(missing) == 1 and "training seed 1" in missing[0] and doc["not_finished"] == missing
        assert "Not finished yet" in (out / "results.md").read_text()
        after = sorted(p for p in (tmp_path / "runs").rglob("*") if "experiment_partial" not in p.parts)
        assert after == before  # nothing trained or evaluated
        (tmp_path / "runs" / "lift_protocol_tiny_2" / "eval" / "seed0" / "results.json").unlink()
        with pytest.raises(LpsError, match="no .* has finished its evaluation on test episodes yet"):
            report_finished(manifest)
    finally:
        os.chdir(cwd)


def test_last_line_of_a_log_is_the_progress_bars_latest_state(tmp_path):
    from lpstrain.experiment import last_line

    f = tmp_path / "chain0.log"
    f.write_text("pretrain: done\npolicy:  10%| 60/600 [00:10<01:30]\rpolicy:  20%| 120/600 [00:20<01:20]\r")
    assert last_line(f) == "policy:  20%| 120/600 [00:20<01:20]"
    f.write_text("x" * 10000 + "\nselect 00001000: 5/20 episodes\n\n")
    assert last_line(f) == "select 00001000: 5/20 episodes"
    f.write_text("")
    assert last_line(f) == ""


def test_grid_chains_share_no_run_directory():
    """`lps experiment --jobs`: the rows that steer one policy (LPS* and LPS-sim* of a demo
    count and training seed) form one chain; chains share no run directory."""
    from lpstrain.experiment import grid_runs, run_chains, run_dirs

    chains = run_chains(grid_runs(ROOT / "manifests" / "lift_sim_cpu.yaml"))
    assert [[(r.index, r.train_seed) for r in c] for c in chains] == [
        [(0, k), (1, k)] for k in (0, 1, 2)] + [[(2, k), (3, k)] for k in (0, 1, 2)]
    dirs = [set().union(*(run_dirs(r) for r in c)) for c in chains]
    assert all(not (a & b) for i, a in enumerate(dirs) for b in dirs[i + 1:])
    # the cores split between the chains side by side; one chain alone keeps them all
    import os

    import torch

    from lpstrain.experiment import chain_plan
    with_all = torch.get_num_threads()
    _, jobs, threads = chain_plan(sum(chains, []), 2)
    assert (jobs, threads) == (2, max(1, min(with_all, (os.cpu_count() or 1) // 2)))
    _, jobs, threads = chain_plan(chains[0], 2)
    assert (jobs, threads) == (1, with_all)
    with pytest.raises(LpsError, match="--jobs must be >= 1"):
        from lpstrain.experiment import run_experiment
        run_experiment(TINY, jobs=0)


@pytest.mark.sim
def test_tiny_grid_chains_side_by_side_then_one_job_reuses_everything(tiny_experiment, tmp_path):
    """The tiny grid with its LPS* rows, at `--jobs 2`: one chain per training seed in two
    processes, each chain's output in its log; the stages and evaluations the fixture ran are
    reused from the copied runs directory, and a re-run at one job trains and evaluates nothing
    and writes the same table."""
    import os
    import shutil

    from lpstrain.experiment import run_experiment

    root, _, _, _ = tiny_experiment
    shutil.copytree(root / "data", tmp_path / "data")
    shutil.copytree(root / "runs", tmp_path / "runs", symlinks=True)  # checkpoints/selected, last
    manifest = tmp_path / "tiny_full.yaml"
    manifest.write_text(TINY.read_text())  # both rows: LPS-sim* (run by the fixture) and LPS*
    reused = sorted((tmp_path / "runs" / "lift_protocol_tiny_2").rglob("checkpoints/*/model.safetensors"))
    evaluated = sorted((tmp_path / "runs" / "lift_protocol_tiny_2").rglob("per_seed/*.json"))
    evaluated += sorted((tmp_path / "runs" / "lift_protocol_tiny_2").rglob("selection/step_*.json"))
    stamp = lambda files: {p: p.stat().st_mtime_ns for p in files}  # noqa: E731
    before, before_eval = stamp(reused), stamp(evaluated)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        lines: list[str] = []
        out = run_experiment(manifest, log=lines.append, jobs=2, status_every=2.0)
        assert any("4 runs in 2 chains, 2 side by side" in x for x in lines)
        # while they run: each running chain's latest progress line, from its log
        status = [x for x in lines if x.startswith(("chain 0: ", "chain 1: ")) and "(log " not in x]
        assert status and all(len(x) > len("chain 0: ") for x in status)
        logs = sorted((out / "logs").glob("chain*.log"))
        assert [p.name for p in logs] == ["chain0.log", "chain1.log"] and all(p.stat().st_size > 0 for p in logs)
        assert sum("finished" in x for x in lines) == 2
        doc = json.loads((out / "results.json").read_text())
        assert [(r["method"], r["train_seeds"]) for r in doc["rows"]] == [("bc", [0, 1]), ("lps", [0, 1]), ("lps", [0, 1])]
        assert reused and stamp(reused) == before  # the fixture's row was not trained again
        assert evaluated and stamp(evaluated) == before_eval  # nor evaluated again, in its copy
        for k in (0, 1):  # the LPS* rows ran in the chains: their own world model per training seed
            assert (tmp_path / "runs" / "lift_protocol_tiny_2_scratch" / "finetune" / f"seed{k}" / "done").is_file()
        everything = sorted((tmp_path / "runs").rglob("per_seed/*.json"))
        again = stamp(everything)
        run_experiment(manifest, log=lambda _: None, jobs=1)
        assert stamp(everything) == again  # nothing evaluated again
        assert json.loads((out / "results.json").read_text())["rows"] == doc["rows"]
    finally:
        os.chdir(cwd)


def test_camera_choice_grid_is_on_dev_and_reuses_the_table_runs():
    """The design choice (which camera the world model sees) is made on dev episodes, with the
    runs of the reported grid, and never writes into its test evaluations."""
    from lpstrain.experiment import grid_runs

    table = {(r.cfg.name, r.train_seed): r.cfg for r in grid_runs(ROOT / "manifests" / "lift_sim_cpu.yaml")}
    runs = grid_runs(ROOT / "manifests" / "lift_sim_cpu_camera.yaml")
    assert {r.cfg.data.camera for r in runs} == {"robot0_eye_in_hand", "agentview"}
    ref = table["lift_sim_cpu_30", 0]
    test_evals = {c.run_dir("eval") for c in table.values()}
    for r in runs:
        assert r.cfg.eval.split == "dev" and r.cfg.run_dir("eval") not in test_evals
        assert r.cfg.run_dir("policy") == ref.run_dir("policy") and r.cfg.policy == ref.policy
    wrist = next(r.cfg for r in runs if r.cfg.data.camera == "robot0_eye_in_hand")
    assert [wrist.run_dir(s) for s in ("pretrain", "finetune", "value")] == [ref.run_dir(s) for s in ("pretrain", "finetune", "value")]
    assert wrist.world_model == ref.world_model and wrist.value == ref.value
    crops = [r.cfg for r in runs if r.cfg.world_model.crop]
    assert [c.world_model.crop for c in crops] == [{"agentview": (0.1, 0.2, 0.6, 0.6)}]
    assert crops[0].run_dir("pretrain") not in {r.cfg.run_dir("pretrain") for r in runs if not r.cfg.world_model.crop}
    cfg = load_config(ROOT / "manifests" / "lift_sim_cpu_camera.yaml")
    assert {f.camera for f in cfg.store_recipe.flow} == {"robot0_eye_in_hand", "agentview"}


def test_store_recipe_flow_passes_the_method_parameters(tmp_path):
    """store_recipe.flow[].params reach the flow method (the still-pixel gate of a real camera),
    and the store records them."""
    from lpsdata.store import Store
    from lpstrain.recipe import build_store

    store = make_store(tmp_path / "s.zarr", {"cam": (make_spec("cam", image_size=16), [6])})
    manifest = tmp_path / "m.yaml"
    manifest.write_text(f"name: gate\nstore: {store}\npreset: tiny\nstore_recipe:\n  flow:\n"
                        "    - {camera: agentview, method: dis-ultrafast, params: {still_threshold: 6, still_radius: 4}}\n")
    report = build_store(load_config(manifest), log=lambda _: None, progress=False)
    assert report["flow"] == [{"dataset": "cam", "camera": "agentview", "computed": 1}]
    with Store.open(store) as s:
        params = s["cam"].attrs["flow"]["agentview"]["params"]
    assert params["still_threshold"] == 6 and params["still_radius"] == 4
    with pytest.raises(LpsError, match="store_recipe.flow"):
        load_config(manifest, ["store_recipe.flow=[{camera: agentview, params: {still_threshold: [1]}}]"])


def test_a_chain_process_stops_when_the_experiment_is_killed(tmp_path):
    """`lps experiment --jobs`: a chain's process watches the experiment's; when that one is
    killed (SIGKILL: no cleanup of its own), the chain stops instead of training on with its
    runs' locks held."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import multiprocessing as mp, sys, time\n"
        "def chain(path):\n"
        "    from lpstrain.experiment import exit_with_parent\n"
        "    exit_with_parent(poll=0.2)\n"
        "    import os\n"
        "    open(path, 'w').write(str(os.getpid()))\n"
        "    time.sleep(120)\n"
        "if __name__ == '__main__':\n"
        "    p = mp.get_context('spawn').Process(target=chain, args=(sys.argv[1],))\n"
        "    p.start()\n"
        "    time.sleep(120)\n")
    pid_file = tmp_path / "chain.pid"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    parent = subprocess.Popen([sys.executable, str(script), str(pid_file)], env=env)
    try:
        deadline = time.time() + 60
        while not (pid_file.is_file() and pid_file.read_text()) and time.time() < deadline:
            time.sleep(0.1)
        child = int(pid_file.read_text())

        def running(pid: int) -> bool:  # an exited process not yet reaped (a zombie) is not running
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return False
            stat = Path(f"/proc/{pid}/stat")
            return not (stat.is_file() and stat.read_text().rsplit(")", 1)[1].split()[0] == "Z")

        assert running(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.time() + 10
        while running(child) and time.time() < deadline:
            time.sleep(0.1)
        assert not running(child)
    finally:
        parent.kill()


def test_a_long_plot_title_is_wrapped_inside_its_figure():
    """The bar plot of a two-method evaluation is 4 inches wide; its title (task, experiment,
    split, horizon) used to run past both edges and was cut off."""
    from lpstrain.report import _plt, _title

    plt = _plt()
    title = "PickPlaceCan (Panda), can_sim_cpu_30, test episodes, horizon 400, training seed 0"
    fig, ax = plt.subplots(figsize=(4, 3.5), dpi=120)
    _title(ax, title, 9)
    fig.tight_layout()
    fig.canvas.draw()
    box = ax.title.get_window_extent()
    assert ax.title.get_text().replace("\n", " ") == title and "\n" in ax.title.get_text()
    assert 0 <= box.x0 and box.x1 <= fig.bbox.width
    plt.close(fig)


@pytest.mark.sim
def test_experiment_of_chosen_variants_trains_only_those(tiny_experiment, tmp_path):
    """`lps experiment --variant K`: only grid variant K trains and evaluates (here: already
    finished, so nothing runs); the table is that of every finished run, the others listed as not
    finished; a position the grid lacks is an error before anything is built or trained."""
    import os
    import shutil

    from lpstrain.experiment import run_experiment

    root, _, _, _ = tiny_experiment
    for d in ("runs", "data"):
        shutil.copytree(root / d, tmp_path / d, symlinks=True)
    manifest = tmp_path / "tiny_full.yaml"  # both variants; the fixture trained only the first
    manifest.write_text(TINY.read_text())
    evals = sorted((tmp_path / "runs").rglob("per_seed/*.json"))
    before = {p: p.stat().st_mtime_ns for p in evals}
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with pytest.raises(LpsError, match="--variant 2: the grid has 2 variants"):
            run_experiment(manifest, log=lambda _: None, variants=[2])
        out = run_experiment(manifest, log=lambda _: None, variants=[0])
    finally:
        os.chdir(cwd)
    assert out.name == "experiment_partial"
    doc = json.loads((tmp_path / out / "results.json").read_text())
    assert [r["method"] for r in doc["rows"]] == ["bc", "lps"] and doc["rows"][0]["train_seeds"] == [0, 1]
    assert len(doc["not_finished"]) == 2 and all("lift_protocol_tiny_2_scratch" in x for x in doc["not_finished"])
    assert not (tmp_path / "runs" / "lift_protocol_tiny_2_scratch").exists()  # the other variant: untouched
    assert {p: p.stat().st_mtime_ns for p in evals} == before  # nothing evaluated again
