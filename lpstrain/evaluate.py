"""``lps eval``: closed-loop episodes in robosuite for each method over seeds.

Methods:

* ``bc``: the diffusion policy alone (its first ``action_horizon`` actions per call);
* ``lps``: steering with the robust value trained in mode ``lps``;
* ``vanilla`` / ``bootstrap``: steering with the value ablations of those modes;
* ``consensus``: the control without a world model or a value: of ``eval.num_plans`` sampled
  plans, the one nearest the others (:class:`lpstrain.steering.Consensus`), ``eval.execute_steps``
  of it executed;
* ``oracle``: steering with perfect foresight of the executed steps: each of ``eval.num_plans``
  plans' ``eval.execute_steps`` actions tried in the simulator itself and undone, the one that
  solves the task soonest (else with the highest shaped reward where it ends) executed
  (:class:`lpstrain.steering.Oracle`). It reads the simulator's state, so it runs its episodes
  in one simulator (``eval.envs`` does not apply) and is a diagnostic, not a robot's method.

The simulator is the same env factory that collected the target data
(:func:`lpsdata.sim.make_env_from_dataset`), run for the task's standard evaluation horizon
(:data:`lpsdata.sim.EVAL_HORIZON`) unless ``eval.max_steps`` says otherwise.

Episode seeds come in disjoint streams (DESIGN.md, "Evaluation protocol"). Episode ``i`` of a
run with base seed ``b`` resets with :func:`lpsdata.sim.episode_seed` ``(b, i)``:

* collection (``lps collect robosuite --seed``): ``b`` in ``[0, 1_000_000)``;
* retired (the evaluations before the protocol, on which design choices were made): ``b`` in
  ``[1_000_000, 2_000_000)``;
* ``dev`` (every choice: checkpoints, budgets, cameras, planner settings): ``b = 2_000_000 + s``;
* ``test`` (frozen; only reported tables): ``b = 3_000_000 + s``,

for evaluation seed ``s`` in ``[0, 1_000_000)``. ``tests/lpstrain/test_protocol.py`` checks that
the reset seeds of the streams never coincide. Every result file names its split. Writes to
``runs/<experiment>/eval/``: ``results.json``, ``results.md`` (the paper's table layout),
``success.png`` (bars with error bars), ``videos/<method>_seed<S>/episode_<I>_<outcome>.mp4`` and
``per_seed/<method>_seed<S>.json`` (each job's result with what it depends on, reused by later runs, also
from a copy of the run: the key holds checkpoint contents, not paths).
Episodes run through :func:`lpstrain.policy.rollout.rollout_policy`, the same loop as the BC
baseline's rollouts: steering methods only swap in their planner and observer. With
``eval.envs`` N > 1 a job's episodes run in N simulator processes side by side
(:func:`lpstrain.policy.rollout.rollout_batched`), each decision batched over the envs that
wait for one (steering: :meth:`lpstrain.steering.Steering.plan_many`); every episode keeps its
seed, noise stream and history. A decision batched over N envs gives the plans one env would
get up to float rounding (about 1e-6: the matrix products' blocking follows the batch), and over
a long episode with contacts that can grow into another trajectory: Can's horizon of 400 steps,
the 30-demo policy and value of training seed 0, dev episode 1 took 173 steps at N = 1, 156 at
N = 2 and 164 at N = 4 (each a success; the short episodes of the tests are equal step for step).
So N changes single episodes, not what they estimate: every method meets the same reset seeds
(the pairing is by reset seed), and a grid keeps one N for all its rows. For one N (and one kind
of CPU) the episodes are the same from run to run. ``per_seed`` results are reused whatever N
made them; each records its N (``sources.envs``).
``eval.workers`` runs that many jobs at a time, each with its own envs; one at a time, the jobs
share one set of simulator processes, each job's envs rebuilt in them
(:meth:`lpsdata.sim.EnvPool.rebuild`), not started again.
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lpsdata.errors import LpsError
from lpsdata.sim import EVAL_HORIZON, EnvPool, env_settings_from_spec, make_env_from_dataset
from lpstrain.data import target_spec
from lpstrain.policy.rollout import BatchPlanner, job_threads, rollout_batched, rollout_policy, torch_threads
from lpstrain.report import write_results
from lpstrain.runs import cached_result, checkpoint_digest, find_checkpoint, keep_result, resolve_device, seed_everything
from lpstrain.significance import steps_to_success
from lpstrain.steering import Consensus, Oracle, Steering
from lpstrain.training import load_checkpoint, require_done, value_run_name

SPLIT_SEED_BASE = {"dev": 2_000_000, "test": 3_000_000}
"""Base seed of evaluation seed 0 of each split (the module docstring gives every stream)."""
SEEDS_PER_STREAM = 1_000_000
STEERING_METHODS = ("lps", "vanilla", "bootstrap")
"""The methods steered by a world model and a value (of the value mode of the same name)."""
CHOICE_METHODS = ("consensus", "oracle")
"""The methods that choose among the policy's plans without a world model or a value."""
METHODS = ("bc", *STEERING_METHODS, *CHOICE_METHODS)
STEERING_SETTINGS = {"num_plans", "execute_steps", "weighting", "score_discount", "filter"}  # BC ignores them
CHOICE_SETTINGS = {"num_plans", "execute_steps"}  # of STEERING_SETTINGS, what CHOICE_METHODS read


