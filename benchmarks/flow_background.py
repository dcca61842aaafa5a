"""Flow of a fixed third-person camera: how still does the static scene stay, and how much of the
arm's motion is kept? Per flow method and image size, on a scripted Lift episode.

A fixed camera sees a static table, walls and robot base; only the arm, gripper and cube move.
For every consecutive pair of frames the exact flow is known: each pixel's 3-D point (rendered
depth and the camera's intrinsics) belongs to one MuJoCo geom (the renderer's segmentation); the
point moves with that geom's pose from frame t to t+1 and is projected back into the camera.
Pixels on depth edges or segmentation boundaries, and points occluded at t+1, have no defined
flow and are left out.

Reported per (method, size):

* ``background_px``: mean |flow| over *static* pixels: their geom does not move, the same pixel
  at t+1 shows a static geom too, and no moving geom is within 2 px in either frame (the
  region a method could honestly blur). The ideal is 0.
* ``background_p95_px`` and ``background_frac_over_0.25px``: its tail.
* ``moving_epe_px``: end-point error against the exact flow on moving pixels (|flow| >= 0.25 px),
  and ``moving_recall``: the fraction of those whose estimate is >= 0.25 px (motion kept).
* frames/s of the method (one thread).

    python benchmarks/flow_background.py [--robot Panda] [--sizes 48 64 84 128] [--methods ...]
        [--gate 0 2]

``--gate T`` also evaluates each method followed by the still-pixel gate of
:mod:`lpsdata.flow` (``still_threshold=T`` grey levels, ``--radius`` px; 0 = off), and
``--noise S`` adds Gaussian noise of S grey levels to the rendered frames (a real camera's
sensor noise, which the renderer lacks and which the gate must sit above).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpsdata.experts import make_expert, run_episode  # noqa: E402
from lpsdata.flow import get_method, method_names, resolve_method, to_gray  # noqa: E402
from lpsdata.sim import make_env  # noqa: E402

MOVE_EPS = 1e-6  # a geom whose pose changes less than this (m, and rotation-matrix entries) is static


def render_all(env, states: np.ndarray, camera: str, size: int):
    """rgb (T, S, S, 3) uint8, depth (T, S, S) metres, geom id (T, S, S) (-1: none), per-frame
    geom poses (T, G, 3) + (T, G, 3, 3), and the camera's K and camera-to-world pose."""
    import mujoco
    from robosuite.utils import camera_utils as cu

    model = env.raw.sim.model._model
    model.vis.quality.offsamples = 0
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
    model.vis.global_.offheight = max(model.vis.global_.offheight, size)
    r = mujoco.Renderer(model, height=size, width=size)
    r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    rgbs, depths, segs, xpos, xmat = [], [], [], [], []
    for s in states:
        env.set_state(s)
        data = env.raw.sim.data._data
        r.update_scene(data, camera=camera)
        r.disable_depth_rendering()
        r.disable_segmentation_rendering()
        rgbs.append(r.render().copy())
        r.enable_depth_rendering()
        depths.append(r.render().astype(np.float64))
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        seg = r.render()
        segs.append(np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1))
        r.disable_segmentation_rendering()
        xpos.append(data.geom_xpos.copy())
        xmat.append(data.geom_xmat.reshape(-1, 3, 3).copy())
    r.close()
    K = cu.get_camera_intrinsic_matrix(env.raw.sim, camera, size, size)
    T = cu.get_camera_extrinsic_matrix(env.raw.sim, camera)
    return np.stack(rgbs), np.stack(depths), np.stack(segs), np.stack(xpos), np.stack(xmat), K, T


