# -sim: the paper's simulated cross-embodiment setting. The world model is pretrained on
# robosuite Lift demos of three robots (IIWA, UR5e, Kinova3; 100 each) with optical flow of the
# wrist (eye-in-hand) camera as the action, then finetuned on 50 Panda Lift demos with the Panda's own
# normalized actions. The policy and the value function train on the Panda demos.
#
# One command builds the store (store_recipe below: the same demos as
#   for robot in IIWA UR5e Kinova3; do
#     lps collect robosuite --store data/lift_sim.zarr --task Lift --robot $robot --episodes 100
#   done
#   lps collect robosuite --store data/lift_sim.zarr --task Lift --robot Panda --episodes 50
#   lps flow compute --store data/lift_sim.zarr --camera robot0_eye_in_hand
#   lps stats data/lift_sim.zarr
# ), trains and evaluates the paper-style grid below:
#
#   lps experiment manifests/lift_sim.yaml
#
# (`lps train stage=all manifest=manifests/lift_sim.yaml` trains one run on a built store.)
# The evaluation protocol (DESIGN.md; lift_sim_cpu.yaml describes it in full): 3 training seeds
# with one shared pretraining, the policy checkpoint chosen on dev episodes (best_dev), 50 test
# episodes per training seed at the Lift horizon of 400 steps (lpsdata.sim.EVAL_HORIZON), the
# paired statistics against BC, and a compute-matched LPS* (pretrain.steps + finetune.steps).
#
# The world model sees the wrist camera: in the agentview image the cube is a few pixels wide,
# and a world model trained on it cannot tell a gripper closed around the cube from one closed
# on air, so its value prefers plans that close early (measured with
# benchmarks/steering_choice.py; see lift_sim_cpu.yaml). The policy sees both cameras.
name: lift_sim
store: data/lift_sim.zarr
preset: small
seed: 0
data:
  pretrain:
    - {dataset: Lift_IIWA, weight: 1.0}
    - {dataset: Lift_UR5e, weight: 1.0}
    - {dataset: Lift_Kinova3, weight: 1.0}
  target: Lift_Panda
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
    - {task: Lift, robot: IIWA, episodes: 100, image_size: 84, seed: 0}
    - {task: Lift, robot: UR5e, episodes: 100, image_size: 84, seed: 0}
    - {task: Lift, robot: Kinova3, episodes: 100, image_size: 84, seed: 0}
    - {task: Lift, robot: Panda, episodes: 50, image_size: 84, seed: 0}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
# The paper-style grid: BC (the policy alone), LPS* (world model trained on the target demos
# only) and LPS-sim* (pretrained on the three other robots, finetuned on the target), at 30 and
# 50 target demos. The policy of a demo count (and training seed) is shared by its three rows
# and the pretrained world model by every LPS-sim* row; LPS* is compute-matched.
grid:
  - label: "30 demos"
    set: ["name=lift_sim_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/lift_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=lift_sim_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_30/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=lift_sim_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/lift_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=lift_sim_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_50/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
