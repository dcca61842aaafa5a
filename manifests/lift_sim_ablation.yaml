# Value-function ablation of the paper (Lift, Panda target, -sim pretraining): the same world
# model and policy steered by values trained three ways - `vanilla` (expert states only),
# `bootstrap` (policy states labelled with the expert reward) and `lps` (Algorithm 1).
# Reuses the stages and the finished BC / LPS evaluations of `lps experiment
# manifests/lift_sim.yaml` (50-demo variant); only the two ablation values are trained and
# evaluated here, for each training seed (the protocol of lift_sim.yaml).
#
#   lps experiment manifests/lift_sim_ablation.yaml
name: lift_sim_ablation
store: data/lift_sim.zarr
preset: small
seed: 0
data:
  pretrain:
    - {dataset: Lift_IIWA, weight: 1.0}
    - {dataset: Lift_UR5e, weight: 1.0}
    - {dataset: Lift_Kinova3, weight: 1.0}
  target: Lift_Panda
  target_episodes: 50
  heldout_episodes: 0
  camera: robot0_eye_in_hand
  policy_cameras: [agentview, robot0_eye_in_hand]
world_model:
  image_size: 64
policy:
  ckpt_every: 500
  select: best_dev
  select_episodes: 20
eval:
  split: test
  episodes: 25
  seeds: [0, 1]
train_seeds: [0, 1, 2]
stage_dirs:
  pretrain: runs/lift_sim/pretrain
  policy: runs/lift_sim_50/policy
  finetune: runs/lift_sim_50/finetune
  value: runs/lift_sim_50/value
  eval: runs/lift_sim_50/eval
grid:
  - label: "50 demos"
    methods: [bc, vanilla, bootstrap, lps]
    names: {bc: "BC", vanilla: "LPS-sim*, vanilla value", bootstrap: "LPS-sim*, bootstrap value", lps: "LPS-sim*"}
