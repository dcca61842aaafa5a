# Which resolution of the agentview camera the world model needs to steer, on dev episodes:
# lift_sim_cpu_camera.yaml found every third-person world model at 64 px 22-38 points below BC
# (the value chose plans that close the gripper on air). This store renders Lift's Panda demos
# at 128 px (the same demos as data/lift_sim.zarr: the same collection seed, so the same
# trajectories), and two LPS* world models of the agentview camera (no pretraining) steer one
# 30-demo policy trained on it: one at 128 px, one at 64 px (the same 128 px images resized), on
# 50 dev episodes at the Lift horizon, beside that policy alone (BC). The last row is LPS-sim*
# of the 64 px agentview model: pretrained on the agentview flow of the three other robots'
# demos (IIWA, UR5e, Kinova3, rendered at 128 px like the target's), as the paper pretrains,
# then finetuned and steering the same policy. The two rows after it steer with the 64 px
# models of the LPS* and LPS-sim* rows and a value at the paper's budget (20000 steps x 64
# windows, from a plan bank of 8 plans per window; benchmarks/results/can_sim_cpu_value/).
#
#   lps experiment manifests/lift_sim_cpu_camera128.yaml
#
# Cost at one thread beside other runs (one chain: the rows share the policy): the Panda demos
# ~15 min, the policy ~55 min and its dev selection ~12 min, the 128 px finetune 57 min (1.2-1.7 s
# per step) and the 64 px one 13 min, each value ~5 min, the three dev evaluations ~12 min; for
# the last row the other robots' 300 demos 32 min (5.6-6.9 s per demo), their agentview flow
# 1.3 min (28,488 frames), the 64 px pretraining 19 min, its finetuning 18 min, value 3 min and
# dev evaluation 7 min; each value at the paper's budget ~15 min (bank 6-8 min for 1938 windows,
# 20000 steps 5-10 min), its dev evaluation ~5 min.
# Everything resumes.
name: lift_sim_cpu_camera128
store: data/lift_sim128.zarr
preset: small
seed: 0
data:
  pretrain:  # the last row's pretraining; the other rows start from scratch
    - {dataset: Lift_IIWA, weight: 1.0}
    - {dataset: Lift_UR5e, weight: 1.0}
    - {dataset: Lift_Kinova3, weight: 1.0}
  target: Lift_Panda
  heldout_episodes: 0
  camera: agentview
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
  from_pretrained: false  # LPS*: no pretraining, but in the last row
  action_norm: minmax
  steps: 2000
  batch_size: 8
  seq_len: 16
  lr: 3.0e-4
  log_every: 50
  ckpt_every: 250
policy:
  steps: 6000
  batch_size: 32
  lr: 3.0e-4
  warmup_steps: 100
  ema_decay: 0.995
  log_every: 25
  ckpt_every: 1000
  select: best_dev
  select_episodes: 20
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
  split: dev
  episodes: 25
  seeds: [0, 1]
  workers: 1  # one job at a time, its episodes in eval.envs (default 4) simulator processes
  num_plans: 16
  execute_steps: 8
  videos: 1
train_seeds: [2]
store_recipe:
  collect:
    - {task: Lift, robot: Panda, episodes: 50, image_size: 128, seed: 0}
    - {task: Lift, robot: IIWA, episodes: 100, image_size: 128, seed: 0}
    - {task: Lift, robot: UR5e, episodes: 100, image_size: 128, seed: 0}
    - {task: Lift, robot: Kinova3, episodes: 100, image_size: 128, seed: 0}
  flow:
    - {camera: agentview, method: dis-medium}
  stats: true
grid:
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera128_30", "data.target_episodes=30", "world_model.image_size=128"]
    methods: [bc, lps]
    names: {lps: "LPS*, agentview 128 px"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera128_30_64px", "data.target_episodes=30",
          "stage_dirs.policy=runs/lift_sim_cpu_camera128_30/policy"]
    methods: [lps]
    names: {lps: "LPS*, agentview 64 px"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera128_sim_64px", "data.target_episodes=30", "finetune.from_pretrained=true",
          "stage_dirs.policy=runs/lift_sim_cpu_camera128_30/policy"]
    methods: [lps]
    names: {lps: "LPS-sim*, agentview 64 px"}
  # the two 64 px rows above steered by a value at the paper's budget (20000 steps x 64 windows,
  # from a plan bank of 8 plans per window) instead of 500 x 16: each reuses its row's world model
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera128_30_64px_valuebank", "data.target_episodes=30",
          "stage_dirs.policy=runs/lift_sim_cpu_camera128_30/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_camera128_30_64px/finetune",
          "value.plan_bank=8", "value.steps=20000", "value.batch_size=64", "value.ckpt_every=5000", "value.log_every=200"]
    methods: [lps]
    names: {lps: "LPS*, agentview 64 px, value 20000 x 64"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera128_sim_64px_valuebank", "data.target_episodes=30", "finetune.from_pretrained=true",
          "stage_dirs.pretrain=runs/lift_sim_cpu_camera128_sim_64px/pretrain",
          "stage_dirs.policy=runs/lift_sim_cpu_camera128_30/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_camera128_sim_64px/finetune",
          "value.plan_bank=8", "value.steps=20000", "value.batch_size=64", "value.ckpt_every=5000", "value.log_every=200"]
    methods: [lps]
    names: {lps: "LPS-sim*, agentview 64 px, value 20000 x 64"}
