# Controls for steering, on dev episodes: the consensus of the plans, and the oracle. On Can's
# demo frames (benchmarks/steering_choice.py, 30 demos, training seeds 0 and 1, 166 decisions of
# 16 plans) the value's chosen plan is 1.33x / 1.24x the average plan's distance from the demo's
# actions: it pulls away from the expert. The plan nearest the other plans
# (lpstrain.steering.Consensus: no world model, no value) is 0.83x / 0.84x. So, in closed loop on
# the same 50 dev episodes at Can's horizon, per training seed: BC (the policy alone), consensus
# (16 plans, the one nearest the others, 8 steps of it executed: the grid's planner settings),
# LPS-sim* (the grid's value) and the oracle (the same 16 plans, each one's 8 steps tried in the
# simulator itself and undone, the one that solves the task soonest, else with the highest shaped
# reward, executed: lpstrain.steering.Oracle). A value worth its imagination beats consensus; the
# oracle is LPS with a perfect world model of the 8 executed steps and the task's shaped reward
# (its staged progress: reach, grasp, lift, hover) as the value.
#
#   lps experiment manifests/can_sim_cpu_consensus.yaml
#
# Reuses the 30-demo runs of `lps experiment manifests/can_sim_cpu.yaml` (the same settings:
# its pretraining, policies, world models and values); every evaluation here is on dev episodes,
# in runs/can_sim_cpu_consensus/eval/, never in the grid's test evaluations. Cost on two cores,
# with those runs done: per training seed BC ~5 min, consensus ~7 min, LPS-sim* ~9 min; the
# oracle runs in one simulator (16 x 8 simulator steps a decision), ~35 min of one core.
name: can_sim_cpu_consensus
store: data/can_sim.zarr
preset: small
seed: 0
data:
  pretrain:
    - {dataset: PickPlaceCan_IIWA, weight: 1.0}
    - {dataset: PickPlaceCan_UR5e, weight: 1.0}
    - {dataset: PickPlaceCan_Kinova3, weight: 1.0}
  target: PickPlaceCan_Panda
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
  steps: 30000  # chosen on dev episodes (can_sim_cpu.yaml's header)
  batch_size: 32
  lr: 3.0e-4
  warmup_steps: 100
  ema_decay: 0.995
  log_every: 25
  ckpt_every: 5000
  select: best_dev
  select_episodes: 20
value:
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
  split: dev
  episodes: 25
  seeds: [0, 1]
  workers: 1  # one job at a time, its episodes in eval.envs (default 4) simulator processes
  num_plans: 16
  execute_steps: 8
  videos: 1
train_seeds: [0, 1, 2]
store_recipe:
  collect:
    - {task: PickPlaceCan, robot: IIWA, episodes: 100, image_size: 84, seed: 0}
    - {task: PickPlaceCan, robot: UR5e, episodes: 100, image_size: 84, seed: 0}
    - {task: PickPlaceCan, robot: Kinova3, episodes: 100, image_size: 84, seed: 0}
    - {task: PickPlaceCan, robot: Panda, episodes: 50, image_size: 84, seed: 0}
  flow:
    - {camera: robot0_eye_in_hand, method: dis-medium}
  stats: true
grid:
  - label: "30 demos"
    set: ["name=can_sim_cpu_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/can_sim_cpu/pretrain",
          "stage_dirs.eval=runs/can_sim_cpu_consensus/eval"]
    methods: [bc, consensus, lps, oracle]
    names: {consensus: "Consensus of 16 plans", lps: "LPS-sim*", oracle: "Oracle of 16 plans (simulator lookahead)"}
