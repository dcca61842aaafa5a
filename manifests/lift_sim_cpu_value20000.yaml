# Lift's table with the value of the other three tasks' grids. lift_sim_cpu.yaml's table (BC /
# LPS* / LPS-sim* at 30 and 50 demos, benchmarks/results/lift_sim_cpu_protocol/) and the paper's
# Table II on Lift (lift_sim_cpu_pretrain_action.yaml: LPS-sim* pretrained with flow, with the
# robots' end-effector actions, with no action) were made with a value trained 500 steps of 16
# windows, one fresh plan each. That value was still rising at its last step; on Can it cost
# LPS-sim* 24 points of dev success against the paper's budget (can_sim_cpu_value.yaml). The
# Can, Square and Transport grids train 20000 steps of 64 windows from a plan bank. So the
# four-task table is one method only when Lift's rows are steered by that value too. This grid
# steers the same policies and world models as those two manifests, with that value, on the
# same paired test episodes:
#
#   lps experiment manifests/lift_sim_cpu_value20000.yaml
#
# Reuses, per training seed: the store, the pretrainings (flow, eef, none), the selected BC
# policies and the finetuned world models of lift_sim_cpu.yaml and
# lift_sim_cpu_pretrain_action.yaml (trained here first where missing). Its own: the values
# and the test evaluations (runs/lift_sim_cpu_<demos>[_<row>]_value20000/). BC is evaluated
# again in this grid's directories: the same policies on the same episodes, so it must give
# that table's BC numbers.
# Cost with those grids' runs done, on one core: 24 values (4 rows x 2 demo counts x 3 training
# seeds; the bank ~5 min, its 20000 steps ~5 min), 24 LPS test evaluations of 50 episodes
# (~12-25 min each) and 6 BC ones (~6 min each): about 10-14 h. From a fresh clone, add
# lift_sim_cpu.yaml's grid (about 11-12 h) and the eef / none pretrainings and finetunes
# (about 2 h). Everything resumes.
name: lift_sim_cpu_value20000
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
  # the value of the Can, Square and Transport grids (can_sim_cpu_value.yaml chose it on Can dev
  # episodes): 20000 steps of 64 windows, drawn from a bank of 8 policy plans per window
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
    - {task: Lift, robot: IIWA, episodes: 100, image_size: 84, seed: 0, workers: 2}
    - {task: Lift, robot: UR5e, episodes: 100, image_size: 84, seed: 0, workers: 2}
    - {task: Lift, robot: Kinova3, episodes: 100, image_size: 84, seed: 0, workers: 2}
    - {task: Lift, robot: Panda, episodes: 50, image_size: 84, seed: 0, workers: 2}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
grid:
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_value20000", "data.target_episodes=30", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain",
          "stage_dirs.policy=runs/lift_sim_cpu_30/policy", "stage_dirs.finetune=runs/lift_sim_cpu_30/finetune"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_scratch_value20000", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_cpu_30/policy", "stage_dirs.finetune=runs/lift_sim_cpu_30_scratch/finetune"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_eef_value20000", "data.target_episodes=30", "pretrain.action_source=eef",
          "stage_dirs.pretrain=runs/lift_sim_cpu_eef/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_30/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_30_eef/finetune"]
    methods: [lps]
    names: {lps: "LPS-sim*, eef"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_none_value20000", "data.target_episodes=30", "pretrain.action_source=none",
          "stage_dirs.pretrain=runs/lift_sim_cpu_none/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_30/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_30_none/finetune"]
    methods: [lps]
    names: {lps: "LPS-sim*, no action (video only)"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50_value20000", "data.target_episodes=50", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain",
          "stage_dirs.policy=runs/lift_sim_cpu_50/policy", "stage_dirs.finetune=runs/lift_sim_cpu_50/finetune"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50_scratch_value20000", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_cpu_50/policy", "stage_dirs.finetune=runs/lift_sim_cpu_50_scratch/finetune"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50_eef_value20000", "data.target_episodes=50", "pretrain.action_source=eef",
          "stage_dirs.pretrain=runs/lift_sim_cpu_eef/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_50/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_50_eef/finetune"]
    methods: [lps]
    names: {lps: "LPS-sim*, eef"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50_none_value20000", "data.target_episodes=50", "pretrain.action_source=none",
          "stage_dirs.pretrain=runs/lift_sim_cpu_none/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_50/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_50_none/finetune"]
    methods: [lps]
    names: {lps: "LPS-sim*, no action (video only)"}
