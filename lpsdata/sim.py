"""One robosuite environment factory for everything that simulates: scripted collection
(``lps collect robosuite``), state replay at ingest, and closed-loop evaluation.

API::

    from lpsdata.sim import make_env, make_env_from_dataset

    env = make_env(robot="Panda", task="Lift", cameras=("agentview", "robot0_eye_in_hand"),
                   image_size=84, seed=0, horizon=200, control_freq=20)
    obs = env.reset(seed=3)          # {"image_<cam>": (H, W, 3) uint8 upright, "proprio": (P,) float32}
    obs, reward, done, info = env.step(action)   # action: (7 * env.arms,) float in [-1, 1]
    env.success()                    # the task's own success check (robosuite _check_success)
    env.get_state()                  # (S,) float64 MuJoCo flattened state [time, qpos, qvel]
    obs = env.reset_to(state, seed)  # reset with ``seed`` (object placement) then load ``state``
    env.close()

    env = make_env_from_dataset(store["Lift_Panda"].spec)  # the settings (and seed) of collection

``make_env(seed=...)`` seeds the *model* (Lift draws its cube size when the model is built) and
the default stream of resets; ``reset(seed)`` fixes one episode's placement and initial joint
noise. Exact replay of a stored episode needs both: the dataset's recorded construction seed
(``make_env_from_dataset``) and the episode's seed.

Observations use the store's keys: ``image_<camera>`` (uint8, top-left origin: robosuite's
OpenGL frames are flipped here) and ``proprio`` = ``[eef_pos (3), eef_quat xyzw (4),
gripper_qpos (G)]`` (``G`` = 2 for Panda's gripper, 6 for the Robotiq grippers), see
:func:`proprio_names`. ``done`` is True only when the horizon is reached (success does not end
an episode: callers decide, with :meth:`SimEnv.success`). Actions are robosuite's OSC_POSE
deltas: ``[dx, dy, dz, dax, day, daz, gripper]`` in [-1, 1] (±0.05 m, ±0.5 rad axis-angle in
the robot base frame; gripper -1 open, +1 close).

Tasks (:data:`TASKS`): Lift, PickPlaceCan, NutAssemblySquare and the bimanual TwoArmTransport.
Transport puts two arms of the same ``robot`` across the table from each other (robosuite's
``opposed`` configuration, as robomimic's Transport data): its action is 14-D, arm 0's seven
numbers then arm 1's (``robot0_dx ... robot0_gripper, robot1_dx ... robot1_gripper``, see
:func:`action_names`), and ``proprio`` is arm 0's block then arm 1's (:func:`proprio_names`).
Its cameras: ``agentview``, ``shouldercamera0`` / ``shouldercamera1`` (over each arm's
shoulder), ``robot0_eye_in_hand`` / ``robot1_eye_in_hand``, ``frontview``, ``birdview``,
``sideview``. Every stage takes the action's dimension and names from the dataset
(``spec.action_space``), which collection fills from :attr:`SimEnv.action_names`.

Rendering is done with our own ``mujoco.Renderer`` per camera (robosuite's camera observables
are off) with MSAA off and planar reflections off: ~3x faster on a CPU (EGL, llvmpipe) with
near-identical images. Each render leaves out the geoms outside the camera's view
(:func:`cull_outside_view`; the same pixels), which a wrist camera mostly is.
``hard_reset=False`` makes a reset take milliseconds; the model is built once per env, so one
env serves many episodes.
"""

from __future__ import annotations

import functools
import logging
import multiprocessing as mp
import os
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import wait
from typing import Any

import numpy as np

from lpsdata.errors import LpsError