def split_base_seed(split: str, seed: int) -> int:
    """Base seed of evaluation seed ``seed`` of ``split``: its episodes reset with
    ``episode_seed(base, i)``."""
    if split not in SPLIT_SEED_BASE:
        raise LpsError(f"eval.split: unknown split {split!r} (valid: {', '.join(SPLIT_SEED_BASE)})")
    if not 0 <= int(seed) < SEEDS_PER_STREAM:
        raise LpsError(f"eval.seeds: {seed} is outside [0, {SEEDS_PER_STREAM}) (the seeds of one split's stream)")
    return SPLIT_SEED_BASE[split] + int(seed)


def eval_horizon(cfg) -> int:
    """``eval.max_steps``, or the target task's standard horizon (:data:`lpsdata.sim.EVAL_HORIZON`)."""
    if cfg.eval.max_steps is not None:
        if cfg.eval.max_steps < 1:
            raise LpsError(f"eval.max_steps must be >= 1, got {cfg.eval.max_steps}")
        return int(cfg.eval.max_steps)
    task = target_spec(cfg).task
    if task not in EVAL_HORIZON:
        raise LpsError(f"eval.max_steps: no standard horizon for task {task!r} (known: {', '.join(EVAL_HORIZON)}); set it")
    return EVAL_HORIZON[task]


def resolve_eval(cfg, default_split: str = "dev"):
    """A copy of ``cfg`` whose ``eval.split`` and ``eval.max_steps`` are concrete (what a result
    depends on and records)."""
    import copy

    cfg = copy.deepcopy(cfg)
    cfg.eval.split = cfg.eval.split or default_split
    cfg.eval.max_steps = eval_horizon(cfg)
    for s in cfg.eval.seeds:
        split_base_seed(cfg.eval.split, s)
    return cfg


def load_steering(method: str, cfg, policy, device) -> Steering:
    """The :class:`lpstrain.steering.Steering` planner of a steering method: its finetuned world
    model and value checkpoints around ``policy``, with the ``eval`` planner settings."""
    if method not in STEERING_METHODS:
        raise LpsError(f"unknown steering method {method!r} (valid: {', '.join(STEERING_METHODS)})")

    loaded_wm = load_checkpoint(require_done(cfg, "finetune"), "world_model", device)
    loaded_value = load_checkpoint(require_done(cfg, value_run_name(method)), "value", device)
    ec = cfg.eval
    # start states filtered as the value's training filtered them (older checkpoints: 4 frames)
    context = loaded_value.meta.get("context", 4) if ec.filter == "context" else None
    return Steering(loaded_wm.model, loaded_wm.normalizer, policy, loaded_value.model, num_plans=ec.num_plans,
                    horizon=ec.execute_steps, weighting=ec.weighting, discount=ec.score_discount, context=context)


def _wm_images(obs: dict[str, np.ndarray], cameras) -> dict[str, np.ndarray]:
    missing = [c for c in cameras if f"image_{c}" not in obs]
    if missing:
        raise LpsError(f"the world model sees cameras {missing}, which the evaluation env does not render")
    return {c: obs[f"image_{c}"] for c in cameras}


