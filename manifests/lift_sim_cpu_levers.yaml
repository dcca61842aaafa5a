# Levers for LPS against a converged BC, tried on dev episodes only (the protocol's rule for
# every choice). Under lift_sim_cpu.yaml at 30 demos BC reaches 90-100% on test episodes and
# LPS-sim* falls below it (benchmarks/results/lift_sim_cpu_protocol/): the value function ranks
# the policy's plans without signal, and its similarity penalty is tiny (-0.03 at cosine 0.93).
# Two levers, each against the BC it steers, on the same 50 dev episodes at the Lift horizon:
#
# - the penalty's scale (value.penalty_scale 10): the value learns more from the gap between the
#   expert's and the policy's imagined states (the 30-demo rows, first: they train a value only);
# - fewer demos (10, then 5), where BC is far from its ceiling and there is room for steering to
#   help (the 10-demo policy of training seed 2 still reaches 95% of 20 dev episodes at step 6000
#   of its selection curve, 35% at step 1000: so the 5-demo rows);
# - at 5 demos, the paper's levers of the planner and of the value's training (the last rows).
#
#   lps experiment manifests/lift_sim_cpu_levers.yaml
#
# Shares the store and the pretrained world model of lift_sim_cpu.yaml (runs/lift_sim_cpu/
# pretrain) and, for the 30-demo rows, the policy and finetuned world model of its training
# seed 2 (runs/lift_sim_cpu_30/{policy,finetune}/seed2); every evaluation here is on dev
# episodes, never in the grid's test evaluations. The unchanged 30-demo row's dev evaluations are
# those of lift_sim_cpu_camera.yaml's wrist row (runs/lift_sim_cpu_camera/eval, the same settings
# and checkpoints: whichever runs first evaluates, the other reuses them).
#
# Cost on two CPU cores: the 10-demo policy (6000 steps + selection) ~21 min, its finetune and
# two values ~8 min, dev evaluations ~15 min; the 5-demo rows about as much without the second
# value; with the 30-demo runs of lift_sim_cpu.yaml done.
name: lift_sim_cpu_levers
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
    - {task: Lift, robot: IIWA, episodes: 100, image_size: 84, seed: 0, workers: 2}
    - {task: Lift, robot: UR5e, episodes: 100, image_size: 84, seed: 0, workers: 2}
    - {task: Lift, robot: Kinova3, episodes: 100, image_size: 84, seed: 0, workers: 2}
    - {task: Lift, robot: Panda, episodes: 50, image_size: 84, seed: 0, workers: 2}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
grid:
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain",
          "stage_dirs.eval=runs/lift_sim_cpu_camera/eval"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_penalty10", "data.target_episodes=30", "value.penalty_scale=10",
          "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_30/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_30/finetune"]
    methods: [lps]
    names: {lps: "LPS-sim*, penalty x10"}
  # the value at the paper's budget (20000 steps of 64 windows, 160x the row above's 500 x 16),
  # trained from a plan bank of 8 policy plans per window (value.plan_bank; ~15 min on one core)
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_valuebank", "data.target_episodes=30", "value.plan_bank=8", "value.steps=20000",
          "value.batch_size=64", "value.ckpt_every=5000", "value.log_every=200",
          "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_30/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_30/finetune"]
    methods: [lps]
    names: {lps: "LPS-sim*, value 20000 x 64 (bank of 8 plans)"}
  - label: "10 demos"
    set: ["name=lift_sim_cpu_10", "data.target_episodes=10", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "10 demos"
    set: ["name=lift_sim_cpu_10_penalty10", "data.target_episodes=10", "value.penalty_scale=10",
          "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_10/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_10/finetune"]
    methods: [lps]
    names: {lps: "LPS-sim*, penalty x10"}
  - label: "5 demos"
    set: ["name=lift_sim_cpu_5", "data.target_episodes=5", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  # The paper's levers at 5 demos, where BC is far from its ceiling (58% of the 50 dev
  # episodes, LPS-sim* 54%: -4 [-22, +14], 10 LPS-only and 12 BC-only episodes), on the trained
  # runs of the 5-demo row (only the values of the last two rows train): fewer plans per
  # decision (the value's argmax over 16 plans picks the spread's extreme,
  # benchmarks/results/lift_sim_cpu_levers/steering_choice_*demos.json), replanning every 4
  # steps instead of 8, a value trained on 8 policy plans per window (value.plans) with the x10
  # penalty, so that it sees the spread it ranks, and the value trained 8x longer (at 500 steps
  # its loss had not come down: 24 at step 50, 47 at step 500,
  # value_metrics_30demos_penalty10.jsonl; at 30 demos a value 4x longer fitted its targets and
  # still chose without signal, README; the paper trains it 20000 steps at batch 64).
  - label: "5 demos"
    set: ["name=lift_sim_cpu_5_plans4", "data.target_episodes=5", "eval.num_plans=4",
          "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_5/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_5/finetune", "stage_dirs.value=runs/lift_sim_cpu_5/value"]
    methods: [lps]
    names: {lps: "LPS-sim*, 4 plans"}
  - label: "5 demos"
    set: ["name=lift_sim_cpu_5_replan4", "data.target_episodes=5", "eval.execute_steps=4",
          "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_5/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_5/finetune", "stage_dirs.value=runs/lift_sim_cpu_5/value"]
    methods: [lps]
    names: {lps: "LPS-sim*, replan every 4 steps"}
  - label: "5 demos"
    set: ["name=lift_sim_cpu_5_plans8_penalty10", "data.target_episodes=5", "value.penalty_scale=10", "value.plans=8",
          "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_5/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_5/finetune"]
    methods: [lps]
    names: {lps: "LPS-sim*, penalty x10, 8 plans per window"}
  - label: "5 demos"
    set: ["name=lift_sim_cpu_5_value4k", "data.target_episodes=5", "value.steps=4000",
          "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_5/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_5/finetune"]
    methods: [lps]
    names: {lps: "LPS-sim*, value 4000 steps"}