TASKS = ("Lift", "PickPlaceCan", "NutAssemblySquare", "TwoArmTransport")
ROBOTS = ("Panda", "IIWA", "UR5e", "Kinova3")
# Bimanual tasks: two robots of the same kind facing each other across the table (robosuite's
# "opposed" configuration, the one robomimic's Transport datasets were recorded in).
BIMANUAL = {"TwoArmTransport": "opposed"}
DEFAULT_CAMERAS = ("agentview", "robot0_eye_in_hand")
DEFAULT_IMAGE_SIZE = 84
DEFAULT_CONTROL_FREQ = 20
# Collection horizons: long enough for every scripted expert (they end a few steps after success).
DEFAULT_HORIZON = {"Lift": 200, "PickPlaceCan": 400, "NutAssemblySquare": 400, "TwoArmTransport": 700}
# Evaluation horizons as robomimic's own rollouts use them (its paper configs: 400 steps for
# Lift, PickPlaceCan and NutAssemblySquare, 700 for TwoArmTransport). Collection keeps the
# shorter DEFAULT_HORIZON: the scripted experts finish well inside it.
EVAL_HORIZON = {"Lift": 400, "PickPlaceCan": 400, "NutAssemblySquare": 400, "TwoArmTransport": 700}
ACTION_NAMES = ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]  # one arm
ACTION_KIND = "eef_delta"
CONTROLLER = "BASIC/OSC_POSE"


def check_task_robot(task: str, robot: str) -> None:
    """Raise :class:`LpsError` listing the valid names when ``task`` or ``robot`` is unknown."""
    if task not in TASKS:
        raise LpsError(f"unknown task {task!r}: valid tasks are {', '.join(TASKS)}")
    if robot not in ROBOTS:
        raise LpsError(f"unknown robot {robot!r}: valid robots are {', '.join(ROBOTS)}")


def num_arms(task: str) -> int:
    """How many robots ``task`` has (2 for the bimanual tasks of :data:`BIMANUAL`)."""
    return 2 if task in BIMANUAL else 1


def action_names(arms: int = 1) -> list[str]:
    """Names of the action dimensions: :data:`ACTION_NAMES` for one arm; for two, arm 0's seven
    then arm 1's, prefixed ``robot0_`` / ``robot1_`` (robosuite's order of the 14-D action)."""
    if arms == 1:
        return list(ACTION_NAMES)
    return [f"robot{i}_{n}" for i in range(arms) for n in ACTION_NAMES]


def proprio_names(gripper_dim: int, arms: int = 1) -> list[str]:
    """Names of the ``proprio`` dimensions for ``arms`` arms whose grippers have ``gripper_dim``
    joints each; with two arms, arm 0's block then arm 1's, prefixed ``robot0_`` / ``robot1_``."""
    one = ["eef_x", "eef_y", "eef_z", "eef_qx", "eef_qy", "eef_qz", "eef_qw"] + [
        f"gripper_q{i}" for i in range(gripper_dim)
    ]
    if arms == 1:
        return one
    return [f"robot{i}_{n}" for i in range(arms) for n in one]


# Headless by default: EGL renders on the CPU (llvmpipe) or a GPU without a display.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")


def _ensure_gl_backend() -> None:
    """mujoco picks its GL backend when it is first imported; robosuite imports mujoco *before*
    it sets ``MUJOCO_GL=egl``, so a process that imported robosuite first holds GLFW, which
    fails without a display. Point mujoco's renderer at EGL then."""
    from mujoco.rendering.classic import gl_context

    if os.environ.get("MUJOCO_GL", "").lower() == "egl" and getattr(gl_context, "GLContext", None) is not None:
        from mujoco.egl import GLContext as EGLContext

        if gl_context.GLContext is not EGLContext:
            gl_context.GLContext = EGLContext


# What robosuite 1.5 logs on every import, none of it actionable for lps: it has no private
# macros file, no robosuite_models (extra robots) and no mink whole-body IK (GR1 humanoid).
_IMPORT_NOTICES = (
    "No private macro file found",
    "It is recommended to use a private macro file",
    "To setup, run:",
    "Could not import robosuite_models",
    "Could not load the mink-based whole-body IK",
)


class _DropImportNotices(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.levelno == logging.WARNING and str(record.msg).startswith(_IMPORT_NOTICES))


def import_robosuite():
    """``import robosuite`` without its import-time notices (see ``_IMPORT_NOTICES``) and its
    INFO lines ("Loading controller configuration from ..."); its other warnings and errors
    still show. robosuite configures its logger ("robosuite_logs", level INFO) while it is
    being imported, so the notices are dropped by a filter set before the import, and the
    level is raised after it."""
    logger = logging.getLogger("robosuite_logs")
    if not any(isinstance(f, _DropImportNotices) for f in logger.filters):
        logger.addFilter(_DropImportNotices())
    import robosuite

    logger.setLevel(max(logger.level, logging.WARNING))
    return robosuite