def load_consensus(cfg, policy) -> Consensus:
    """The ``consensus`` method's planner around ``policy``, with the ``eval`` planner settings."""
    return Consensus(policy, num_plans=cfg.eval.num_plans, horizon=cfg.eval.execute_steps)


def steering_planner(method: str, cfg, policy, device, env=None):
    """(planner, observer, reset, the cameras the observer reads on every frame) of a steering
    method, or of a :data:`CHOICE_METHODS` one (which observe nothing; ``oracle`` tries its plans
    in ``env``, the episodes' simulator), for :func:`rollout_policy`."""
    if method == "consensus":
        return choice_callbacks(load_consensus(cfg, policy))
    if method == "oracle":
        if env is None:
            raise LpsError("the oracle method needs the episodes' simulator (env)")
        return choice_callbacks(Oracle(policy, env, num_plans=cfg.eval.num_plans, horizon=cfg.eval.execute_steps))
    return steering_callbacks(load_steering(method, cfg, policy, device))


def choice_callbacks(chooser: Consensus | Oracle):
    """(planner, observer, reset, observed cameras) of a :data:`CHOICE_METHODS` planner for
    :func:`rollout_policy`: it observes nothing between decisions."""

    def plan(history: dict[str, np.ndarray], gen: torch.Generator):
        chooser.generator = gen
        return chooser.plan(history)

    return plan, None, None, None


def steering_callbacks(steering: Steering):
    """(planner, observer, reset, the cameras the observer reads on every frame) that steer the
    episodes of :func:`rollout_policy` with ``steering``, one episode at a time."""
    cams = list(steering.wm.cameras)

    def observe(obs: dict[str, np.ndarray], action: np.ndarray | None) -> None:
        steering.observe(_wm_images(obs, cams), action)

    def plan(history: dict[str, np.ndarray], gen: torch.Generator):
        steering.generator = gen
        return steering.plan(history)  # the Decision: its plan is executed, its scores captioned on videos

    return plan, observe, steering.reset, cams


class SteeringBatchPlanner(BatchPlanner):
    """A steering method over the envs of a batched evaluation
    (:func:`lpstrain.policy.rollout.rollout_batched`): one :class:`lpstrain.steering.Track` per
    env, every waiting env's decision in one :meth:`lpstrain.steering.Steering.plan_many` call."""

    observes = True

    def __init__(self, steering: Steering):
        super().__init__(steering.policy)
        self.steering = steering
        self.observer_cameras = list(steering.wm.cameras)
        self.tracks: dict[int, Any] = {}

    def start(self, slot: int) -> None:
        self.tracks[slot] = self.steering.new_track()

    def observe(self, slot: int, obs: dict[str, np.ndarray], action: np.ndarray | None) -> None:
        self.steering.observe(_wm_images(obs, self.observer_cameras), action, self.tracks[slot])

    def plan(self, slots, histories, generators):
        return self.steering.plan_many(histories, generators, [self.tracks[s] for s in slots])


class ConsensusBatchPlanner(BatchPlanner):
    """The ``consensus`` method over the envs of a batched evaluation: every waiting env's
    decision in one :meth:`lpstrain.steering.Consensus.plan_many` call (it observes nothing)."""

    def __init__(self, consensus: Consensus):
        super().__init__(consensus.policy)
        self.consensus = consensus

    def plan(self, slots, histories, generators):
        return self.consensus.plan_many(histories, generators)


def batch_planner(method: str, cfg, policy, device) -> BatchPlanner | None:
    """The :class:`BatchPlanner` of a method for :func:`rollout_batched` (``None``: plain BC)."""
    if method == "bc":
        return None
    if method == "consensus":
        return ConsensusBatchPlanner(load_consensus(cfg, policy))
    if method == "oracle":
        raise LpsError("the oracle method tries its plans in the episode's own simulator: it runs with eval.envs=1")
    return SteeringBatchPlanner(load_steering(method, cfg, policy, device))


def job_envs(ec, method: str) -> int:
    """How many simulators a (method, seed) job runs its episodes in: ``eval.envs`` (at most
    ``eval.episodes``), and one for the oracle, which tries its plans in its episode's own."""
    return 1 if method == "oracle" else min(ec.envs, ec.episodes)


