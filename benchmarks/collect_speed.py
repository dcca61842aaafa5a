"""Collection speed: `lps collect robosuite` against a bare loop of env.step, same settings, one run.

    python benchmarks/collect_speed.py [--robot Panda] [--task Lift] [--episodes 6] [--image-size 84]

Rows (steps/s, two cameras agentview + robot0_eye_in_hand):

* ``collect``: :func:`lpsdata.sources.robosuite.collect_robosuite` into a fresh store: expert,
  rendering, buffering, atomic zarr appends, index updates - everything but building the env.
* ``bare_env_step`` (the baseline): the same :class:`lpsdata.sim.SimEnv` (same robot, task,
  cameras, size, controller, fast render), resetting to each collected episode's seed and
  stepping through its stored actions, nothing else. Goal: collect / bare >= 0.9.
* ``collect_workers``: the same collection with ``workers=N`` simulator processes (``--workers``,
  default 2), same seed, so the same episodes (checked); reported against ``collect`` as a ratio.
* ``robosuite_camera_obs`` (reference): robosuite's own camera observables at the same size
  (``use_camera_obs=True``, its default MSAA renderer, ``hard_reset=False``), same actions.

Writes benchmarks/results/collect_speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="Panda")
    p.add_argument("--task", default="Lift")
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rounds", type=int, default=2, help="alternating collect/bare rounds (median reported)")
    p.add_argument("--workers", type=int, default=2, help="simulator processes of the collect_workers row")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "collect_speed.json"))
    args = p.parse_args()

    from lpsdata.sim import DEFAULT_CAMERAS, make_env
    from lpsdata.sources.robosuite import collect_robosuite
    from lpsdata.store import Store

    cams = list(DEFAULT_CAMERAS)
    # Rounds alternate the two loops so that a change of machine load hits both alike.
    collect_rates, bare_rates, worker_rates = [], [], []
    for rnd in range(args.rounds):
        with tempfile.TemporaryDirectory() as tmp:
            store = Path(tmp) / "bench.zarr"
            r = collect_robosuite(store, task=args.task, robot=args.robot, episodes=args.episodes, cameras=cams,
                                  image_size=args.image_size, seed=args.seed + rnd, progress=False)
            # only stored episodes count as frames; failed attempts (rare) cost time too
            collect_rates.append(r["frames"] / r["seconds"])
            with Store.open(store) as s:
                ds = s[r["dataset"]]
                eps = [(ds.episode_meta(i)["seed"], ds.read("action", *ds.episode_bounds(i))) for i in range(ds.num_episodes)]
                size_on_disk = ds.nbytes_on_disk()
            par = Path(tmp) / "workers.zarr"
            rp = collect_robosuite(par, task=args.task, robot=args.robot, episodes=args.episodes, cameras=cams,
                                   image_size=args.image_size, seed=args.seed + rnd, progress=False, workers=args.workers)
            worker_rates.append(rp["frames"] / rp["seconds"])
            with Store.open(par) as s:
                same = all(np.array_equal(s[r["dataset"]].read("action", *s[r["dataset"]].episode_bounds(i)), a)
                           for i, (_, a) in enumerate(eps)) and s[r["dataset"]].num_episodes == len(eps)
            if not same:
                raise SystemExit("collect_workers stored other episodes than collect: a bug")
        env = make_env(args.robot, args.task, cams, args.image_size, seed=args.seed + rnd)
        t0 = time.perf_counter()
        n = 0
        for seed, actions in eps:
            env.reset(seed)
            for a in actions:
                env.step(a)
                n += 1
        bare_rates.append(n / (time.perf_counter() - t0))
        env.close()
        print(f"round {rnd}: collect {collect_rates[-1]:.1f} steps/s, {args.workers} workers {worker_rates[-1]:.1f} steps/s, "
              f"bare env.step {bare_rates[-1]:.1f} steps/s", flush=True)
    collect_sps, bare_sps = float(np.median(collect_rates)), float(np.median(bare_rates))

    import robosuite
    from robosuite.controllers import load_composite_controller_config

    raw = robosuite.make(
        args.task, robots=args.robot, controller_configs=load_composite_controller_config(controller=None, robot=args.robot),
        has_renderer=False, has_offscreen_renderer=True, use_camera_obs=True, camera_names=cams,
        camera_heights=args.image_size, camera_widths=args.image_size, control_freq=20, hard_reset=False,
        ignore_done=True, seed=args.seed,
    )
    t0 = time.perf_counter()
    m = 0
    for seed, actions in eps[:2]:
        raw.reset()
        for a in actions:
            raw.step(a)
            m += 1
    ref_sps = m / (time.perf_counter() - t0)
    raw.close()

    res = {
        "robot": args.robot, "task": args.task, "cameras": cams, "image_size": args.image_size,
        "episodes_per_round": len(eps),
        "rounds": args.rounds,
        "collect_steps_per_s_rounds": [round(x, 2) for x in collect_rates],
        "bare_steps_per_s_rounds": [round(x, 2) for x in bare_rates],
        "collect_steps_per_s": round(collect_sps, 2),
        "bare_env_step_steps_per_s": round(bare_sps, 2),
        "ratio_collect_over_bare": round(collect_sps / bare_sps, 3),
        "workers": args.workers,
        "collect_workers_steps_per_s_rounds": [round(x, 2) for x in worker_rates],
        "collect_workers_steps_per_s": round(float(np.median(worker_rates)), 2),
        "ratio_workers_over_collect": round(float(np.median(worker_rates)) / collect_sps, 3),
        "cores": len(os.sched_getaffinity(0)),
        "robosuite_camera_obs_steps_per_s": round(ref_sps, 2),
        "store_bytes_per_frame": round(size_on_disk / max(1, r["frames"]), 1),
    }
    print(json.dumps(res, indent=2))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    allres = json.loads(out.read_text()) if out.exists() else {}
    allres[f"{args.task}/{args.robot}/{args.image_size}px"] = res
    out.write_text(json.dumps(allres, indent=2))


if __name__ == "__main__":
    main()
