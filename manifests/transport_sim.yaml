# -sim for TwoArmTransport: the paper's simulated cross-embodiment setting. The world model is
# pretrained on robosuite TwoArmTransport demos of the other robots with optical flow of the wrist
# (eye-in-hand) camera as the action, then finetuned on 50 Panda demos with the Panda's own
# normalized actions. The policy and the value function train on the Panda demos.
#
# Build the store first:
#
#   for robot in IIWA UR5e Kinova3; do
#     lps collect robosuite --store data/transport_sim.zarr --task TwoArmTransport --robot $robot --episodes 100
#   done
#   lps collect robosuite --store data/transport_sim.zarr --task TwoArmTransport --robot Panda --episodes 50
#   lps flow compute --store data/transport_sim.zarr --camera robot0_eye_in_hand
#   lps stats data/transport_sim.zarr
#
# Then `lps train stage=all manifest=manifests/transport_sim.yaml`, or `lps experiment
# manifests/transport_sim.yaml` for the paper-style grid below.
#
# Evaluation: TwoArmTransport's robomimic horizon (lpsdata.sim.EVAL_HORIZON), success as the
# environment's own _check_success.
#
# Bimanual: two arms of the same robot, 14-D actions (arm 0's seven then arm 1's). No
# scripted Transport expert exists yet (lpsdata/experts.py), so `lps collect robosuite
# --task TwoArmTransport` refuses; the store can be built from robomimic-layout Transport
# HDF5 files instead (`lps ingest robosuite FILE --store data/transport_sim.zarr --dataset
# TwoArmTransport_<robot>`). The manifest describes the paper's setting for when it does.
name: transport_sim
store: data/transport_sim.zarr
preset: small
seed: 0
data:
  pretrain:
    - {dataset: TwoArmTransport_IIWA, weight: 1.0}
    - {dataset: TwoArmTransport_UR5e, weight: 1.0}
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
eval:
  episodes: 50
  max_steps: 700
  seeds: [0, 1, 2]
# The paper-style grid: BC (the policy alone), LPS* (world model trained on the target demos
# only) and LPS-sim* (pretrained on the other robots, finetuned on the target), at 30 and
# 50 target demos. The policy of a demo count is shared by its three rows and the pretrained
# world model by every LPS-sim* row.
grid:
  - label: "30 demos"
    set: ["name=transport_sim_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/transport_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=transport_sim_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/transport_sim_30/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=transport_sim_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/transport_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=transport_sim_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/transport_sim_50/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