def exact_flow(z1, z2, g1, g2, pos1, mat1, pos2, mat2, moving, K, T):
    """Exact flow of frame 1 -> 2 for a fixed camera (camera-to-world ``T``, OpenCV axes) and
    rigid geoms. Returns flow (H, W, 2), valid (H, W), static (H, W), moving_px (H, W)."""
    h, w = z1.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = u + 0.5, v + 0.5
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    Pw = (rays * z1[..., None]) @ T[:3, :3].T + T[:3, 3]
    gid = np.where(g1 >= 0, g1, 0)
    R1, R2, x1, x2 = mat1[gid], mat2[gid], pos1[gid], pos2[gid]
    local = np.einsum("hwji,hwj->hwi", R1, Pw - x1)  # R1^T (P - x1)
    Pw2 = np.einsum("hwij,hwj->hwi", R2, local) + x2
    Pw2 = np.where((g1 >= 0)[..., None], Pw2, Pw)
    Tinv = np.linalg.inv(T)
    Pc2 = Pw2 @ Tinv[:3, :3].T + Tinv[:3, 3]
    proj = Pc2 @ K.T
    u2, v2 = proj[..., 0] / proj[..., 2], proj[..., 1] / proj[..., 2]
    flow = np.stack([u2 - u, v2 - v], -1).astype(np.float32)
    inside = (u2 >= 0.5) & (u2 <= w - 0.5) & (v2 >= 0.5) & (v2 <= h - 0.5)
    zs = cv2.remap(z2.astype(np.float32), (u2 - 0.5).astype(np.float32), (v2 - 0.5).astype(np.float32), cv2.INTER_NEAREST)
    visible = np.abs(zs - Pc2[..., 2]) < 0.01 * Pc2[..., 2]
    inv = (1.0 / z1).astype(np.float32)
    crease = np.abs(cv2.Laplacian(inv, cv2.CV_32F, ksize=1)) * z1 > 0.005
    kernel = np.ones((3, 3), np.uint8)
    gf = g1.astype(np.float32)
    boundary = (cv2.dilate(gf, kernel) != cv2.erode(gf, kernel))
    smooth = cv2.dilate((crease | boundary).astype(np.uint8), kernel) == 0
    valid = inside & visible & smooth
    mov1 = (g1 >= 0) & moving[np.where(g1 >= 0, g1, 0)]
    mov2 = (g2 >= 0) & moving[np.where(g2 >= 0, g2, 0)]
    near = cv2.dilate((mov1 | mov2).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    static = ~near & smooth
    return flow, valid, static, mov1 & valid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot", default="Panda")
    ap.add_argument("--camera", default="agentview")
    ap.add_argument("--sizes", type=int, nargs="+", default=[48, 64, 84, 128])
    ap.add_argument("--methods", nargs="+", default=None, help="default: every method usable here")
    ap.add_argument("--gate", type=float, nargs="+", default=[0.0], help="still-pixel gate thresholds (grey levels)")
    ap.add_argument("--radius", type=int, default=2, help="still-pixel gate radius (px)")
    ap.add_argument("--noise", type=float, default=0.0,
                    help="Gaussian noise (grey levels) added to every rendered frame, as a camera's sensor would")
    ap.add_argument("--stride", type=int, default=1, help="use every k-th frame pair")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "flow_background.json"))
    args = ap.parse_args()
    cv2.setNumThreads(1)
    methods = []
    for m in args.methods or method_names():
        try:
            resolve_method(m)
            methods.append(m)
        except Exception as e:  # e.g. tvl1 without opencv-contrib
            print(f"skipped {m}: {e}", file=sys.stderr)

    env = make_env(args.robot, "Lift", cameras=[], seed=args.seed)
    ep = run_episode(env, make_expert(env, np.random.default_rng(args.seed)), seed=args.seed, record=True)
    states = ep["state"]
    print(f"Lift/{args.robot} expert episode: {len(states)} frames, success {ep['success']}", file=sys.stderr)
    rows = []
    for size in args.sizes:
        rgb, depth, seg, xpos, xmat, K, T = render_all(env, states, args.camera, size)
        if args.noise > 0:
            noise_rng = np.random.default_rng(args.seed + size)
            rgb = np.clip(rgb + noise_rng.normal(0, args.noise, rgb.shape), 0, 255).astype(np.uint8)
        gray = [to_gray(f) for f in rgb]
        pairs = []
        for t in range(0, len(states) - 1, args.stride):
            moving = (np.abs(xpos[t + 1] - xpos[t]).max(-1) > MOVE_EPS) | (np.abs(xmat[t + 1] - xmat[t]).reshape(len(xpos[t]), -1).max(-1) > MOVE_EPS)
            gt, valid, static, mov = exact_flow(depth[t], depth[t + 1], seg[t], seg[t + 1], xpos[t], xmat[t],
                                                xpos[t + 1], xmat[t + 1], moving, K, T)
            pairs.append((t, gt, valid, static, mov & (np.linalg.norm(gt, axis=-1) >= 0.25)))
        gt_static = np.concatenate([np.linalg.norm(p[1], axis=-1)[p[3] & p[2]] for p in pairs])
        for m in methods:
            for gate in args.gate:
                fn = get_method(m, **({"still_threshold": gate, "still_radius": args.radius} if gate else {}))
                t0 = time.perf_counter()
                est = [fn(gray[t], gray[t + 1]) for t, *_ in pairs]
                fps = len(pairs) / (time.perf_counter() - t0)
                bg = np.concatenate([np.linalg.norm(e, axis=-1)[p[3]] for e, p in zip(est, pairs)])
                mv_err = np.concatenate([np.linalg.norm(e - p[1], axis=-1)[p[4]] for e, p in zip(est, pairs)])
                mv_mag = np.concatenate([np.linalg.norm(e, axis=-1)[p[4]] for e, p in zip(est, pairs)])
                mv_gt = np.concatenate([np.linalg.norm(p[1], axis=-1)[p[4]] for p in pairs])
                row = {"method": m, "still_threshold": gate, "still_radius": args.radius if gate else 0,
                       "noise": args.noise, "size": size, "pairs": len(pairs),
                       "background_px": float(bg.mean()), "background_p95_px": float(np.percentile(bg, 95)),
                       "background_frac_over_0.25px": float((bg > 0.25).mean()),
                       "static_fraction": float(np.mean([p[3].mean() for p in pairs])),
                       "moving_pixels_per_pair": float(np.mean([p[4].sum() for p in pairs])),
                       "moving_gt_px": float(mv_gt.mean()) if mv_gt.size else 0.0,
                       "moving_epe_px": float(mv_err.mean()) if mv_err.size else 0.0,
                       "moving_recall": float((mv_mag >= 0.25).mean()) if mv_mag.size else 0.0,
                       "fps": fps}
                rows.append(row)
                print(f"  {m:<14} gate {gate:<4g} {size:>4}px  background {row['background_px']:.3f} px "
                      f"(p95 {row['background_p95_px']:.3f}, >0.25px {row['background_frac_over_0.25px']:.1%})  "
                      f"moving EPE {row['moving_epe_px']:.3f} px of {row['moving_gt_px']:.2f}, recall {row['moving_recall']:.1%}  "
                      f"{fps:.0f} pairs/s", file=sys.stderr)
        print(f"  {size}px exact flow on static pixels: max {gt_static.max() if gt_static.size else 0:.2e} px", file=sys.stderr)

    print("\n| method | gate | size | background mean px | p95 px | > 0.25 px | moving EPE px | moving recall | pairs/s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['method']} | {r['still_threshold']:g} | {r['size']} | {r['background_px']:.3f} | {r['background_p95_px']:.3f} | "
              f"{r['background_frac_over_0.25px']:.1%} | {r['moving_epe_px']:.3f} | {r['moving_recall']:.1%} | {r['fps']:.0f} |")
    out = {"benchmark": "flow_background", "task": "Lift", "robot": args.robot, "camera": args.camera,
           "episode_frames": int(len(states)), "opencv": cv2.__version__, "threads": 1, "rows": rows}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2))
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