def episode_seed(base_seed: int, index: int) -> int:
    """Seed of episode ``index`` of a collection run with ``base_seed`` (independent streams)."""
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1, dtype=np.uint32)[0])


def cull_outside_view(scene: Any, aspect: float, margin: float = 1.05) -> int:
    """Leave out of ``scene`` (a ``mujoco.MjvScene`` after ``mjv_updateScene``) the geoms whose
    bounding sphere (``modelrbound``, widened by ``margin``) lies wholly outside its camera's view
    frustum, by setting their type to ``mjGEOM_NONE``, which ``mjr_render`` skips; returns how
    many geoms are left to draw. ``aspect``: the viewport's width / height (the frustum's width
    when the camera leaves it to the viewport, as fixed cameras do).

    A CPU rasterizer spends its time per triangle, not per pixel, at our image sizes, so a
    camera that sees a small part of the scene (a wrist camera) draws several times fewer
    triangles. The image is the same pixel for pixel: a geom outside the frustum draws no
    fragment. That holds without shadows and reflections (a geom out of view can cast either
    into it), so the caller culls only when both are off; geoms without a bounding sphere
    (planes, decor) and orthographic cameras are left alone."""
    import mujoco

    # without stereo, mjr_render draws from the average of the two eyes' cameras (each eye is
    # half the model's inter-pupillary distance to one side)
    cam = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
    n = scene.ngeom
    if cam.orthographic or n == 0 or scene.stereo != mujoco.mjtStereo.mjSTEREO_NONE:
        return n
    geoms = [scene.geoms[i] for i in range(n)]
    radius = np.array([g.modelrbound for g in geoms]) * margin
    v = np.array([g.pos for g in geoms]) - np.asarray(cam.pos)
    fwd, up = np.asarray(cam.forward), np.asarray(cam.up)
    z, y, x = v @ fwd, v @ up, v @ np.cross(fwd, up)
    near = cam.frustum_near
    half = cam.frustum_width or 0.5 * aspect * (cam.frustum_top - cam.frustum_bottom)
    out = z + radius < near
    # each side plane passes through the eye: coordinate = slope * depth; the sphere is outside
    # when its centre is beyond the plane by more than its radius
    for coord, slope, side in ((x, (cam.frustum_center + half) / near, 1.0), (x, (cam.frustum_center - half) / near, -1.0),
                               (y, cam.frustum_top / near, 1.0), (y, cam.frustum_bottom / near, -1.0)):
        out |= side * (coord - slope * z) / np.sqrt(1.0 + slope * slope) > radius
    out &= radius > 0
    for i in np.flatnonzero(out):
        geoms[i].type = mujoco.mjtGeom.mjGEOM_NONE
    return n - int(out.sum())


