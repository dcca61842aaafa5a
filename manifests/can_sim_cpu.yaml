# The grid of manifests/can_sim.yaml (BC / LPS* / LPS-sim* at 30 and 50 Panda demos) at the
# budget of manifests/lift_sim_cpu.yaml (two CPU cores), under the same protocol: the same
# model sizes, steps, training seeds, dev selection and paired test episodes, at
# PickPlaceCan's robomimic horizon (lpsdata.sim.EVAL_HORIZON), with the policy's steps chosen for
# this task on dev episodes (below). Same store as can_sim.yaml.
#
#   lps experiment manifests/can_sim_cpu.yaml --jobs 2
#
# Cost, one core per job (steps timed on the AMD EPYC with AVX512-BF16): the store about 1.5-2 h;
# 6 policies of 30000 steps at ~0.18 s about 9 h, their dev curves (6 checkpoints x 20 episodes)
# about 1 h; world models about 2 h; values about 2 h; the test episodes about 2 h (a failed
# rollout runs the whole 400-step horizon). About 16 h of one core after the store.
#
# The policy's budget, chosen on dev episodes (20 per kept checkpoint, the 30-demo policy of
# training seed 0; benchmarks/results/can_bc_budget/): at Lift's 6000 steps the dev curves were
# still rising at their end (seed 0: 0, 5, 20, 50, 50, 55% at 1000-6000, curve_6000steps.json;
# seed 1: 0, 0, 10, 35, 40, 50%, curve_6000steps_seed1.json); at 30000 steps
#   lps train stage=policy manifest=manifests/can_sim_cpu.yaml name=can_bc_budget_30 data.target_episodes=30
#   lps train stage=select manifest=manifests/can_sim_cpu.yaml name=can_bc_budget_30 data.target_episodes=30
# it solved 5, 11, 11, 12, 10, 10 of 20 at 5000-30000 steps (curve.json): a plateau at 50-60%
# from 10000 steps on, while the train loss kept falling. 30000 steps with the best dev checkpoint
# is the budget (the plateau inside every seed's own curve).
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
  steps: 30000  # chosen on dev episodes (header)
  batch_size: 32
  lr: 3.0e-4
  warmup_steps: 100
  ema_decay: 0.995
  log_every: 25
  ckpt_every: 5000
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
