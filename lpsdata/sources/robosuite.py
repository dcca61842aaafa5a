"""robosuite data into the store: scripted collection in the simulator, and ingest of the two
HDF5 layouts users already have.

* :func:`collect_robosuite` runs a scripted expert (:mod:`lpsdata.experts`) in
  :func:`lpsdata.sim.make_env` and appends each episode atomically. Episode ``i`` of a run with
  ``seed`` uses ``episode_seed(seed, i)`` for the env and the expert, so a run is deterministic
  and a killed run resumes where it stopped (stored episodes are kept, by source id).
* :func:`ingest_robosuite` reads

  - the **robomimic layout**: ``data/demo_i/{obs/<camera>_image, obs/robot0_eef_pos, ...,
    actions, rewards, dones, states}`` with ``data.attrs["env_args"]`` (JSON) - images are read
    as they are (robosuite's OpenGL convention is bottom-up: flipped here);
  - robosuite's own **demo.hdf5**: ``data/demo_i/{states, actions}`` + ``attrs["model_file"]``
    and ``data.attrs["env"]``/``["env_info"]``, no images - the states are replayed in the
    simulator to render the cameras, proprio, rewards and success.

  Every demo is checked (keys, shapes, lengths, finite values) before anything is written.

Source ids hold the file's content digest (``robomimic:<sha256[:16]>:<demo>``): two different
files with the same name are two sources, the same file is the same source wherever it lies
and whatever its name (a re-run resumes). Each episode's info keeps the file's path.

Per-frame arrays of a robosuite dataset: ``image_<cam>``, ``action`` (7: dx, dy, dz, dax, day,
daz, gripper; kind ``eef_delta``; 14 for the bimanual Transport, arm 0's seven then arm 1's),
``reward`` (sparse task reward after the action),
``proprio`` (``[eef_pos 3, eef_quat xyzw 4, gripper_qpos G]`` per arm; names in
``provenance["proprio_names"]``), ``state`` (MuJoCo flattened state at t, float64; ``state[0]``
is the initial state) when the source has states. ``provenance["env"]`` holds the
:func:`lpsdata.sim.make_env` settings (see :func:`lpsdata.sim.make_env_from_dataset`).
"""

from __future__ import annotations

import atexit
import json
import re
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from lpsdata.errors import LpsError
from lpsdata.experts import EXPERT_TASKS, expert_gripper, make_expert, run_episode
from lpsdata.imaging import resize_frames
from lpsdata.schema import (
    ActionSpace,
    DatasetSpec,
    Episode,
    check_image_size,
    check_name,
)
from lpsdata.sim import (
    ACTION_KIND,
    DEFAULT_CAMERAS,
    DEFAULT_HORIZON,
    DEFAULT_IMAGE_SIZE,
    action_names,
    check_task_robot,
    episode_seed,
    import_robosuite,
    make_env,
    num_arms,
    proprio_names,
)
from lpsdata.sources import content_digest
from lpsdata.sources.ingest import IngestReport, Reading, ingest
from lpsdata.store import Store

SOURCE_COLLECT = "robosuite"
SOURCE_ROBOMIMIC = "robomimic"
# robomimic files name their controller in env_args; single-arm robosuite data is OSC_POSE deltas
CONTROLLER_FROM_FILE = "BASIC/OSC_POSE"


def _versions() -> dict[str, str]:
    import mujoco  # noqa: PLC0415  (after lpsdata.sim chose the GL backend: mujoco fixes it at import)

    robosuite = import_robosuite()
    return {"robosuite": robosuite.__version__, "mujoco": mujoco.__version__}


def sim_dataset_spec(env: Any, name: str, source: str, with_state: bool = True, **provenance: Any) -> DatasetSpec:
    """The :class:`DatasetSpec` of episodes recorded in a :class:`lpsdata.sim.SimEnv`."""
    extras = {}
    if with_state:
        extras["state"] = {"shape": [int(env.get_state().shape[0])], "dtype": "float64"}
    prov = {"env": env.settings, "proprio_names": env.proprio_names, **_versions(), **provenance}
    return DatasetSpec(
        name=name,
        source=source,
        embodiment=env.robot,
        task=env.task,
        fps=float(env.control_freq),
        cameras=list(env.cameras),
        image_size=env.image_size,
        action_space=ActionSpace(env.action_dim, list(env.action_names), ACTION_KIND),
        proprio_dim=env.proprio_dim,
        extras=extras,
        provenance=prov,
    )