def job_checkpoints(cfg, method: str) -> dict[str, Path]:
    """``{stage: checkpoint directory}`` of what a method's evaluation loads."""
    stages = ["policy", "finetune", value_run_name(method)] if method in STEERING_METHODS else ["policy"]
    return {stage: find_checkpoint(cfg.run_dir(stage)) for stage in stages}


def job_key(cfg, method: str, checkpoints: dict[str, Path]) -> dict[str, Any]:
    """What a (method, seed) result depends on besides the seed: the evaluation settings, the
    simulator settings of the target dataset and the contents of the checkpoints it loads
    (``checkpoints``, :func:`job_checkpoints`; :func:`lpstrain.runs.checkpoint_digest`), not
    where they lie: a copied or moved run (or store) reuses its results."""
    import dataclasses

    ignored = {"bc": STEERING_SETTINGS, **{m: STEERING_SETTINGS - CHOICE_SETTINGS for m in CHOICE_METHODS}}.get(method, set())
    skip = {"methods", "seeds", "workers", "envs"} | ignored
    settings = {k: v for k, v in dataclasses.asdict(cfg.eval).items() if k not in skip}
    ckpts = {stage: checkpoint_digest(ckpt) for stage, ckpt in checkpoints.items()}
    return {"method": method, "env": env_settings_from_spec(target_spec(cfg)), "settings": settings, "checkpoints": ckpts}


def run_job(cfg, method: str, seed: int, video_dir: Path | None, position: int | None = None,
            threads: int | None = None, pools: dict[int, EnvPool] | None = None) -> dict[str, Any]:
    """The episodes of one method at one evaluation seed: in a simulator of its own, or with
    ``eval.envs`` > 1 in that many simulator processes with the policy (and the steering
    planner) batched across them in this process (the same episodes up to float rounding, see
    the module docstring). ``threads``:
    the torch threads of this process while the job runs. ``pools``: simulator processes kept
    from job to job (``{size: pool}``, filled here, closed by the caller), rebuilt with this
    job's envs instead of started again."""
    with torch_threads(threads):
        return _run_job(cfg, method, seed, video_dir, position, pools)


@contextlib.contextmanager
def _job_pool(make, n: int, pools: dict[int, EnvPool] | None):
    """The ``n`` simulator processes of one job, their envs built by ``make``: a pool of its own,
    or the one of size ``n`` in ``pools`` (started here the first time)."""
    if pools is None:
        with EnvPool(make, n) as pool:
            yield pool
        return
    if n in pools:
        pools[n].rebuild(make)
    else:
        pools[n] = EnvPool(make, n)
    yield pools[n]


def _run_job(cfg, method: str, seed: int, video_dir: Path | None, position: int | None,
             pools: dict[int, EnvPool] | None = None) -> dict[str, Any]:
    ec = cfg.eval
    device = resolve_device(cfg.device)
    policy = load_checkpoint(require_done(cfg, "policy"), "policy", device).model
    wm_cams = cfg.data.world_model_cameras() if method in STEERING_METHODS else []
    cams = list(dict.fromkeys([*policy.cameras, *wm_cams]))
    if ec.split is None or ec.max_steps is None:
        raise LpsError("run_job needs a config from resolve_eval (a concrete eval.split and eval.max_steps)")
    base = split_base_seed(ec.split, seed)
    desc = f"{method} seed {seed}"
    # the scene is built from the episodes' base seed, not the training seed: every training
    # seed and method meets the same episodes
    make = functools.partial(make_env_from_dataset, target_spec(cfg), seed=base, cameras=cams, horizon=ec.max_steps)
    envs = job_envs(ec, method)
    if envs > 1:
        with _job_pool(make, envs, pools) as pool:
            seed_everything(seed)
            planner = batch_planner(method, cfg, policy, device)
            return rollout_batched(policy, pool, ec.episodes, seed=base, max_steps=ec.max_steps, video_dir=video_dir,
                                   videos=ec.videos, planner=planner, desc=desc, position=position)
    env = make()
    try:
        seed_everything(seed)
        planner, observer, reset, observed = ((None, None, None, None) if method == "bc"
                                              else steering_planner(method, cfg, policy, device, env))
        return rollout_policy(policy, env, ec.episodes, seed=base, max_steps=ec.max_steps,
                              video_dir=video_dir, videos=ec.videos, planner=planner, observer=observer, on_reset=reset,
                              desc=desc, position=position, observer_cameras=observed)
    finally:
        env.close()


