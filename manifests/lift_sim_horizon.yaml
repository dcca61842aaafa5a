# Planning-horizon sweep (h = 4, 8, 16): how many steps of each plan are imagined, scored and
# executed before replanning. Reuses the 50-demo -sim stages of manifests/lift_sim.yaml; only
# evaluation runs here. A choice of planner setting: it is made on dev episodes (eval.split: dev),
# with the runs of training seed 0.
#
#   lps experiment manifests/lift_sim_horizon.yaml
name: lift_sim_horizon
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
  split: dev
  episodes: 25
  seeds: [0, 1]
train_seeds: [0]
stage_dirs:
  pretrain: runs/lift_sim/pretrain
  policy: runs/lift_sim_50/policy
  finetune: runs/lift_sim_50/finetune
  value: runs/lift_sim_50/value
grid:
  - {label: "h=4", set: [name=lift_sim_h4, eval.execute_steps=4], methods: [lps], names: {lps: "LPS-sim*"}}
  - {label: "h=8", set: [name=lift_sim_h8, eval.execute_steps=8], methods: [lps], names: {lps: "LPS-sim*"}}
  - {label: "h=16", set: [name=lift_sim_h16, eval.execute_steps=16], methods: [bc, lps], names: {bc: "BC", lps: "LPS-sim*"}}