def default_dataset_name(task: str, robot: str) -> str:
    return f"{task}_{robot}"


def parse_cameras(cameras: str | Sequence[str]) -> list[str]:
    if isinstance(cameras, str):
        cams = [c.strip() for c in cameras.split(",") if c.strip()]
    else:
        cams = list(cameras)
    if len(set(cams)) != len(cams):
        raise LpsError(f"--cameras lists a camera twice: {','.join(cams)}")
    return cams


# ---------------------------------------------------------------------------------------------
# collection


def collect_source_id(task: str, robot: str, seed: int, index: int) -> str:
    return f"robosuite-scripted/{task}/{robot}/seed{seed}/ep{index:05d}"


_SID_RE = re.compile(r"/seed(-?\d+)/ep(\d+)$")


def _check_same_env(spec: DatasetSpec, new: DatasetSpec) -> None:
    old_env, new_env = spec.provenance.get("env", {}), new.provenance.get("env", {})
    for key in ("robot", "task", "gripper", "control_freq", "horizon", "controller"):
        if key == "gripper" and key not in old_env:  # collected before the gripper was recorded: the robot's own
            continue
        if old_env.get(key) != new_env.get(key):
            raise LpsError(
                f"dataset {spec.name!r} was collected with {key}={old_env.get(key)!r}, this run has "
                f"{new_env.get(key)!r}: use another --dataset"
            )


def collect_robosuite(
    store_path: str | Path,
    task: str = "Lift",
    robot: str = "Panda",
    episodes: int = 100,
    dataset: str | None = None,
    cameras: Sequence[str] = ("agentview", "robot0_eye_in_hand"),
    image_size: int | tuple[int, int] = 84,
    seed: int = 0,
    horizon: int | None = None,
    control_freq: int = 20,
    keep_failed: bool = False,
    max_attempts: int | None = None,
    progress: bool = True,
    workers: int = 1,
) -> dict[str, Any]:
    """Collect ``episodes`` scripted demos of ``task`` on ``robot`` into dataset ``dataset``
    (default ``<task>_<robot>``) of the store at ``store_path`` (created if missing), with the
    gripper the expert grasps with (:func:`lpsdata.experts.expert_gripper`: the robot's own but
    for Can and Square on UR5e / Kinova3), recorded in ``provenance.env.gripper``.

    ``workers`` > 1 runs the episodes in that many simulator processes (the simulator is
    single-threaded); they are stored in index order, so the store is the same for any
    ``workers``, frame for frame.

    Without ``keep_failed`` only successful episodes are stored and collection goes on until
    ``episodes`` of this seed are stored (at most ``max_attempts`` tries, default
    ``3 * episodes + 10``). Re-running the same command resumes: episodes already stored for
    this seed count, and collection continues after the last stored index.

    Returns ``{"dataset", "stored", "attempted", "successes", "frames", "seconds"}``."""
    check_task_robot(task, robot)
    if robot not in EXPERT_TASKS.get(task, ()):
        raise LpsError(f"no scripted expert for {task}/{robot}: robots with one are {', '.join(EXPERT_TASKS[task])}")
    if episodes < 1:
        raise LpsError(f"--episodes must be >= 1, got {episodes}")
    if min((image_size, image_size) if isinstance(image_size, int) else image_size) < 8:
        raise LpsError(f"--image-size must be >= 8, got {image_size}")
    check_image_size(image_size)
    name = check_name("dataset", dataset or default_dataset_name(task, robot))
    cams = parse_cameras(cameras)
    if not cams:
        raise LpsError("--cameras must name at least one camera")
    if workers < 1:
        raise LpsError(f"--workers must be >= 1, got {workers}")
    max_attempts = 3 * episodes + 10 if max_attempts is None else max_attempts

    env_kw = dict(robot=robot, task=task, cameras=cams, image_size=image_size, seed=seed, horizon=horizon,
                  control_freq=control_freq, gripper=expert_gripper(task, robot))
    env = make_env(**env_kw)
    t0 = time.perf_counter()
    try:
        spec = sim_dataset_spec(
            env, name, SOURCE_COLLECT, collector="scripted", expert=f"{task}Expert", keep_failed=keep_failed,
        )
        with Store.open(store_path, mode="a", create=True) as store:
            ds = store.create_dataset(spec)
            _check_same_env(ds.spec, spec)
            mine = [_SID_RE.search(s) for s in ds.source_ids if s.startswith(f"robosuite-scripted/{task}/{robot}/")]
            done_idx = sorted(int(m.group(2)) for m in mine if m and int(m.group(1)) == seed)
            stored = len(done_idx)
            start = done_idx[-1] + 1 if done_idx else 0
            attempted = successes = frames = 0
            bar = tqdm(total=episodes, initial=min(stored, episodes), unit="ep", desc=f"{name}", disable=not progress)
            indices = range(start, start + max_attempts)
            if workers > 1 and stored < episodes:
                env.close()  # the spec is taken; the workers build their own
                env = None
                attempts = _attempts_in_processes(indices, workers, env_kw, lambda: episodes - stored)
            else:
                attempts = (_attempt(env, seed, i) for i in indices)
            try:
                while stored < episodes:
                    success, ep = next(attempts, (None, None))
                    if ep is None:  # max_attempts reached
                        break
                    attempted += 1
                    successes += int(success)
                    if (success or keep_failed) and ds.append_episode(ep):
                        stored += 1
                        frames += ep.length
                        bar.update(1)
                    bar.set_postfix(success=f"{successes}/{attempted}")
            finally:
                attempts.close()
                bar.close()
    finally:
        if env is not None:
            env.close()
    if stored < episodes:
        raise LpsError(
            f"{name}: only {stored} of {episodes} episodes stored after {attempted} attempts "
            f"({successes} successful); the stored ones are kept, re-run to continue or pass --keep-failed"
        )
    return {
        "dataset": name, "stored": stored, "attempted": attempted, "successes": successes,
        "frames": frames, "seconds": time.perf_counter() - t0,
    }


