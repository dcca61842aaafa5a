# How long the value function trains, decided on dev episodes. On the first row of
# can_sim_cpu.yaml (30 demos, training seed 0) LPS-sim* first fell to 10% of the test episodes
# against BC's 48%, its value choosing the plans with the gripper open
# (benchmarks/results/can_sim_cpu_partial/). That value trained 500 steps of 16 windows, each
# with one fresh policy plan: its loss had not come down (0.3 to 7.5 from step to step) and its
# mean value was still rising at the last step; the paper trains 20000 steps of 64. This grid
# steers the same policy with the same world model and two values, on 50 dev episodes at Can's
# horizon, beside BC:
# - a value trained 20000 x 64 from a plan bank (value.plan_bank: every window imagined once
#   with 8 plans of the policy, the steps draw from it; value/train.py's PlanBank), which
#   can_sim_cpu.yaml now trains (its first row, the grid's own runs);
# - the value it trained first (500 x 16, fresh plans: the second row).
#
#   lps experiment manifests/can_sim_cpu_value.yaml
#
# Reuses the 30-demo runs of `lps experiment manifests/can_sim_cpu.yaml` of training seed 0 from
# before its policy budget was chosen (the grid's policies now train 30000 steps): the 6000-step
# policy and its value in runs/can_sim_cpu_30_steps6000/, the pretraining and the finetuned world
# model the grid still uses. Its evaluations go to runs/can_sim_cpu_value/eval/ and
# runs/can_sim_cpu_30_value500/eval/ (dev), never to the grid's test evaluations. Cost on one
# core: the bank ~8 min (6393 windows x 8 plans), its 20000 steps ~5 min, the 500-step value
# ~4 min; dev evaluations ~10 min (BC) and 15-25 min per LPS row (its failed episodes run the
# whole 400 steps).
name: can_sim_cpu_value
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
  split: dev
  episodes: 25
  seeds: [0, 1]
  workers: 1  # one job at a time, its episodes in eval.envs (default 4) simulator processes
  num_plans: 16
  execute_steps: 8
  videos: 1
train_seeds: [0]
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
    set: ["name=can_sim_cpu_30_steps6000", "data.target_episodes=30", "stage_dirs.pretrain=runs/can_sim_cpu/pretrain",
          "stage_dirs.finetune=runs/can_sim_cpu_30/finetune", "stage_dirs.eval=runs/can_sim_cpu_value/eval"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*, value 20000 x 64 (bank of 8 plans)"}
  - label: "30 demos"
    set: ["name=can_sim_cpu_30_value500", "data.target_episodes=30", "stage_dirs.pretrain=runs/can_sim_cpu/pretrain",
          "stage_dirs.policy=runs/can_sim_cpu_30_steps6000/policy", "stage_dirs.finetune=runs/can_sim_cpu_30/finetune",
          "value.plan_bank=0", "value.steps=500", "value.batch_size=16", "value.ckpt_every=250", "value.log_every=50"]
    methods: [lps]
    names: {lps: "LPS-sim*, value 500 x 16 (fresh plans)"}
