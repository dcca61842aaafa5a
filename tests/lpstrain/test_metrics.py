"""Metric rows (metrics.jsonl + TensorBoard), the header line and the step timer."""

from __future__ import annotations

import json
import time

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from lpsdata.loader import MixtureEntry
from lpstrain.metrics import StepTimer, header
from lpstrain.runs import Run
from tests.factories import make_spec, make_store


def scalars(root, tag: str) -> list[tuple[int, float]]:
    ea = EventAccumulator(str(root))
    ea.Reload()
    return [(e.step, e.value) for e in ea.Scalars(tag)]


def test_log_writes_jsonl_and_tensorboard_and_a_resume_replaces_the_rows_after_its_checkpoint(tmp_path):
    run = Run(tmp_path / "r")
    run.start({})
    for step in (1, 2, 3, 4):
        run.log(step, {"train/loss": 10.0 - step, "time/steps_per_s": 2.0})
    with open(tmp_path / "r" / "metrics.jsonl", "a") as f:
        f.write('{"step": 5, "train/lo')  # torn by a kill
    assert scalars(tmp_path / "r", "train/loss") == [(1, 9.0), (2, 8.0), (3, 7.0), (4, 6.0)]

    # a new process resumed from the step-2 checkpoint logs step 3 again. TensorBoard reads
    # event files in name order, and a name starts with its creation second (then host, pid and
    # a per-process counter): a resumed process always starts in a later second, so this one does
    # too (in the same second the counter decides, and "...10" sorts before "...9")
    started = int(time.time())
    while int(time.time()) == started:
        time.sleep(0.05)
    again = Run(tmp_path / "r")
    again.log(3, {"train/loss": 0.5})
    again.log(4, **{"train/loss": 0.25})
    again.finish()
    rows = [json.loads(x) for x in (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()]
    assert [(r["step"], r["train/loss"]) for r in rows] == [(1, 9.0), (2, 8.0), (3, 0.5), (4, 0.25)]
    assert scalars(tmp_path / "r", "train/loss") == [(1, 9.0), (2, 8.0), (3, 0.5), (4, 0.25)]
    assert len(list((tmp_path / "r").glob("events.out.tfevents.*"))) == 2


def test_only_the_main_rank_writes(tmp_path):
    run = Run(tmp_path / "r", is_main=False)
    run.log(1, {"train/loss": 1.0})
    assert not (tmp_path / "r").exists()


def test_header_names_parameters_device_data_steps_and_batch(tmp_path):
    spec = make_spec("ds")
    path = make_store(tmp_path / "s.zarr", {"ds": (spec, [10, 12, 14])})
    line = header("policy", 1_234_567, "cpu", 2, [MixtureEntry(str(path), "ds", 1.0, [0, 2])], 5, 100, 8)
    assert line == ("policy: 1.23M parameters | cpu x 2 ranks | data ds: 2 episodes, 24 frames | steps 5..100 | "
                    "batch 8 (4 per rank)")
    assert header("value", 800, "cuda:0", 1, [MixtureEntry(str(path), "ds")], 0, 4, 2).startswith(
        "value: 0.8k parameters | cuda:0 | data ds: 3 episodes, 36 frames |")


def test_step_timer_rates_are_reciprocal():
    t = StepTimer()
    for _ in range(3):
        t.tick()
    r = t.rates()
    assert r["time/steps_per_s"] == pytest.approx(1 / r["time/step_s"]) and r["time/steps_per_s"] > 0
    assert t.n == 0