def _attempt(env: Any, seed: int, i: int) -> tuple[bool, Episode]:
    """Episode ``i`` of base seed ``seed``: the expert's run from its own seed, as an Episode."""
    ep_seed = episode_seed(seed, i)
    expert = make_expert(env, np.random.default_rng([ep_seed, 1]))
    rec = run_episode(env, expert, ep_seed, record=True)
    ep = _episode_from_record(rec, list(env.cameras), collect_source_id(env.task, env.robot, seed, i), ep_seed,
                              {"index": i, "base_seed": seed, "style": _style(expert)})
    return bool(rec["success"]), ep


_WORKER: dict[str, Any] = {}


def _worker_init(env_kw: dict[str, Any]) -> None:
    _WORKER["env"], _WORKER["seed"] = make_env(**env_kw), env_kw["seed"]
    atexit.register(_WORKER["env"].close)  # the GL context goes before the interpreter's teardown


def _worker_attempt(i: int) -> tuple[bool, Episode]:
    return _attempt(_WORKER["env"], _WORKER["seed"], i)


def _attempts_in_processes(indices: Sequence[int], workers: int, env_kw: dict[str, Any],
                           wanted: Callable[[], int]) -> Iterator[tuple[bool, Episode]]:
    """:func:`_attempt` over ``indices`` in ``workers`` spawned simulator processes, results in
    index order; at most ``2 * workers`` episodes in flight and never more than ``wanted()``
    (the episodes still to store, read as each result is taken), so that no episode runs past
    the last one needed; the rest cancelled when the caller stops reading."""
    import multiprocessing as mp  # noqa: PLC0415
    from concurrent.futures import ProcessPoolExecutor  # noqa: PLC0415
    from concurrent.futures.process import BrokenProcessPool  # noqa: PLC0415

    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init, initargs=(env_kw,))
    pending: deque = deque()
    todo = iter(indices)

    def submit() -> None:
        while len(pending) < min(2 * workers, wanted()):
            i = next(todo, None)
            if i is None:
                return
            pending.append(pool.submit(_worker_attempt, i))

    try:
        submit()
        while pending:
            try:
                result = pending.popleft().result()
            except BrokenProcessPool as e:
                raise LpsError(
                    f"a simulator process died ({e}); the episodes stored so far are kept. A script that collects "
                    "with workers > 1 must start from an `if __name__ == \"__main__\":` block (processes are spawned)"
                ) from None
            yield result
            submit()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _style(expert: Any) -> dict[str, float]:
    return {k: float(getattr(expert, k)) for k in ("speed", "kp", "kr", "noise", "pause_prob")}


