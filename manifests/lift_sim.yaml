# -sim: the paper's simulated cross-embodiment setting. The world model is pretrained on
# robosuite Lift demos of three robots (IIWA, UR5e, Kinova3; 100 each) with optical flow of the
# agentview camera as the action, then finetuned on 50 Panda Lift demos with the Panda's own
# normalized actions. The policy and the value function train on the Panda demos.
#
# Build the store first:
#
#   for robot in IIWA UR5e Kinova3; do
#     lps collect robosuite --store data/lift_sim.zarr --task Lift --robot $robot --episodes 100
#   done
#   lps collect robosuite --store data/lift_sim.zarr --task Lift --robot Panda --episodes 50
#   lps flow compute --store data/lift_sim.zarr --camera agentview
#   lps stats data/lift_sim.zarr
#
# Then `lps train stage=all manifest=manifests/lift_sim.yaml` (or `lps experiment` for the # The paper-style grid (`lps experiment manifests/lift_sim.yaml`): BC (the policy alone),
# LPS* (world model trained on the target demos only) and LPS-sim* (pretrained on the three
# other robots, finetuned on the target), at 30 and 50 target demos. The policy of a demo count
# is shared by its three rows and the pretrained world model by every LPS-sim* row.
grid:
  - label: "30 demos"
    set: ["name=lift_sim_30", "data.target_episodes=30", "stage_dirs.pretrain=runs/lift_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "30 demos"
    set: ["name=lift_sim_30_scratch", "data.target_episodes=30", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_30/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
  - label: "50 demos"
    set: ["name=lift_sim_50", "data.target_episodes=50", "stage_dirs.pretrain=runs/lift_sim/pretrain"]
    methods: [bc, lps]
    names: {lps: "LPS-sim*"}
  - label: "50 demos"
    set: ["name=lift_sim_50_scratch", "data.target_episodes=50", "finetune.from_pretrained=false",
          "stage_dirs.policy=runs/lift_sim_50/policy"]
    methods: [lps]
    names: {lps: "LPS*"}
