"""The open-loop prediction picture: labelled rows (truth with its context frames, imagined,
|error|) per window, beside the per-step numbers."""

from __future__ import annotations

import json

import cv2
import torch

from lpsdata.stats import Normalizer, compute_stats
from lpsdata.store import Store
from lpstrain.world_model.config import PRESETS, WorldModelConfig
from lpstrain.world_model.model import WorldModel
from lpstrain.world_model.predict import predict_report
from tests.factories import make_spec, make_store


def test_open_loop_picture_has_truth_imagined_and_error_rows_per_window(tmp_path):
    torch.set_num_threads(1)
    path = make_store(tmp_path / "s.zarr", {"t": (make_spec("t", image_size=32), [24, 24])})
    with Store.open(path, "a") as s:
        st = compute_stats(s["t"])
        torch.manual_seed(0)
        wm = WorldModel(WorldModelConfig(**PRESETS["tiny"]["world_model"]), 7)
        rep = predict_report(wm, Normalizer(st["action"], "minmax"), s["t"], [0, 1], tmp_path / "pred", context=5, horizon=16,
                             max_rows=2, checkpoint="ckpt")
    img = cv2.imread(str(tmp_path / "pred" / "open_loop.png"))
    tile = 64  # the model's 32 px frames enlarged 2x
    assert img.shape[1] > (5 + 16) * tile  # context + imagined columns and the row labels
    assert img.shape[0] > 2 * 3 * tile  # two windows of three rows
    assert rep["grid"]["windows"] == [[0, 0], [1, 0]]
    assert json.loads((tmp_path / "pred" / "open_loop.json").read_text())["grid"]["rows"].startswith("truth")
