"""Evaluation throughput: episodes per minute of the batched evaluation loop (several simulator
processes, one batched policy call per decision) against today's sequential loop, for the same
episodes, interleaved round by round in the same run, and the floor.

Loops, each over the same episode seeds (episode ``i`` resets with ``episode_seed(seed, i)``):

* ``sequential``: :func:`lpstrain.policy.rollout.run_episode` one episode after another in one
  process (``lps eval`` with ``eval.workers=1 eval.envs=1``);
* ``sequential_full_render``: the same loop with every geom of the scene drawn on every render
  (``make_env(cull_geoms=False)``): the loop as it ran before renders left out the geoms outside
  each camera's view (the same images; ``render_speed.py``);
* ``sequential_workers2``: the same loop in two processes side by side, each with its own env
  and policy at one torch thread, half of the episodes each (``eval.workers=2``, what the grid
  runs: two (method, seed) jobs at a time);
* ``batched_envsN``: :func:`lpstrain.policy.rollout.rollout_batched` over an
  :class:`lpsdata.sim.EnvPool` of N simulator processes (``eval.envs=N``), for each
  N of ``--envs`` (``gN``: the envs in N pipeline groups, ``--groups``; 2 groups, one stepping
  while the policy plans for the other, were 0.88-0.89x of one group for BC at 2 and 4 envs:
  ``results/eval_speed_pipelining.json``, so ``lps eval`` decides for all waiting envs at once);
* ``floor_envsN``: the same pool and loop with a planner that costs nothing (zero actions):
  the simulator steps plus the renders the loop needs, what no policy can go below;
* ``sim+render``: one env in one process, stepped with zero actions for the same steps,
  rendering both cameras on every step (the single-process floor of the old, every-frame loop).

Methods (``--methods``): ``bc``, a ``small`` policy with random weights (it never succeeds, so
every episode runs to the horizon and every loop does the same steps); ``lps``, steering with a
``small`` world model and value of random weights (``--plans`` plans, ``--execute`` steps each).
Two 84 px cameras; the world model sees ``--wm-camera`` (agentview; the grids' world models see
robot0_eye_in_hand, which is then rendered on every frame).

    python benchmarks/eval_speed.py [--episodes 4] [--steps 200] [--envs 2 4] [--methods bc lps]

Reports episodes/min and CPU-seconds per episode (all processes together) of each loop, and
``batched / sequential_workers2`` and ``batched / sequential`` (episodes/min ratios); only
ratios from the same run count on a loaded machine. On a machine busy with other work the
processes of a loop do not get a core each: there the CPU-seconds per episode say how much
work each loop does, and episodes/min how much of the machine it got.
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpsdata.sim import EVAL_HORIZON, EnvPool, episode_seed, make_env  # noqa: E402
from lpsdata.stats import Normalizer  # noqa: E402
from lpstrain.config import load_config  # noqa: E402
from lpstrain.evaluate import SteeringBatchPlanner, steering_callbacks  # noqa: E402
from lpstrain.policy.model import DiffusionPolicy  # noqa: E402
from lpstrain.policy.rollout import BatchPlanner, policy_planner, rollout_batched, run_episode  # noqa: E402
from lpstrain.steering import Steering  # noqa: E402
from lpstrain.value.model import RobustValue  # noqa: E402
from lpstrain.world_model.model import WorldModel  # noqa: E402

CAMS = ["agentview", "robot0_eye_in_hand"]
A, P = 7, 9  # Panda Lift: action and proprio sizes


def make_policy(preset: str) -> DiffusionPolicy:
    torch.manual_seed(0)
    cfg = load_config(None, [f"preset={preset}"]).policy
    an = Normalizer({"min": [-1.0] * A, "max": [1.0] * A}, "minmax")
    pn = Normalizer({"min": [-1.0] * P, "max": [1.0] * P}, "minmax")
    return DiffusionPolicy(cfg, CAMS, A, an, P, pn).eval()


def make_steering(policy: DiffusionPolicy, preset: str, plans: int, execute: int, wm_camera: str) -> Steering:
    torch.manual_seed(1)
    cfg = load_config(None, [f"preset={preset}"])
    wm = WorldModel(cfg.world_model, A, [wm_camera]).eval()
    value = RobustValue(wm.feature_dim, cfg.value.units, cfg.value.layers).eval()
    norm = Normalizer({"min": [-1.0] * A, "max": [1.0] * A}, "minmax")
    return Steering(wm, norm, policy, value, num_plans=plans, horizon=execute, context=4)


class Method:
    """A method's policy and planner, built the same way in every process (same weights)."""

    def __init__(self, name: str, args: argparse.Namespace):
        self.name = name
        self.policy = make_policy(args.preset)
        self.steering = make_steering(self.policy, args.preset, args.plans, args.execute, args.wm_camera) if name == "lps" else None

    def run_sequential(self, env, seeds: list[int], steps: int) -> list[int]:
        """Today's loop (:func:`rollout_policy`'s body) over ``seeds``; the episodes' lengths."""
        if self.steering is None:
            plan, observe, reset, cams = policy_planner(self.policy), None, None, None
        else:
            plan, observe, reset, cams = steering_callbacks(self.steering)
        lengths = []
        with torch.no_grad():
            for s in seeds:
                if reset is not None:
                    reset()
                res = run_episode(env, plan, self.policy.obs_horizon, s, steps, torch.Generator().manual_seed(s),
                                  observer=observe, observer_cameras=cams)
                lengths.append(res["length"])
        return lengths

    def batch_planner(self) -> BatchPlanner:
        return BatchPlanner(self.policy) if self.steering is None else SteeringBatchPlanner(self.steering)


