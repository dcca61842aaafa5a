"""A store dataset back out as a robomimic-layout HDF5, so data moves both ways.

Layout written (what robomimic's ``SequenceDataset`` loads with its defaults, and what
:func:`lpsdata.sources.robosuite.ingest_robosuite` reads)::

    data/                   attrs: total (frames), env_args (JSON: env_name, type=1, env_kwargs)
      demo_<i>/             attrs: num_samples, model_file (MuJoCo XML, when available),
                                   source_id, seed, success
        obs/<cam>_image     (T, H, W, 3) uint8   bottom-up rows (robosuite's OpenGL convention)
        obs/robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos   from ``proprio`` (and robot1_*
                            for the bimanual TwoArmTransport, whose actions are 14-D)
        obs/object          (T, O) float64       robosuite's ``object-state`` observable
        next_obs/<key>      obs/<key> one step later; the last step repeats the last
                            observation (its ``dones`` is 1, so no value is bootstrapped from it)
        actions (T, A) float64, rewards (T,) float64, dones (T,) int64, states (T, S) float64
    mask/train, mask/valid  demo names (bytes), robomimic's filter keys

``object``: the dataset's ``object`` array when it has one, else recomputed from the stored
MuJoCo ``state`` of each frame in a camera-less env of the dataset's settings (the observable
is a function of the state, so this is exact); datasets without states or simulator settings
get no ``object`` (the export reports it).

Train/valid split (deterministic, no RNG): ``valid`` holds ``round(valid_fraction * E)``
demos (at least one when there are two or more), evenly spaced from the last demo backwards:
demo ``E - 1 - floor(j * E / n_valid)`` for ``j < n_valid``; ``train`` holds the others.

The file is written to ``<out>.tmp`` and renamed at the end: a failure leaves no partial file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from lpsdata.errors import LpsError
from lpsdata.sim import BIMANUAL, make_env_from_dataset, num_arms
from lpsdata.store import Store


def _env_args(spec: Any) -> dict[str, Any]:
    env = (spec.provenance or {}).get("env") or {}
    h, w = spec.image_size
    kw = {
        "robots": [spec.embodiment] * num_arms(spec.task),
        "control_freq": int(env.get("control_freq", spec.fps)),
        "horizon": env.get("horizon"),
        "camera_names": list(spec.cameras),
        "camera_heights": int(h),
        "camera_widths": int(w),
        "has_renderer": False,
        "has_offscreen_renderer": True,
        "use_camera_obs": True,
        "use_object_obs": True,
        "reward_shaping": False,
        "ignore_done": True,
        "hard_reset": False,
    }
    if spec.task in BIMANUAL:
        kw["env_configuration"] = BIMANUAL[spec.task]
    if env.get("gripper"):  # robosuite.make's own key: the exported demos replay on the gripper they were made with
        kw["gripper_types"] = env["gripper"]
    return {"env_name": spec.task, "type": 1, "env_kwargs": kw, "lps_provenance": spec.provenance}


def valid_split(num_demos: int, valid_fraction: float = 0.1) -> list[int]:
    """Indices of the validation demos (see the module docstring), in increasing order."""
    if not 0 <= valid_fraction < 1:
        raise LpsError(f"valid fraction {valid_fraction}: expected a number in [0, 1)")
    if num_demos < 2 or valid_fraction == 0:
        return []
    n = min(num_demos - 1, max(1, int(round(valid_fraction * num_demos))))
    return sorted(num_demos - 1 - (j * num_demos) // n for j in range(n))


def object_states(env: Any, states: np.ndarray) -> np.ndarray:
    """robosuite's ``object-state`` observable at each flattened MuJoCo state, (T, O) float64."""
    out = []
    for s in states:
        env.set_state(s)
        if "object-state" not in env.raw_obs:
            raise LpsError(f"{env.task}: the environment has no object-state observable")
        out.append(np.asarray(env.raw_obs["object-state"], np.float64))
    return np.stack(out)


