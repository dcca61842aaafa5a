"""The four-task table: per-task cells from experiment results files, averages over the tasks
that have results, the paper's averages beside them."""

from __future__ import annotations

import json

import pytest

from lpsdata.errors import LpsError
from lpstrain.paper_table import PAPER_AVERAGE, gather, main, markdown


def _results(path, bc30, lps30, bc50):
    rows = [
        {"variant": "30 demos", "label": "30 demos: BC (Diffusion Policy)", "method": "bc", "mean": bc30, "std": 0.0},
        {"variant": "30 demos", "label": "30 demos: LPS-sim*", "method": "lps", "mean": lps30, "std": 0.0},
        {"variant": "50 demos", "label": "50 demos: BC (Diffusion Policy)", "method": "bc", "mean": bc50, "std": 0.0},
    ]
    path.write_text(json.dumps({"manifest": "m.yaml", "rows": rows}))
    return path


def test_gather_averages_the_tasks_with_results(tmp_path):
    lift = _results(tmp_path / "lift.json", 0.30, 0.40, 0.50)
    can = _results(tmp_path / "can.json", 0.10, 0.20, 0.70)
    t = gather({"Lift": lift, "Can": can, "Square": None, "Transport": tmp_path / "missing.json"})
    assert t["methods"] == ["BC", "LPS-sim*"]
    assert t["cells"]["BC"]["30 demos"] == pytest.approx({"Lift": 30.0, "Can": 10.0})
    assert t["average"]["BC"]["30 demos"] == pytest.approx((20.0, 2))
    assert t["average"]["BC"]["50 demos"] == pytest.approx((60.0, 2))
    assert t["average"]["LPS-sim*"]["50 demos"] is None
    md = markdown(t)
    bc = next(line for line in md.splitlines() if line.startswith("| BC |"))
    # Lift/Can/Square/Transport at 30, then at 50, our averages, the paper's
    assert bc.split(" | ")[1:] == ["30.0", "10.0", "-", "-", "50.0", "70.0", "-", "-",
                                   "20.0 (2/4 tasks)", "60.0 (2/4 tasks)", "33.2", "57.3 |"]
    mix = next(line for line in md.splitlines() if line.startswith("| LPS-mix* |"))
    assert mix.endswith(f"| {PAPER_AVERAGE['LPS-mix*'][0]} | {PAPER_AVERAGE['LPS-mix*'][1]} |")
    # under the table: where each task's cells come from
    assert f"- Lift: `{lift}` (no split recorded (before the evaluation protocol))" in md
    assert "- Square: no results yet" in md and "- Transport: no results yet" in md


def test_a_partial_table_says_how_many_runs_are_not_finished(tmp_path):
    """A `lps experiment --finished` file lists its unfinished runs; the table says so under it."""
    part = _results(tmp_path / "part.json", 0.9, 0.8, 0.85)
    doc = json.loads(part.read_text())
    doc.update(split="test", not_finished=[{"variant": "50 demos", "train_seed": 1}, {"variant": "50 demos", "train_seed": 2}])
    doc["rows"][0]["train_seeds"] = [0]  # 30 demos: BC of one training seed so far
    part.write_text(json.dumps(doc))
    full = _results(tmp_path / "full.json", 0.5, 0.6, 0.7)
    t = gather({"Lift": part, "Can": full, "Square": None, "Transport": None})
    assert t["sources"]["Lift"]["not_finished"] == 2
    md = markdown(t)
    assert f"- Lift: `{part}` (test episodes; partial: 2 (variant, training seed) runs not finished)" in md
    # in the table itself: the partial task's cells say how many training seeds they hold, and
    # the averages they enter say they are partial; the complete task's cells stay plain
    bc = next(line for line in md.splitlines() if line.startswith("| BC |")).split(" | ")
    assert bc[1:3] == ["90.0 (partial: 1 training seed)", "50.0"]
    assert bc[9] == "70.0 (2/4 tasks, partial)"


