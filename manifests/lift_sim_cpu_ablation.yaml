# Value-function ablation at the budget of lift_sim_cpu.yaml (Lift, Panda target, 30 demos,
# -sim pretraining): the same world model and policy steered by values trained three ways -
# `vanilla` (expert states only), `bootstrap` (policy states labelled with the expert reward)
# and `lps` (Algorithm 1). Reuses the stages and the finished BC / LPS evaluations of
# `lps experiment manifests/lift_sim_cpu.yaml` (its 30-demo LPS-sim* variant); only the two
# ablation values are trained and evaluated here, for each of its training seeds (the same
# protocol: per-seed runs under each stage directory below, test episodes, paired statistics).
#
#   lps experiment manifests/lift_sim_cpu_ablation.yaml
name: lift_sim_cpu_ablation
store: data/lift_sim.zarr
preset: small
seed: 0
data:
  pretrain:
    - {dataset: Lift_IIWA, weight: 1.0}
    - {dataset: Lift_UR5e, weight: 1.0}
    - {dataset: Lift_Kinova3, weight: 1.0}
  target: Lift_Panda
  target_episodes: 30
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
stage_dirs:
  pretrain: runs/lift_sim_cpu/pretrain
  policy: runs/lift_sim_cpu_30/policy
  finetune: runs/lift_sim_cpu_30/finetune
  value: runs/lift_sim_cpu_30/value
  eval: runs/lift_sim_cpu_30/eval
grid:
  - label: "30 demos"
    methods: [bc, vanilla, bootstrap, lps]
    names: {bc: "BC", vanilla: "LPS-sim*, vanilla value", bootstrap: "LPS-sim*, bootstrap value", lps: "LPS-sim*"}
