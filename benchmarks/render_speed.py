"""Render time with and without leaving out the geoms outside each camera's view, same frames,
same process.

    python benchmarks/render_speed.py [--pairs Lift:Panda,PickPlaceCan:Panda] [--size 84] [--steps 400]

For each (task, robot) a scripted expert runs one episode (up to ``--steps`` steps) in a
:class:`lpsdata.sim.SimEnv` with the task's cameras (agentview and every arm's wrist camera).
After every step each camera is rendered twice, once with :attr:`SimEnv.cull_geoms` off (the
baseline: every geom of the scene drawn, as before culling existed) and once on
(:func:`lpsdata.sim.cull_outside_view`), in alternating order, timed in CPU seconds of this
process (EGL's llvmpipe rasterizes in this process's threads). Reported per camera: the
milliseconds per render each way, their ratio (culled / full, below 1 is faster), the share of
the scene's geoms drawn, and the pixels that differ between the two images (expected: 0).
Per pair also the simulator step alone (physics, controller, observables) and a collection
step's ratio: the step plus every camera's render, culled over full.

Writes benchmarks/results/render_speed.json (``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

PAIRS = "Lift:Panda,PickPlaceCan:Panda,NutAssemblySquare:Panda,TwoArmTransport:Panda,Lift:UR5e,PickPlaceCan:Kinova3"


def measure(task: str, robot: str, size: int, steps: int, seed: int) -> dict:
    from lpsdata.experts import expert_gripper, make_expert
    from lpsdata.sim import cull_outside_view, make_env, num_arms

    cams = ["agentview"] + [f"robot{i}_eye_in_hand" for i in range(num_arms(task))]
    out = {c: {"full_s": 0.0, "culled_s": 0.0, "drawn": [], "differing_pixels": 0} for c in cams}
    step_s, frames = 0.0, 0
    with make_env(robot, task, cameras=cams, image_size=size, seed=seed, gripper=expert_gripper(task, robot)) as env:
        env.reset(seed=seed)
        expert = make_expert(env, np.random.default_rng(seed))
        expert.reset()
        for t in range(steps):
            if expert.done:
                break
            a = expert.act().astype(np.float32)
            t0 = time.process_time()
            env.step(a, cameras=[])
            step_s += time.process_time() - t0
            for cam in cams:
                images = {}
                for cull in ((False, True) if t % 2 == 0 else (True, False)):
                    env.cull_geoms = cull
                    t0 = time.process_time()
                    images[cull] = env.render(cam)
                    out[cam]["culled_s" if cull else "full_s"] += time.process_time() - t0
                out[cam]["differing_pixels"] += int((images[True] != images[False]).any(-1).sum())
                env._renderer.update_scene(env.raw.sim.data._data, camera=cam)
                n = env._renderer.scene.ngeom
                out[cam]["drawn"].append(cull_outside_view(env._renderer.scene, 1.0) / n)  # square images
            frames += 1
    cameras = {}
    for cam, v in out.items():
        cameras[cam] = {"full_ms": 1e3 * v["full_s"] / frames, "culled_ms": 1e3 * v["culled_s"] / frames,
                        "ratio": v["culled_s"] / v["full_s"], "geoms_drawn_share": float(np.mean(v["drawn"])),
                        "differing_pixels": v["differing_pixels"]}
    step_ms = 1e3 * step_s / frames
    full = step_ms + sum(c["full_ms"] for c in cameras.values())
    culled = step_ms + sum(c["culled_ms"] for c in cameras.values())
    return {"task": task, "robot": robot, "frames": frames, "sim_step_ms": step_ms, "cameras": cameras,
            "collection_step_ms": {"full": full, "culled": culled}, "collection_step_ratio": culled / full}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pairs", default=PAIRS, help="comma-separated task:robot pairs")
    p.add_argument("--size", type=int, default=84, help="image size (px)")
    p.add_argument("--steps", type=int, default=400, help="at most this many steps of the expert's episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "render_speed.json"))
    args = p.parse_args()
    rows = []
    for pair in args.pairs.split(","):
        task, robot = pair.split(":")
        row = measure(task, robot, args.size, args.steps, args.seed)
        rows.append(row)
        cams = ", ".join(f"{c} {v['full_ms']:.1f} -> {v['culled_ms']:.1f} ms ({v['ratio']:.2f}x, "
                         f"{v['geoms_drawn_share']:.0%} of geoms, {v['differing_pixels']} px differ)"
                         for c, v in row["cameras"].items())
        print(f"{task}/{robot} ({row['frames']} frames): {cams}; step {row['sim_step_ms']:.1f} ms; "
              f"collection step {row['collection_step_ratio']:.2f}x", flush=True)
    result = {"benchmark": "render_speed", "size": args.size, "steps": args.steps, "seed": args.seed,
              "baseline": "the same SimEnv with cull_geoms off, same frames, same process",
              "machine": platform.machine(), "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()),
              "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
