"""The scripted experts' grasp check (both finger pads on the object) and re-grasp after a miss,
and a whole TwoArmTransport expert episode, in the real simulator without cameras (the experts
read privileged poses and contacts)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

pytestmark = pytest.mark.sim


def _lift_expert_missing_first(env, rng):
    """A Lift expert whose first grasp closes 6 cm beside the cube; its check sends it back above
    the cube for a second try (the mechanism the Transport arms use at the hand-over)."""
    from lpsdata.experts import LiftExpert, _yaw_of_quat_wxyz

    class MissFirst(LiftExpert):
        def build(self) -> list[dict]:
            cube = np.array(self.sim.data.body_xpos[self.env.raw.cube_body_id])
            aim = [cube + np.r_[0.06, 0.0, 0.0]]  # beside the cube, then the cube itself
            yaw = self.grasp_yaw(_yaw_of_quat_wxyz(np.array(self.sim.data.body_xquat[self.env.raw.cube_body_id])),
                                 np.pi / 2)
            over = lambda: aim[0] + np.r_[0.0, 0.0, 0.08]
            at = lambda: aim[0] + np.r_[0.0, 0.0, self.grip.grasp_dz]
            self.tries_seen = []

            def missed() -> None:
                self.tries_seen.append(self.holding(self.env.raw.cube))
                aim[0] = cube

            return [
                self.move(over, yaw, -1.0, tol=0.01, max_steps=80, label="over"),
                self.move(at, yaw, -1.0, tol=0.006, max_steps=60),
                {"kind": "gripper", "steps": self.grip.close_steps + 4, "target": at, "yaw": yaw, "gripper": 1.0,
                 "check": lambda: self.holding(self.env.raw.cube), "retry": "over", "on_retry": missed},
                self.move(lambda: cube + np.r_[0.0, 0.0, 0.15], yaw, 1.0, tol=0.01, max_steps=100,
                          end_on_success=True),
            ]

    return MissFirst(env, rng)


def test_holding_needs_both_pads_on_the_object_and_a_miss_is_grasped_again():
    from lpsdata.sim import make_env

    with make_env("Panda", "Lift", cameras=(), seed=0) as env:
        expert = _lift_expert_missing_first(env, np.random.default_rng(0))
        env.reset(4)
        expert.reset()
        expert.noise = 0.0
        closed_beside, steps = None, 0
        while not expert.done and steps < env.horizon:
            env.step(expert.act())
            steps += 1
            if closed_beside is None and expert.i == 2 and expert.steps_in_phase == expert.phases[2]["steps"]:
                closed_beside = expert.holding(env.raw.cube)  # fingers shut on air beside the cube
        assert closed_beside is False and expert.tries_seen == [False]  # the miss was seen, retried once
        assert expert.phases[2]["tries"] == 1
        assert expert.holding(env.raw.cube) and env.success()  # the second grasp holds and lifts it


@pytest.mark.slow
def test_transport_expert_succeeds_with_the_wrist_clear_of_its_limits():
    """Episode 3 of collection seed 0: the hammer lies head towards arm 0, so it must turn it by
    about 180° before the hand-over. Arm 0's wrist used to reach its last joint's limit there and
    stall short of the hand-over point (arm 1 then closed on air and arm 0 let go). Now the turn
    is planned clear of the limit, arm 1 says "taken" only with both pads on the handle, and the
    episode succeeds."""
    from lpsdata.experts import make_expert
    from lpsdata.sim import episode_seed, make_env

    with make_env("Panda", "TwoArmTransport", cameras=()) as env:
        s = episode_seed(0, 3)
        expert = make_expert(env, np.random.default_rng([s, 1]))
        env.reset(s)
        expert.reset()
        hammer = env.raw.transport.payload
        margin, held_when_taken, steps = np.inf, None, 0
        while not expert.done and steps < env.horizon:
            env.step(expert.act())
            steps += 1
            q, lo, hi, _ = expert.arms[0].wrist()
            margin = min(margin, q - lo, hi - q)
            if held_when_taken is None and expert.flags["taken"]:
                held_when_taken = expert.arms[1].holding(hammer)
        assert env.success() and steps < env.horizon
        assert held_when_taken is True
        assert margin > 0.05  # never at the limit (it stopped there at 2.90 of 2.8973 before)


@pytest.mark.slow
def test_transport_hand_over_leaves_arm_1_room_to_carry():
    """Episode 12 of collection seed 0: with the hand-over point midway between the robots,
    arm 1 reached the handle stretched out, its elbow (the Panda's fourth joint) at its limit,
    and its carry stalled there, the hammer still in the air at step 700. The hand-over point
    is now 3 cm towards arm 1: its elbow keeps clear of the limit and the episode succeeds."""
    from lpsdata.experts import make_expert
    from lpsdata.sim import episode_seed, make_env

    with make_env("Panda", "TwoArmTransport", cameras=()) as env:
        s = episode_seed(0, 12)
        expert = make_expert(env, np.random.default_rng([s, 1]))
        env.reset(s)
        expert.reset()
        robot = env.raw.robots[1]
        joint = env.raw.sim.model.joint_name2id(robot.robot_joints[3])
        lo, hi = env.raw.sim.model.jnt_range[joint]
        margin, steps = np.inf, 0
        while not expert.done and steps < env.horizon:
            env.step(expert.act())
            steps += 1
            if expert.flags["taken"]:  # from the grasp at the hand-over through the carry
                q = float(env.raw.sim.data.qpos[env.raw.sim.model.jnt_qposadr[joint]])
                margin = min(margin, q - lo, hi - q)
        print(f"elbow margin {margin:.4f}, {steps} steps")
        assert env.success() and steps < env.horizon
        assert margin > 0.1


@pytest.mark.slow
def test_transport_on_iiwa_works_at_the_brisk_end_of_the_style():
    """Episode 1 of collection seed 0 on IIWA arms (Panda grippers): at the Panda's pace it ran
    out of the 700 steps with arm 1 still carrying the hammer to the target bin. The IIWA's
    operator draws the same style at its brisk end (pace 0.75-1.0, half the pauses): the same
    draws, so every other part of the episode's stream is unchanged, and the episode succeeds."""
    from lpsdata.experts import Expert, expert_gripper, make_expert
    from lpsdata.sim import episode_seed, make_env

    s = episode_seed(0, 1)
    with make_env("IIWA", "TwoArmTransport", cameras=(), gripper=expert_gripper("TwoArmTransport", "IIWA")) as env:
        assert env.gripper == "PandaGripper"
        expert = make_expert(env, np.random.default_rng([s, 1]))
        env.reset(s)
        expert.reset()
        plain = make_expert(env, np.random.default_rng([s, 1]))
        Expert.draw_style(plain)  # the style the Panda's operator would draw from the same stream
        assert 0.75 <= expert.speed <= 1.0 and 0.45 <= plain.speed <= 1.0
        assert expert.speed == pytest.approx(0.75 + (plain.speed - 0.45) * 0.25 / 0.55)
        assert expert.pause_prob == pytest.approx(plain.pause_prob / 2)
        assert (expert.kp, expert.kr, expert.noise) == (plain.kp, plain.kr, plain.noise)
        steps = 0
        while not expert.done and steps < env.horizon:
            env.step(expert.act())
            steps += 1
        assert env.success() and steps < env.horizon
        assert env.raw.transport.trash_in_trash_bin and env.raw.transport.payload_in_target_bin


def test_tilted_hand_frame_leans_out_away_from_the_base():
    """The hand frame of a hand-over at the edge of reach: the down-pointing frame turned about
    its closing axis (x, kept) so that the fingers point down and out, away from the robot's
    base, whichever way round the hand's yaw is; a right-handed rotation."""
    from lpsdata.experts import _down_frame, make_expert
    from lpsdata.sim import make_env

    with make_env("Kinova3", "TwoArmTransport", cameras=(), gripper="PandaGripper") as env:
        env.reset(0)
        expert = make_expert(env, np.random.default_rng(0))
        expert.reset()
        for arm in expert.arms:
            target = np.array([0.05, 0.05, 1.08])  # over the gap between the tables
            out = np.r_[target[:2] - arm.base_pos[:2], 0.0]
            out /= np.linalg.norm(out)
            for yaw in (0.3, 0.3 + np.pi, -1.2):
                F, D = arm.tilted_frame(yaw, target, 0.75), _down_frame(yaw)
                assert np.allclose(F.T @ F, np.eye(3), atol=1e-12) and np.linalg.det(F) == pytest.approx(1.0)
                assert np.allclose(F[:, 0], D[:, 0])  # the fingers close along the same axis
                assert F[:, 2] @ out == pytest.approx(np.sin(0.75) * np.linalg.norm(D[:, 1] @ out), abs=1e-9)
                assert F[:, 2] @ np.r_[0.0, 0.0, -1.0] == pytest.approx(np.cos(0.75))


def test_kinova3_transport_wrist_turns_on_and_its_housing_clears_the_bin_wall():
    """Kinova3's last joint has no limits (robosuite reads its range as (0, 0)): the expert's
    wrist margin is unbounded, not negative. In episode 0 of collection seed 0 the hammer's far
    end lies 9 cm from the start bin's wall: one of the two grasp yaws across the handle turns
    the wrist's camera housing (8.7 cm out to the hand's -y) into the wall, and arm 0 takes the
    other."""
    from lpsdata.experts import expert_gripper, make_expert
    from lpsdata.sim import episode_seed, make_env

    s = episode_seed(0, 0)
    with make_env("Kinova3", "TwoArmTransport", cameras=(), gripper=expert_gripper("TwoArmTransport", "Kinova3")) as env:
        expert = make_expert(env, np.random.default_rng([s, 1]))
        env.reset(s)
        expert.reset()
        arm = expert.arms[0]
        q, lo, hi, _ = arm.wrist()
        assert (lo, hi) == (-np.inf, np.inf) and arm.wrist_margin(q, q + 10.0) == np.inf
        c, d = expert.hammer()
        grasp = c + expert.s0 * d
        plan = expert.plan_presentation(arm, 0.0)
        assert expert.wrist_clearance(grasp, plan["yaw"]) > 0.05
        assert expert.wrist_clearance(grasp, plan["yaw"] + np.pi) < 0.0  # the housing in the wall
    with make_env("Panda", "TwoArmTransport", cameras=()) as env:
        expert = make_expert(env, np.random.default_rng([s, 1]))
        env.reset(s)
        expert.reset()
        assert expert.wrist_clearance(np.zeros(3), 0.0) == np.inf  # no such housing on the Panda


@pytest.mark.slow
def test_transport_on_kinova3_leans_its_hands_out_at_the_hand_over():
    """A whole Transport episode on Kinova3 arms (Panda grippers): the hand-over point is beyond
    the arm's reach with the hand pointing down, so both hands lean out (HANDOVER_TILT) from the
    presentation to the grasp; the episode succeeds within the horizon."""
    from lpsdata.experts import TwoArmTransportExpert, expert_gripper, make_expert
    from lpsdata.sim import episode_seed, make_env

    s = episode_seed(0, 0)
    with make_env("Kinova3", "TwoArmTransport", cameras=(), gripper=expert_gripper("TwoArmTransport", "Kinova3")) as env:
        expert = make_expert(env, np.random.default_rng([s, 1]))
        env.reset(s)
        expert.reset()
        tilt = TwoArmTransportExpert.HANDOVER_TILT["Kinova3"]
        leaning = {k: [ph.get("tilt", 0.0) for ph in arm.phases] for k, arm in enumerate(expert.arms)}
        assert all(tilt in t for t in leaning.values())
        lean_seen = 0.0
        steps = 0
        while not expert.done and steps < env.horizon:
            env.step(expert.act())
            steps += 1
            if expert.flags["presented"] and not expert.flags["taken"]:  # arm 0 holds the hammer out
                z = expert.arms[0].eef_rot()[:, 2]
                lean_seen = max(lean_seen, float(np.arccos(np.clip(-z[2], -1.0, 1.0))))
        assert env.success() and steps < env.horizon
        assert env.raw.transport.trash_in_trash_bin and env.raw.transport.payload_in_target_bin
        assert lean_seen > 0.7 * tilt  # the hand leaned out from pointing down
