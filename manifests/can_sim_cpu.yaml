# The grid of manifests/can_sim.yaml (BC / LPS* / LPS-sim* at 30 and 50 Panda demos) at the
# budget of manifests/lift_sim_cpu.yaml (two CPU cores): the same model sizes, steps and
# evaluation settings, with PickPlaceCan's evaluation horizon. Same store as can_sim.yaml (build it
# as that file says).
#
#   lps experiment manifests/can_sim_cpu.yaml
#
# Evaluation: PickPlaceCan's robomimic horizon (lpsdata.sim.EVAL_HORIZON), success as the
# environment's own _check_success.
#
# The paper pretrains on the three other robots (IIWA, UR5e, Kinova3). The scripted experts
# of UR5e and Kinova3 cannot pick the can: their Robotiq 85 grippers stop with the finger pads
# about 5.6 cm apart (the gripper's linkage collides with itself in robosuite 1.5.2), wider
# than the 5 cm can (ENVIRONMENT.md, benchmarks/results/expert_success.json). Until they can,
# the world model pretrains on IIWA's flow only; add the two datasets to data.pretrain when
# their experts exist.
name: can_sim_cpu
store: data/can_sim.zarr
preset: small
seed: 0
data:
  pretrain:
    - {dataset: PickPlaceCan_IIWA, weight: 1.0}
  target: PickPlaceCan_Panda
  heldout_episodes: 0
  camera: robot0_eye_in_hand
  policy_cameras: [agentview, robot0_eye_in_hand]
world_model:
  image_size: 64
  deter: 256
  hidden: 256
  stoch: 16
  classes: 16
  cnn_depth: 16
  mlp_units: 128
  flow_depth: 8
  reward_bins: 63
pretrain:
  action_source: flow
  steps: 2000
  batch_size: 8
  seq_len: 16
  lr: 3.0e-4
  log_every: 50
  ckpt_every: 250
finetune:
  from_pretrained: true
  action_norm: minmax
  steps: 2000
  batch_size: 8
  seq_len: 16
  lr: 3.0e-4
  log_every: 50
  ckpt_every: 250
policy:
  steps: 2000
  batch_size: 32
  lr: 3.0e-4
  warmup_steps: 100
  ema_decay: 0.995
  log_every: 25
  ckpt_every: 250
value:
  mode: lps
  horizon: 16
  units: 64
  layers: 2
  steps: 500
  batch_size: 16
  log_every: 50
  ckpt_every: 250
eval:
  episodes: 50
  seeds: [0, 1, 2]
  workers: 2
  num_plans: 16
  execute_steps: 8
  max_steps: 400
  videos: 1
grid:
  - label: "30 demos"
    set: ["name=can_sim_cpu_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/can_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=can_sim_cpu_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/can_sim_cpu_30/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=can_sim_cpu_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/can_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=can_sim_cpu_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/can_sim_cpu_50/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
