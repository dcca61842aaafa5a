# Quickstart: the whole chain in minutes on a CPU (`lps quickstart` runs it end to end).
# World-model pretraining on scripted robosuite Lift demos of two robots (IIWA, UR5e) with optical
# flow as the action, finetuning on the Panda with its own actions. The store is built by
# `lps quickstart`. The world model sees the wrist camera, where the cube between the fingers is
# visible (lift_sim_cpu.yaml says what a world model of the agentview image gets wrong); the
# policy sees both cameras. By hand:
#
#   for robot in IIWA UR5e; do lps collect robosuite --store data/quickstart.zarr --task Lift --robot $robot --episodes 12 --image-size 64; done
#   lps collect robosuite --store data/quickstart.zarr --task Lift --robot Panda --episodes 30 --image-size 64
#   lps flow compute --store data/quickstart.zarr --camera robot0_eye_in_hand
#   lps stats data/quickstart.zarr
#   lps train stage=all manifest=manifests/quickstart.yaml
name: quickstart
store: data/quickstart.zarr
preset: tiny
seed: 0
data:
  pretrain:
    - {dataset: Lift_IIWA, weight: 1.0}
    - {dataset: Lift_UR5e, weight: 1.0}
  target: Lift_Panda
  heldout_episodes: 2
  camera: robot0_eye_in_hand
world_model:
  # a little wider than `tiny` so that the open-loop report shows something after minutes
  image_size: 32
  deter: 64
  hidden: 64
  stoch: 8
  classes: 8
  cnn_depth: 8
  mlp_units: 64
  flow_depth: 8
  reward_bins: 63
pretrain:
  action_source: flow
  steps: 300
  batch_size: 8
  seq_len: 16
  lr: 3.0e-4
  log_every: 25
  ckpt_every: 100
finetune:
  from_pretrained: true
  steps: 300
  batch_size: 8
  seq_len: 16
  lr: 3.0e-4
  log_every: 25
  ckpt_every: 100
policy:
  # between `tiny` and `small`: learns Lift from 20 demos in minutes on 2 cores
  image_size: 64
  encoder_channels: [16, 16, 32, 32]
  down_dims: [32, 64, 128]
  step_embed_dim: 32
  n_groups: 8
  num_keypoints: 16
  image_feature_dim: 32
  inference_steps: 8
  steps: 2000
  batch_size: 32
  lr: 3.0e-4
  warmup_steps: 50
  ema_decay: 0.995
  log_every: 25
  ckpt_every: 200
value:
  # the four-task grids' value budget (20000 steps of 64 windows, each window imagined once with
  # 8 policy plans: value.plan_bank), about 2 minutes on 2 cores; manifests/quickstart_value.yaml
  # compares it with shorter values on the same dev episodes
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
  # 3 evaluation seeds x 10 dev episodes = 30 paired episodes per method: enough for the paired
  # interval against BC to say whether a gap of the size seen is more than chance, not for a
  # result (manifests/lift_sim_cpu.yaml is the protocol's table)
  methods: [bc, lps]
  episodes: 10
  seeds: [0, 1, 2]
  num_plans: 16
  execute_steps: 16
  max_steps: 150
  videos: 2