def _episode_from_record(rec: dict, cams: list[str], source_id: str, seed: int, info: dict) -> Episode:
    T = rec["length"]
    images = {c: np.stack([o[f"image_{c}"] for o in rec["obs"]]) for c in cams}
    proprio = np.stack([o["proprio"] for o in rec["obs"]]).astype(np.float32)
    terminal = np.zeros(T, bool)
    terminal[-1] = bool(rec["success"])
    return Episode(
        source_id=source_id, images=images, action=rec["action"], reward=rec["reward"],
        is_terminal=terminal, proprio=proprio, extras={"state": rec["state"]},
        success=bool(rec["success"]), seed=seed, info=info,
    )


def replay_actions(env: Any, state0: np.ndarray, actions: np.ndarray, seed: int | None = None) -> dict[str, Any]:
    """Reset ``env`` (with ``seed``), load ``state0`` and execute ``actions`` (T, A) open loop.
    Returns ``{"success": bool at the end, "states": (T, S) states before each action}``.

    Exact (bit for bit) for collected episodes when ``env`` was built with the collection's
    construction seed (``make_env_from_dataset``; an episode collected with another ``--seed``
    into the same dataset records it in ``info["base_seed"]``) and ``seed`` is the episode's."""
    env.reset_to(state0, seed)
    states = []
    for a in np.asarray(actions):
        states.append(env.get_state())
        env.step(a)
    return {"success": env.success(), "states": np.asarray(states)}


# ---------------------------------------------------------------------------------------------
# ingest


def _open_h5(path: Path):
    if not path.exists():
        raise LpsError(f"{path}: no such file")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise LpsError(f"{path}: cannot be read as HDF5 (truncated or not an HDF5 file: {e})") from None


def _demo_keys(f: Any, path: Path) -> list[str]:
    if "data" not in f:
        raise LpsError(f"{path}: not a robomimic/robosuite demo file: missing key 'data' (top level has {sorted(f.keys())})")
    keys = [k for k in f["data"].keys() if k.startswith("demo")]
    if not keys:
        raise LpsError(f"{path}: 'data' holds no demo_* groups")

    def order(k: str) -> tuple[int, str]:
        m = re.search(r"(\d+)$", k)
        return (int(m.group(1)) if m else -1, k)

    return sorted(keys, key=order)


def _env_description(f: Any, path: Path) -> dict[str, Any]:
    """``{task, robot, control_freq, horizon, layout}`` from the file's attributes."""
    attrs = f["data"].attrs
    if "env_args" in attrs:
        try:
            args = json.loads(attrs["env_args"])
        except (TypeError, ValueError) as e:
            raise LpsError(f"{path}: data.attrs['env_args'] is not JSON ({e})") from None
        kw = args.get("env_kwargs", {})
        task = args.get("env_name")
        robots = kw.get("robots")
        layout = "robomimic"
    elif "env" in attrs:
        task = attrs["env"]
        task = task.decode() if isinstance(task, bytes) else str(task)
        kw = {}
        if "env_info" in attrs:
            try:
                kw = json.loads(attrs["env_info"])
            except (TypeError, ValueError) as e:
                raise LpsError(f"{path}: data.attrs['env_info'] is not JSON ({e})") from None
        robots = kw.get("robots")
        layout = "demo.hdf5"
    else:
        raise LpsError(f"{path}: missing key data.attrs['env_args'] (robomimic) or data.attrs['env'] (robosuite demo.hdf5)")
    arms = 1
    if isinstance(robots, (list, tuple)):
        arms = len(robots)
        if arms != num_arms(str(task)) or len(set(robots)) != 1:
            raise LpsError(
                f"{path}: env args name robots {list(robots)} for {task}; supported: "
                f"{num_arms(str(task))} robot(s) of one kind"
            )
        robots = robots[0]
    if not task or not robots:
        raise LpsError(f"{path}: the env args name no task or robot (env_name / robots)")
    gripper = kw.get("gripper_types")
    if isinstance(gripper, (list, tuple)):
        if len(set(gripper)) > 1:
            raise LpsError(f"{path}: env args name grippers {list(gripper)}; supported: one gripper on every arm")
        gripper = gripper[0] if gripper else None
    return {
        "task": str(task), "robot": str(robots), "arms": arms, "control_freq": int(kw.get("control_freq", 20)),
        "horizon": kw.get("horizon"), "layout": layout, "env_kwargs": kw,
        "gripper": None if gripper in (None, "default") else str(gripper),
    }


