"""The planner: highest score wins, all B plans imagined in one batched call."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lpsdata.stats import Normalizer
from lpstrain.steering import Consensus, Oracle, Steering, consensus_scores, lookahead_scores, plan_weights
from lpstrain.world_model.config import PRESETS, WorldModelConfig
from lpstrain.world_model.model import WorldModel


class FixedPlans:
    """A stand-in policy that returns given plans (the planner's only use of it is sample())."""

    pred_horizon = 8
    cameras = ["agentview"]
    uses_proprio = False
    device = torch.device("cpu")

    def __init__(self, plans):
        self.plans = plans
        self.calls = []

    def sample(self, obs, num_samples=1, generator=None):
        self.calls.append(num_samples)
        return self.plans[:num_samples]


def tiny_wm():
    cfg = WorldModelConfig(**PRESETS["tiny"]["world_model"])
    torch.manual_seed(0)
    return WorldModel(cfg, action_dim=3, cameras=["agentview"]).eval()


def test_weights():
    w = plan_weights(4, "discounted", 0.5)
    assert torch.allclose(w, torch.tensor([1, 2, 4, 8.0]) / 15) and torch.isclose(w.sum(), torch.tensor(1.0))
    assert torch.allclose(plan_weights(3, "mean", 0.5), torch.full((3,), 1 / 3))
    assert plan_weights(3, "last", 0.5).tolist() == [0, 0, 1]


def test_planner_picks_the_best_plan_in_one_batched_imagination():
    wm = tiny_wm()
    B, h = 6, 5
    plans = torch.rand(B, 8, 3) * 2 - 1
    policy = FixedPlans(plans)
    w = torch.randn(wm.feature_dim)
    value = lambda feat: feat @ w  # a hand-made value function
    norm = Normalizer({"min": [-1, -1, -1], "max": [1, 1, 1]}, "minmax")
    st = Steering(wm, norm, policy, value, num_plans=B, horizon=h, weighting="discounted", discount=0.8)
    calls = []
    imagine = wm.imagine
    wm.imagine = lambda start, actions, sample=True: calls.append(actions.shape) or imagine(start, actions, sample)
    img = np.random.default_rng(0).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    st.observe({"agentview": img}, None)
    st.observe({"agentview": img}, np.zeros(3))
    d = st.plan({"image_agentview": np.stack([img, img])})
    assert calls == [(B, h, 3)]  # all B plans in one call
    assert policy.calls == [B]
    # independent scoring, one plan at a time
    weights = plan_weights(h, "discounted", 0.8)
    expected = []
    for b in range(B):
        with torch.no_grad():
            states = imagine({k: v for k, v in st.state.items()}, plans[b : b + 1, :h], sample=False)
            expected.append(float((value(wm.feature(states))[0] * weights).sum()))
    assert np.allclose(d.scores, expected, atol=1e-5)
    assert d.best == int(np.argmax(expected))
    np.testing.assert_allclose(d.plan, plans[d.best, :h].numpy())
    assert d.plans.shape == (B, h, 3)


def test_score_observed_is_the_value_on_the_posterior_of_each_plans_own_frames():
    """Steering.score_observed: each plan's states filtered from the frames it produced, as
    observe() filters an episode's (from the decision's start state, each action then the frame
    after it), weighted as score() weighs imagined ones; all plans in one batch."""
    wm = tiny_wm()
    B, h = 4, 3
    plans = torch.rand(B, 8, 3) * 2 - 1
    w = torch.randn(wm.feature_dim)
    value = lambda feat: feat @ w
    norm = Normalizer({"min": [-2, -1, -1], "max": [2, 1, 1]}, "minmax")
    st = Steering(wm, norm, FixedPlans(plans), value, num_plans=B, horizon=h, weighting="discounted", discount=0.8)
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)
    st.observe({"agentview": img}, None)
    start = {k: v.clone() for k, v in st.state.items()}
    frames = {"agentview": rng.integers(0, 255, (B, h, 32, 32, 3), dtype=np.uint8)}
    got = st.score_observed(plans[:, :h], frames)
    weights = plan_weights(h, "discounted", 0.8)
    for b in range(B):
        st.track.state = {k: v.clone() for k, v in start.items()}
        feats = []
        for k in range(h):
            st.observe({"agentview": frames["agentview"][b, k]}, plans[b, k].numpy())
            feats.append(wm.feature(st.state))
        expected = float((value(torch.cat(feats)) * weights).sum())
        assert got[b].item() == pytest.approx(expected, abs=1e-4)
    # other frames, other scores: the frames are what is scored, not an imagination
    st.track.state = start
    other = st.score_observed(plans[:, :h], {"agentview": np.zeros((B, h, 32, 32, 3), np.uint8)})
    assert not torch.allclose(other, got)


