"""Batched evaluation: the episodes of one job in several simulator processes, the policy (and
the steering planner) batched across them, are the episodes of the sequential loop: the same
successes, lengths, decisions and executed actions, episode by episode."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from lpsdata.errors import LpsError
from lpsdata.sim import EnvPool, make_env
from lpsdata.stats import Normalizer
from lpstrain.config import load_config
from lpstrain.evaluate import ConsensusBatchPlanner, SteeringBatchPlanner, choice_callbacks, steering_callbacks
from lpstrain.policy.model import DiffusionPolicy
from lpstrain.policy.rollout import BatchPlanner, policy_planner, rollout_batched, rollout_policy
from lpstrain.steering import Consensus, Steering, consensus_scores
from lpstrain.world_model.config import PRESETS, WorldModelConfig
from lpstrain.world_model.model import WorldModel

pytestmark = pytest.mark.sim
CAMS = ("agentview", "robot0_eye_in_hand")
EPISODES, MAX_STEPS, SEED = 3, 14, 7
MAKE = functools.partial(make_env, "Panda", "Lift", cameras=CAMS, image_size=32, seed=0, horizon=MAX_STEPS)


def tiny_policy(proprio_dim: int) -> DiffusionPolicy:
    cfg = load_config(None, ["preset=tiny", "policy.action_horizon=6"]).policy
    an = Normalizer({"min": [-1.0] * 7, "max": [1.0] * 7}, "minmax")
    pn = Normalizer({"min": [-2.0] * proprio_dim, "max": [2.0] * proprio_dim}, "minmax")
    torch.manual_seed(0)
    return DiffusionPolicy(cfg, list(CAMS), 7, an, proprio_dim, pn).eval()


def tiny_steering(policy: DiffusionPolicy, context: int | None) -> Steering:
    torch.manual_seed(1)
    wm = WorldModel(WorldModelConfig(**PRESETS["tiny"]["world_model"]), action_dim=7, cameras=["agentview"]).eval()
    w = torch.randn(wm.feature_dim)
    norm = Normalizer({"min": [-1.0] * 7, "max": [1.0] * 7}, "minmax")
    return Steering(wm, norm, policy, lambda feat: feat @ w, num_plans=4, horizon=5, context=context)


@pytest.fixture(scope="module")
def env():
    e = MAKE()
    yield e
    e.close()


@pytest.fixture(scope="module")
def pool():
    with EnvPool(MAKE, 2) as p:
        yield p


class Recorder:
    """Per episode: every decision's plan (what is executed) and the proprio it was made from."""

    def __init__(self):
        self.plans: list[list[np.ndarray]] = []
        self.proprio: list[list[np.ndarray]] = []

    def new_episode(self) -> int:
        self.plans.append([])
        self.proprio.append([])
        return len(self.plans) - 1

    def add(self, episode: int, history, out) -> None:
        self.plans[episode].append(np.asarray(out.plan if hasattr(out, "plan") else out))
        self.proprio[episode].append(history["proprio"].copy())


def sequential(env, policy, steering=None):
    """The sequential loop; ``steering``: a Steering or Consensus planner (None: BC)."""
    rec = Recorder()
    current = [-1]
    if steering is None:
        plan, observe, reset, cams = policy_planner(policy), None, None, None
    elif isinstance(steering, Consensus):
        plan, observe, reset, cams = choice_callbacks(steering)
    else:
        plan, observe, reset, cams = steering_callbacks(steering)

    def on_reset():
        current[0] = rec.new_episode()
        if reset is not None:
            reset()

    def recorded(history, gen):
        out = plan(history, gen)
        rec.add(current[0], history, out)
        return out

    res = rollout_policy(policy, env, EPISODES, seed=SEED, max_steps=MAX_STEPS, planner=recorded, observer=observe,
                         on_reset=on_reset, observer_cameras=cams)
    return res, rec


