# -sim for TwoArmTransport: the paper's simulated cross-embodiment setting. The world model is
# pretrained on robosuite TwoArmTransport demos of the other robots (UR5e, IIWA and Kinova3, 100 demos each) with
# optical flow of the wrist (eye-in-hand) camera as the action, then finetuned on 50 Panda
# demos with the Panda's own normalized actions. The policy and the value function train on
# the Panda demos.
#
# One command builds the store (store_recipe below: the same demos as
#   lps collect robosuite --store data/transport_sim.zarr --task TwoArmTransport --robot UR5e --episodes 100
#   lps collect robosuite --store data/transport_sim.zarr --task TwoArmTransport --robot IIWA --episodes 100
#   lps collect robosuite --store data/transport_sim.zarr --task TwoArmTransport --robot Kinova3 --episodes 100
#   lps collect robosuite --store data/transport_sim.zarr --task TwoArmTransport --robot Panda --episodes 50
#   lps flow compute --store data/transport_sim.zarr --camera robot0_eye_in_hand
#   lps stats data/transport_sim.zarr
# ), trains and evaluates the grid below:
#
#   lps experiment manifests/transport_sim.yaml
#
# (`lps train stage=all manifest=manifests/transport_sim.yaml` trains one run on a built store.)
# The evaluation protocol is lift_sim.yaml's (DESIGN.md; lift_sim_cpu.yaml describes it in
# full), at TwoArmTransport's robomimic horizon (lpsdata.sim.EVAL_HORIZON), success as the
# environment's own _check_success.
#
# Bimanual: two arms of the same robot facing each other (robosuite's opposed configuration),
# a 14-D action (arm 0's seven numbers, then arm 1's: robot0_dx ... robot0_gripper,
# robot1_dx ... robot1_gripper), proprio arm 0's block then arm 1's. The world model sees
# arm 0's wrist camera; robot1_eye_in_hand, shouldercamera0/1 and agentview are the other
# cameras.
#
# Scripted experts (lpsdata/experts.py): Panda, and IIWA, UR5e and Kinova3 with the Panda gripper
# (the Robotiq grippers reach the bin's floor with their fingertips before their pads close on
# the hammer's handle; Kinova3's hands lean out at the hand-over, beyond its reach pointing
# down), so the world model pretrains on the three other robots' flow as the paper does
# (store_recipe below collects them). A Transport demo is ~550 steps (expert_transport.json),
# about a minute to collect with two 64 px cameras: the store's 350 demos take about 3 h on two cores.
name: transport_sim
store: data/transport_sim.zarr
preset: small
seed: 0
data:
  pretrain:
    - {dataset: TwoArmTransport_UR5e, weight: 1.0}
    - {dataset: TwoArmTransport_IIWA, weight: 1.0}
    - {dataset: TwoArmTransport_Kinova3, weight: 1.0}
  target: TwoArmTransport_Panda
  heldout_episodes: 0
  camera: robot0_eye_in_hand
  policy_cameras: [agentview, robot0_eye_in_hand]
world_model:
  image_size: 64
pretrain:
  action_source: flow
finetune:
  from_pretrained: true
  action_norm: minmax
policy:
  ckpt_every: 500
  select: best_dev
  select_episodes: 20
eval:
  split: test
  episodes: 25
  seeds: [0, 1]
train_seeds: [0, 1, 2]
store_recipe:
  collect:
    - {task: TwoArmTransport, robot: UR5e, episodes: 100, image_size: 84, seed: 0}
    - {task: TwoArmTransport, robot: IIWA, episodes: 100, image_size: 84, seed: 0}
    - {task: TwoArmTransport, robot: Kinova3, episodes: 100, image_size: 84, seed: 0}
    - {task: TwoArmTransport, robot: Panda, episodes: 50, image_size: 84, seed: 0}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
# The paper-style grid: BC (the policy alone), LPS* (world model trained on the target demos
# only) and LPS-sim* (pretrained on the other robots, finetuned on the target), at 30 and
# 50 target demos. The policy of a demo count (and training seed) is shared by its three rows
# and the pretrained world model by every LPS-sim* row; LPS* is compute-matched.
grid:
  - label: "30 demos"
    set: ["name=transport_sim_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/transport_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=transport_sim_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/transport_sim_30/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=transport_sim_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/transport_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=transport_sim_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/transport_sim_50/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
