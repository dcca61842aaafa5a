"""The still-pixel gate of every flow method: a fixed camera's static scene gets zero flow, the
moving object keeps its flow; its parameters are validated, recorded only when on, and reach
``lps flow compute`` through ``--param``."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from lpsdata.errors import LpsError
from lpsdata.flow import flow_attrs, get_method, parse_params, resolve_method
from tests.factories import make_store, textured_image


def moving_square_pair(noise: float, seed: int = 0):
    """A flat grey table (with sensor noise) and a textured 16 px square moving 2 px right."""
    rng = np.random.default_rng(seed)
    h = w = 64
    patch = textured_image(16, 16, seed=seed + 1)

    def frame(x: int) -> np.ndarray:
        img = np.full((h, w, 3), 200.0)
        img[24:40, x : x + 16] = patch
        return np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)

    moving = np.zeros((h, w), bool)
    moving[26:38, 22:34] = True  # inside the square at t
    static = np.ones((h, w), bool)
    static[14:50, 10:48] = False  # far from the square in both frames
    return frame(20), frame(22), moving, static


@pytest.mark.parametrize("method", ["dis-medium", "dis-ultrafast", "farneback"])
def test_gate_zeroes_the_static_scene_and_keeps_the_motion(method):
    a, b, moving, static = moving_square_pair(noise=1.5)
    plain = get_method(method)(a, b)
    gated = get_method(method, still_threshold=6, still_radius=4)(a, b)
    if method.startswith("dis"):  # sensor noise alone makes DIS's blank table move
        assert np.linalg.norm(plain, axis=-1)[static].mean() > 0.05
    assert np.abs(gated[static]).max() == 0.0
    # the square's flow (2 px to the right) is kept where it moved
    assert np.allclose(gated[moving], plain[moving])
    assert np.median(gated[moving][:, 0]) > 1.0


def test_gate_parameters_are_validated_and_recorded_only_when_on():
    _, p_off = resolve_method("dis-medium")
    assert "still_threshold" not in p_off and "still_radius" not in p_off
    _, p_on = resolve_method("dis-medium", {"still_threshold": 3, "still_radius": 1})
    assert p_on["still_threshold"] == 3.0 and p_on["still_radius"] == 1
    _, p_zero = resolve_method("farneback", {"still_threshold": 0})
    assert "still_threshold" not in p_zero
    with pytest.raises(LpsError, match="still_threshold"):
        resolve_method("dis-medium", {"still_threshold": -1})
    with pytest.raises(LpsError, match="must be numbers"):
        resolve_method("dis-medium", {"still_radius": "wide"})
    with pytest.raises(LpsError, match="no parameter"):
        resolve_method("dis-medium", {"still_treshold": 3})


def test_parse_params():
    assert parse_params(["still_threshold=4", "still_radius=2", "use_spatial_propagation=false"]) == {
        "still_threshold": 4, "still_radius": 2, "use_spatial_propagation": False}
    with pytest.raises(LpsError, match="KEY=VALUE"):
        parse_params(["still_threshold"])


def test_flow_compute_cli_takes_method_parameters(tmp_path):
    store = make_store(tmp_path / "s.zarr")
    res = CliRunner().invoke(app, ["flow", "compute", "--store", str(store), "--quiet",
                                   "--param", "still_threshold=2", "--param", "still_radius=1"])
    assert res.exit_code == 0, res.output
    from lpsdata.store import Store

    with Store.open(store) as s:
        rec = flow_attrs(s["ds"], "agentview")
    assert rec["params"]["still_threshold"] == 2.0 and rec["params"]["still_radius"] == 1
    bad = CliRunner().invoke(app, ["flow", "compute", "--store", str(store), "--quiet", "--param", "radius=1"])
    assert bad.exit_code != 0 and "no parameter" in bad.output
