"""Scripted experts for robosuite tasks, with the variety of human teleoperation.

An expert reads privileged state from the simulator (object poses, the gripper site) and emits
the same 7-dim OSC_POSE delta action a teleoperator would (see :mod:`lpsdata.sim`; 14-dim for
the bimanual Transport, in each robot's own base frame). Every
episode draws its own *style* from the expert's generator: approach via-points off the straight
line, speed limits and gains, hover and lift heights, grasp yaw choice, pauses at phase
boundaries, and small Gaussian action noise. Demos of one task therefore differ in path and
timing like human demos do (a policy trained on them sees several modes), while staying
successful.

Experts:

=============  ==================================  ========================================
task           robots                              phases
=============  ==================================  ========================================
Lift           Panda, IIWA, UR5e, Kinova3          approach, descend, close, lift
PickPlaceCan   Panda, IIWA, UR5e*, Kinova3*        approach, descend, close, lift, carry,
                                                   lower, release, retreat
Square         Panda, IIWA, UR5e*, Kinova3*        approach the handle, descend, close, lift,
                                                   carry over the peg turning the nut square
                                                   to it (closed loop on the nut), lower,
                                                   release, retreat
Transport      Panda, IIWA*, UR5e*, Kinova3*       arm 0: lid off the start bin, hammer out
               (both arms)                         of it, held out over the gap; arm 1: trash
                                                   into the trash bin, takes the hammer, into
                                                   the target bin (the arms wait for each
                                                   other at the hand-over; grasps checked
                                                   by contact, a miss grasped again)
=============  ==================================  ========================================

(Square: ``NutAssemblySquare``; Transport: ``TwoArmTransport``, 14-D action, one expert per
arm.) * with a gripper other than the robot's own (:data:`EXPERT_GRIPPERS`): for Can and
Square the Robotiq 140, as UR5e's and Kinova3's own Robotiq 85 stops with the fingertips
~5.6 cm apart in robosuite 1.5.2 (its linkage collides with itself), wider than the 5 cm can
and the nut's 3.2 cm handle; for Transport the Panda gripper, which closes on the hammer's
handle on the bin's floor.

Grippers (:data:`GRIPPERS`, by robosuite gripper class): Panda's parallel jaw grasps the cube
across two faces; the Robotiq 85 (UR5e, Kinova3) slips on faces and holds the cube across its
diagonal (45° yaw) a little below its centre; the Robotiq 140 (IIWA) grasps across faces like
Panda.

Usage::

    expert = make_expert(env, rng=np.random.default_rng(seed))
    obs = env.reset(seed)
    expert.reset()
    while not expert.done:
        obs, r, done, info = env.step(expert.act())
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lpsdata.errors import LpsError
from lpsdata.sim import SimEnv

EXPERT_TASKS = {
    "Lift": ("Panda", "IIWA", "UR5e", "Kinova3"),
    "PickPlaceCan": ("Panda", "IIWA", "UR5e", "Kinova3"),
    "NutAssemblySquare": ("Panda", "IIWA", "UR5e", "Kinova3"),
    # Both arms the same robot. IIWA, UR5e and Kinova3 grasp with the Panda gripper
    # (EXPERT_GRIPPERS); Kinova3 turns its wrist's camera housing away from the start bin's
    # walls (TwoArmTransportExpert.WRIST_LOBES) and leans its hands out at the hand-over
    # (HANDOVER_TILT), which is beyond its reach with the hand pointing down.
    "TwoArmTransport": ("Panda", "IIWA", "UR5e", "Kinova3"),
}

EXPERT_GRIPPERS = {
    # The Robotiq 85 (UR5e's and Kinova3's own gripper) stops with its fingertips ~5.6 cm apart
    # in robosuite 1.5.2 (its linkage collides with itself): wider than the 5 cm can, and it
    # cannot close on the nut's 3.2 cm handle. These experts grasp with the Robotiq 140 (IIWA's
    # gripper) on those arms; the store records the gripper (provenance.env.gripper).
    ("PickPlaceCan", "UR5e"): "Robotiq140Gripper",
    ("PickPlaceCan", "Kinova3"): "Robotiq140Gripper",
    ("NutAssemblySquare", "UR5e"): "Robotiq140Gripper",
    ("NutAssemblySquare", "Kinova3"): "Robotiq140Gripper",
    # Transport's hammer handle lies on the start bin's floor: the Robotiq 140 (IIWA's own) and
    # the Robotiq 85 reach the floor with their fingertips before their pads are low enough to
    # close around the 3 cm handle (open, the Robotiq 140's fingertips stand 7 cm to each side
    # of the grip site with their pads 3 cm above it; IIWA's hand stopped 3 cm above the handle's
    # axis). IIWA, UR5e and Kinova3 arms grasp with the Panda gripper.
    ("TwoArmTransport", "IIWA"): "PandaGripper",
    ("TwoArmTransport", "UR5e"): "PandaGripper",
    ("TwoArmTransport", "Kinova3"): "PandaGripper",
}
"""The gripper an expert of (task, robot) needs where it is not the robot's own."""


def expert_gripper(task: str, robot: str) -> str | None:
    """The gripper :func:`lpsdata.sim.make_env` must put on ``robot`` for ``task``'s expert
    (None: the robot's own)."""
    return EXPERT_GRIPPERS.get((task, robot))


@dataclass(frozen=True)
class GripperProfile:
    """How a gripper grasps: yaw offset from the object's faces, grasp height below the
    object's centre, and the fewest closing steps that hold."""

    yaw_offset: float
    grasp_dz: float
    close_steps: int
    handle_dz: float = 0.008  # grasp height above a flat handle's centre (NutAssemblySquare)


GRIPPERS = {  # by robosuite gripper class (Panda's own, IIWA's own, UR5e's and Kinova3's own)
    "PandaGripper": GripperProfile(yaw_offset=0.0, grasp_dz=-0.003, close_steps=12),
    "Robotiq140Gripper": GripperProfile(yaw_offset=0.0, grasp_dz=-0.008, close_steps=18),
    "Robotiq85Gripper": GripperProfile(yaw_offset=np.pi / 4, grasp_dz=-0.018, close_steps=22),
}


def _wrap(a: float, period: float) -> float:
    """Wrap an angle to [-period/2, period/2)."""
    return (a + period / 2) % period - period / 2