def _need(group: Any, key: str, path: Path, where: str) -> Any:
    if key not in group:
        raise LpsError(f"{path}: missing key '{where}/{key}'")
    return group[key]


def inspect_hdf5(path: str | Path) -> dict[str, Any]:
    """Layout, env, demos and cameras of a robomimic-layout or robosuite demo.hdf5 file."""
    path = Path(path)
    with _open_h5(path) as f:
        demos = _demo_keys(f, path)
        env = _env_description(f, path)
        first = f["data"][demos[0]]
        if "obs" in first:
            env["layout"] = "robomimic"
            env["cameras"] = sorted(k[: -len("_image")] for k in first["obs"].keys() if k.endswith("_image"))
        else:
            env["layout"] = "demo.hdf5"
            env["cameras"] = None
        env["demos"] = demos
        return env


def ingest_robosuite(
    file: str | Path,
    store_path: str | Path,
    dataset: str | None = None,
    cameras: Sequence[str] | None = None,
    image_size: int | tuple[int, int] | None = None,
    flip: bool = True,
    progress: bool = True,
    use_model_file: bool = True,
) -> IngestReport:
    """Ingest a robomimic-layout HDF5 or a robosuite demo.hdf5 into dataset ``dataset`` (default
    ``<task>_<robot>``). ``cameras`` default: every ``*_image`` in the file (robomimic) or
    agentview + robot0_eye_in_hand (demo.hdf5, rendered). ``image_size`` default: the file's
    (robomimic) or 84 (rendered). ``flip``: robomimic images are bottom-up (robosuite's OpenGL
    convention); flip them to the store's top-left origin. ``use_model_file``: replay each
    demo.hdf5 demo in the MuJoCo model it recorded (``model_file``), else in this robosuite's
    default model of the task. Idempotent by the file's content digest and the demo key.

    Returns the ingest's :class:`~lpsdata.sources.ingest.IngestReport` (one file)."""
    if image_size is not None:
        check_image_size(image_size)
    path = Path(file)
    info = inspect_hdf5(path)
    name = check_name("dataset", dataset or default_dataset_name(info["task"], info["robot"]))

    def read(_: Path, stored: frozenset[str]) -> Reading:
        if info["layout"] == "robomimic":
            return read_robomimic(path, name, info, cameras, image_size, flip, stored)
        return read_demo_hdf5(path, name, info, cameras, image_size, use_model_file, stored)

    # statistics are left to `lps stats` / the recipe's stats step, as for collected datasets
    return ingest(store_path, name, [path], read, stats=False, progress=progress, episode_bar=True, total=len(info["demos"]))


def _check_finite(ds: Any, path: Path, name: str) -> None:
    values = np.asarray(ds[:])
    if np.issubdtype(values.dtype, np.number) and not np.isfinite(values).all():
        row = int(np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).all(axis=1))[0])
        raise LpsError(f"{path}: '{name}' holds NaN or inf (first at row {row})")


PROPRIO_KEYS = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": None}
"""robomimic proprio observations and their widths (None: any, the gripper's joint count)."""


def _arm_keys(arms: int) -> list[str]:
    """robomimic's proprio observation keys, arm by arm (``robot0_*``, then ``robot1_*``)."""
    return [f"robot{i}_{k}" for i in range(arms) for k in ("eef_pos", "eef_quat", "gripper_qpos")]


