# The evaluation protocol of lift_sim_cpu.yaml on `tiny` settings: a smoke run of the whole
# chain in a few minutes on a CPU, from nothing (the store is built from store_recipe). Its
# numbers mean nothing; its files have the layout of the real grid's.
#
#   lps experiment manifests/lift_protocol_tiny.yaml
#
# Builds data/lift_protocol_tiny.zarr (1 IIWA and 2 Panda demos at 32 px, wrist-camera flow,
# statistics), then for training seeds 0 and 1: the policy (checkpoints every 2 steps, each rolled
# out on 1 dev episode, the best one selected), the shared pretraining, finetuning, the value, a
# compute-matched from-scratch world model (pretrain.steps + finetune.steps), and 1 test
# episode per method and training seed; runs/lift_protocol_tiny/experiment/ holds the table.
name: lift_protocol_tiny
store: data/lift_protocol_tiny.zarr
preset: tiny
seed: 0
data:
  pretrain:
    - {dataset: Lift_IIWA, weight: 1.0}
  target: Lift_Panda
  heldout_episodes: 0
  camera: robot0_eye_in_hand
  policy_cameras: [agentview, robot0_eye_in_hand]
policy:
  select: best_dev
  select_episodes: 1
eval:
  split: test
  episodes: 1
  seeds: [0]
  max_steps: 12
  num_plans: 4
  execute_steps: 4
  videos: 0
train_seeds: [0, 1]
store_recipe:
  collect:
    - {task: Lift, robot: IIWA, episodes: 1, image_size: 32, seed: 0}
    - {task: Lift, robot: Panda, episodes: 2, image_size: 32, seed: 0}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
grid:
  - label: "2 demos"
    set: ["name=lift_protocol_tiny_2", "stage_dirs.pretrain=runs/lift_protocol_tiny/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "2 demos"
    set: ["name=lift_protocol_tiny_2_scratch", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_protocol_tiny_2/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
