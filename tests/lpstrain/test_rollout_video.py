"""Evaluation videos: H.264, enlarged to >= 256 px, captioned with the step and, for a steering
planner, its chosen plan and the plans' values."""

from __future__ import annotations

import av
import numpy as np

from lpstrain.config import load_config
from lpstrain.policy.model import DiffusionPolicy
from lpstrain.policy.rollout import frame_caption, rollout_policy
from lpstrain.steering import Decision
from lpsdata.stats import Normalizer


def test_frame_caption_names_the_step_and_the_chosen_plan():
    plans = np.zeros((4, 8, 7))
    d = Decision(plans[2], np.array([0.1, 0.3, 0.8, 0.2]), 2, plans)
    lines, scores, chosen = frame_caption(17, 400, d, 3)
    assert lines == ["step 17/400   decision 3", "plan 2/4: score 0.8  (best 0.8, mean 0.35)"]
    assert chosen == 2 and scores.tolist() == [0.1, 0.3, 0.8, 0.2]
    assert frame_caption(0, 400, None, 0) == (["step 0/400   decision 0"], None, None)


class BoxEnv:
    """A small deterministic stand-in for :class:`lpsdata.sim.SimEnv` (the rollout loop is what
    is tested here): a 32 px camera showing a box that moves with the action's first entry."""

    cameras = ["agentview"]
    proprio_dim = 9

    def _obs(self):
        img = np.full((32, 32, 3), 200, np.uint8)
        x = int(np.clip(self.x, 0, 24))
        img[12:20, x : x + 8] = (200, 30, 30)
        return {"image_agentview": img, "proprio": np.zeros(9, np.float32)}

    def reset(self, seed):
        self.x, self.t = float(seed % 8), 0
        return self._obs()

    def step(self, action):
        self.x += 4 * float(action[0])
        self.t += 1
        return self._obs(), 0.0, False, {"success": False}

    def success(self):
        return False


def test_steering_rollout_video_is_h264_with_the_overlay_size(tmp_path):
    env = BoxEnv()
    cfg = load_config(None, ["preset=tiny"]).policy
    an = Normalizer({"min": [-1.0] * 7, "max": [1.0] * 7}, "minmax")
    pn = Normalizer({"min": [-2.0] * env.proprio_dim, "max": [2.0] * env.proprio_dim}, "minmax")
    policy = DiffusionPolicy(cfg, ["agentview"], 7, an, env.proprio_dim, pn).eval()
    rng = np.random.default_rng(0)

    def planner(history, gen):  # a steering-shaped planner: B=8 scored plans, the best executed
        plans = rng.uniform(-0.5, 0.5, (8, 4, 7))
        scores = rng.normal(size=8)
        return Decision(plans[int(scores.argmax())], scores, int(scores.argmax()), plans)

    res = rollout_policy(policy, env, episodes=1, seed=0, max_steps=6, video_dir=tmp_path / "v", videos=1,
                         planner=planner, desc="lps seed 0")
    (video,) = (tmp_path / "v").glob("*.mp4")
    with av.open(str(video)) as c:
        s = c.streams.video[0]
        assert s.codec_context.name == "h264" and s.codec_context.pix_fmt == "yuv420p"
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(s)]
    assert res["lengths"] == [6] and len(frames) == 7  # the first frame and one per step
    # the 32 px camera enlarged 12x to 384 (>= 256 high, >= 384 wide for the caption), under
    # three caption lines and the plans' bar strip
    assert frames[0].shape == (384 + 3 * 20 + 6 + 18, 384, 3)
    band = frames[-1][: 3 * 20 + 6 + 18].astype(int)
    yellow = (band[..., 0] > 180) & (band[..., 1] > 140) & (band[..., 2] < 100)
    assert yellow.sum() > 10  # the chosen plan's bar
    assert (band.max(-1) > 200).sum() > 200  # the caption's white text
