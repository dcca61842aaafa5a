# The grid of manifests/can_sim.yaml (BC / LPS* / LPS-sim* at 30 and 50 Panda demos) at the
# budget of manifests/lift_sim_cpu.yaml (two CPU cores), under the same protocol: the same
# model sizes, steps, training seeds, dev selection and paired test episodes, at
# PickPlaceCan's robomimic horizon (lpsdata.sim.EVAL_HORIZON). Same store as can_sim.yaml.
#
#   lps experiment manifests/can_sim_cpu.yaml
#
# Cost: lift_sim_cpu.yaml's estimate, with longer episodes: the scripted demos are ~3x as long
# as Lift's (benchmarks/results/expert_success.json), and a failed rollout runs the whole
# horizon.
#
# The value trains at the paper's budget, 20000 steps of 64 windows, from a bank of 8 policy
# plans per window (value.plan_bank; ~13 min on one core). Chosen on dev episodes
# (can_sim_cpu_value.yaml, benchmarks/results/can_sim_cpu_value/): the value this grid first
# trained (500 steps of 16 windows, a fresh plan each) steered 30-demo LPS-sim* to 16% of 50 dev
# episodes against BC's 42%; this one to 40% (+24 [+8, +40] points, McNemar p = 0.012).
#
# Pretraining on the three other robots as the paper does (IIWA, UR5e, Kinova3). UR5e and
# Kinova3 collect with the Robotiq 140 gripper (IIWA's) instead of their own Robotiq 85,
# which stops with the fingertips ~5.6 cm apart in robosuite 1.5.2 and cannot close on the
# 5 cm can (lpsdata.experts.EXPERT_GRIPPERS; the store records it in provenance.env.gripper);
# expert success per pair: benchmarks/results/expert_success.json.
name: can_sim_cpu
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
value:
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
    - {task: PickPlaceCan, robot: IIWA, episodes: 100, image_size: 84, seed: 0}
    - {task: PickPlaceCan, robot: UR5e, episodes: 100, image_size: 84, seed: 0}
    - {task: PickPlaceCan, robot: Kinova3, episodes: 100, image_size: 84, seed: 0}
    - {task: PickPlaceCan, robot: Panda, episodes: 50, image_size: 84, seed: 0}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
grid:
  - label: "30 demos"
    set: ["name=can_sim_cpu_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/can_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=can_sim_cpu_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/can_sim_cpu_30/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=can_sim_cpu_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/can_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=can_sim_cpu_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/can_sim_cpu_50/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