def test_only_the_cells_with_fewer_training_seeds_than_planned_are_partial(tmp_path):
    """Rows that record their grid's planned training seeds mark only their own cells partial: a
    row that has all of them reads plain although the file lists other runs not finished."""
    part = _results(tmp_path / "part.json", 0.9, 0.8, 0.85)
    doc = json.loads(part.read_text())
    doc.update(split="test", not_finished=["50 demos (x), training seed 1: bc not evaluated on test episodes yet"])
    for r, seeds in zip(doc["rows"], ([0, 1, 2], [0, 1, 2], [0])):
        r.update(train_seeds=seeds, planned_train_seeds=[0, 1, 2])
    part.write_text(json.dumps(doc))
    t = gather({"Lift": part, "Can": None, "Square": None, "Transport": None})
    assert t["sources"]["Lift"]["partial"] == {("BC", "30 demos"): False, ("LPS-sim*", "30 demos"): False,
                                               ("BC", "50 demos"): True}
    bc = next(line for line in markdown(t).splitlines() if line.startswith("| BC |")).split(" | ")
    assert bc[1] == "90.0" and bc[5] == "85.0 (partial: 1 training seed)"
    assert bc[9:11] == ["90.0 (1/4 tasks)", "85.0 (1/4 tasks, partial)"]


def test_the_default_lift_cells_are_the_protocols_table_and_say_so():
    """Without arguments Lift's cells come from the protocol's finished grid (test episodes, every
    (variant, training seed) run done), not from the grid before the protocol."""
    from pathlib import Path

    from lpstrain.paper_table import DEFAULT_RESULTS, METHOD_NAMES

    lift = Path(__file__).resolve().parents[2] / DEFAULT_RESULTS["Lift"]
    doc = json.loads(lift.read_text())
    t = gather({"Lift": lift})
    assert t["sources"]["Lift"]["split"] == "test" == doc["split"]
    assert t["sources"]["Lift"]["not_finished"] == len(doc.get("not_finished") or []) == 0
    # every row of the file is a cell, BC under its short name, in percent
    for r in doc["rows"]:
        method = r["label"].removeprefix(f"{r['variant']}: ")
        method = METHOD_NAMES.get(method, method)
        assert t["cells"][method][r["variant"]]["Lift"] == pytest.approx(100 * r["mean"])
    assert {"BC", "LPS-sim*", "LPS*"} <= set(t["methods"])
    assert {"30 demos", "50 demos"} <= set(t["cells"]["BC"])
    assert "(test episodes; value: settings not recorded in the file)" in markdown(t) and "partial" not in markdown(t)


def test_the_table_says_how_each_tasks_values_were_trained(tmp_path):
    """Rows of LPS methods record their value's budget; the line under the table names it, so a
    table whose tasks trained their values differently says so."""
    lift = _results(tmp_path / "lift.json", 0.9, 0.8, 0.85)
    can = _results(tmp_path / "can.json", 0.4, 0.4, 0.5)
    doc = json.loads(can.read_text())
    doc["rows"][1]["value"] = {"settings": {"steps": 20000, "batch_size": 64, "plan_bank": 8, "units": 64, "layers": 2}}
    can.write_text(json.dumps(doc))
    doc = json.loads(lift.read_text())
    doc["rows"][1]["value"] = {"settings": {"steps": 500, "batch_size": 16, "plan_bank": 0, "units": 64, "layers": 2}}
    lift.write_text(json.dumps(doc))
    md = markdown(gather({"Lift": lift, "Can": can}))
    assert f"- Can: `{can}` (no split recorded (before the evaluation protocol); value: 20000 steps x 64 windows from a plan bank of 8)" in md
    assert f"- Lift: `{lift}` (no split recorded (before the evaluation protocol); value: 500 steps x 16 windows, fresh plans)" in md


def test_bad_results_file_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(LpsError, match="bad.json: not an experiment results file"):
        gather({"Lift": bad})
    with pytest.raises(SystemExit, match="expected TASK=FILE"):
        main(["--results", "Stack=x.json"])
    out = tmp_path / "t.md"
    main(["--results", f"Lift={_results(tmp_path / 'l.json', 0.5, 0.6, 0.7)}", "--out", str(out)])
    assert "| BC | 50.0 |" in out.read_text() and "| BC | 50.0 |" in capsys.readouterr().out
