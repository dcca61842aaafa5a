# The grid of manifests/lift_sim.yaml (BC / LPS* / LPS-sim* at 30 and 50 Panda demos) at a budget
# two CPU cores can afford, under the evaluation protocol (DESIGN.md): a world model of deter 256
# on the 64 px wrist camera (2000 pretrain and 2000 finetune steps), the `small` diffusion policy
# (84 px, two cameras), a small value (500 steps). One command from a fresh clone builds the
# store (store_recipe below), trains and evaluates everything and writes the table:
#
#   lps experiment manifests/lift_sim_cpu.yaml            (or --jobs 2: two chains side by side)
#
# Protocol:
# - 3 training seeds (train_seeds): each trains its own policy, finetuned world model and value
#   (runs/<variant>/<stage>/seed<k>/). Pretraining is shared: one pretrained world model
#   (runs/lift_sim_cpu/pretrain, seed 0) for every LPS-sim* row and training seed, as the paper
#   pretrains once.
# - BC converged and chosen on dev episodes: 6000 policy steps, a checkpoint every 1000, each
#   rolled out on 20 dev episodes; the best one (policy.select: best_dev) is what BC and steering
#   use. The learning curve lands in runs/<variant>/policy/seed<k>/selection/curve.{json,png}.
#   (At 2000 steps BC was still climbing: benchmarks/results/bc_lift.json. Under this manifest, training
#   seed 0 at 30 demos: 15/40/80/90/95/95% dev success at 1k..6k steps, a plateau from 4k:
#   benchmarks/results/lift_sim_cpu_protocol/.)
# - Test episodes: 2 evaluation seeds x 25 episodes = 50 per training seed, the same 50 for every
#   method and training seed (paired), at robomimic's Lift horizon of 400 steps
#   (lpsdata.sim.EVAL_HORIZON; eval.max_steps unset). Reported: mean ± std over training seeds,
#   steps to success, and against BC a paired bootstrap 95% interval and McNemar's p over the
#   150 paired test episodes of a row.
# - LPS* is compute-matched (compute_matched: true): its from-scratch world model trains for
#   pretrain.steps + finetune.steps = 4000 steps.
#
# Cost on two idle CPU cores (per-step figures of benchmarks/results and the README: policy
# train step ~0.26 s at batch 32 (bc_lift.json: 2000 steps in 526 s), world-model step at batch
# 8 x 16 ~0.2 s (wm_speed.json: 0.82 s at 16 x 32), value step ~0.3 s, env step with two 84 px
# cameras ~30 ms, steering decision B=16 ~0.13 s (steering_latency.json), a rollout of 400 steps
# when it fails; scripted collection ~13 steps/s (collect_speed.json)):
#   store: 350 demos x ~65 steps                                 ~30 min
#   pretrain 2000 steps (once)                                   ~7 min
#   6 policies x 6000 steps                                      ~2.6 h
#   6 selections x 6 checkpoints x 20 dev episodes (~12-16 s each: early checkpoints fail more
#   and a failure runs 400 steps)                                ~2.4-3.2 h (1.0-1.3 h batched on both cores)
#   6 x (finetune 2000 + scratch 4000 + 2 values x 500 steps)    ~2.5 h
#   test: 6 rows x 3 seeds x 50 episodes (~12-13 s each)         ~3.1 h (1.3 h batched on both cores)
# about 11-12 h of single-process time, 7.5-8.5 h of wall-clock time with evaluation batched over
# eval.envs 4 simulator processes (eval_speed.json: 1.24x the episodes/min of two processes). The
# previous grid (one training seed, a 120-step cap) took about 80 min. An estimate from
# those per-step figures, not a measurement. Everything resumes: re-run the command after a stop.
#
# Why the wrist camera: a world model of the 32 px agentview image (the first version of this
# grid) could not see whether the cube was between the fingers. Its value function preferred
# plans that close the gripper early (benchmarks/steering_choice.py: the chosen plan's gripper
# action +0.34 above the average plan's, the chosen plan 1.35x farther from the demo's actions
# than the average plan) and LPS fell to 0-4% success. On the wrist camera the chosen plan is
# 0.89x the average plan's distance. That choice was made on the retired evaluation seeds
# (before the dev/test split); re-checking it on dev episodes is a dev experiment of its own.
name: lift_sim_cpu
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
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=lift_sim_cpu_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_cpu_30/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/lift_sim_cpu/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=lift_sim_cpu_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_cpu_50/policy"]
    compute_matched: true
    methods: [lps]
    names: {lps: "LPS*"}