def export_robomimic(
    store_path: str | Path,
    dataset: str,
    out: str | Path,
    overwrite: bool = False,
    flip: bool = True,
    model_file: bool = True,
    object_obs: bool = True,
    valid_fraction: float = 0.1,
) -> dict[str, Any]:
    """Write dataset ``dataset`` of the store as a robomimic-layout HDF5 at ``out``.

    ``flip`` writes images bottom-up (robomimic files made by robosuite are); ingest flips them
    back by default, so export -> ingest round-trips exactly. ``model_file`` adds the MuJoCo XML
    of the dataset's env to every demo (needs ``provenance.env``; skipped otherwise).
    ``object_obs`` writes ``obs/object`` where the dataset allows it (see the module docstring).
    Returns ``{"demos", "frames", "train", "valid", "object", "notes"}``."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise LpsError(f"{out}: exists (pass --overwrite to replace it)")
    with Store.open(store_path, mode="r") as store:
        ds = store[dataset]
        spec = ds.spec
        if spec.action_space is None:
            raise LpsError(f"dataset {dataset!r} has no actions: robomimic demos need 'actions'")
        arms = num_arms(spec.task)
        if spec.action_space.dim != 7 * arms:
            raise LpsError(
                f"dataset {dataset!r} has {spec.action_space.dim}-dim actions; "
                f"robomimic {spec.task} data has {7 * arms}"
            )
        if ds.num_episodes == 0:
            raise LpsError(f"dataset {dataset!r} has no episodes")
        valid = set(valid_split(ds.num_episodes, valid_fraction))
        has_env = bool((spec.provenance or {}).get("env"))
        has_state = "state" in spec.extras
        notes: list[str] = []
        object_from = None
        if object_obs:
            if "object" in spec.extras:
                object_from = "array"
            elif has_env and has_state:
                object_from = "state"
            else:
                notes.append("no 'object' observation: the dataset has neither an 'object' array nor "
                             "MuJoCo states with simulator settings")
        env = None
        xml = None
        try:
            if (model_file or object_from == "state") and has_env:
                env = make_env_from_dataset(spec, cameras=())
                xml = env.raw.sim.model.get_xml() if model_file else None
                sdim = 1 + env.raw.sim.model.nq + env.raw.sim.model.nv
                if object_from == "state" and int(spec.extras["state"]["shape"][0]) != sdim:
                    object_from = None  # recorded with another robosuite/model: states do not load
                    notes.append(f"no 'object' observation: the stored states have {spec.extras['state']['shape'][0]} "
                                 f"values, {spec.task}/{spec.embodiment} in this robosuite has {sdim}")
            names = (spec.provenance or {}).get("proprio_names") or []
            tmp = out.with_name(out.name + ".tmp")
            out.parent.mkdir(parents=True, exist_ok=True)
            frames = 0
            try:
                with h5py.File(tmp, "w") as f:
                    data = f.create_group("data")
                    for i in range(ds.num_episodes):
                        ep = ds.episode(i)
                        meta = ds.episode_meta(i)
                        g = data.create_group(f"demo_{i}")
                        obs_arrays: dict[str, np.ndarray] = {}
                        for cam in spec.cameras:
                            img = ep[f"image_{cam}"]
                            obs_arrays[f"{cam}_image"] = img[:, ::-1] if flip else img
                        if "proprio" in ep and len(names) >= 7 * arms:
                            # arm by arm: [eef_pos 3, eef_quat 4, gripper_qpos G] (lpsdata.sim.proprio_names)
                            for arm, p in enumerate(np.split(ep["proprio"].astype(np.float64), arms, axis=1)):
                                obs_arrays[f"robot{arm}_eef_pos"] = p[:, 0:3]
                                obs_arrays[f"robot{arm}_eef_quat"] = p[:, 3:7]
                                obs_arrays[f"robot{arm}_gripper_qpos"] = p[:, 7:]
                        if object_from == "array":
                            obs_arrays["object"] = np.asarray(ep["object"], np.float64)
                        elif object_from == "state":
                            obs_arrays["object"] = object_states(env, ep["state"])
                        obs, next_obs = g.create_group("obs"), g.create_group("next_obs")
                        for key, x in obs_arrays.items():
                            # next_obs[t] = obs[t + 1]; the last step repeats the last observation
                            nxt = np.concatenate([x[1:], x[-1:]])
                            kw = {"compression": "gzip", "compression_opts": 1} if x.ndim == 4 else {}
                            obs.create_dataset(key, data=x, **kw)
                            next_obs.create_dataset(key, data=nxt, **kw)
                        g.create_dataset("actions", data=ep["action"].astype(np.float64))
                        g.create_dataset("rewards", data=ep["reward"].astype(np.float64))
                        dones = np.zeros(len(ep["action"]), np.int64)
                        dones[-1] = 1
                        g.create_dataset("dones", data=dones)
                        if "state" in ep:
                            g.create_dataset("states", data=ep["state"].astype(np.float64))
                        T = int(len(ep["action"]))
                        g.attrs["num_samples"] = T
                        g.attrs["source_id"] = meta["source_id"]
                        g.attrs["seed"] = -1 if meta["seed"] is None else int(meta["seed"])
                        g.attrs["success"] = -1 if meta["success"] is None else int(meta["success"])
                        if xml is not None:
                            g.attrs["model_file"] = xml
                        frames += T
                    data.attrs["total"] = frames
                    data.attrs["env_args"] = json.dumps(_env_args(spec))
                    demos = [f"demo_{i}" for i in range(ds.num_episodes)]
                    mask = f.create_group("mask")
                    mask.create_dataset("train", data=np.array([d for i, d in enumerate(demos) if i not in valid], dtype="S"))
                    mask.create_dataset("valid", data=np.array([d for i, d in enumerate(demos) if i in valid], dtype="S"))
                os.replace(tmp, out)
            finally:
                if tmp.exists():
                    tmp.unlink()
        finally:
            if env is not None:
                env.close()
    return {"demos": ds.num_episodes, "frames": frames, "train": ds.num_episodes - len(valid), "valid": len(valid),
            "object": object_from is not None, "notes": notes}
