# -mix: world-model pretraining on everything at once: the -sim robots (robosuite Lift on IIWA,
# UR5e and Kinova3), the -real robots (four Open X-Embodiment datasets, ~2,000 episodes) and
# human play video. The target is robosuite Lift on the Panda.
#
# Build the stores first (the -real commands are those of manifests/real.yaml):
#
#   for robot in IIWA UR5e Kinova3 Panda; do
#     lps collect robosuite --store data/sim.zarr --task Lift --robot $robot --episodes 100 --image-size 128
#   done
#   OXE=/path/to/tensorflow_datasets
#   for ds in fractal20220817_data/0.1.0 bridge/0.1.0 taco_play/0.1.0 kuka/0.1.0; do
#     lps ingest oxe --data-dir $OXE/$ds --store data/real.zarr --episodes 500 \
#       --min-len 32 --max-len 300 --image-size 128 --camera-name primary=agentview
#   done
#   lps ingest video /path/to/human_videos/*.mp4 --store data/human.zarr --dataset human_video \
#     --image-size 128 --camera-name agentview
#   lps flow compute --store data/sim.zarr --camera agentview
#   for s in data/real.zarr data/human.zarr; do   # real cameras: the still-pixel gate (manifests/real.yaml says why)
#     lps flow compute --store $s --camera agentview --param still_threshold=6 --param still_radius=4
#   done
#
# Every dataset stores the camera the world model reads as `agentview`. Weights are per
# dataset; the three groups get equal total weight (sim 3 x 1/3, real 4 x 1/4, human 1).
# Camera: the world model here sees the third-person `agentview` camera, the one OXE and
# human video share, at 64 px from images stored at 128 px: on Lift dev episodes the agentview
# world model steered as well as BC only in a store rendered at 128 px (LPS*, no pretraining,
# steering that store's policy: 92% against BC 94%; in the 84 px store 70% against 92%), and
# pretraining it on the other robots' agentview flow lowered that to 78%
# (benchmarks/results/lift_sim_cpu_camera128/, lift_sim_cpu_camera/).
# So expect third-person pretraining to steer below BC until a setting is found where it helps.
name: mix
store: data/sim.zarr
preset: small
data:
  pretrain:
    - {dataset: Lift_IIWA, weight: 0.3333}
    - {dataset: Lift_UR5e, weight: 0.3333}
    - {dataset: Lift_Kinova3, weight: 0.3333}
    - {dataset: fractal20220817_data, weight: 0.25, store: data/real.zarr}
    - {dataset: bridge, weight: 0.25, store: data/real.zarr}
    - {dataset: taco_play, weight: 0.25, store: data/real.zarr}
    - {dataset: kuka, weight: 0.25, store: data/real.zarr}
    - {dataset: human_video, weight: 1.0, store: data/human.zarr}
  target: Lift_Panda