def _check_robomimic(f: Any, path: Path, demos: list[str], cams: list[str], arms: int = 1) -> tuple[dict, list[int]]:
    """Validate every demo (keys, shapes, lengths, finite values); returns (obs key shapes of
    the first demo, lengths). Nothing is written before this passes for the whole file."""
    data = f["data"]
    lengths, shapes = [], None
    for d in demos:
        g, where = data[d], f"data/{d}"
        actions = _need(g, "actions", path, where)
        T = int(actions.shape[0])
        if actions.ndim != 2 or actions.shape[1] != 7 * arms:
            raise LpsError(f"{path}: '{where}/actions' has shape {actions.shape}, expected (T, {7 * arms})")
        if T == 0:
            raise LpsError(f"{path}: '{where}' is an empty demo (0 steps)")
        _check_finite(actions, path, f"{where}/actions")
        obs = _need(g, "obs", path, where)
        for key in [f"{c}_image" for c in cams]:
            a = _need(obs, key, path, f"{where}/obs")
            if a.ndim != 4 or a.shape[0] != T or a.shape[-1] != 3 or a.dtype != np.uint8:
                raise LpsError(f"{path}: '{where}/obs/{key}' has shape {a.shape} {a.dtype}, expected ({T}, H, W, 3) uint8")
        for key in ("rewards", "dones", "states"):
            if key in g and g[key].shape[0] != T:
                raise LpsError(f"{path}: '{where}/{key}' has {g[key].shape[0]} rows, 'actions' has {T}")
        for key in ("rewards", "dones"):
            a = _need(g, key, path, where)
            if a.shape != (T,):
                raise LpsError(f"{path}: '{where}/{key}' has shape {a.shape}, expected ({T},)")
            _check_finite(a, path, f"{where}/{key}")
        if "states" in g:
            if g["states"].ndim != 2:
                raise LpsError(f"{path}: '{where}/states' has shape {g['states'].shape}, expected ({T}, S)")
            _check_finite(g["states"], path, f"{where}/states")
        for key in _arm_keys(arms):
            width = PROPRIO_KEYS[f"robot0_{key[len('robotN_'):]}"]
            if key not in obs:
                continue
            a = obs[key]
            if a.ndim != 2 or a.shape[0] != T or (width is not None and a.shape[1] != width):
                expected = f"({T}, {width if width is not None else 'G'})"
                raise LpsError(f"{path}: '{where}/obs/{key}' has shape {a.shape}, expected {expected}")
            _check_finite(a, path, f"{where}/obs/{key}")
        here = {k: (tuple(obs[k].shape[1:]), str(obs[k].dtype)) for k in obs.keys()}
        here["states"] = tuple(g["states"].shape[1:]) if "states" in g else None
        if shapes is None:
            shapes = here
        else:
            for k in [f"{c}_image" for c in cams] + ["robot0_gripper_qpos", "states"]:
                if shapes.get(k) != here.get(k):
                    raise LpsError(f"{path}: '{where}' differs from the first demo in {k!r}: {here.get(k)} vs {shapes.get(k)}")
        lengths.append(T)
    return shapes, lengths


def _refuse_legacy_ids(stored: frozenset[str], name: str, path: Path, kind: str, demos: list[str]) -> None:
    """Ids of older lps were ``<kind>:<file name>:<demo>``: they cannot tell this file from
    another of the same name, so resuming over them could skip or duplicate demos."""
    if any(f"{kind}:{path.name}:{d}" in stored for d in demos):
        raise LpsError(
            f"dataset {name!r} holds demos of a file named {path.name!r} ingested by an older lps "
            "(source ids without the file's content digest): whether they are this file's cannot be "
            "told, ingest into a new --dataset"
        )


