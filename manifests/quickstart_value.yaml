# How long the quickstart's value trains, on the quickstart's own dev episodes: its policy and
# world model steered by seven values, beside BC, on the 30 paired dev episodes `lps quickstart`
# evaluates (3 evaluation seeds x 10, horizon 150):
# - the value quickstart.yaml trains (20000 steps of 64 windows from a plan bank of 8 policy
#   plans per window, the four-task grids' setting): the first row, the quickstart's own runs;
# - the same bank, 15000, 10000, 4000 and 2000 steps (one training run stopped at four points);
# - the value the quickstart trained before (300 steps of 16 windows, one fresh plan each);
# - the quickstart's budget from a bank of 32 plans per window instead of 8 (does the value lose
#   its ranking of plans by fitting a small fixed bank? benchmarks/results/quickstart_value/).
#
#   lps quickstart && lps experiment manifests/quickstart_value.yaml
#
# The table lands in runs/quickstart/runs/quickstart_value/experiment/. After `lps quickstart`
# only the other values train and are evaluated (~15 min on 2 cores). From a fresh clone the
# store_recipe collects the quickstart's store (the same scripted demos: the same robots,
# episodes, cameras, image size and seed) and the grid trains what is missing.
# 30 paired episodes tell a gap of about 25 points from chance, not a smaller one.
name: quickstart_value
store: runs/quickstart/store.zarr
runs_dir: runs/quickstart/runs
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
  split: dev  # lps experiment evaluates on test episodes unless told; this grid decides
  methods: [bc, lps]
  episodes: 10
  seeds: [0, 1, 2]
  num_plans: 16
  execute_steps: 16
  max_steps: 150
  videos: 2
store_recipe:
  collect:
    - {task: Lift, robot: IIWA, episodes: 12, image_size: 64, seed: 0}
    - {task: Lift, robot: UR5e, episodes: 12, image_size: 64, seed: 0}
    - {task: Lift, robot: Panda, episodes: 30, image_size: 64, seed: 0}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
grid:
  - label: "quickstart"
    set: ["name=quickstart"]
    methods: [bc, lps]
    names: {lps: "LPS, value 20000 x 64 (bank of 8 plans)"}
  - label: "quickstart"
    set: ["name=quickstart_value15000", "stage_dirs.pretrain=runs/quickstart/runs/quickstart/pretrain",
          "stage_dirs.policy=runs/quickstart/runs/quickstart/policy",
          "stage_dirs.finetune=runs/quickstart/runs/quickstart/finetune", "value.steps=15000"]
    methods: [lps]
    names: {lps: "LPS, value 15000 x 64 (bank of 8 plans)"}
  - label: "quickstart"
    set: ["name=quickstart_value10000", "stage_dirs.pretrain=runs/quickstart/runs/quickstart/pretrain",
          "stage_dirs.policy=runs/quickstart/runs/quickstart/policy",
          "stage_dirs.finetune=runs/quickstart/runs/quickstart/finetune", "value.steps=10000"]
    methods: [lps]
    names: {lps: "LPS, value 10000 x 64 (bank of 8 plans)"}
  - label: "quickstart"
    set: ["name=quickstart_value4000", "stage_dirs.pretrain=runs/quickstart/runs/quickstart/pretrain",
          "stage_dirs.policy=runs/quickstart/runs/quickstart/policy",
          "stage_dirs.finetune=runs/quickstart/runs/quickstart/finetune", "value.steps=4000",
          "value.ckpt_every=1000", "value.log_every=100"]
    methods: [lps]
    names: {lps: "LPS, value 4000 x 64 (bank of 8 plans)"}
  - label: "quickstart"
    set: ["name=quickstart_value2000", "stage_dirs.pretrain=runs/quickstart/runs/quickstart/pretrain",
          "stage_dirs.policy=runs/quickstart/runs/quickstart/policy",
          "stage_dirs.finetune=runs/quickstart/runs/quickstart/finetune", "value.steps=2000", "value.ckpt_every=1000", "value.log_every=100"]
    methods: [lps]
    names: {lps: "LPS, value 2000 x 64 (bank of 8 plans)"}
  - label: "quickstart"
    set: ["name=quickstart_value300", "stage_dirs.pretrain=runs/quickstart/runs/quickstart/pretrain",
          "stage_dirs.policy=runs/quickstart/runs/quickstart/policy",
          "stage_dirs.finetune=runs/quickstart/runs/quickstart/finetune", "value.plan_bank=0",
          "value.steps=300", "value.batch_size=16", "value.ckpt_every=100", "value.log_every=25"]
    methods: [lps]
    names: {lps: "LPS, value 300 x 16 (fresh plans)"}
  - label: "quickstart"
    set: ["name=quickstart_value_bank32", "stage_dirs.pretrain=runs/quickstart/runs/quickstart/pretrain",
          "stage_dirs.policy=runs/quickstart/runs/quickstart/policy",
          "stage_dirs.finetune=runs/quickstart/runs/quickstart/finetune", "value.plan_bank=32"]
    methods: [lps]
    names: {lps: "LPS, value 20000 x 64 (bank of 32 plans)"}
