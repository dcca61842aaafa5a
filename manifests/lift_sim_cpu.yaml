# The grid of manifests/lift_sim.yaml (BC / LPS* / LPS-sim* at 30 and 50 Panda demos) at a budget
# two CPU cores can afford: a world model of deter 256 on the 64 px wrist camera (2000 pretrain
# and 2000 finetune steps), the `small` diffusion policy (84 px, two cameras, 2000 steps), a
# small value (500 steps), 3 evaluation seeds of 50 episodes, run two at a time. Same store as
# lift_sim.yaml (build it as that file says, with the wrist camera's flow).
#
#   lps experiment manifests/lift_sim_cpu.yaml
#
# Why the wrist camera: a world model of the 32 px agentview image (the first version of this
# grid) could not see whether the cube was between the fingers. Its value function preferred
# plans that close the gripper early (benchmarks/steering_choice.py: the chosen plan's gripper
# action +0.34 above the average plan's, the chosen plan 1.35x farther from the demo's actions
# than the average plan) and LPS fell to 0-4% success. On the wrist camera the chosen plan is
# 0.89x the average plan's distance.
name: lift_sim_cpu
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
  max_steps: 120
  videos: 1
grid:
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_cpu_30/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_cpu_50/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