def read_robomimic(path: Path, name: str, info: dict[str, Any], cameras: Sequence[str] | None,
                   image_size: int | tuple[int, int] | None, flip: bool, stored: frozenset[str] = frozenset()) -> Reading:
    """The reader of a robomimic-layout HDF5 (``info``: :func:`inspect_hdf5`'s): every demo is
    checked before the first is read; demos whose id is in ``stored`` are skipped unread."""
    f = _open_h5(path)
    try:
        demos = info["demos"]
        have = info["cameras"]
        cams = parse_cameras(cameras) if cameras else list(have)
        if not cams:
            raise LpsError(f"{path}: no '<camera>_image' observations in data/{demos[0]}/obs")
        for c in cams:
            if c not in have:
                raise LpsError(f"{path}: camera {c!r} is not in the file (cameras: {', '.join(have) or 'none'})")
        arms = info.get("arms", 1)
        shapes, _ = _check_robomimic(f, path, demos, cams, arms)
        h, w = shapes[f"{cams[0]}_image"][0][:2]
        for c in cams[1:]:
            if shapes[f"{c}_image"][0][:2] != (h, w) and image_size is None:
                raise LpsError(f"{path}: cameras have different sizes; pass --image-size")
        size = ((image_size, image_size) if isinstance(image_size, int) else tuple(image_size)) if image_size else (h, w)
        has_proprio = all(k in shapes for k in _arm_keys(arms))
        gdim = shapes["robot0_gripper_qpos"][0][0] if has_proprio else 0
        has_state = shapes["states"] is not None
        extras = {"state": {"shape": [int(shapes["states"][0])], "dtype": "float64"}} if has_state else {}
        kw = info["env_kwargs"]
        env_settings = {
            "robot": info["robot"], "task": info["task"], "cameras": cams, "image_size": list(size),
            "seed": 0, "horizon": int(kw.get("horizon") or 0) or DEFAULT_HORIZON.get(info["task"], 400),
            "control_freq": info["control_freq"], "controller": CONTROLLER_FROM_FILE, "render": {"origin": "top-left"},
            **({"gripper": info["gripper"]} if info["gripper"] else {}),
        }
        spec = DatasetSpec(
            name=name, source=SOURCE_ROBOMIMIC, embodiment=info["robot"], task=info["task"],
            fps=float(info["control_freq"]), cameras=cams, image_size=size,
            action_space=ActionSpace(7 * arms, action_names(arms), ACTION_KIND),
            proprio_dim=(7 + gdim) * arms if has_proprio else 0, extras=extras,
            provenance={"env": env_settings, "proprio_names": proprio_names(gdim, arms) if has_proprio else [],
                        "file": str(path), "layout": "robomimic", "flipped": bool(flip),
                        "env_args": json.loads(f["data"].attrs["env_args"])},
        )
        _refuse_legacy_ids(stored, name, path, "robomimic", demos)
    except BaseException:
        f.close()
        raise
    sparse = not bool(kw.get("reward_shaping", False))

    def load(sid: str, d: str, g: Any) -> Episode:
        obs = g["obs"]
        images = {}
        for c in cams:
            x = obs[f"{c}_image"][:]
            x = x[:, ::-1] if flip else x
            images[c] = resize_frames(np.ascontiguousarray(x), size)
        rewards = np.asarray(g["rewards"][:], np.float32)
        dones = np.asarray(g["dones"][:]).astype(bool)
        success = bool(rewards[-1] >= 1.0) if sparse else bool(dones[-1])
        terminal = np.zeros(len(rewards), bool)
        terminal[-1] = success
        proprio = None
        if has_proprio:
            proprio = np.concatenate([obs[k][:] for k in _arm_keys(arms)], axis=1).astype(np.float32)
        return Episode(
            source_id=sid, images=images, action=np.asarray(g["actions"][:], np.float32),
            reward=rewards, is_terminal=terminal, proprio=proprio,
            extras={"state": np.asarray(g["states"][:], np.float64)} if has_state else {},
            success=success, info={"file": str(path), "demo": d},
        )

    return Reading(spec, _demo_episodes(f, path, "robomimic", demos, stored, load), close=f.close)