def batched(pool, policy, steering=None, groups=1):
    rec = Recorder()
    if steering is None:
        inner = BatchPlanner(policy)
    elif isinstance(steering, Consensus):
        inner = ConsensusBatchPlanner(steering)
    else:
        inner = SteeringBatchPlanner(steering)
    episode_of: dict[int, int] = {}

    class Recorded(type(inner)):
        def __init__(self):
            self.__dict__.update(inner.__dict__)

        def start(self, slot):
            episode_of[slot] = rec.new_episode()  # episodes start in index order
            super().start(slot)

        def plan(self, slots, histories, generators):
            outs = super().plan(slots, histories, generators)
            for s, h, o in zip(slots, histories, outs):
                rec.add(episode_of[s], h, o)
            return outs

    res = rollout_batched(policy, pool, EPISODES, seed=SEED, max_steps=MAX_STEPS, planner=Recorded(), groups=groups)
    return res, rec


def assert_same_episodes(a, b) -> None:
    """Same results, the same number of decisions, the same plans and states at each. A batch
    sums in another order than one row (plans differ by ~1e-6), which can move an edge pixel of
    a later frame by one grey level, and the random policy answers that with a plan a few 1e-4
    away: plans agree to 2e-3, states to 1e-5."""
    (res_a, rec_a), (res_b, rec_b) = a, b
    assert res_a == res_b  # successes, lengths, seeds
    assert [len(p) for p in rec_a.plans] == [len(p) for p in rec_b.plans]
    for pa, pb, oa, ob in zip(rec_a.plans, rec_b.plans, rec_a.proprio, rec_b.proprio):
        for x, y in zip(pa, pb):
            np.testing.assert_allclose(x, y, atol=2e-3)
        for x, y in zip(oa, ob):
            np.testing.assert_allclose(x, y, atol=1e-5)


@pytest.mark.parametrize("groups", [1, 2])
def test_batched_bc_episodes_are_the_sequential_ones(env, pool, groups):
    policy = tiny_policy(env.proprio_dim)
    seq = sequential(env, policy)
    bat = batched(pool, policy, groups=groups)
    assert_same_episodes(seq, bat)
    assert seq[0]["lengths"] == [MAX_STEPS] * EPISODES  # plans of 6 cut at the horizon: 6 + 6 + 2
    assert [len(p) for p in seq[1].plans] == [3] * EPISODES
    # the episodes differ from each other (each its own seed and noise stream)
    assert not np.allclose(seq[1].plans[0][0], seq[1].plans[1][0])


@pytest.mark.parametrize("context", [2, None])
def test_batched_steering_episodes_are_the_sequential_ones(env, pool, context):
    policy = tiny_policy(env.proprio_dim)
    seq = sequential(env, policy, tiny_steering(policy, context))
    steering = tiny_steering(policy, context)
    calls = []
    imagine = steering.wm.imagine
    steering.wm.imagine = lambda start, actions, sample=True: calls.append(actions.shape[0]) or imagine(start, actions, sample)
    bat = batched(pool, policy, steering)
    assert_same_episodes(seq, bat)
    assert [len(p) for p in seq[1].plans] == [3] * EPISODES  # plans of 5: 5 + 5 + 4
    # 2 envs decide together (4 plans each in one imagination) until the third episode runs alone
    assert calls[:3] == [8, 8, 8] and calls[-1] == 4


def test_batched_consensus_episodes_are_the_sequential_ones(env, pool):
    """The consensus control: the same episodes batched as one at a time; every executed plan
    is the one of its decision's sampled plans nearest the others."""
    policy = tiny_policy(env.proprio_dim)
    chosen = []

    class Kept(Consensus):
        def plan_many(self, obs, generators):
            out = super().plan_many(obs, generators)
            chosen.extend(out)
            return out

    seq = sequential(env, policy, Kept(policy, num_plans=4, horizon=5))
    bat = batched(pool, policy, Kept(policy, num_plans=4, horizon=5))
    assert_same_episodes(seq, bat)
    assert [len(p) for p in seq[1].plans] == [3] * EPISODES  # plans of 5: 5 + 5 + 4
    for d in chosen:
        assert d.best == int(np.argmax(consensus_scores(torch.as_tensor(d.plans)).numpy()))
        np.testing.assert_allclose(d.plan, d.plans[d.best])
    assert len({d.best for d in chosen}) > 1  # not always the same index