def _yaw_of_quat_wxyz(q: np.ndarray) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _axis_angle(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> axis * angle (3,)."""
    cos = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-6:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = np.linalg.norm(v)
    if s < 1e-9:  # angle ~ pi: take the axis from the symmetric part
        w, V = np.linalg.eigh((R + R.T) / 2)
        return V[:, np.argmax(w)] * angle
    return v / s * angle


def _down_frame(yaw: float) -> np.ndarray:
    """Gripper frame pointing down (site z = -world z) with its x axis at ``yaw``."""
    x = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([x, np.cross(z, x), z], axis=1)


class Expert:
    """Base: waypoint following with a per-episode style. Subclasses build ``self.plan``."""

    def __init__(self, env: SimEnv, rng: np.random.Generator | None = None):
        if env.robot not in EXPERT_TASKS.get(env.task, ()):
            raise LpsError(
                f"no scripted expert for {env.task}/{env.robot}: experts exist for "
                + "; ".join(f"{t}: {', '.join(r)}" for t, r in EXPERT_TASKS.items())
            )
        need = expert_gripper(env.task, env.robot)
        if need is not None and env.gripper != need:
            raise LpsError(
                f"the {env.task} expert on {env.robot} grasps with {need}, this env has {env.gripper}: "
                f"make_env(..., gripper={need!r}) (collection does it)"
            )
        if env.gripper not in GRIPPERS:
            raise LpsError(f"no expert grasps with {env.gripper} (grippers with one: {', '.join(GRIPPERS)})")
        self.env = env
        self.rng = rng if rng is not None else np.random.default_rng()
        self.grip = GRIPPERS[env.gripper]
        self.done = False
        self.arm = 0  # which robot of the env this expert drives (bimanual tasks: one expert per arm)
        self.base_rot: np.ndarray | None = None  # world -> that robot's base frame, when it is turned

    # ---------------------------------------------------------------- sim reads
    @property
    def sim(self):
        return self.env.raw.sim

    def eef_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.env.raw.robots[self.arm].eef_site_id["right"]])

    def eef_rot(self) -> np.ndarray:
        return np.array(self.sim.data.site_xmat[self.env.raw.robots[self.arm].eef_site_id["right"]]).reshape(3, 3)

    def eef_yaw(self) -> float:
        x = self.eef_rot()[:, 0]
        return float(np.arctan2(x[1], x[0]))

    def wrist(self) -> tuple[float, float, float, float]:
        """The arm's last joint, which turns the hand about its axis: its position, lower and
        upper limit (±inf for a joint without limits: Kinova3's turns on, its range reads
        (0, 0)), and the world z of its axis (radians of hand yaw per radian of the joint while
        the hand points down)."""
        robot = self.env.raw.robots[self.arm]
        j = robot._ref_joint_indexes[-1]
        lo, hi = self.sim.model.jnt_range[j] if self.sim.model.jnt_limited[j] else (-np.inf, np.inf)
        return (float(self.sim.data.qpos[robot._ref_joint_pos_indexes[-1]]), float(lo), float(hi),
                float(self.sim.data.xaxis[j][2]))

    def holding(self, obj) -> bool:
        """Both finger pads touch ``obj`` (a robosuite object model): a grasp, not fingers
        closed beside it."""
        return bool(self.env.raw._check_grasp(self.env.raw.robots[self.arm].gripper["right"], obj))

    # ---------------------------------------------------------------- style
    PACE = (0.45, 1.0)
    """The range the hand's pace (``speed``: max |action| on position dims) is drawn from."""

    def draw_style(self) -> None:
        r = self.rng
        self.speed = r.uniform(*self.PACE)
        self.kp = r.uniform(10.0, 22.0)  # action per metre of error
        self.kr = r.uniform(2.0, 4.0)  # action per radian of error
        self.noise = r.uniform(0.01, 0.08)  # std of action noise on arm dims
        self.pause_prob = r.uniform(0.0, 0.5)

    def pause(self) -> int:
        return int(self.rng.integers(2, 10)) if self.rng.random() < self.pause_prob else 0

    def via_point(self, start: np.ndarray, goal: np.ndarray) -> list[np.ndarray]:
        """Zero or one via-point off the straight line (a human's curved approach)."""
        if self.rng.random() < 0.35:
            return []
        f = self.rng.uniform(0.3, 0.7)
        p = start + f * (goal - start)
        p[:2] += self.rng.normal(0, 0.06, 2)
        p[2] = max(p[2], goal[2]) + self.rng.uniform(0.0, 0.08)
        return [p]

    # ---------------------------------------------------------------- control
    def track(self, target: np.ndarray, yaw: float, gripper: float, tol: float,
              tilt: float = 0.0) -> tuple[np.ndarray, bool]:
        err = target - self.eef_pos()
        a = np.zeros(7)
        a[:3] = np.clip(err * self.kp, -self.speed, self.speed)
        frame = self.tilted_frame(yaw, target, tilt) if tilt else _down_frame(yaw)
        rot_err = _axis_angle(frame @ self.eef_rot().T)
        a[3:6] = np.clip(rot_err * self.kr, -1.0, 1.0)
        a[6] = gripper
        reached = bool(np.linalg.norm(err) < tol and np.linalg.norm(rot_err) < 0.15)
        if self.base_rot is not None:  # OSC takes its deltas in the robot's base frame
            a[:3], a[3:6] = self.base_rot.T @ a[:3], self.base_rot.T @ a[3:6]
        return a, reached

    def tilted_frame(self, yaw: float, target: np.ndarray, tilt: float) -> np.ndarray:
        """:func:`_down_frame` turned by ``tilt`` radians about its closing axis (x), the
        fingers pointing down and out, away from the robot's base (horizontally towards
        ``target``): the wrist stays that much nearer the shoulder, for a target at the edge of
        the arm's reach."""
        root = self.sim.model.body_name2id(self.env.raw.robots[self.arm].robot_model.root_body)
        out = np.asarray(target, dtype=float)[:2] - self.sim.data.body_xpos[root][:2]
        u = np.r_[out / max(float(np.linalg.norm(out)), 1e-9), 0.0]
        x, y, z = _down_frame(yaw).T
        phi = -tilt if y @ u >= 0 else tilt  # z' = z cos(phi) - y sin(phi) leans towards +u
        c, s = np.cos(phi), np.sin(phi)
        return np.stack([x, y * c + z * s, z * c - y * s], axis=1)

    def act(self) -> np.ndarray:
        """The next action (7,) in [-1, 1]."""
        self.quiet = False
        a = self.step_plan()
        noise = self.rng.normal(0, self.noise, 6)  # drawn every step: the stream does not depend on phases
        if not self.quiet:
            a[:6] += noise
        return np.clip(a, -1.0, 1.0)

    def step_plan(self) -> np.ndarray:
        raise NotImplementedError

    def reset(self) -> None:
        raise NotImplementedError


class _Phased(Expert):
    """Experts as a list of phases; each phase is (kind, params) and ends by reaching its
    target, by a step count, or by the task's success. A move with ``until`` (a callable) ends
    when it returns True instead (waiting for the other arm); a phase's ``then`` (a callable)
    runs when the phase ends. A phase with ``check`` (a callable, e.g. "the fingers hold the
    object") that fails when the phase ends goes back to the phase labelled ``retry`` instead,
    calling ``on_retry`` first, at most ``retries`` times (default 2); ``then`` runs only once
    the check passes or the retries are spent."""

    def reset(self) -> None:
        self.draw_style()
        self.done = False
        self.phases: list[dict] = self.build()
        self.i = 0
        self.steps_in_phase = 0
        self.success_steps = 0
        self.hold = int(self.rng.integers(2, 8))  # steps kept after success (demos end a bit after)

    def build(self) -> list[dict]:
        raise NotImplementedError

    def step_plan(self) -> np.ndarray:
        if self.env.success():
            self.success_steps += 1
        if self.i < len(self.phases) and self.success_steps >= self.hold and self.phases[self.i].get("end_on_success", False):
            self.done = True
        while True:
            ph = self.phases[min(self.i, len(self.phases) - 1)]
            if self.i >= len(self.phases):
                self.done = True
                return self._hold(ph)
            kind = ph["kind"]
            if kind == "pause":
                if self.steps_in_phase < ph["steps"]:
                    self.steps_in_phase += 1
                    return self._hold(ph)
            elif kind == "gripper":
                if self.steps_in_phase < ph["steps"]:
                    self.steps_in_phase += 1
                    a, _ = self.track(ph["target"](), self._yaw(ph), ph["gripper"], 1.0, self._tilt(ph))
                    self.quiet = True  # no hand tremor while the fingers close
                    return a
            else:  # move
                a, reached = self.track(ph["target"](), self._yaw(ph), ph["gripper"], ph["tol"], self._tilt(ph))
                if "until" in ph:  # a wait: ends on its condition (another arm's progress), not on arrival
                    reached = ph["until"]()
                if "slow" in ph:  # a gentler hand (carrying what a jerk would shake loose)
                    a[:6] *= ph["slow"]
                limit = ph.get("max_steps", 80)
                if not reached and self.steps_in_phase < limit:
                    self.steps_in_phase += 1
                    return a
            if "check" in ph and ph.get("tries", 0) < ph.get("retries", 2) and not ph["check"]():
                ph["tries"] = ph.get("tries", 0) + 1  # missed: back to an earlier phase, once more
                if "on_retry" in ph:
                    ph["on_retry"]()
                self.i = next(j for j, p in enumerate(self.phases) if p.get("label") == ph["retry"])
                self.steps_in_phase = 0
                continue
            if "then" in ph:  # tell the other arm this phase is over
                ph["then"]()
            self.i += 1
            self.steps_in_phase = 0

    @staticmethod
    def _yaw(ph: dict) -> float:
        """A phase's gripper yaw: a number, or a function of the current state (closed loop)."""
        return ph["yaw"]() if callable(ph["yaw"]) else ph["yaw"]

    @staticmethod
    def _tilt(ph: dict) -> float:
        """A phase's lean of the hand (:meth:`Expert.tilted_frame`; 0: pointing down), a number
        or a function of the current state."""
        tilt = ph.get("tilt", 0.0)
        return tilt() if callable(tilt) else tilt

    def _hold(self, ph: dict) -> np.ndarray:
        a = np.zeros(7)
        a[6] = ph.get("gripper", -1.0)
        return a

    # phase constructors
    @staticmethod
    def move(target, yaw, gripper, tol=0.01, **kw) -> dict:
        return {"kind": "move", "target": target if callable(target) else (lambda t=np.array(target): t),
                "yaw": yaw, "gripper": gripper, "tol": tol, **kw}

    def pause_phase(self, gripper: float) -> list[dict]:
        n = self.pause()
        return [{"kind": "pause", "steps": n, "gripper": gripper}] if n else []

    def approach_and_grasp(self, hover: np.ndarray, grasp: np.ndarray, yaw: float,
                           extra_close: tuple[int, int] = (0, 8)) -> list[dict]:
        """To ``hover`` above the object (by a random via-point at times), a pause at times, down
        to ``grasp`` and the gripper closed there for ``close_steps`` plus a number of steps drawn
        from ``extra_close``."""
        phases = [self.move(p, yaw, -1.0, tol=0.03) for p in self.via_point(self.eef_pos(), hover)]
        phases += [self.move(hover, yaw, -1.0, tol=0.015)]
        phases += self.pause_phase(-1.0)
        phases += [self.move(grasp, yaw, -1.0, tol=0.006, max_steps=60)]
        phases += [{"kind": "gripper", "steps": self.grip.close_steps + int(self.rng.integers(*extra_close)),
                    "target": lambda g=grasp: g, "yaw": yaw, "gripper": 1.0}]
        return phases

    def grasp_yaw(self, obj_yaw: float, period: float) -> float:
        """Gripper yaw that aligns with the object's faces (mod ``period``) plus the gripper's
        offset, nearest to the current yaw, with a little human imprecision."""
        cur = self.eef_yaw()
        target = obj_yaw + self.grip.yaw_offset
        return cur + _wrap(target - cur, period) + self.rng.normal(0, np.deg2rad(3))


class LiftExpert(_Phased):
    """Lift the cube: approach above it, descend, close, lift until the task succeeds."""

    def build(self) -> list[dict]:
        env, r = self.env.raw, self.rng
        cube = np.array(self.sim.data.body_xpos[env.cube_body_id])
        cube_yaw = _yaw_of_quat_wxyz(np.array(self.sim.data.body_xquat[env.cube_body_id]))
        yaw = self.grasp_yaw(cube_yaw, np.pi / 2)
        offset = np.r_[r.normal(0, 0.003, 2), 0.0]
        hover = cube + offset + np.r_[0, 0, r.uniform(0.04, 0.12)]
        grasp = cube + offset + np.r_[0, 0, self.grip.grasp_dz + r.uniform(-0.003, 0.003)]
        lift = grasp + np.r_[r.normal(0, 0.02, 2), r.uniform(0.12, 0.2)]
        phases = self.approach_and_grasp(hover, grasp, yaw)
        phases += self.pause_phase(1.0)
        phases += [self.move(lift, yaw, 1.0, tol=0.01, max_steps=120, end_on_success=True)]
        phases += [{"kind": "pause", "steps": 30, "gripper": 1.0, "end_on_success": True}]
        return phases


class PickPlaceCanExpert(_Phased):
    """Pick the can from the left bin and drop it into its compartment of the right bin."""

    def build(self) -> list[dict]:
        env, r = self.env.raw, self.rng
        can_name = env.objects[env.object_id].name
        can = np.array(self.sim.data.body_xpos[env.obj_body_id[can_name]])
        target = np.array(env.target_bin_placements[env.object_id])
        yaw = self.eef_yaw() + r.normal(0, np.deg2rad(15))  # the can is round: any yaw holds
        offset = np.r_[r.normal(0, 0.003, 2), 0.0]
        hover = can + offset + np.r_[0, 0, r.uniform(0.06, 0.12)]
        grasp = can + offset + np.r_[0, 0, self.grip.grasp_dz * 0.5 + r.uniform(-0.005, 0.005)]
        carry_z = env.bin2_pos[2] + r.uniform(0.2, 0.28)
        lifted = np.r_[grasp[:2], carry_z]
        # Aim between the compartment's centre and the bin's centre: the outer corners are at
        # the edge of the arms' reach, and success only needs the can inside the compartment.
        bin_center = np.asarray(env.bin2_pos[:2], float)
        aim = target[:2] + r.uniform(0.3, 0.5) * (bin_center - target[:2]) + r.normal(0, 0.006, 2)
        above = np.r_[aim, carry_z]
        lower = np.r_[aim, env.bin2_pos[2] + r.uniform(0.13, 0.17)]
        rise = r.uniform(0.1, 0.16)
        retreat_at: list[np.ndarray] = []

        def retreat() -> np.ndarray:
            # straight up from wherever the hand let go (the success check needs it away from the can)
            if not retreat_at:
                retreat_at.append(self.eef_pos() + np.r_[0, 0, rise])
            return retreat_at[0]

        phases = self.approach_and_grasp(hover, grasp, yaw)
        phases += [self.move(lifted, yaw, 1.0, tol=0.03, max_steps=80)]
        phases += [self.move(p, yaw, 1.0, tol=0.04) for p in self.via_point(lifted, above)]
        phases += [self.move(above, yaw, 1.0, tol=0.015, max_steps=100)]
        phases += self.pause_phase(1.0)
        phases += [self.move(lower, yaw, 1.0, tol=0.015, max_steps=60)]
        phases += [{"kind": "gripper", "steps": int(r.integers(6, 12)),
                    "target": lambda g=lower: g, "yaw": yaw, "gripper": -1.0}]
        phases += [self.move(retreat, yaw, -1.0, tol=0.02, max_steps=60, end_on_success=True)]
        phases += [{"kind": "pause", "steps": 20, "gripper": -1.0, "end_on_success": True}]
        return phases


class NutAssemblySquareExpert(_Phased):
    """Pick the square nut by its handle, carry it over the square peg turned so that its hole
    lines up with the peg (a quarter-turn symmetry), lower it down the peg, let go, back off.

    The fingers close across the handle's width (the gripper's closing axis along the nut's y
    axis). Over the peg the hand is steered by the nut's own position and yaw (closed loop), as a
    teleoperator watches the nut, not the hand."""

    HANDLE_PERIOD = np.pi  # the handle is held across its width, either way round

    # Kinova3's hand reaches x ~0.18 m at the carry's height (the peg stands at 0.23): with the
    # handle to a side, the hand is beside the nut and stalls 4 cm short of the peg (1 of 4
    # episodes placed it); with the handle pointing back the hand is 6 cm behind the nut.
    HANDLE_BACK = ("Kinova3",)
    # The nut swings in the Robotiq 140's grasp during the pause over the peg (UR5e, episode 31:
    # 1.2 cm in 7 steps) and then rests on the peg's top: these arms line the nut up again over
    # the peg, position and turn, before they lower it (50 episodes: IIWA 43 -> 47, UR5e
    # 43 -> 45, Kinova3 41 -> 49).
    REALIGN = ("IIWA", "UR5e", "Kinova3")

    def handle_yaws(self) -> tuple[float, ...]:
        """The nut yaws the carry may turn it to: its handle pointing back at the robot, or to a
        side (the smallest turn is taken); only back for the short-reach arms of
        :attr:`HANDLE_BACK`."""
        if self.env.robot in self.HANDLE_BACK:
            return (np.pi,)
        return (np.pi / 2, np.pi, -np.pi / 2)

    def nut(self) -> tuple[np.ndarray, float]:
        env = self.env.raw
        body = env.obj_body_id[env.nuts[env.nut_id].name]
        return np.array(self.sim.data.body_xpos[body]), _yaw_of_quat_wxyz(np.array(self.sim.data.body_xquat[body]))

    def build(self) -> list[dict]:
        env, r = self.env.raw, self.rng
        site = env.object_site_ids[env.nut_id]
        _, nut_yaw = self.nut()
        yaw = self.grasp_yaw(nut_yaw + np.pi / 2, self.HANDLE_PERIOD)
        # the handle is 2 cm thick and lies on the table: hold it a little above its centre
        offset = np.r_[r.normal(0, 0.002, 2), self.grip.handle_dz + r.uniform(-0.002, 0.002)]
        hover_dz = r.uniform(0.05, 0.12)

        # The nut is placed a little above the table and settles during the first steps: the
        # hand follows the handle where it is now.
        out = r.uniform(0.006, 0.014)  # towards the handle's end: the fingers clear the ring

        def handle(dz: float = 0.0):
            def target() -> np.ndarray:
                _, ny = self.nut()
                return (np.array(self.sim.data.site_xpos[site]) + offset
                        + np.r_[out * np.cos(ny), out * np.sin(ny), dz])
            return target

        held: list[np.ndarray] = []

        def grasp() -> np.ndarray:
            if not held:  # fixed once the fingers start closing
                held.append(handle()())
            return held[0]

        peg = np.array(self.sim.data.body_xpos[env.peg1_body_id])
        table_z = float(env.table_offset[2])
        carry_dz = r.uniform(0.17, 0.22)  # nut above the table: clears the peg's top (+0.13)
        above_dz = r.uniform(0.16, 0.19)
        release_dz = r.uniform(0.035, 0.05)  # let go once the nut is low on the peg
        aim = r.normal(0, 0.002, 2)

        def nut_goal(dz: float):
            # the hand target that brings the nut's centre to (peg + aim, table + dz)
            def target() -> np.ndarray:
                pos, _ = self.nut()
                goal = np.r_[peg[:2] + aim, table_z + dz]
                return self.eef_pos() + (goal - pos)
            return target

        def square_turn() -> float:
            # The nut's turn to square with the peg, its handle pointing back or sideways: with
            # the handle on the far side the hand would have to reach past the peg, at the edge
            # of the arms' workspace.
            _, ny = self.nut()
            return min((_wrap(c - ny, 2 * np.pi) for c in self.handle_yaws()), key=abs)

        def square_yaw() -> float:
            return self.eef_yaw() + square_turn()

        def lifted() -> np.ndarray:
            return np.r_[grasp()[:2], table_z + carry_dz + offset[2]]
        retreat_at: list[np.ndarray] = []
        rise = r.uniform(0.08, 0.14)

        def retreat() -> np.ndarray:
            if not retreat_at:
                retreat_at.append(self.eef_pos() + np.r_[0, 0, rise])
            return retreat_at[0]

        start = self.eef_pos()
        hover0 = handle(hover_dz)()
        phases = [self.move(p, yaw, -1.0, tol=0.03) for p in self.via_point(start, hover0)]
        phases += [self.move(handle(hover_dz), yaw, -1.0, tol=0.015)]
        phases += self.pause_phase(-1.0)
        phases += [self.move(handle(), yaw, -1.0, tol=0.005, max_steps=60)]
        phases += [{"kind": "gripper", "steps": self.grip.close_steps + int(r.integers(0, 8)),
                    "target": grasp, "yaw": yaw, "gripper": 1.0}]
        phases += [self.move(lifted, yaw, 1.0, tol=0.03, max_steps=60)]
        phases += [self.move(nut_goal(carry_dz), square_yaw, 1.0, tol=0.02, max_steps=120)]
        phases += [self.move(nut_goal(above_dz), square_yaw, 1.0, tol=0.004, max_steps=80)]
        phases += self.pause_phase(1.0)
        if self.env.robot in self.REALIGN:
            def aligned() -> bool:  # over the peg (3 mm) and square to it (0.03 rad)
                pos, _ = self.nut()
                return bool(np.linalg.norm(pos[:2] - (peg[:2] + aim)) < 0.003 and abs(square_turn()) < 0.03)
            phases += [self.move(nut_goal(above_dz), square_yaw, 1.0, tol=0.004, max_steps=60, until=aligned)]
        phases += [self.move(nut_goal(release_dz), square_yaw, 1.0, tol=0.006, max_steps=60)]
        # open fully before backing off: half-open fingers drag the nut back up the peg
        phases += [{"kind": "gripper", "steps": int(r.integers(12, 18)), "target": lambda: self.eef_pos(),
                    "yaw": lambda: self.eef_yaw(), "gripper": -1.0}]
        phases += [self.move(retreat, lambda: self.eef_yaw(), -1.0, tol=0.02, max_steps=60, end_on_success=True)]
        phases += [{"kind": "pause", "steps": 20, "gripper": -1.0, "end_on_success": True}]
        return phases


class _TransportArm(_Phased):
    """One arm of :class:`TwoArmTransportExpert`: a phase list of its own (built by the owner),
    reading robot ``arm``'s gripper site and acting in that robot's base frame (the two robots
    are turned ±90° about z, facing each other)."""

    def __init__(self, owner: TwoArmTransportExpert, arm: int, rng: np.random.Generator):
        super().__init__(owner.env, rng)
        self.owner, self.arm = owner, arm
        root = self.sim.model.body_name2id(self.env.raw.robots[arm].robot_model.root_body)
        self.base_rot = np.array(self.sim.data.body_xmat[root]).reshape(3, 3)
        self.base_pos = np.array(self.sim.data.body_xpos[root])

    def azimuth(self, p: np.ndarray) -> float:
        """Direction of ``p`` seen from above the robot's base (the first joint turns the arm to it)."""
        return float(np.arctan2(p[1] - self.base_pos[1], p[0] - self.base_pos[0]))

    def wrist_after(self, dyaw: float, daz: float) -> float:
        """The last joint's position after the hand's yaw turns by ``dyaw`` while the arm swings
        by ``daz`` about its base (the first and last joints both turn the hand about the vertical)."""
        q, _, _, axis_z = self.wrist()
        return q + (dyaw - daz) / axis_z

    def wrist_margin(self, *qs: float) -> float:
        """How far the last joint stays from its limits over the positions ``qs``."""
        _, lo, hi, _ = self.wrist()
        return min(min(q - lo, hi - q) for q in qs)

    def draw_style(self) -> None:  # one operator's style for both hands
        for k in ("speed", "kp", "kr", "noise", "pause_prob"):
            setattr(self, k, getattr(self.owner, k))

    def build(self) -> list[dict]:
        return self.owner.build_arm(self)


class TwoArmTransportExpert(Expert):
    """TwoArmTransport with two opposed arms. Arm 0 (beside the start bin) lifts the lid off the
    start bin and puts it down on its table, picks the hammer by the end of its handle, and
    holds it out over the gap between the tables, handle along the gap, head first. Arm 1
    meanwhile takes the trash cube out of the target bin and drops it into the trash bin, then
    waits above the hand-over point; once the hammer is held out it grasps the handle next to
    the head, arm 0 lets go and backs off, and arm 1 lowers the hammer into the target bin
    (turned diagonal to it) and lets go. Success is robosuite's own check: the hammer touches
    the target bin's floor and the trash the trash bin's floor.

    The arms run their own phase lists at once and wait for each other at the hand-over (the
    ``flags`` they set). Both follow one style (speed, gains, noise, pauses), drawn per episode;
    grasp points along the handle, heights, the hand-over point and the via-points are drawn
    per episode as well.

    Both hammer grasps are checked by contact (both finger pads on the hammer, robosuite's own
    grasp test): a miss opens the hand and grasps again from above the handle, and arm 1 tells
    arm 0 to let go only once it holds the handle. Arm 0 chooses which way round it grasps the
    handle, the heading it holds it out at (within 0.4 rad of +y) and the direction it turns it
    there so that its wrist's last joint stays clear of its limits (the hammer lies head towards
    either arm: the turn is up to 180°); arm 1 carries the hammer at 60% of the pace.

    On the robots of :attr:`BRISK` the operator works at the brisk end of the style: the hand's
    pace drawn from 0.75-1.0 instead of 0.45-1.0 and half as many pauses."""

    BRISK = ("IIWA", "Kinova3")
    """Robots slower than the Panda under the same controller (Lift 76 against 64 steps on
    average, Square 277 against 208): at the Panda's pace the IIWA ran out of the 700 steps in
    2 of its first 2 episodes, arm 1 still carrying the hammer to the target bin; Kinova3 in 1
    of its first 6 (the others 503-689 steps)."""
    BRISK_PACE = (0.75, 1.0)
    HANDOVER_TILT = {"Kinova3": 0.5}
    """Robots whose hands lean out (radians, :meth:`Expert.tilted_frame`) at the hand-over:
    with the hand pointing straight down, Kinova3's wrist centre would have to be 0.81 m from
    its shoulder, beyond the 0.735 m its upper arm and forearm span (the hand-over is 0.75-0.8 m
    from each base, 11 cm below the shoulder; the wrist centre stands 26 cm above the grip
    site): arm 0 stopped 5 cm short of it and arm 1's wrist reached its bend limit (0 of 2
    episodes). Leaning 0.5 rad brings the wrist centre to 0.69 m. The lean turns the handle
    with the hand (about the closing axis): arm 0 leans in over the last 25 cm of the
    presentation, as a sudden lean (with the turn to the heading) swung the hammer down out of
    the pads; at 0.75 rad the handle rose past 45° and arm 1 knocked it out (2 of 19)."""
    WRIST_LOBES = {"Kinova3": (0.087, -np.pi / 2, 0.8)}
    """Wrists that stand out to one side below the start bin's walls (15 cm) while the hand
    grasps the hammer's handle on its floor: (reach from the grip site's vertical, direction in
    the hand's frame, half-width of the lobe). Kinova3's Bracelet_Link (the camera housing)
    stands out 8.5-8.7 cm towards the hand's -y over about ±0.8 rad, from 9.2 cm above the grip
    site, 3.5 cm elsewhere (its collision mesh); turned towards a nearby wall it meets the wall
    2.4 cm above the grasp height and the grasp misses."""

    def draw_style(self) -> None:
        super().draw_style()  # the same draws whatever the robot: the episode's stream is unchanged
        if self.env.robot in self.BRISK:  # the drawn pace's place in PACE, carried over to BRISK_PACE
            (lo, hi), (blo, bhi) = Expert.PACE, self.BRISK_PACE
            self.speed = blo + (self.speed - lo) * (bhi - blo) / (hi - lo)
            self.pause_prob *= 0.5

    def reset(self) -> None:
        self.draw_style()
        self.done = False
        self.flags: dict[str, bool] = {"presented": False, "taken": False, "clear": False}
        r = self.rng
        raw = self.env.raw
        self.table_z = float(raw.table_offsets[0][2])
        # Grasp points along the handle, from the hammer's centre towards the head: arm 0 holds
        # the far end, arm 1 the part next to the head, near the centre of mass (5.9 cm towards
        # the head), 11-14 cm apart (a Panda palm is 6.4 cm thick along the handle). The fingers'
        # pads hold no torque about their closing axis, so the hammer hangs ~20° head-down from
        # arm 0's hand. The hand-over point is 3 cm from midway between the robots towards
        # arm 1 (each base is 0.81 m from midway, the edge of a Panda's reach at this height):
        # arm 1 grasps there and then carries, and at midway it was stretched out, its elbow
        # at its limit, where the operational-space controller cannot bring the hand back
        # towards the base (5 of 10 failures in 50 episodes); arm 0 only holds and lets go.
        # The handle is held out heading +y (towards arm 1), turned up to 0.4 rad off that where
        # the wrist's last joint would otherwise reach its limit (see plan_presentation).
        self.s0, self.s1 = r.uniform(-0.08, -0.065), r.uniform(0.045, 0.06)
        self.mid = np.array([r.uniform(-0.03, 0.05), r.normal(0.03, 0.01), self.table_z + r.uniform(0.24, 0.3)])
        self.heading = np.pi / 2
        self.arms = [_TransportArm(self, i, np.random.default_rng(r.integers(2**63, size=2))) for i in (0, 1)]
        for arm in self.arms:
            arm.reset()

    def act(self) -> np.ndarray:
        a = np.concatenate([arm.act() for arm in self.arms])
        self.done = all(arm.done for arm in self.arms)
        return a

    def step_plan(self) -> np.ndarray:  # the arms plan for themselves (act)
        raise NotImplementedError

    # ---------------------------------------------------------------- object reads
    def hammer(self) -> tuple[np.ndarray, np.ndarray]:
        """The hammer's centre (middle of the handle) and its handle axis towards the head."""
        tr = self.env.raw.transport
        R = np.array(self.sim.data.body_xmat[tr.payload_body_id]).reshape(3, 3)
        return np.array(self.sim.data.body_xpos[tr.payload_body_id]), R[:, 2]

    def hammer_point(self, s: float, dz: float):
        """A target on the handle, ``s`` metres from the centre towards the head (closed loop)."""
        def target() -> np.ndarray:
            c, d = self.hammer()
            return c + s * d + np.r_[0.0, 0.0, dz]
        return target

    def hammer_yaw(self) -> float:
        _, d = self.hammer()
        return float(np.arctan2(d[1], d[0]))

    def handover(self) -> np.ndarray:
        """Where the hammer's centre is held out: the point midway between the two hands' grasp
        points is ``mid``, the handle along ``heading``."""
        u = np.r_[np.cos(self.heading), np.sin(self.heading), 0.0]
        return self.mid - (self.s0 + self.s1) / 2 * u

    def plan_presentation(self, arm: _TransportArm, jitter: float) -> dict:
        """Arm 0's grasp yaw on the hammer (fingers across the handle, either way round), the
        heading it holds the handle out at and the way it turns it there, chosen so that the
        wrist's last joint stays clear of its limits at the grasp and at the hand-over (at a
        limit the joint stops and the operational-space controller stops the hand's travel too),
        and, on a robot with a wrist housing (:attr:`WRIST_LOBES`), that the housing stays clear
        of the start bin's walls at the grasp. The joint is predicted from the hand's yaw and the
        arm's swing about its base."""
        c, d = self.hammer()
        h_yaw = float(np.arctan2(d[1], d[0]))
        cur = arm.eef_yaw()
        grasp_pt = c + self.s0 * d
        near = cur + _wrap(h_yaw + np.pi / 2 - cur, np.pi) + jitter
        far = near - np.pi if near > cur else near + np.pi
        swing_to_grasp = _wrap(arm.azimuth(grasp_pt) - arm.azimuth(arm.eef_pos()), 2 * np.pi)
        best, best_score = None, -np.inf
        for yaw in (near, far):
            q_grasp = arm.wrist_after(yaw - cur, swing_to_grasp)
            blocked = self.wrist_clearance(grasp_pt, yaw) < 0.01
            for off in np.linspace(-0.4, 0.4, 9):
                heading = np.pi / 2 + off
                u = np.r_[np.cos(heading), np.sin(heading), 0.0]
                hand = self.mid - (self.s0 + self.s1) / 2 * u + self.s0 * u
                swing = swing_to_grasp + _wrap(arm.azimuth(hand) - arm.azimuth(grasp_pt), 2 * np.pi)
                short = _wrap(heading - h_yaw, 2 * np.pi)
                for turn in (short, short - np.copysign(2 * np.pi, short)):
                    q_out = arm.wrist_after(yaw - cur + turn, swing)
                    # enough clearance first, then the heading nearest +y and the shortest turn
                    # (a wrist that would meet the bin's wall only where no grasp yaw is clear)
                    score = min(arm.wrist_margin(q_grasp, q_out), 0.5) - 0.3 * abs(off) - 0.05 * abs(turn) - 2.0 * blocked
                    if score > best_score:
                        best, best_score = {"yaw": yaw, "heading": heading, "turn": turn}, score
        return best

    def wrist_clearance(self, grasp: np.ndarray, yaw: float) -> float:
        """How far inside the start bin's walls the wrist's lobe (:attr:`WRIST_LOBES`) stays
        with the grip site at ``grasp`` and the hand at ``yaw`` (metres; inf for a robot
        without one)."""
        lobe = self.WRIST_LOBES.get(self.env.robot)
        if lobe is None:
            return np.inf
        reach, angle, half = lobe
        tr = self.env.raw.transport
        centre = np.array(self.sim.data.geom_xpos[self.sim.model.geom_name2id(tr.start_bin.base_geoms[0])])
        inner = np.asarray(tr.bin_size[:2]) / 2 - tr.start_bin.wall_thickness
        a = yaw + angle + np.linspace(-half, half, 5)
        pts = grasp[:2] + reach * np.stack([np.cos(a), np.sin(a)], -1)
        return float(np.min(inner - np.abs(pts - centre[:2])))

    def hammer_to(self, arm: _TransportArm, goal):
        """Hand target that brings the hammer's centre to ``goal()`` (steered by the hammer)."""
        def target() -> np.ndarray:
            c, _ = self.hammer()
            return arm.eef_pos() + (goal() - c)
        return target

    def turn_hammer(self, arm: _TransportArm, heading, first_turn=None):
        """Hand yaw that turns the handle (towards the head) to ``heading`` (a number or a
        callable); none while the handle is steeper than 45° (its heading is not defined when it
        hangs). The turn keeps one direction, ``first_turn()``'s where given (a turn over 180°
        goes the long way round), and stops short of the wrist's last joint's limits."""
        last: list[float] = []

        def yaw() -> float:
            _, d = self.hammer()
            if np.hypot(d[0], d[1]) < np.sqrt(0.5):
                return arm.eef_yaw()
            rem = _wrap((heading() if callable(heading) else heading) - self.hammer_yaw(), 2 * np.pi)
            ref = last[0] if last else (first_turn() if first_turn is not None else rem)
            rem = ref + _wrap(rem - ref, 2 * np.pi)  # the branch nearest the last: no flip at 180°
            last[:] = [rem]
            rem = float(np.clip(rem, -2.5, 2.5))  # under 180° per target: the controller turns this way
            q, lo, hi, axis_z = arm.wrist()
            dq = rem / axis_z
            if (dq > 0 and hi - q < 0.1) or (dq < 0 and q - lo < 0.1):
                rem = 0.0
            return arm.eef_yaw() + rem
        return yaw

    def flag(self, name: str):
        return lambda: self.flags.__setitem__(name, True)

    def build_arm(self, arm: _TransportArm) -> list[dict]:
        return self.build_lid_and_hammer(arm) if arm.arm == 0 else self.build_trash_and_receive(arm)

    # ---------------------------------------------------------------- arm 0
    def build_lid_and_hammer(self, arm: _TransportArm) -> list[dict]:
        r, tr, tz = arm.rng, self.env.raw.transport, self.table_z
        gid = tr.lid_handle_geom_ids[0]
        handle = np.array(self.sim.data.geom_xpos[gid])
        lid_x = np.array(self.sim.data.geom_xmat[gid]).reshape(3, 3)[:, 0]
        lid_yaw = float(np.arctan2(lid_x[1], lid_x[0]))
        yaw = arm.grasp_yaw(lid_yaw, np.pi)  # closes across the handle's 2 cm width
        grasp = handle + np.r_[r.normal(0, 0.002, 2), r.uniform(0.001, 0.005)]
        hover = grasp + np.r_[0, 0, r.uniform(0.05, 0.1)]
        lifted = grasp + np.r_[0, 0, r.uniform(0.07, 0.11)]
        # put the lid down on the table beside the bin, on the side away from the hand-over
        place = np.r_[handle[0] - r.uniform(0.33, 0.4), handle[1] + r.normal(0, 0.02), lifted[2]]
        down = np.r_[place[:2], tz + 0.025 + r.uniform(0.03, 0.06)]  # lid's underside 2.5 cm below the hand
        high = tz + r.uniform(0.24, 0.28)  # over the bin walls (15 cm) with the fingers
        up = np.r_[down[:2], high]

        jitter = r.normal(0, np.deg2rad(3))
        plan: dict = {}

        def hyaw() -> float:  # planned when the hand sets off for the hammer (again after a miss)
            if not plan:
                plan.update(self.plan_presentation(arm, jitter))
                self.heading = plan["heading"]
            return plan["yaw"]
        s0 = self.s0
        h_hover = self.hammer_point(s0, r.uniform(0.15, 0.2))
        h_grasp = self.hammer_point(s0, r.uniform(0.002, 0.006))
        held: list[np.ndarray] = []

        def h_held() -> np.ndarray:
            if not held:
                held.append(h_grasp())
            return held[0]

        h_lift = lambda: np.r_[held[0][:2], tz + r_lift]
        r_lift = r.uniform(0.28, 0.32)
        goal = self.handover
        present_yaw = self.turn_hammer(arm, lambda: self.heading, first_turn=lambda: plan["turn"])
        lean = self.HANDOVER_TILT.get(self.env.robot, 0.0)

        def lean_in() -> float:  # the lean grows over the last 25 cm: a sudden one swings the hammer
            c, _ = self.hammer()
            return lean * float(np.clip(1.0 - np.linalg.norm(goal() - c) / 0.25, 0.0, 1.0))
        hammer = tr.payload

        def missed() -> None:  # open and go back above the handle; plan the grasp afresh
            held.clear()
            plan.clear()
        out_at: list[np.ndarray] = []

        def back_off() -> np.ndarray:
            if not out_at:  # up out of the way of the hammer, then back towards the robot
                out_at.append(arm.eef_pos() + np.r_[0, 0, r.uniform(0.06, 0.1)])
            return out_at[0]

        def home() -> np.ndarray:
            return out_at[0] + np.r_[0, -r_home, 0]
        r_home = r.uniform(0.12, 0.2)
        ph = arm.approach_and_grasp(hover, grasp, yaw, extra_close=(2, 8))
        ph += [arm.move(lifted, yaw, 1.0, tol=0.02, max_steps=60)]
        ph += [arm.move(place, yaw, 1.0, tol=0.02, max_steps=100)]
        ph += [arm.move(down, yaw, 1.0, tol=0.02, max_steps=40)]
        ph += [{"kind": "gripper", "steps": int(r.integers(6, 10)), "target": lambda g=down: g, "yaw": yaw,
                "gripper": -1.0}]
        ph += [arm.move(up, yaw, -1.0, tol=0.03, max_steps=60)]
        ph += [arm.move(h_hover, hyaw, -1.0, tol=0.015, max_steps=100, label="hammer")]
        ph += arm.pause_phase(-1.0)
        ph += [arm.move(h_grasp, hyaw, -1.0, tol=0.005, max_steps=60)]
        ph += [{"kind": "gripper", "steps": arm.grip.close_steps + int(r.integers(2, 8)),
                "target": h_held, "yaw": hyaw, "gripper": 1.0,
                "check": lambda: arm.holding(hammer), "retry": "hammer", "on_retry": missed}]
        ph += [arm.move(h_lift, hyaw, 1.0, tol=0.03, max_steps=60,
                        check=lambda: arm.holding(hammer), retry="hammer", on_retry=missed)]
        # hold the hammer out over the gap, the handle pointing at arm 1 (about +y), head first
        ph += [arm.move(self.hammer_to(arm, goal), present_yaw, 1.0, tol=0.015,
                        max_steps=150, then=self.flag("presented"), tilt=lean_in if lean else 0.0)]
        ph += [arm.move(self.hammer_to(arm, goal), present_yaw, 1.0, tol=1.0,
                        until=lambda: self.flags["taken"], max_steps=400, tilt=lean)]
        ph += [{"kind": "gripper", "steps": int(r.integers(10, 15)), "target": lambda: arm.eef_pos(),
                "yaw": lambda: arm.eef_yaw(), "gripper": -1.0, "tilt": lean}]
        ph += [arm.move(back_off, lambda: arm.eef_yaw(), -1.0, tol=0.02, max_steps=40, then=self.flag("clear"),
                        tilt=lean)]
        ph += [arm.move(home, lambda: arm.eef_yaw(), -1.0, tol=0.03, max_steps=60)]
        ph += [{"kind": "pause", "steps": 400, "gripper": -1.0, "end_on_success": True}]
        return ph

    # ---------------------------------------------------------------- arm 1
    def build_trash_and_receive(self, arm: _TransportArm) -> list[dict]:
        r, tr, tz = arm.rng, self.env.raw.transport, self.table_z
        trash = np.array(tr.trash_pos)
        t_yaw = _yaw_of_quat_wxyz(np.array(self.sim.data.body_xquat[tr.trash_body_id]))
        yaw = arm.grasp_yaw(t_yaw, np.pi / 2)
        offset = np.r_[r.normal(0, 0.003, 2), 0.0]
        hover = trash + offset + np.r_[0, 0, r.uniform(0.15, 0.2)]
        grasp = trash + offset + np.r_[0, 0, arm.grip.grasp_dz + r.uniform(-0.003, 0.003)]
        high = tz + r.uniform(0.26, 0.3)
        lifted = np.r_[grasp[:2], high]
        bin_ = np.array(tr.trash_bin_pos)
        above = np.r_[bin_[:2] + r.normal(0, 0.015, 2), high]
        drop = np.r_[above[:2], bin_[2] + r.uniform(0.12, 0.16)]

        # the hand-over: wait above arm 1's grasp point on the held-out handle (along +y)
        s1 = self.s1
        wait_s, wait_dz = s1 + r.uniform(0.0, 0.04), r.uniform(0.16, 0.22)

        def wait_at() -> np.ndarray:  # follows the heading arm 0 plans
            u = np.r_[np.cos(self.heading), np.sin(self.heading), 0.0]
            return self.handover() + wait_s * u + np.r_[0.0, 0.0, wait_dz]
        wait_yaw = lambda: arm.eef_yaw() + _wrap(self.heading + np.pi / 2 - arm.eef_yaw(), np.pi)
        jitter = r.normal(0, np.deg2rad(3))
        grasp_yaw: list[float] = []

        def ryaw() -> float:  # fingers across the handle as it is held out, fixed once it is
            if not grasp_yaw:
                cur = arm.eef_yaw()
                grasp_yaw.append(cur + _wrap(self.hammer_yaw() + np.pi / 2 - cur, np.pi) + jitter)
            return grasp_yaw[0]
        hammer = tr.payload

        def missed() -> None:  # open and go back above the handle; aim afresh
            held.clear()
            grasp_yaw.clear()
        back = np.r_[0.0, 0.0, r.uniform(0.06, 0.1)]
        h_grasp = self.hammer_point(s1, r.uniform(0.002, 0.006))
        h_hover = lambda: h_grasp() + back
        held: list[np.ndarray] = []

        def h_held() -> np.ndarray:
            if not held:
                held.append(h_grasp())
            return held[0]

        tbin = np.array(tr.target_bin_pos)
        side, tilt = r.choice([-1.0, 1.0]), r.normal(0, 0.1)
        turn_to: list[float] = []

        def heading() -> float:
            # diagonal to the bin, the diagonal whose turn keeps the wrist's last joint clear of
            # its limits (either when both do)
            if not turn_to:
                options = [np.pi / 2 + k * np.pi / 4 + tilt for k in (side, -side)]
                margins = [arm.wrist_margin(arm.wrist_after(_wrap(h - self.hammer_yaw(), 2 * np.pi), 0.0))
                           for h in options]
                turn_to.append(options[0] if margins[0] >= min(margins[1], 0.5) else options[1])
            return turn_to[0]
        carry_to: list[float] = []

        def carry_yaw() -> float:
            # One turn of the hand, fixed when the carry starts: the hammer turns a little in the
            # pads as it swings, and a hand steered by the hammer's heading would wind on after it.
            if not carry_to:
                _, d = self.hammer()
                turn = _wrap(heading() - self.hammer_yaw(), 2 * np.pi) if np.hypot(d[0], d[1]) >= np.sqrt(0.5) else 0.0
                carry_to.append(arm.eef_yaw() + turn)
            return carry_to[0]
        carry = lambda: np.r_[tbin[:2] + aim, tz + r_carry]
        lower = lambda: np.r_[tbin[:2] + aim, tbin[2] + r_lower]
        aim, r_carry, r_lower = r.normal(0, 0.01, 2), r.uniform(0.28, 0.32), r.uniform(0.07, 0.09)
        rise_at: list[np.ndarray] = []

        def rise() -> np.ndarray:
            if not rise_at:
                rise_at.append(arm.eef_pos() + np.r_[0, 0, r.uniform(0.1, 0.15)])
            return rise_at[0]

        lean = self.HANDOVER_TILT.get(self.env.robot, 0.0)
        ph = arm.approach_and_grasp(hover, grasp, yaw)
        ph += [arm.move(lifted, yaw, 1.0, tol=0.03, max_steps=60)]
        ph += [arm.move(above, yaw, 1.0, tol=0.02, max_steps=100)]
        ph += [arm.move(drop, yaw, 1.0, tol=0.02, max_steps=40)]
        ph += [{"kind": "gripper", "steps": int(r.integers(6, 12)), "target": lambda g=drop: g, "yaw": yaw,
                "gripper": -1.0}]
        ph += [arm.move(above, yaw, -1.0, tol=0.04, max_steps=40)]
        ph += [arm.move(wait_at, wait_yaw, -1.0, tol=0.02, max_steps=120, tilt=lean)]
        # high above the hand-over point (out of the way of the hammer's head) until it is held out
        ph += [arm.move(wait_at, wait_yaw, -1.0, tol=1.0, until=lambda: self.flags["presented"], max_steps=500,
                        tilt=lean)]
        ph += [arm.move(h_hover, ryaw, -1.0, tol=0.015, max_steps=60, label="handle", tilt=lean)]
        ph += [arm.move(h_grasp, ryaw, -1.0, tol=0.005, max_steps=60, tilt=lean)]
        # "taken" (arm 0 lets go) only once both finger pads are on the handle
        ph += [{"kind": "gripper", "steps": arm.grip.close_steps + int(r.integers(2, 8)),
                "target": h_held, "yaw": ryaw, "gripper": 1.0, "then": self.flag("taken"), "tilt": lean,
                "check": lambda: arm.holding(hammer), "retry": "handle", "on_retry": missed, "retries": 3}]
        # still until arm 0's open hand is up off the handle: moving now would drag it along
        ph += [arm.move(h_held, ryaw, 1.0, tol=1.0, until=lambda: self.flags["clear"], max_steps=100, tilt=lean)]
        # at 60% of the pace: the hammer hangs from the pads, which hold no torque about their axis
        ph += [arm.move(self.hammer_to(arm, carry), carry_yaw, 1.0, tol=0.04, max_steps=200, slow=0.6)]
        ph += [arm.move(self.hammer_to(arm, lower), carry_yaw, 1.0, tol=0.015, max_steps=70, slow=0.6)]
        ph += [{"kind": "gripper", "steps": int(r.integers(10, 15)), "target": lambda: arm.eef_pos(),
                "yaw": lambda: arm.eef_yaw(), "gripper": -1.0}]
        ph += [arm.move(rise, lambda: arm.eef_yaw(), -1.0, tol=0.02, max_steps=60, end_on_success=True)]
        ph += [{"kind": "pause", "steps": 30, "gripper": -1.0, "end_on_success": True}]
        return ph


def make_expert(env: SimEnv, rng: np.random.Generator | None = None) -> Expert:
    """The scripted expert for ``env.task`` / ``env.robot`` (raises :class:`LpsError` listing
    the supported pairs when there is none)."""
    cls = {"Lift": LiftExpert, "PickPlaceCan": PickPlaceCanExpert,
           "NutAssemblySquare": NutAssemblySquareExpert, "TwoArmTransport": TwoArmTransportExpert}.get(env.task)
    if cls is None or env.robot not in EXPERT_TASKS.get(env.task, ()):
        raise LpsError(
            f"no scripted expert for {env.task}/{env.robot}: experts exist for "
            + "; ".join(f"{t}: {', '.join(r)}" for t, r in EXPERT_TASKS.items())
        )
    return cls(env, rng)


def run_episode(env: SimEnv, expert: Expert, seed: int, record: bool = False) -> dict:
    """Run one expert episode from ``env.reset(seed)`` until the expert is done or the horizon.

    Returns ``{"success", "length"}`` and, with ``record``, the per-frame arrays:
    ``obs`` (list of obs dicts at t, before action t), ``action`` (T, 7), ``reward`` (T,),
    ``state`` (T, S) float64 (state at t), ``success_t`` (T,) bool (after action t)."""
    obs = env.reset(seed)
    expert.reset()
    frames, actions, rewards, states, succ = [], [], [], [], []
    done = False
    while not expert.done and not done:
        # float32 is what the store keeps: executing the rounded action makes replay exact
        a = expert.act().astype(np.float32)
        if record:
            frames.append(obs)
            states.append(env.get_state())
        obs, reward, done, info = env.step(a)
        actions.append(a)
        rewards.append(reward)
        succ.append(info["success"])
    out = {"success": env.success(), "length": len(actions)}
    if record:
        out.update(
            obs=frames,
            action=np.asarray(actions, np.float32).reshape(-1, env.action_dim),
            reward=np.asarray(rewards, np.float32),
            state=np.asarray(states, np.float64),
            success_t=np.asarray(succ, bool),
        )
    return out