def read_demo_hdf5(path: Path, name: str, info: dict[str, Any], cameras: Sequence[str] | None,
                   image_size: int | tuple[int, int] | None, use_model_file: bool = True,
                   stored: frozenset[str] = frozenset()) -> Reading:
    """The reader of a robosuite demo.hdf5 (``info``: :func:`inspect_hdf5`'s): every demo is
    checked, then replayed in the simulator to render its frames; demos whose id is in
    ``stored`` are skipped unreplayed."""
    check_task_robot(info["task"], info["robot"])
    cams = parse_cameras(cameras) if cameras else list(DEFAULT_CAMERAS)
    size = image_size or DEFAULT_IMAGE_SIZE
    f = _open_h5(path)
    env = None
    try:
        demos = info["demos"]
        for d in demos:
            g, where = f["data"][d], f"data/{d}"
            states = _need(g, "states", path, where)
            actions = _need(g, "actions", path, where)
            if actions.ndim != 2 or actions.shape[1] != 7 * info["arms"]:
                raise LpsError(f"{path}: '{where}/actions' has shape {actions.shape}, expected (T, {7 * info['arms']})")
            if states.shape[0] != actions.shape[0] or states.shape[0] == 0:
                raise LpsError(f"{path}: '{where}/states' has {states.shape[0]} rows, 'actions' has {actions.shape[0]}")
            _check_finite(actions, path, f"{where}/actions")
            _check_finite(states, path, f"{where}/states")
        env = make_env(info["robot"], info["task"], cams, size, seed=0, control_freq=info["control_freq"],
                       gripper=info["gripper"])
        sdim = int(env.get_state().shape[0])
        for d in demos:
            if f["data"][d]["states"].shape[1] != sdim:
                raise LpsError(
                    f"{path}: 'data/{d}/states' has {f['data'][d]['states'].shape[1]} values per row, "
                    f"{info['task']}/{info['robot']} in this robosuite has {sdim}"
                )
        spec = sim_dataset_spec(env, name, SOURCE_COLLECT, file=str(path), layout="demo.hdf5",
                                collector="replayed states")
        _refuse_legacy_ids(stored, name, path, "robosuite-demo", demos)
    except BaseException:
        if env is not None:
            env.close()
        f.close()
        raise
    loaded_xml = None

    def load(sid: str, d: str, g: Any) -> Episode:
        nonlocal loaded_xml
        xml = g.attrs.get("model_file") if use_model_file else None
        if xml is not None:
            xml = xml.decode() if isinstance(xml, bytes) else str(xml)
            if xml != loaded_xml:
                env.load_model_xml(xml)  # the recorded model: object sizes, visual placements
                loaded_xml = xml
        return _replay_demo(env, g, cams, sid, {"file": str(path), "demo": d}, reset=xml is None)

    def close() -> None:
        env.close()
        f.close()

    return Reading(spec, _demo_episodes(f, path, "robosuite-demo", demos, stored, load), close=close)


def _demo_episodes(f: Any, path: Path, kind: str, demos: list[str], stored: frozenset[str],
                   load: Callable[[str, str, Any], Episode]) -> Iterator[Episode | str]:
    """Each demo of an HDF5 file as ``load(source id, demo key, group)``, or as its source id
    ``<kind>:<file digest>:<demo>`` when the store holds it (not read)."""
    digest = content_digest(path)
    for d in demos:
        sid = f"{kind}:{digest}:{d}"
        yield sid if sid in stored else load(sid, d, f["data"][d])


def _replay_demo(env: Any, g: Any, cams: list[str], sid: str, info: dict, reset: bool = True) -> Episode:
    """Render each recorded state; rewards/success from the state after each action (the next
    recorded state, and for the last action one simulated step from the last state).
    ``reset=False`` when the env was just rebuilt from the demo's model (a reset would re-sample
    the model-side placements that the XML fixed)."""
    states = np.asarray(g["states"][:], np.float64)
    actions = np.asarray(g["actions"][:], np.float32)
    T = len(states)
    if reset:
        env.reset(0)
    frames = {c: [] for c in cams}
    proprio, succ = [], []
    for t in range(T):
        obs = env.set_state(states[t])
        for c in cams:
            frames[c].append(obs[f"image_{c}"])
        proprio.append(obs["proprio"])
        if t > 0:
            succ.append(env.success())
    env.set_state(states[-1])
    env.step(actions[-1])
    succ.append(env.success())
    succ = np.asarray(succ, bool)
    terminal = np.zeros(T, bool)
    terminal[-1] = bool(succ[-1])
    return Episode(
        source_id=sid, images={c: np.stack(v) for c, v in frames.items()}, action=actions,
        reward=succ.astype(np.float32), is_terminal=terminal, proprio=np.stack(proprio),
        extras={"state": states}, success=bool(succ[-1]), info=info,
    )