def test_steering_plan_many_is_plan_per_episode(env):
    """Two episodes at different points (different numbers of frames seen): one plan_many call
    gives each the decision that plan() gives it alone."""
    policy = tiny_policy(env.proprio_dim)
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 255, (5, 32, 32, 3), dtype=np.uint8)
    acts = rng.uniform(-1, 1, (5, 7))
    hist = {"image_agentview": imgs[:2], "image_robot0_eye_in_hand": imgs[2:4], "proprio": rng.normal(size=(2, 9)).astype(np.float32)}
    single = []
    for n in (1, 4):
        st = tiny_steering(policy, context=3)
        for k in range(n):
            st.observe({"agentview": imgs[k]}, acts[k] if k else None)
        st.generator = torch.Generator().manual_seed(n)
        single.append(st.plan(hist))
    st = tiny_steering(policy, context=3)
    tracks = [st.new_track(), st.new_track()]
    for t, n in zip(tracks, (1, 4)):
        for k in range(n):
            st.observe({"agentview": imgs[k]}, acts[k] if k else None, t)
    many = st.plan_many([hist, hist], [torch.Generator().manual_seed(1), torch.Generator().manual_seed(4)], tracks)
    for a, b in zip(single, many):
        assert a.best == b.best
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-5)
        np.testing.assert_allclose(a.plans, b.plans, atol=1e-5)
    assert not np.allclose(many[0].plans, many[1].plans)


def test_a_rebuilt_pool_has_the_envs_of_a_new_one(env):
    """EnvPool.rebuild: the same processes with other envs (another scene seed, other cameras)
    reset to what a pool started with those envs resets to; rebuilt back, they run the
    sequential loop's episodes; an equal builder keeps the envs they have."""
    other = functools.partial(make_env, "Panda", "Lift", cameras=("agentview",), image_size=32, seed=5, horizon=MAX_STEPS)
    with EnvPool(MAKE, 2) as pool:
        pids = [p.pid for p in pool.procs]
        pool.rebuild(functools.partial(make_env, "Panda", "Lift", cameras=CAMS, image_size=32, seed=0, horizon=MAX_STEPS))
        assert pool.make is MAKE  # equal to the builder it has: nothing rebuilt
        pool.rebuild(other)
        assert pool.cameras == ["agentview"] and pool.make is other
        assert [p.pid for p in pool.procs] == pids
        pool.send(1, "reset", 11)
        ((_, (rebuilt, _)),) = pool.replies([1])
        with EnvPool(other, 1) as fresh:
            fresh.send(0, "reset", 11)
            ((_, (new, _)),) = fresh.replies([0])
        assert rebuilt.keys() == new.keys() == {"image_agentview", "proprio"}
        for k in new:
            np.testing.assert_array_equal(rebuilt[k], new[k])
        pool.rebuild(MAKE)
        policy = tiny_policy(env.proprio_dim)
        assert_same_episodes(sequential(env, policy), batched(pool, policy))


def test_a_failing_simulator_process_is_an_error_naming_it():
    with pytest.raises(LpsError, match="(?s)simulator process 0 failed:.*no_such_task"):
        EnvPool(functools.partial(make_env, "Panda", "no_such_task"), 1)


def test_job_threads_split_cores_between_jobs_not_with_their_simulators(monkeypatch):
    """One evaluation job keeps the caller's threads (its simulator processes wait while it
    plans); jobs side by side split the cores, never above the caller's own count."""
    from lpstrain.policy.rollout import job_threads, torch_threads

    monkeypatch.setattr("os.cpu_count", lambda: 8)
    with torch_threads(8):
        assert job_threads(1) is None
        assert job_threads(2) == 4
        assert job_threads(3) == 2
        assert job_threads(16) == 1
    with torch_threads(1):  # OMP_NUM_THREADS=1 of the caller (two grids side by side)
        assert job_threads(2) == 1
        assert torch.get_num_threads() == 1