def test_consensus_scores_rank_plans_by_their_mean_distance_to_the_others():
    # three plans of 2 steps x 1 action: 0, 1 and 0.4 everywhere; mean distances to the others
    # 0.7, 0.8 and 0.5: the middle one is the consensus
    plans = torch.tensor([0.0, 1.0, 0.4])[:, None, None].expand(3, 2, 1)
    assert torch.allclose(consensus_scores(plans), torch.tensor([-0.7, -0.8, -0.5]))
    # leading dimensions are decisions, each ranked among its own plans
    many = torch.rand(4, 5, 3, 2)
    np.testing.assert_allclose(consensus_scores(many)[2].numpy(), consensus_scores(many[2]).numpy(), atol=1e-6)
    # the distance is over every step and action dimension
    far = torch.zeros(3, 4, 2)
    far[1, 3, 1] = 8.0
    assert consensus_scores(far).argmin() == 1


def test_consensus_executes_the_plan_nearest_the_others_without_a_world_model():
    B, h = 5, 4
    plans = torch.zeros(B, 8, 3)
    plans[0] += 0.9  # the outliers: far from the rest
    plans[4] -= 0.7
    plans[2] += 0.05  # the plan nearest the others
    plans[1] += 0.1
    plans[3] -= 0.1
    policy = FixedPlans(plans)
    c = Consensus(policy, num_plans=B, horizon=h)
    img = np.zeros((2, 32, 32, 3), np.uint8)
    d = c.plan({"image_agentview": img})
    assert policy.calls == [B]
    assert d.best == 2
    np.testing.assert_allclose(d.plan, plans[2, :h].numpy())
    assert d.plans.shape == (B, h, 3) and d.scores.shape == (B,)
    np.testing.assert_allclose(d.scores, consensus_scores(plans[:, :h]).numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="plan length 8"):
        Consensus(policy, num_plans=B, horizon=9)


class LookaheadEnv:
    """A simulator stand-in for the oracle: a plan "solves the task" once its first action
    dimension's running sum passes 1; the shaped reward is that sum (below 1)."""

    def __init__(self):
        self.tried: list[np.ndarray] = []

    def lookahead(self, actions):
        self.tried.append(np.array(actions))
        total = np.cumsum(actions[:, 0])
        hit = np.flatnonzero(total > 1.0)
        if len(hit):
            return {"success": True, "steps": int(hit[0]) + 1, "reward": 1.0}
        return {"success": False, "steps": len(actions), "reward": float(min(total[-1], 0.99))}


def test_the_oracle_executes_the_plan_that_does_best_in_the_simulator():
    """Oracle: every plan's executed actions tried in the env; a plan that solves the task beats
    any that does not and the sooner the better; otherwise the higher shaped reward."""
    B, h = 4, 4
    plans = torch.zeros(B, 8, 3)
    plans[0, :, 0] = 0.2  # shaped reward 0.8, not solved in 4 steps
    plans[1, :, 0] = 0.3  # solves at step 4
    plans[2, :, 0] = 0.6  # solves at step 2: the best
    plans[3, :, 0] = -0.5
    plans[2, 4:, 0] = -9.0  # actions beyond the executed ones are not tried
    env = LookaheadEnv()
    policy = FixedPlans(plans)
    oracle = Oracle(policy, env, num_plans=B, horizon=h)
    d = oracle.plan({"image_agentview": np.zeros((2, 32, 32, 3), np.uint8)})
    assert policy.calls == [B] and len(env.tried) == B and all(t.shape == (h, 3) for t in env.tried)
    assert d.best == 2
    np.testing.assert_allclose(d.plan, plans[2, :h].numpy())
    np.testing.assert_allclose(d.scores, [0.8, 2 - 4 / 4, 2 - 2 / 4, -2.0], atol=1e-6)
    np.testing.assert_allclose(lookahead_scores(env, plans[:, :h]).numpy(), d.scores)
    with pytest.raises(ValueError, match="plan length 8"):
        Oracle(policy, env, num_plans=B, horizon=9)


def test_context_filtering_starts_from_the_last_frames_only():
    """With ``context=K`` the start state is the initial state filtered over the last K frames
    (the first of them with a zero action), as the value's training filters its start states."""
    wm = tiny_wm()
    norm = Normalizer({"min": [-1, -1, -1], "max": [1, 1, 1]}, "minmax")
    policy = FixedPlans(torch.zeros(2, 8, 3))
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 255, (7, 32, 32, 3), dtype=np.uint8)
    actions = rng.uniform(-1, 1, (7, 3)).astype(np.float32)  # actions[i]: executed before frame i
    ctx = Steering(wm, norm, policy, lambda f: f.sum(-1), num_plans=2, horizon=4, context=3)
    whole = Steering(wm, norm, policy, lambda f: f.sum(-1), num_plans=2, horizon=4)
    for i, f in enumerate(frames):
        for st in (ctx, whole):
            st.observe({"agentview": f}, None if i == 0 else actions[i])
    obs = {"image_agentview": frames[-2:]}
    ctx.plan(obs)
    whole.plan(obs)
    # wm.observe takes the action *taken at* each frame: the ones executed after frames -3 and -2
    acts = torch.zeros(3, 3)
    acts[:2] = torch.as_tensor(actions[-2:])
    first = torch.tensor([[True, False, False]])
    with torch.no_grad():
        ref = wm.observe({"agentview": torch.as_tensor(frames[-3:])[None]}, acts[None], first, sample=False)
    for k in ref:
        torch.testing.assert_close(ctx.state[k], ref[k][:, -1])
    assert not torch.allclose(ctx.state["deter"], whole.state["deter"])  # the whole episode differs
    ctx.reset()
    with np.testing.assert_raises(RuntimeError):
        ctx.plan(obs)


