# TwoArmTransport's whole chain at the quickstart's budget (minutes on 2 CPU cores): the
# -sim setting of transport_sim.yaml (pretrain on the other robots' wrist-camera flow, finetune
# and train the policy on the Panda) with the quickstart's model sizes and steps, evaluated
# on dev episodes at Transport's robomimic horizon (700 steps). It shows that every stage
# runs on the bimanual task and its 14-D action; at this budget neither method is expected to
# solve the task (the scripted demos are ~550 steps of two arms; transport_sim_cpu.yaml is the
# protocol's grid). By hand:
#
#   lps collect robosuite --store data/transport_quick.zarr --task TwoArmTransport --robot UR5e --episodes 6 \
#       --image-size 64 --cameras agentview,robot0_eye_in_hand
#   lps collect robosuite --store data/transport_quick.zarr --task TwoArmTransport --robot IIWA --episodes 6 \
#       --image-size 64 --cameras agentview,robot0_eye_in_hand
#   lps collect robosuite --store data/transport_quick.zarr --task TwoArmTransport --robot Panda --episodes 14 \
#       --image-size 64 --cameras agentview,robot0_eye_in_hand
#   lps flow compute --store data/transport_quick.zarr --camera robot0_eye_in_hand
#   lps stats data/transport_quick.zarr
#   lps train stage=all manifest=manifests/transport_quick.yaml
#   lps eval manifest=manifests/transport_quick.yaml
name: transport_quick
store: data/transport_quick.zarr
preset: tiny
seed: 0
data:
  pretrain:
    - {dataset: TwoArmTransport_UR5e, weight: 1.0}
    - {dataset: TwoArmTransport_IIWA, weight: 1.0}
  target: TwoArmTransport_Panda
  heldout_episodes: 2
  camera: robot0_eye_in_hand
  policy_cameras: [agentview, robot0_eye_in_hand]
world_model:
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
  ckpt_every: 500
value:
  mode: lps
  horizon: 16
  units: 64
  layers: 2
  steps: 300
  batch_size: 16
  log_every: 25
  ckpt_every: 100
eval:
  methods: [bc, lps]
  episodes: 8
  seeds: [0]
  num_plans: 16
  execute_steps: 16
  max_steps: 700  # TwoArmTransport's robomimic horizon (the tiny preset's 20 would end every episode early)
  videos: 1
