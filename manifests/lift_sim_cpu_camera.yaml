# Which camera the world model sees, decided on dev episodes (the protocol's rule for every
# design choice): LPS-sim* with a world model of the wrist camera (robot0_eye_in_hand, what
# lift_sim_cpu.yaml uses), one of the agentview camera, and one pretrained on agentview (its
# flow) that sees the wrist camera beside it from finetuning on (data.extra_cameras: what
# pretraining on third-person video of other robots or people allows), all 64 px, all steering
# the same 30-demo policy of lift_sim_cpu.yaml (training seed 0, its checkpoint chosen on dev),
# on 50 dev episodes at the Lift horizon; and one of the agentview image's workspace alone
# (world_model.crop). The wrist camera was first chosen on the retired
# evaluation seeds; this grid is the dev-episode evidence.
#
#   lps experiment manifests/lift_sim_cpu_camera.yaml
#
# Reuses the 30-demo runs of `lps experiment manifests/lift_sim_cpu.yaml` (the policy, the
# wrist-camera pretraining, finetuning and value of training seed 0); its evaluations go to
# runs/lift_sim_cpu_camera*/eval/ (dev), never to the grid's test evaluations. The agentview
# world model needs its own pretraining (and the store's agentview flow, which store_recipe adds);
# the agentview + wrist row finetunes that pretraining.
name: lift_sim_cpu_camera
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
train_seeds: [0]
store_recipe:
  collect:
    - {task: Lift, robot: IIWA, episodes: 100, image_size: 84, seed: 0}
    - {task: Lift, robot: UR5e, episodes: 100, image_size: 84, seed: 0}
    - {task: Lift, robot: Kinova3, episodes: 100, image_size: 84, seed: 0}
    - {task: Lift, robot: Panda, episodes: 50, image_size: 84, seed: 0}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
    - {camera: agentview, method: dis-medium}
  stats: true
grid:
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain",
          "stage_dirs.eval=runs/lift_sim_cpu_camera/eval"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*, wrist camera"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera_agentview", "data.target_episodes=30", "data.camera=agentview",
          "stage_dirs.pretrain=runs/lift_sim_cpu_camera_agentview/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_30/policy"]
    methods: [lps]
    names: {lps: "LPS-sim*, agentview camera"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera_both", "data.target_episodes=30", "data.camera=agentview",
          "data.extra_cameras=[robot0_eye_in_hand]", "stage_dirs.pretrain=runs/lift_sim_cpu_camera_agentview/pretrain",
          "stage_dirs.policy=runs/lift_sim_cpu_30/policy"]
    methods: [lps]
    names: {lps: "LPS-sim*, agentview + wrist cameras"}
  # the same, the wrist camera's gate at its own learning rate (finetune.gate_lr): at the stage's
  # 3e-4 the gate above reached only -0.13 in 2000 steps (at 1e-2: -0.28, the same wrist image
  # error, 56% on dev against 72%; benchmarks/results/lift_sim_cpu_camera/)
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera_both_gate", "data.target_episodes=30", "data.camera=agentview",
          "data.extra_cameras=[robot0_eye_in_hand]", "finetune.gate_lr=0.01",
          "stage_dirs.pretrain=runs/lift_sim_cpu_camera_agentview/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_30/policy"]
    methods: [lps]
    names: {lps: "LPS-sim*, agentview + wrist cameras, gate lr 1e-2"}
  # the workspace of the agentview image (rows 8-59, columns 17-67 of the stored 84 px: the
  # cube, the gripper over it and the lift) at the world model's 64 px, 1.7x the cube's pixels
  # of the whole image resized; pretrained on the other robots' flow of the same box
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera_agentview_crop", "data.target_episodes=30", "data.camera=agentview",
          "world_model.crop.agentview=[0.1,0.2,0.6,0.6]",
          "stage_dirs.pretrain=runs/lift_sim_cpu_camera_agentview_crop/pretrain", "stage_dirs.policy=runs/lift_sim_cpu_30/policy"]
    methods: [lps]
    names: {lps: "LPS-sim*, agentview workspace crop"}
  # the agentview world model without pretraining (finetuned from scratch, the LPS* of the
  # protocol's tables): on a 128 px store of the same demos (lift_sim_cpu_camera128.yaml) the
  # agentview LPS* rows were within 4 points of BC, where the pretrained agentview row above is
  # 26 below; this row asks the same of this store and this policy
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera_agentview_scratch", "data.target_episodes=30", "data.camera=agentview",
          "finetune.from_pretrained=false", "stage_dirs.policy=runs/lift_sim_cpu_30/policy"]
    methods: [lps]
    names: {lps: "LPS*, agentview camera (no pretraining)"}
  # the same world model steered by a value at the paper's budget (20000 steps x 64 windows, from
  # a plan bank of 8 plans per window) instead of 500 x 16 (~20 min with its dev evaluation)
  - label: "30 demos"
    set: ["name=lift_sim_cpu_camera_agentview_scratch_valuebank", "data.target_episodes=30", "data.camera=agentview",
          "finetune.from_pretrained=false", "stage_dirs.policy=runs/lift_sim_cpu_30/policy",
          "stage_dirs.finetune=runs/lift_sim_cpu_camera_agentview_scratch/finetune",
          "value.plan_bank=8", "value.steps=20000", "value.batch_size=64", "value.ckpt_every=5000", "value.log_every=200"]
    methods: [lps]
    names: {lps: "LPS*, agentview camera (no pretraining), value 20000 x 64"}
