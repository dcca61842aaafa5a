"""The typed-config machinery on its own: dataclasses from dicts, errors that name the key and
the source, nested merges, and a module the stage modules can import without a loop."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from typing import Literal

import pytest

from lpsdata.errors import LpsError
from lpstrain.ranges import positive
from lpstrain.typed_config import deep_update, from_dict


@dataclass
class Inner:
    width: int
    lr: float = 1e-3
    mode: Literal["a", "b"] = "a"

    def __post_init__(self) -> None:
        positive(self, "width")


@dataclass
class Outer:
    inner: Inner
    seeds: list[int] = field(default_factory=list)
    size: tuple[int, int] = (84, 84)
    store: str | None = None
    names: dict[str, str] = field(default_factory=dict)


def test_from_dict_builds_nested_dataclasses_and_coerces_values():
    cfg = from_dict(Outer, {"inner": {"width": 2.0, "lr": "1e-4", "mode": "b"}, "seeds": "1,2", "size": [96, 128],
                            "names": {"lps": "LPS-sim*"}}, "m.yaml")
    assert cfg == Outer(Inner(2, 1e-4, "b"), [1, 2], (96, 128), None, {"lps": "LPS-sim*"})
    assert type(cfg.inner.width) is int and type(cfg.size) is tuple
    assert from_dict(Outer, {"inner": {"width": 1}, "seeds": 5}, "m.yaml").seeds == [5]  # seeds=5: a list of one


@pytest.mark.parametrize("data, message", [
    ({"inner": {"width": 1, "depth": 2}}, "m.yaml: unknown key 'inner.depth' (valid keys here: lr, mode, width)"),
    ({"inner": {"width": "wide"}}, "m.yaml: inner.width: expected an integer, got str 'wide'"),
    ({"inner": {"width": 1, "mode": "c"}}, "m.yaml: inner.mode: expected one of ['a', 'b'], got 'c'"),
    ({"inner": {"width": 0}}, "m.yaml: inner.width: must be > 0"),
    ({"inner": {}}, "m.yaml: missing key 'inner.width'"),
    ({"inner": {"width": 1}, "size": [1, 2, 3]}, "m.yaml: size: expected 2 values, got 3"),
    ([1], "m.yaml: manifest: expected a mapping, got list [1]"),
])
def test_from_dict_errors_name_the_key_and_the_source(data, message):
    with pytest.raises(LpsError) as e:
        from_dict(Outer, data, "m.yaml")
    assert str(e.value).startswith(message)


def test_deep_update_merges_nested_mappings_in_place():
    dst = {"a": {"b": 1, "c": 2}, "d": 3}
    out = deep_update(dst, {"a": {"c": 20, "e": 5}, "d": {"x": 1}})
    assert out is dst
    assert dst == {"a": {"b": 1, "c": 20, "e": 5}, "d": {"x": 1}}


def test_typed_config_imports_no_stage_module():
    code = ("import sys, lpstrain.typed_config; "
            "print(sorted(m for m in sys.modules if m.startswith(('lpstrain.', 'torch'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['lpstrain.ranges', 'lpstrain.typed_config']"
