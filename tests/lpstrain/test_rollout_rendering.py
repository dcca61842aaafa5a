"""Evaluation renders only the frames something reads, and its episodes stay what they were:
the same decisions from the same images, the same observed frames, the same outcome."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from lpsdata.sim import make_env
from lpstrain.policy.rollout import run_episode

pytestmark = pytest.mark.sim
CAMS = ("agentview", "robot0_eye_in_hand")


@pytest.fixture(scope="module")
def env():
    e = make_env("Panda", "Lift", cameras=CAMS, image_size=32, seed=0, horizon=60)
    yield e
    e.close()


def _digest(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _episode(env, observer_cameras, with_observer=True, record=False):
    """An episode of a planner whose actions depend on the images it is given (a change in any
    image the planner reads changes the trajectory), counting the renders."""
    decisions, observed, renders = [], [], [0]
    render = env.render

    def counting(camera):
        renders[0] += 1
        return render(camera)

    def planner(history, gen):
        decisions.append(_digest(history[f"image_{c}"] for c in CAMS))
        means = [history[f"image_{c}"].astype(np.float64).mean() / 255.0 for c in CAMS]
        a = np.zeros((8, 7))
        a[:, 0] = 0.5 * np.sin(10 * means[0])
        a[:, 1] = 0.5 * np.cos(10 * means[1])
        a[:, 6] = -1.0
        a[:, 0] += torch.rand(8, generator=gen).numpy() * 0.1
        return a

    def observer(obs, action):
        observed.append(_digest([obs["image_robot0_eye_in_hand"]]))

    env.render = counting
    try:
        res = run_episode(env, planner, 2, 5, 30, torch.Generator().manual_seed(5),
                          frames=[] if record else None, video_cameras=list(CAMS),
                          observer=observer if with_observer else None, observer_cameras=observer_cameras)
    finally:
        del env.render
    return res, decisions, observed, renders[0]


def test_steering_episode_renders_less_and_stays_the_same(env):
    full, d_full, o_full, n_full = _episode(env, None)
    lazy, d_lazy, o_lazy, n_lazy = _episode(env, ["robot0_eye_in_hand"])
    assert full == lazy
    assert d_full == d_lazy and len(d_full) == 4  # 30 steps in plans of 8
    assert o_full == o_lazy and len(o_full) == 31  # the observer still sees every frame
    # per plan of 8 steps: the wrist camera every step, agentview on the 2 the next decision reads
    assert n_full == 2 * 31 and n_lazy == n_full - 6 * 3 - 6


def test_bc_episode_renders_only_the_frames_its_decisions_read(env):
    full, d_full, _, n_full = _episode(env, None, with_observer=False, record=True)  # a video: every frame
    lazy, d_lazy, _, n_lazy = _episode(env, None, with_observer=False)
    assert full == lazy and d_full == d_lazy
    # the reset frame and, per plan of 8 steps, the 2 frames its successor reads
    assert n_full == 2 * 31 and n_lazy == 2 * (1 + 3 * 2)


def test_a_camera_the_env_does_not_render_is_an_error(env):
    from lpsdata.errors import LpsError

    env.reset(seed=0)
    with pytest.raises(LpsError, match="'frontview' is not rendered by this env"):
        env.step(np.zeros(7), cameras=["frontview"])