class ZeroPlanner(BatchPlanner):
    """Zero actions for every env, instantly (the floor: what the loop costs without a policy),
    rendering what the method's planner would read."""

    def __init__(self, inner: BatchPlanner, n: int):
        super().__init__(inner.policy)
        self.observes, self.observer_cameras, self.n = inner.observes, inner.observer_cameras, n

    def plan(self, slots, histories, generators):
        return [np.zeros((self.n, A), np.float32) for _ in slots]


def cpu_seconds(pids: list[int]) -> float:
    """User + system CPU time so far of the processes ``pids`` (every thread), from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return total


def _sequential_worker(conn, method: str, args: argparse.Namespace) -> None:
    """A process of the ``sequential_workers2`` loop: its own env and policy, one thread."""
    torch.set_num_threads(1)
    env = make_env(args.robot, "Lift", cameras=CAMS, image_size=84, seed=args.seed, horizon=args.steps)
    m = Method(method, args)
    conn.send("ready")
    while (seeds := conn.recv()) is not None:
        conn.send(m.run_sequential(env, seeds, args.steps))
    env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=4, help="episodes per loop and round")
    ap.add_argument("--rounds", type=int, default=1, help="rounds; each runs every loop once, in alternating order")
    ap.add_argument("--steps", type=int, default=EVAL_HORIZON["Lift"], help="steps per episode (the Lift horizon)")
    ap.add_argument("--envs", type=int, nargs="+", default=[2, 4], help="simulator processes of the batched loops")
    ap.add_argument("--groups", type=int, nargs="+", default=[1], help="pipeline groups of the batched loops")
    ap.add_argument("--methods", nargs="+", default=["bc", "lps"], choices=["bc", "lps"])
    ap.add_argument("--plans", type=int, default=64, help="lps: plans per decision (eval.num_plans)")
    ap.add_argument("--execute", type=int, default=16, help="lps: steps executed per plan (eval.execute_steps)")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--wm-camera", default="agentview", choices=CAMS, help="lps: the camera the world model sees")
    ap.add_argument("--robot", default="Panda")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1,
                    help="torch threads of the sequential and batched loops' planner (default: every core, as "
                         "`lps eval` runs one job; the two-process loop has one thread per process)")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "eval_speed.json"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    seeds = [episode_seed(args.seed, i) for i in range(args.episodes)]
    make = functools.partial(make_env, args.robot, "Lift", cameras=CAMS, image_size=84, seed=args.seed, horizon=args.steps)
    env = make()
    env_full_render = make(cull_geoms=False)
    pools = {n: EnvPool(make, n) for n in args.envs}
    ctx = mp.get_context("spawn")
    out = {"benchmark": "eval_speed", "preset": args.preset, "robot": args.robot, "steps": args.steps,
           "episodes": args.episodes, "rounds": args.rounds, "threads": args.threads, "cpu_count": os.cpu_count(),
           "torch": torch.__version__, "lps_plans": args.plans, "lps_execute_steps": args.execute, "wm_camera": args.wm_camera,
           "methods": {}}
    try:
        for method in args.methods:
            m = Method(method, args)
            workers = []
            for _ in range(2):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_sequential_worker, args=(child, method, args), daemon=True)
                proc.start()
                workers.append((parent, proc))
            for conn, _ in workers:
                conn.recv()

            def sequential() -> list[int]:
                return m.run_sequential(env, seeds, args.steps)

            def sequential_full_render() -> list[int]:
                return m.run_sequential(env_full_render, seeds, args.steps)

            def sequential_workers2() -> list[int]:
                for k, (conn, _) in enumerate(workers):
                    conn.send(seeds[k::2])
                return [x for conn, _ in workers for x in conn.recv()]

            def batched(n: int, groups: int, floor: bool = False):
                def run() -> list[int]:
                    planner = m.batch_planner()
                    if floor:
                        planner = ZeroPlanner(planner, args.execute if method == "lps" else m.policy.action_horizon)
                    with torch.no_grad():
                        return rollout_batched(m.policy, pools[n], args.episodes, seed=args.seed, max_steps=args.steps,
                                               planner=planner, desc=f"{method} envs={n}", groups=groups)["lengths"]
                return run

            def sim_render() -> list[int]:
                zero = np.zeros(A, np.float32)
                for s in seeds:
                    env.reset(seed=s)
                    for _ in range(args.steps):
                        env.step(zero)
                return [args.steps] * len(seeds)

            loops = {"sequential": sequential, "sequential_full_render": sequential_full_render,
                     "sequential_workers2": sequential_workers2}
            for n in args.envs:
                for g in args.groups:
                    loops[f"batched_envs{n}" + (f"_g{g}" if g > 1 else "")] = batched(n, g)
                loops[f"floor_envs{n}"] = batched(n, 1, floor=True)
            loops["sim+render"] = sim_render
            times = {k: 0.0 for k in loops}
            cpu = {k: 0.0 for k in loops}
            steps = {k: 0 for k in loops}
            # every process of this benchmark: the idle ones add nothing to a loop's CPU time
            pids = [os.getpid(), *(p.pid for _, p in workers), *(p.pid for pool in pools.values() for p in pool.procs)]
            for r in range(args.rounds):
                for name in (list(loops) if r % 2 == 0 else list(loops)[::-1]):
                    c, t = cpu_seconds(pids), time.perf_counter()
                    lengths = loops[name]()
                    times[name] += time.perf_counter() - t
                    cpu[name] += cpu_seconds(pids) - c
                    steps[name] += sum(lengths)
                    print(f"{method} round {r} {name}: {times[name]:.1f} s, {cpu[name]:.1f} CPU-s ({sum(lengths)} steps)",
                          file=sys.stderr, flush=True)
            for conn, proc in workers:
                conn.send(None)
                proc.join()
            n_eps = args.episodes * args.rounds
            res = {k: {"episodes_per_min": 60.0 * n_eps / times[k], "s_per_episode": times[k] / n_eps,
                       "cpu_s_per_episode": cpu[k] / n_eps, "steps_per_s": steps[k] / times[k]} for k in loops}
            best = max((k for k in loops if k.startswith("batched")), key=lambda k: res[k]["episodes_per_min"])
            out["methods"][method] = {
                "loops": res,
                "best_batched": best,
                "best_batched_over_sequential_workers2": res[best]["episodes_per_min"] / res["sequential_workers2"]["episodes_per_min"],
                "best_batched_over_sequential": res[best]["episodes_per_min"] / res["sequential"]["episodes_per_min"],
                "best_batched_over_sequential_full_render": res[best]["episodes_per_min"]
                / res["sequential_full_render"]["episodes_per_min"],
                # 1.0: as fast as its simulator processes alone
                "best_batched_share_of_its_floor": res[best]["episodes_per_min"]
                / res[f"floor_envs{best.split('envs')[1].split('_')[0]}"]["episodes_per_min"],
                # the work per episode (CPU-s of every process), which machine load does not change
                "cpu_per_episode_sequential_over_best_batched": res["sequential"]["cpu_s_per_episode"]
                / res[best]["cpu_s_per_episode"],
                "cpu_per_episode_sequential_full_render_over_best_batched":
                res["sequential_full_render"]["cpu_s_per_episode"] / res[best]["cpu_s_per_episode"],
            }
            print(json.dumps(out["methods"][method], indent=2), flush=True)
    finally:
        env.close()
        env_full_render.close()
        for pool in pools.values():
            pool.close()
    out["load_average"] = list(os.getloadavg())
    print(json.dumps(out, indent=2))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
