# The grid of manifests/lift_sim.yaml (BC / LPS* / LPS-sim* at 30 and 50 Panda demos) at a budget
# that two CPU cores finish in about an hour: quickstart-sized world model (32 px), the `small`
# diffusion policy (84 px, two cameras, 2000 steps), a small value, 50 evaluation episodes of one
# seed. Same store as lift_sim.yaml (build it as that file says).
#
#   lps experiment manifests/lift_sim_cpu.yaml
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
  camera: agentview
  policy_cameras: [agentview, robot0_eye_in_hand]
world_model:
  image_size: 32
  deter: 128
  hidden: 128
  stoch: 16
  classes: 16
  cnn_depth: 16
  mlp_units: 128
  flow_depth: 8
  reward_bins: 63
pretrain:
  action_source: flow
  steps: 1000
  batch_size: 8
  seq_len: 16
  lr: 3.0e-4
  log_every: 50
  ckpt_every: 250
finetune:
  from_pretrained: true
  action_norm: minmax
  steps: 500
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
  seeds: [0]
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
