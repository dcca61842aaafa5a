"""Manifests: typed loading, presets, overrides, and errors that name the key and the file."""

from __future__ import annotations

import pytest

from lpsdata.errors import LpsError
from lpstrain.config import config_from_json, load_config, save_config
from lpstrain.typed_config import parse_overrides


def write(tmp_path, text):
    p = tmp_path / "m.yaml"
    p.write_text(text)
    return p


def test_manifest_presets_and_overrides_layer_in_order(tmp_path):
    m = write(tmp_path, "name: exp\npreset: tiny\nstore: s.zarr\ndata:\n  target: Lift_Panda\n  pretrain:\n    - {dataset: Lift_IIWA, weight: 3}\n    - {dataset: Lift_UR5e}\npolicy:\n  steps: 7\n")
    cfg = load_config(m, ["policy.lr=1e-3", "finetune.from_pretrained=false", "eval.seeds=0,1,2", "eval.methods=bc,lps"])
    assert cfg.name == "exp" and cfg.preset == "tiny"
    assert cfg.world_model.deter == 32  # from the tiny preset
    assert cfg.policy.steps == 7  # manifest beats preset
    assert cfg.policy.lr == 1e-3  # command line beats manifest (1e-3 is a string in YAML 1.1)
    assert cfg.finetune.from_pretrained is False
    assert cfg.eval.seeds == [0, 1, 2] and cfg.eval.methods == ["bc", "lps"]
    assert [(i.dataset, i.weight) for i in cfg.data.pretrain] == [("Lift_IIWA", 3.0), ("Lift_UR5e", 1.0)]
    save_config(cfg, tmp_path / "config.json")
    assert config_from_json(tmp_path / "config.json") == cfg


def test_preset_on_command_line_wins(tmp_path):
    m = write(tmp_path, "preset: paper\n")
    assert load_config(m, ["preset=tiny"]).world_model.deter == 32
    assert load_config(m).world_model.deter == 512


@pytest.mark.parametrize(
    "text, message",
    [
        ("world_model:\n  detr: 3\n", "m.yaml: unknown key 'world_model.detr'"),
        ("policy:\n  steps: many\n", "m.yaml: policy.steps: expected an integer, got str 'many'"),
        ("data:\n  pretrain:\n    - {dataset: a, wieght: 2}\n", "m.yaml: unknown key 'data.pretrain[0].wieght'"),
        ("value:\n  mode: best\n", "m.yaml: value.mode: expected one of"),
        ("finetune:\n  from_pretrained: 3\n", "m.yaml: finetune.from_pretrained: expected true/false"),
        ("- a\n- b\n", "m.yaml: a manifest must be a mapping"),
        ("data: [1\n", "m.yaml: not valid YAML"),
        ("preset: huge\n", "m.yaml: preset: unknown preset 'huge'"),
    ],
)
def test_bad_manifest_names_key_and_file(tmp_path, text, message):
    m = write(tmp_path, text)
    with pytest.raises(LpsError) as e:
        load_config(m)
    assert message in str(e.value)
    assert "\n" not in str(e.value)


def test_missing_manifest_and_bad_overrides(tmp_path):
    with pytest.raises(LpsError, match="nope.yaml: manifest not found"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(LpsError, match="command line: unknown key 'policy.stepz'"):
        load_config(None, ["policy.stepz=3"])
    with pytest.raises(LpsError, match="expected key=value"):
        load_config(None, ["policy.steps"])


def test_parse_overrides_nests_and_types():
    assert parse_overrides(["a.b=1", "a.c=x", "d=true", "e=0.5"]) == {"a": {"b": 1, "c": "x"}, "d": True, "e": 0.5}


def test_overrides_do_not_leak_into_later_loads():
    first = load_config(None, ["preset=tiny", "world_model.deter=99", "eval.seeds=5"])
    again = load_config(None, ["preset=tiny"])
    assert first.world_model.deter == 99 and again.world_model.deter == 32
    assert again.eval.seeds == [0]