def test_steering_regret_compares_each_rule_with_the_simulators_ranking():
    """benchmarks/steering_regret.py's summary: agreement with the simulator's best plans (ties
    count), the simulator's score of each rule's pick, the mean rank correlation over decisions
    the simulator tells apart, and the share of decisions some plan solves."""
    from benchmarks.steering_regret import _spearman, summarize

    records = [
        # the simulator: plan 2 solves the task; the value picks it, consensus picks plan 0
        {"lookahead": [0.1, 0.2, 1.5, 0.3], "value": [0.0, 1.0, 2.0, 3.0 - 1.5], "consensus": [4.0, 3.0, 2.0, 1.0]},
        # every plan alike to the simulator: any pick agrees, no rank correlation
        {"lookahead": [0.4, 0.4, 0.4, 0.4], "value": [1.0, 0.0, 0.0, 0.0], "consensus": [0.0, 0.0, 0.0, 1.0]},
    ]
    s = summarize(records)
    assert s["decisions"] == 2 and s["solvable"] == 0.5
    assert s["chance"] == pytest.approx((1 / 4 + 1) / 2)
    assert s["lookahead_best"] == pytest.approx((1.5 + 0.4) / 2)
    assert s["lookahead_mean_plan"] == pytest.approx((2.1 / 4 + 0.4) / 2)
    assert s["value"]["agree"] == 1.0 and s["consensus"]["agree"] == 0.5
    assert s["value"]["lookahead_of_pick"] == pytest.approx((1.5 + 0.4) / 2)
    assert s["consensus"]["lookahead_of_pick"] == pytest.approx((0.1 + 0.4) / 2)
    assert s["value"]["spearman_decisions"] == 1
    assert s["value"]["spearman"] == pytest.approx(_spearman(np.array([0, 1, 2, 1.5]), np.array([0.1, 0.2, 1.5, 0.3])))
    assert s["consensus"]["spearman"] == pytest.approx(-0.8)
    # on the decisions some plan solves: whether the pick solves it, against a random pick's odds
    assert s["chance_when_solvable"] == pytest.approx(1 / 4)
    assert s["value"]["solves_when_solvable"] == 1.0 and s["consensus"]["solves_when_solvable"] == 0.0
    # ties share their average rank; a constant side has no correlation
    assert _spearman(np.array([1.0, 1.0, 2.0]), np.array([0.0, 0.0, 5.0])) == pytest.approx(1.0)
    assert _spearman(np.array([1.0, 1.0]), np.array([0.0, 1.0])) is None


def test_steering_regret_pools_the_decisions_of_several_evaluation_seeds():
    """benchmarks/steering_regret.py --pool: evaluation seeds run in separate processes summarize
    as one run would, over all their decisions; results of different runs are refused."""
    from benchmarks.steering_regret import pool, summarize

    def result(seed, records, successes):
        return {"manifest": "m.yaml", "variant": "v", "variant_index": 0, "train_seed": 0, "split": "dev",
                "max_steps": 50, "num_plans": 3, "execute_steps": 4, "eval_seed": seed, "successes": successes,
                "lengths": [50 if not s else 20 for s in successes], "summary": summarize(records),
                "decisions": records}

    a = [{"lookahead": [0.1, 1.5, 0.2], "value": [0.0, 1.0, 2.0], "consensus": [1.0, 0.0, 0.0]}]
    b = [{"lookahead": [0.3, 0.2, 0.1], "value": [3.0, 2.0, 1.0], "consensus": [0.0, 0.0, 1.0]},
         {"lookahead": [0.5, 0.4, 0.6], "value": [0.0, 0.0, 1.0], "consensus": [0.0, 1.0, 0.0]}]
    pooled = pool([result(0, a, [True]), result(1, b, [False, False])])
    assert pooled["summary"] == summarize(a + b) and pooled["summary"]["decisions"] == 3
    assert pooled["eval_seeds"] == [0, 1] and pooled["episodes"] == 3
    assert pooled["success_rate"] == pytest.approx(1 / 3) and pooled["lengths"] == [20, 50, 50]
    assert pooled["per_eval_seed"]["1"] == summarize(b)
    other = result(1, b, [False, False]) | {"train_seed": 1}
    with pytest.raises(ValueError, match="train_seed"):
        pool([result(0, a, [True]), other])
    with pytest.raises(ValueError, match="variant_index"):  # grid variants may share a label
        pool([result(0, a, [True]), result(1, b, [False, False]) | {"variant_index": 2}])
    with pytest.raises(ValueError, match="no decisions"):
        pool([{k: v for k, v in result(0, a, [True]).items() if k != "decisions"}])
