"""The world model's pretraining refuses datasets without flow with the command that computes it,
and that command runs (it once named ``lps flow compute STORE``, which the CLI refuses)."""

from __future__ import annotations

import re
import shlex

import pytest
from typer.testing import CliRunner

from cli.main import app
from lpsdata.errors import LpsError
from lpstrain.config import load_config
from lpstrain.world_model.train import pretrain_data
from tests.factories import make_spec, make_store
from tests.lpstrain.wm_fixtures import write_manifest


def test_pretraining_without_flow_names_a_command_that_computes_it(tmp_path):
    store = make_store(tmp_path / "s.zarr", {
        "lift_iiwa": (make_spec("lift_iiwa", image_size=16, embodiment="IIWA"), [10, 9]),
        "lift_panda": (make_spec("lift_panda", image_size=16), [10, 10, 10]),
    })
    cfg = load_config(write_manifest(tmp_path, store, data={
        "pretrain": [{"dataset": "lift_iiwa"}], "target": "lift_panda", "heldout_episodes": 1,
    }))
    with pytest.raises(LpsError, match="dataset 'lift_iiwa'.* has no array 'flow_agentview'") as e:
        pretrain_data(cfg)
    command = shlex.split(re.search(r"run `(lps [^`]+)`", str(e.value)).group(1))
    assert command == ["lps", "flow", "compute", "--store", str(store), "--dataset", "lift_iiwa", "--camera", "agentview"]
    res = CliRunner().invoke(app, [*command[1:], "-q"])
    assert res.exit_code == 0, res.output
    data = pretrain_data(cfg)
    assert len(data.dataset) > 0 and "flow_agentview" in data.dataset.keys
