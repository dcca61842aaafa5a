# The paper's Table II on Lift at a 2-core budget: what the pretraining action is worth.
# LPS-sim* pretrained on the same three robots' videos (IIWA, UR5e, Kinova3) with
#   - flow:  the optical flow of the camera as the action (the method; lift_sim_cpu.yaml's rows),
#   - eef:   the robots' own end-effector actions, normalized per robot (pretrain.action_source=eef),
#   - none:  a zero action, video alone (pretrain.action_source=none): how much of the gain comes
#            from the flow action and how much from seeing more frames,
# each finetuned, valued and evaluated as lift_sim_cpu.yaml's LPS-sim* rows are (same store,
# world model, budgets, training seeds, the same BC policies, the same paired test episodes),
# beside BC. The paper (average of four tasks, LPS-sim): flow 35.9 / 62.4, eef 34.4 / 59.1 at
# 30 / 50 demos.
#
#   lps experiment manifests/lift_sim_cpu_pretrain_action.yaml
#
# Shares lift_sim_cpu.yaml's runs: its store, its flow pretraining and its 30- and 50-demo
# policies, finetuned world models, values and test evaluations (the flow rows are that table's
# own rows, reused, not run again). New: two pretrainings (eef, none: ~9 min each on two cores)
# and, per (demos, training seed), two finetunes and values and their test evaluations
# (~12 min each): about 2.7 h after lift_sim_cpu.yaml's grid. Everything resumes.
name: lift_sim_cpu_pretrain_action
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
    set: ["name=lift_sim_cpu_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*, flow"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_eef", "data.target_episodes=30", "pretrain.action_source=eef",
          "stage_dirs.pretrain=runs/lift_sim_cpu_eef/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_30/policy"]
    methods: [lps]
    names: {lps: "LPS-sim*, eef"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_none", "data.target_episodes=30", "pretrain.action_source=none",
          "stage_dirs.pretrain=runs/lift_sim_cpu_none/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_30/policy"]
    methods: [lps]
    names: {lps: "LPS-sim*, no action (video only)"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*, flow"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50_eef", "data.target_episodes=50", "pretrain.action_source=eef",
          "stage_dirs.pretrain=runs/lift_sim_cpu_eef/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_50/policy"]
    methods: [lps]
    names: {lps: "LPS-sim*, eef"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50_none", "data.target_episodes=50", "pretrain.action_source=none",
          "stage_dirs.pretrain=runs/lift_sim_cpu_none/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_50/policy"]
    methods: [lps]
    names: {lps: "LPS-sim*, no action (video only)"}