class SimEnv:
    """A robosuite env with store-keyed observations and fast offscreen rendering.

    Build it with :func:`make_env`. ``raw`` is the underlying robosuite env (experts read object
    poses from it)."""

    def __init__(
        self,
        robot: str,
        task: str,
        cameras: Sequence[str],
        image_size: int | tuple[int, int],
        seed: int,
        horizon: int,
        control_freq: int,
        gripper: str | None = None,
        cull_geoms: bool = True,
    ):
        check_task_robot(task, robot)
        suite = import_robosuite()
        check_gripper(gripper)
        import mujoco
        from robosuite.controllers import load_composite_controller_config

        self.robot, self.task = robot, task
        self.cameras = list(cameras)
        hw = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        self.image_size = (int(hw[0]), int(hw[1]))
        self.seed = int(seed)
        self.horizon = int(horizon)
        self.control_freq = int(control_freq)
        config = load_composite_controller_config(controller=None, robot=robot)
        self.arms = num_arms(task)
        if self.arms > 1:
            layout = {"robots": [robot] * self.arms, "env_configuration": BIMANUAL[task]}
        else:
            layout = {"robots": robot}
        self.raw = suite.make(
            task,
            **layout,
            controller_configs=config,
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            control_freq=self.control_freq,
            horizon=self.horizon,
            hard_reset=False,
            ignore_done=True,  # the horizon is enforced here, so that done means one thing
            reward_shaping=False,
            seed=self.seed,
            **({} if gripper is None else {"gripper_types": gripper}),
        )
        self.gripper = type(self.raw.robots[0].gripper["right"]).__name__
        """The robosuite gripper class on every arm (the robot's own unless ``gripper`` named one)."""
        model = self.raw.sim.model._model
        valid = [model.camera(i).name for i in range(model.ncam)]
        missing = [c for c in self.cameras if c not in valid]
        if missing:
            self.raw.close()
            raise LpsError(f"camera {missing[0]!r} does not exist in {task}/{robot}: cameras are {', '.join(valid)}")
        self._renderer = None
        self._renderer_model = None
        self.cull_geoms = bool(cull_geoms)
        """Whether :meth:`render` leaves out the geoms outside the camera's view
        (:func:`cull_outside_view`): the same images, fewer triangles. It never does where a
        light casts shadows (:attr:`_shadows`; robosuite's task lights cast none)."""
        self._shadows = False
        self._mujoco = mujoco
        self._make_renderer()
        self._obs: dict[str, np.ndarray] = {}
        self._t = 0
        self.gripper_dim = int(np.asarray(self.raw.reset()["robot0_gripper_qpos"]).shape[0])
        self.proprio_dim = (7 + self.gripper_dim) * self.arms
        self.action_dim = int(self.raw.action_dim)
        if self.action_dim != len(ACTION_NAMES) * self.arms:
            self.raw.close()
            raise LpsError(f"{task}/{robot}: robosuite's action has {self.action_dim} dims, expected 7 per arm")

    def _make_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if not self.cameras:
            return
        mujoco = self._mujoco
        model = self.raw.sim.model._model
        # Must be set before the GL context exists: MSAA costs ~3x on a CPU rasterizer.
        model.vis.quality.offsamples = 0
        _ensure_gl_backend()
        h, w = self.image_size
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, w)
        model.vis.global_.offheight = max(model.vis.global_.offheight, h)
        self._renderer = mujoco.Renderer(model, height=h, width=w)
        self._renderer_model = model
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        # a geom out of view can shade the image: no culling then
        self._shadows = bool(model.light_castshadow.any()) and bool(self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW])

    def load_model_xml(self, xml: str) -> None:
        """Rebuild the simulation from a MuJoCo XML (a recorded demo's ``model_file``), so that
        model-level randomization (object sizes, visual placements) matches the recording."""
        try:
            self.raw.reset_from_xml_string(xml)
        except Exception as e:  # mujoco raises ValueError/XML errors of several kinds
            raise LpsError(f"the recorded MuJoCo model does not load in this robosuite: {e}") from None
        self._make_renderer()

    @property
    def model_xml(self) -> str:
        """The MuJoCo XML of the current simulation (robosuite's ``model_file``)."""
        return self.raw.sim.model.get_xml()

    # ------------------------------------------------------------------ settings
    @property
    def settings(self) -> dict[str, Any]:
        """Everything needed to rebuild this env (:func:`make_env` keyword arguments)."""
        return {
            "robot": self.robot,
            "task": self.task,
            "gripper": self.gripper,
            "cameras": list(self.cameras),
            "image_size": list(self.image_size),
            "seed": self.seed,
            "horizon": self.horizon,
            "control_freq": self.control_freq,
            "controller": CONTROLLER,
            "arms": self.arms,
            "render": {"offsamples": 0, "reflection": False, "origin": "top-left"},
        }

    @property
    def proprio_names(self) -> list[str]:
        return proprio_names(self.gripper_dim, self.arms)

    @property
    def action_names(self) -> list[str]:
        return action_names(self.arms)

    @property
    def timestep(self) -> int:
        return self._t

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start an episode. ``seed`` fixes the object placement and the robot's initial joint
        noise (the env's generator is re-seeded in place: robosuite's samplers hold it)."""
        if seed is not None:
            self.raw.rng.bit_generator.state = np.random.default_rng(int(seed)).bit_generator.state
        raw_obs = self.raw.reset()
        self._t = 0
        return self._make_obs(raw_obs)

    def step(self, action: np.ndarray, cameras: Sequence[str] | None = None,
             ) -> tuple[dict[str, np.ndarray], float, bool, dict[str, Any]]:
        """One control step. ``action``: (7 * arms,) in [-1, 1]. Returns ``(obs, reward, done, info)``;
        ``done`` is True at the horizon; ``info["success"]`` is the task's success check.
        ``cameras``: the images to render after this step (default: every camera of the env).
        Rendering reads the state and changes nothing, so skipping it leaves the episode as it is."""
        a = self._check_action(np.asarray(action, dtype=np.float64).reshape(-1))
        _, reward, _, info = self.raw.step(np.clip(a, -1.0, 1.0))
        # mj_step leaves the kinematics (body poses) one physics substep behind qpos; recompute
        # them so that images and proprio show exactly the recorded state (as a replay does).
        # mj_forward changes no state, so the trajectory is the same with or without it.
        self.raw.sim.forward()
        raw_obs = self.raw._get_observations(force_update=True)
        self._t += 1
        info = dict(info)
        info["success"] = self.success()
        return self._make_obs(raw_obs, cameras), float(reward), self._t >= self.horizon, info

    def _check_action(self, a: np.ndarray) -> np.ndarray:
        """``a`` (..., D) unchanged, or an error when D is not the env's action size."""
        if a.shape[-1] != self.raw.action_dim:
            raise LpsError(f"action has {a.shape[-1]} dims, {self.task}/{self.robot} takes {self.raw.action_dim}")
        return a

    def success(self) -> bool:
        return bool(self.raw._check_success())

    def get_state(self) -> np.ndarray:
        """(S,) float64: ``[time, qpos, qvel]`` of the MuJoCo sim."""
        return np.asarray(self.raw.sim.get_state().flatten(), dtype=np.float64)

    def set_state(self, state: np.ndarray) -> dict[str, np.ndarray]:
        """Load a flattened state (from :meth:`get_state`) and return the observation there."""
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        expected = 1 + self.raw.sim.model.nq + self.raw.sim.model.nv
        if state.shape[0] != expected:
            raise LpsError(
                f"state has {state.shape[0]} values, {self.task}/{self.robot} needs {expected} "
                "(1 + nq + nv): it was recorded with another robot or task"
            )
        self.raw.sim.set_state_from_flattened(state)
        self.raw.sim.forward()
        # robosuite caches observables; force them to read the new state
        raw_obs = self.raw._get_observations(force_update=True)
        return self._make_obs(raw_obs)

    def reset_to(self, state: np.ndarray, seed: int | None = None) -> dict[str, np.ndarray]:
        """Reset (with ``seed``, so that model-side placements match) and load ``state``."""
        self.reset(seed)
        return self.set_state(state)

    # ------------------------------------------------------------------ lookahead
    def _stateful_parts(self) -> list[Any]:
        """The Python objects whose attributes a step reads and writes besides the MuJoCo data:
        the robosuite env (its clock, ``done``, task bookkeeping such as PickPlace's
        ``objects_in_bins``), each robot, its composite and part controllers (goals, reference
        frames) and its gripper models (a gripper's ``current_action`` moves by a speed per step)."""
        parts: list[Any] = [self.raw]
        for robot in self.raw.robots:
            cc = robot.composite_controller
            parts += [robot, cc, *cc.part_controllers.values(), *robot.gripper.values()]
        return parts

    def snapshot(self) -> dict[str, Any]:
        """Everything a step depends on, to come back to with :meth:`restore`: MuJoCo's whole
        integration state (``mj_getState``: time, qpos, qvel, actuator activations, warm start,
        controls, applied forces, mocap) and copies of the plain values (arrays, numbers, flags)
        of :meth:`_stateful_parts`."""
        import copy

        m, d = self.raw.sim.model._model, self.raw.sim.data._data
        spec = self._mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(self._mujoco.mj_stateSize(m, spec))
        self._mujoco.mj_getState(m, d, physics, spec)
        plain = (np.ndarray, np.generic, int, float, bool, str, type(None))

        def keep(v: Any) -> bool:
            return isinstance(v, plain) or (isinstance(v, dict) and all(isinstance(x, plain) for x in v.values()))

        python = [{k: copy.deepcopy(v) for k, v in vars(o).items() if keep(v)} for o in self._stateful_parts()]
        return {"physics": physics, "python": python, "t": self._t}

    def restore(self, snap: dict[str, Any]) -> None:
        """Come back to a :meth:`snapshot` of this env: the episode goes on as if nothing had
        run since it was taken."""
        import copy

        m, d = self.raw.sim.model._model, self.raw.sim.data._data
        self._mujoco.mj_setState(m, d, snap["physics"], self._mujoco.mjtState.mjSTATE_INTEGRATION)
        self._mujoco.mj_forward(m, d)
        for o, attrs in zip(self._stateful_parts(), snap["python"]):
            for k, v in attrs.items():
                setattr(o, k, copy.deepcopy(v))
        self._t = snap["t"]
        self._raw_obs = self.raw._get_observations(force_update=True)

    def shaped_reward(self) -> float:
        """The task's own dense reward at the current state (robosuite's ``reward_shaping``:
        e.g. reaching, grasping, lifting and hovering stages for PickPlace; ``reward_scale``
        when solved), whatever ``reward_shaping`` the env was built with."""
        shaping = self.raw.reward_shaping
        self.raw.reward_shaping = True
        try:
            return float(self.raw.reward(None))
        finally:
            self.raw.reward_shaping = shaping

    def lookahead(self, actions: np.ndarray, cameras: Sequence[str] = ()) -> dict[str, Any]:
        """Execute ``actions`` ((h, 7 * arms)) from the current state, then come back to it
        (:meth:`snapshot` / :meth:`restore`): ``{success, steps, reward}``, whether the task
        succeeded within them, after how many actions (all of them if it did not) and the
        :meth:`shaped_reward` where they stopped. Without ``cameras`` nothing is rendered and the
        actions stop at the first success. With ``cameras`` every action is executed and
        ``frames`` holds ``{camera: (h, H, W, 3) uint8}``, the
        images seen after each action, as :meth:`step` renders them (after ``mj_forward``, which
        moves the tried physics at float rounding only: the same outcome to about 1e-9). The
        simulator's own foresight, for evaluation diagnostics: not something a robot has."""
        actions = self._check_action(np.asarray(actions, dtype=np.float64).reshape(len(actions), -1))
        self._check_cameras(cameras)  # before the state is touched
        snap = self.snapshot()
        try:
            success, steps, reward = False, 0, None
            frames: dict[str, list[np.ndarray]] = {c: [] for c in cameras}
            for i, a in enumerate(actions):
                self.raw.step(np.clip(a, -1.0, 1.0))
                if not success:
                    steps += 1
                    success = bool(self.success())
                stop = (success and not cameras) or i == len(actions) - 1
                if stop:  # read before the renders' mj_forward: the same reward with or without them
                    reward = self.shaped_reward()
                if cameras:
                    self.raw.sim.forward()  # the kinematics of the new state, as step() renders it
                for c in cameras:
                    frames[c].append(self.render(c))
                if stop:
                    break
            out = {"success": success, "steps": steps, "reward": self.shaped_reward() if reward is None else reward}
            if cameras:
                out["frames"] = {c: np.stack(v) for c, v in frames.items()}
            return out
        finally:
            self.restore(snap)

    def observe(self) -> dict[str, np.ndarray]:
        """The observation of the current state (without stepping; kinematics recomputed)."""
        self.raw.sim.forward()
        return self._make_obs(self.raw._get_observations(force_update=True))

    def render(self, camera: str) -> np.ndarray:
        """(H, W, 3) uint8, top-left origin (``mujoco.Renderer`` already flips OpenGL rows)."""
        if not self.cameras:
            raise LpsError("this env was made without cameras")
        if self._renderer is None or self._renderer_model is not self.raw.sim.model._model:
            self._make_renderer()  # the sim was rebuilt (reset_from_xml_string, e.g. by a wrapper)
        self._renderer.update_scene(self.raw.sim.data._data, camera=camera)
        if self.cull_geoms and not self._shadows:
            h, w = self.image_size
            cull_outside_view(self._renderer.scene, w / h)
        return self._renderer.render()

    def _check_cameras(self, cameras: Sequence[str] | None) -> None:
        if cameras is not None and not set(cameras) <= set(self.cameras):
            raise LpsError(f"camera {sorted(set(cameras) - set(self.cameras))[0]!r} is not rendered by this env "
                           f"(it renders {list(self.cameras)})")

    def _make_obs(self, raw_obs: dict[str, np.ndarray], cameras: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        self._check_cameras(cameras)
        obs = {f"image_{cam}": self.render(cam) for cam in (self.cameras if cameras is None else cameras)}
        obs["proprio"] = np.concatenate(
            [raw_obs[f"robot{i}_{k}"] for i in range(self.arms) for k in ("eef_pos", "eef_quat", "gripper_qpos")]
        ).astype(np.float32)
        self._raw_obs = raw_obs
        return obs

    @property
    def raw_obs(self) -> dict[str, np.ndarray]:
        """robosuite's own (low-dim) observation dict of the last step."""
        return self._raw_obs

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.raw.close()

    def __enter__(self) -> SimEnv:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def make_env(
    robot: str = "Panda",
    task: str = "Lift",
    cameras: Sequence[str] = DEFAULT_CAMERAS,
    image_size: int | tuple[int, int] = DEFAULT_IMAGE_SIZE,
    seed: int = 0,
    horizon: int | None = None,
    control_freq: int = DEFAULT_CONTROL_FREQ,
    gripper: str | None = None,
    cull_geoms: bool = True,
) -> SimEnv:
    """Build a :class:`SimEnv`. ``cameras=()`` skips rendering (low-dim only, ~5x faster).
    ``horizon`` defaults to the task's :data:`DEFAULT_HORIZON`. A bimanual task
    (:data:`BIMANUAL`) puts two ``robot`` arms in it. ``gripper``: a robosuite gripper class
    (e.g. ``Robotiq140Gripper``) on every arm instead of the robot's own (None).
    ``cull_geoms=False`` draws every geom of the scene on every render (the same images,
    slower: :func:`cull_outside_view`)."""
    check_task_robot(task, robot)
    horizon = DEFAULT_HORIZON[task] if horizon is None else int(horizon)
    return SimEnv(robot, task, cameras, image_size, seed, horizon, control_freq, gripper, cull_geoms)


def check_gripper(gripper: str | None) -> None:
    """Raise :class:`LpsError` listing robosuite's grippers when ``gripper`` is not one (None
    passes: the robot's own)."""
    if gripper is None:
        return
    from robosuite.models.grippers import GRIPPER_MAPPING

    valid = sorted(k for k in GRIPPER_MAPPING if k is not None)
    if gripper not in valid:
        raise LpsError(f"unknown gripper {gripper!r}: robosuite's grippers are {', '.join(valid)}")


def env_settings_from_spec(spec: Any) -> dict[str, Any]:
    """The :func:`make_env` settings recorded in a dataset's provenance (``spec.provenance["env"]``)."""
    env = (spec.provenance or {}).get("env")
    if not env:
        raise LpsError(
            f"dataset {spec.name!r} has no simulator settings (provenance.env): it was not collected "
            "or ingested from robosuite"
        )
    return env


def make_env_from_dataset(
    spec: Any,
    seed: int | None = None,
    cameras: Sequence[str] | None = None,
    image_size: int | tuple[int, int] | None = None,
    horizon: int | None = None,
) -> SimEnv:
    """An env with the settings a dataset was collected with (robot, task, gripper, control
    frequency, horizon, cameras, image size, seed); any argument given overrides the recorded one.

    The construction ``seed`` fixes model-level randomization (Lift draws its cube's size when
    the model is built): keep the recorded one to replay stored episodes exactly; another seed
    gives a slightly different scene, which is what an evaluation on new seeds wants."""
    s = env_settings_from_spec(spec)
    return make_env(
        robot=s["robot"],
        task=s["task"],
        cameras=s["cameras"] if cameras is None else cameras,
        image_size=tuple(s["image_size"]) if image_size is None else image_size,
        seed=int(s.get("seed", 0)) if seed is None else seed,
        horizon=s["horizon"] if horizon is None else horizon,
        control_freq=s["control_freq"],
        gripper=s.get("gripper"),  # absent from datasets made before it was recorded: the robot's own
    )


# ---------------------------------------------------------------------------- simulator processes
def serve_env(conn: Any, make: Callable[[], Any]) -> None:
    """A simulator process: builds its env with ``make()`` and serves the parent's requests
    ``("reset", seed) -> (obs, success)``, ``("run", actions (n, A), cameras per step) ->
    (obs of each step executed, success, done)`` (stops after the first success or the
    horizon), ``("make", make) -> cameras`` (its env closed and another built, in the same
    process) and ``("close",)``. An exception goes back as ``("error", traceback)``.

    This module imports neither torch nor robosuite at the top, so the spawned process loads
    only what ``make`` needs."""
    os.environ["OMP_NUM_THREADS"] = "1"
    env = None
    try:
        env = make()
        conn.send(("ready", list(env.cameras)))
        while True:
            msg = conn.recv()
            if msg[0] == "close":
                break
            if msg[0] == "reset":
                obs = env.reset(seed=msg[1])
                conn.send(("ok", (obs, bool(env.success()))))
            elif msg[0] == "run":
                out, success, done = [], False, False
                for a, cams in zip(msg[1], msg[2]):
                    obs, _, done, info = env.step(a, cameras=cams)
                    out.append(obs)
                    success = bool(info.get("success", env.success()))
                    if success or done:
                        break
                conn.send(("ok", (out, success, done)))
            elif msg[0] == "make":
                env.close()
                env = None
                env = msg[1]()
                conn.send(("ready", list(env.cameras)))
            else:
                raise ValueError(f"unknown request {msg[0]!r}")
    except (EOFError, KeyboardInterrupt):
        pass
    except BaseException:
        conn.send(("error", traceback.format_exc()))
    finally:
        if env is not None:
            env.close()
        conn.close()


def _same_make(a: Callable[[], Any], b: Callable[[], Any]) -> bool:
    """Whether two env builders build the same env: the same callable, or ``functools.partial``
    objects of the same function with equal arguments."""
    if a is b:
        return True
    if isinstance(a, functools.partial) and isinstance(b, functools.partial):
        try:
            return a.func is b.func and a.args == b.args and a.keywords == b.keywords
        except Exception:  # arguments without a usable ==
            return False
    return False


class EnvPool:
    """``n`` simulator processes (spawned), each with its own env built by ``make()`` (a
    picklable callable, e.g. a ``functools.partial`` of :func:`make_env_from_dataset`). The
    parent sends requests to env ``i`` and waits for the replies of several at once, so the
    envs step side by side while it works. :meth:`rebuild` gives the same processes other envs
    (a process start and its imports cost several seconds of CPU each; an env in a warm process
    about one)."""

    def __init__(self, make: Callable[[], Any], n: int):
        if n < 1:
            raise LpsError(f"an env pool needs at least one env, got {n}")
        ctx = mp.get_context("spawn")
        self.conns, self.procs = [], []
        self.make = make
        try:
            for _ in range(n):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=serve_env, args=(child, make), daemon=True)
                proc.start()
                child.close()
                self.conns.append(parent)
                self.procs.append(proc)
            cams = [self._reply(i) for i in range(n)]
        except BaseException:
            self.close()
            raise
        self.cameras: list[str] = cams[0]

    def __len__(self) -> int:
        return len(self.conns)

    def rebuild(self, make: Callable[[], Any]) -> None:
        """Every process's env replaced by ``make()`` (nothing done when ``make`` builds the
        env they have): the same envs as a new pool of ``make`` would have."""
        if _same_make(make, self.make):
            return
        for i in range(len(self)):
            self.send(i, "make", make)
        cams = [self._reply(i) for i in range(len(self))]
        self.make, self.cameras = make, cams[0]

    def send(self, i: int, *request: Any) -> None:
        self.conns[i].send(request)

    def _reply(self, i: int) -> Any:
        try:
            kind, payload = self.conns[i].recv()
        except EOFError:
            raise LpsError(f"simulator process {i} died (exit code {self.procs[i].exitcode})") from None
        if kind == "error":
            raise LpsError(f"simulator process {i} failed:\n{payload}")
        return payload

    def replies(self, waiting: Sequence[int]) -> list[tuple[int, Any]]:
        """Block until at least one of the envs ``waiting`` replied; ``(i, reply)`` of each that did."""
        ready = wait([self.conns[i] for i in waiting])
        return [(i, self._reply(i)) for i in waiting if self.conns[i] in ready]

    def close(self) -> None:
        for conn in self.conns:
            try:
                conn.send(("close",))
            except (OSError, ValueError):
                pass
        for proc in self.procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
                proc.join()
        for conn in self.conns:
            conn.close()
        self.conns, self.procs = [], []

    def __enter__(self) -> EnvPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
