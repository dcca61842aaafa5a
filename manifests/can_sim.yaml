# -sim for PickPlaceCan: the paper's simulated cross-embodiment setting. The world model is
# pretrained on robosuite PickPlaceCan demos of the other robots (IIWA, UR5e, Kinova3; 100 each) with
# optical flow of the wrist (eye-in-hand) camera as the action, then finetuned on 50 Panda
# demos with the Panda's own normalized actions. The policy and the value function train on
# the Panda demos.
#
# One command builds the store (store_recipe below: the same demos as
#   for robot in IIWA UR5e Kinova3; do
#     lps collect robosuite --store data/can_sim.zarr --task PickPlaceCan --robot $robot --episodes 100
#   done
#   lps collect robosuite --store data/can_sim.zarr --task PickPlaceCan --robot Panda --episodes 50
#   lps flow compute --store data/can_sim.zarr --camera robot0_eye_in_hand
#   lps stats data/can_sim.zarr
# ), trains and evaluates the paper-style grid below:
#
#   lps experiment manifests/can_sim.yaml
#
# (`lps train stage=all manifest=manifests/can_sim.yaml` trains one run on a built store.)
# The evaluation protocol is lift_sim.yaml's (DESIGN.md; lift_sim_cpu.yaml describes it in
# full), at PickPlaceCan's robomimic horizon (lpsdata.sim.EVAL_HORIZON), success as the
# environment's own _check_success.
#
# Pretraining on the three other robots as the paper does (IIWA, UR5e, Kinova3). UR5e and
# Kinova3 collect with the Robotiq 140 gripper (IIWA's) instead of their own Robotiq 85,
# which stops with the fingertips ~5.6 cm apart in robosuite 1.5.2 and cannot close on the
# 5 cm can (lpsdata.experts.EXPERT_GRIPPERS; the store records it in provenance.env.gripper);
# expert success per pair: benchmarks/results/expert_success.json.
name: can_sim
store: data/can_sim.zarr
preset: small
seed: 0
data:
  pretrain:
    - {dataset: PickPlaceCan_IIWA, weight: 1.0}
    - {dataset: PickPlaceCan_UR5e, weight: 1.0}
    - {dataset: PickPlaceCan_Kinova3, weight: 1.0}
  target: PickPlaceCan_Panda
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
    - {task: PickPlaceCan, robot: IIWA, episodes: 100, image_size: 84, seed: 0}
    - {task: PickPlaceCan, robot: UR5e, episodes: 100, image_size: 84, seed: 0}
    - {task: PickPlaceCan, robot: Kinova3, episodes: 100, image_size: 84, seed: 0}
    - {task: PickPlaceCan, robot: Panda, episodes: 50, image_size: 84, seed: 0}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
# The paper-style grid: BC (the policy alone), LPS* (world model trained on the target demos
# only) and LPS-sim* (pretrained on the other robots, finetuned on the target), at 30 and
# 50 target demos. The policy of a demo count (and training seed) is shared by its three rows
# and the pretrained world model by every LPS-sim* row; LPS* is compute-matched.
grid:
  - label: "30 demos"
    set: ["name=can_sim_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/can_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=can_sim_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/can_sim_30/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=can_sim_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/can_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=can_sim_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/can_sim_50/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
