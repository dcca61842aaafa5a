# -sim for NutAssemblySquare: the paper's simulated cross-embodiment setting. The world model is
# pretrained on robosuite NutAssemblySquare demos of the other robots with optical flow of the wrist
# (eye-in-hand) camera as the action, then finetuned on 50 Panda demos with the Panda's own
# normalized actions. The policy and the value function train on the Panda demos.
#
# Build the store first:
#
#   for robot in IIWA; do
#     lps collect robosuite --store data/square_sim.zarr --task NutAssemblySquare --robot $robot --episodes 100
#   done
#   lps collect robosuite --store data/square_sim.zarr --task NutAssemblySquare --robot Panda --episodes 50
#   lps flow compute --store data/square_sim.zarr --camera robot0_eye_in_hand
#   lps stats data/square_sim.zarr
#
# Then `lps train stage=all manifest=manifests/square_sim.yaml`, or `lps experiment
# manifests/square_sim.yaml` for the paper-style grid below.
#
# Evaluation: NutAssemblySquare's robomimic horizon (lpsdata.sim.EVAL_HORIZON), success as the
# environment's own _check_success.
#
# The paper pretrains on the three other robots (IIWA, UR5e, Kinova3). The Robotiq 85 grippers
# of UR5e and Kinova3 stop with their pads about 5.6 cm apart, wider than the nut's 3.2 cm
# handle, so they have no Square expert: the world model pretrains on IIWA's flow only; add
# the two datasets to data.pretrain when their experts exist.
name: square_sim
store: data/square_sim.zarr
preset: small
seed: 0
data:
  pretrain:
    - {dataset: NutAssemblySquare_IIWA, weight: 1.0}
  target: NutAssemblySquare_Panda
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
eval:
  episodes: 50
  max_steps: 400
  seeds: [0, 1, 2]
# The paper-style grid: BC (the policy alone), LPS* (world model trained on the target demos
# only) and LPS-sim* (pretrained on the other robots, finetuned on the target), at 30 and
# 50 target demos. The policy of a demo count is shared by its three rows and the pretrained
# world model by every LPS-sim* row.
grid:
  - label: "30 demos"
    set: ["name=square_sim_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/square_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=square_sim_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/square_sim_30/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=square_sim_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/square_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=square_sim_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/square_sim_50/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
