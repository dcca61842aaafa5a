# The grid of manifests/transport_sim.yaml (BC / LPS* / LPS-sim* at 30 and 50 Panda demos) at the
# budget of manifests/lift_sim_cpu.yaml (two CPU cores), under the same protocol: the same
# model sizes, steps, training seeds, dev selection and paired test episodes, at
# TwoArmTransport's robomimic horizon (lpsdata.sim.EVAL_HORIZON). Same store as transport_sim.yaml.
#
#   lps experiment manifests/transport_sim_cpu.yaml
#
# The policy's budget is not chosen on dev episodes yet: `policy.steps` is Lift's 6000. On Can and
# Square 6000 steps left BC's dev curve rising or at zero, and both now train 30000 steps
# (can_sim_cpu.yaml, square_sim_cpu.yaml); Transport's whole chain at 12 demos and 2000 steps
# solved 0/8 (benchmarks/results/transport_quick/). Choose it first, as their headers say, on
# a 30000-step run of the 30-demo policy of training seed 0:
#   lps train stage=policy manifest=manifests/transport_sim_cpu.yaml name=transport_bc_budget_30 data.target_episodes=30 policy.steps=30000 policy.ckpt_every=5000
#   lps train stage=select manifest=manifests/transport_sim_cpu.yaml name=transport_bc_budget_30 data.target_episodes=30 policy.steps=30000 policy.ckpt_every=5000
#
# Cost at 30000 policy steps, in core-hours (one core per job, `--jobs 2` runs two), from the
# rates measured on the AMD EPYC with AVX512-BF16: a policy step ~0.2 s (Can's, same cameras);
# a failed 700-step episode ~50 core-s for BC and ~60 for LPS (transport_quick's evaluation:
# 8 episodes in 3.4 / 4.0 min on 2 cores); the value's plan bank ~20 windows/s (Can's 6393 in
# ~5 min; Transport's demos are ~580 steps: a 30-demo bank ~17400 windows, ~15 min; 50 demos
# ~25 min). The budget run ~4; the store ~4 (about 2 h on two cores); 6 policies ~10; their dev
# curves (6 checkpoints x 20 episodes each) ~10; world models ~5; 12 values ~5; the test
# episodes ~14 (BC 6 x 50, LPS 12 x 50). About 50 core-hours: a day on two cores.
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
# about a minute to collect with two 64 px cameras: the store's 350 demos took about 3 h on two
# cores before renders left out the geoms outside each camera's view (a Transport collection step
# is 0.56x since, benchmarks/results/render_speed.json: about 2 h).
name: transport_sim_cpu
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
  steps: 6000
  batch_size: 32
  lr: 3.0e-4
  warmup_steps: 100
  ema_decay: 0.995
  log_every: 25
  ckpt_every: 1000
  select: best_dev
  select_episodes: 20
value:  # the paper's budget from a plan bank, as can_sim_cpu.yaml (chosen on Can's dev episodes)
  mode: lps
  horizon: 16
  units: 64
  layers: 2
  plan_bank: 8
  steps: 20000
  batch_size: 64
  log_every: 200
  ckpt_every: 5000
eval:
  split: test
  episodes: 25
  seeds: [0, 1]
  workers: 1  # one job at a time, its episodes in eval.envs (default 4) simulator processes
  num_plans: 16
  execute_steps: 8
  videos: 1
train_seeds: [0, 1, 2]
store_recipe:
  collect:
    - {task: TwoArmTransport, robot: UR5e, episodes: 100, image_size: 84, seed: 0, workers: 2}
    - {task: TwoArmTransport, robot: IIWA, episodes: 100, image_size: 84, seed: 0, workers: 2}
    - {task: TwoArmTransport, robot: Kinova3, episodes: 100, image_size: 84, seed: 0, workers: 2}
    - {task: TwoArmTransport, robot: Panda, episodes: 50, image_size: 84, seed: 0, workers: 2}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
grid:
  - label: "30 demos"
    set: ["name=transport_sim_cpu_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/transport_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=transport_sim_cpu_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/transport_sim_cpu_30/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=transport_sim_cpu_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/transport_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=transport_sim_cpu_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/transport_sim_cpu_50/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