def evaluate(cfg, out_dir: Path | None = None, default_split: str = "dev") -> dict[str, Any]:
    """Evaluate every method of ``cfg.eval.methods`` over ``cfg.eval.seeds`` of split
    ``eval.split`` (``default_split`` when unset); write the artifacts.

    Each (method, seed) result is kept in ``per_seed/<method>_seed<S>.json`` with what it
    depends on (:func:`job_key`): a run that stopped part-way resumes, and adding seeds or
    methods only runs the new ones. With ``eval.workers`` > 1 the remaining jobs run in that
    many processes; with ``eval.envs`` > 1 each job's episodes run in that many simulator
    processes (:func:`run_job`)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    cfg = resolve_eval(cfg, default_split)
    ec = cfg.eval
    for m in ec.methods:
        if m not in METHODS:
            raise LpsError(f"eval.methods: unknown method {m!r} (valid: {', '.join(METHODS)})")
    if ec.workers < 1:
        raise LpsError(f"eval.workers must be >= 1, got {ec.workers}")
    if ec.envs < 1:
        raise LpsError(f"eval.envs must be >= 1, got {ec.envs}")
    out_dir = Path(out_dir or cfg.run_dir("eval"))
    cache = out_dir / "per_seed"
    done: dict[tuple[str, int], dict[str, Any]] = {}
    todo: list[tuple[str, int, dict[str, Any]]] = []
    store = str(Path(cfg.data.target_store or cfg.store).resolve())
    sources: dict[str, dict[str, Any]] = {}  # per method: where its key's checkpoints and store lie
    for method in ec.methods:
        ckpts = job_checkpoints(cfg, method)
        key = job_key(cfg, method, ckpts)
        sources[method] = {"checkpoints": {stage: str(ckpt) for stage, ckpt in ckpts.items()}, "store": store}
        for seed in ec.seeds:
            res = cached_result(cache / f"{method}_seed{seed}.json", key)
            if res is not None:
                done[method, seed] = res
            else:
                todo.append((method, seed, key))

    def video_dir(method: str, seed: int) -> Path | None:
        return out_dir / "videos" / f"{method}_seed{seed}" if seed == ec.seeds[0] and ec.videos else None

    def keep(method: str, seed: int, key: dict[str, Any], res: dict[str, Any]) -> None:
        keep_result(cache / f"{method}_seed{seed}.json", key, res, {**sources[method], "envs": job_envs(ec, method)})
        done[method, seed] = res

    workers = min(ec.workers, len(todo))
    threads = job_threads(workers)  # jobs side by side split the cores
    if workers <= 1:
        pools: dict[int, EnvPool] = {}  # one set of simulator processes for the jobs in turn
        try:
            for method, seed, key in todo:
                keep(method, seed, key, run_job(cfg, method, seed, video_dir(method, seed), threads=threads, pools=pools))
        finally:
            for pool in pools.values():
                pool.close()
    else:
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(run_job, cfg, method, seed, video_dir(method, seed), i % workers, threads): (method, seed, key)
                       for i, (method, seed, key) in enumerate(todo)}
            for fut in as_completed(futures):
                keep(*futures[fut], fut.result())

    spec = target_spec(cfg)
    results: dict[str, Any] = {"experiment": cfg.name, "task": spec.task, "robot": spec.embodiment,
                               "split": ec.split, "max_steps": ec.max_steps, "train_seed": cfg.seed,
                               "episode_seed_bases": {str(s): split_base_seed(ec.split, s) for s in ec.seeds},
                               "episodes_per_seed": ec.episodes, "seeds": list(ec.seeds), "methods": {}}
    for method in ec.methods:
        per_seed = {str(seed): done[method, seed] for seed in ec.seeds}
        rates = np.array([r["success_rate"] for r in per_seed.values()])
        successes = [x for r in per_seed.values() for x in r["successes"]]
        lengths = [x for r in per_seed.values() for x in r["lengths"]]
        results["methods"][method] = {"per_seed": per_seed, "mean": float(rates.mean()), "std": float(rates.std()),
                                      "steps_to_success": steps_to_success(successes, lengths)}
    write_results(results, out_dir)
    return results
