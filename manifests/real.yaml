# -real: world-model pretraining on ~2,000 real-robot episodes of Open X-Embodiment, 500 from
# each of four robots: Google Robot (fractal20220817_data, RT-1), WidowX (bridge, BridgeData V2),
# Franka (taco_play) and KUKA iiwa (kuka, QT-Opt). The target is robosuite Lift on the Panda.
#
# Build the stores first. Each --data-dir is a TFDS dataset *version* directory as downloaded
# (e.g. gs://gresearch/robotics/fractal20220817_data/0.1.0). Episodes shorter than the
# world model's sequence length (32 at the small preset) cannot give a training window and
# very long ones would dominate sampling: keep 32..300 steps. The OXE primary camera is stored
# as `agentview`, the camera name the world model reads in every dataset of the mixture.
#
#   OXE=/path/to/tensorflow_datasets
#   for ds in fractal20220817_data/0.1.0 bridge/0.1.0 taco_play/0.1.0 kuka/0.1.0; do
#     lps ingest oxe --data-dir $OXE/$ds --store data/real.zarr --episodes 500 \
#       --min-len 32 --max-len 300 --image-size 128 --camera-name primary=agentview
#   done
#   lps flow compute --store data/real.zarr --camera agentview --param still_threshold=6 --param still_radius=4
#   lps collect robosuite --store data/sim.zarr --task Lift --robot Panda --episodes 100 --image-size 128
#   lps flow compute --store data/sim.zarr --camera agentview
#
# A real camera's sensor noise moves a fixed camera's static background: 0.4-1.0 px of flow for
# every DIS preset at 1.5 grey levels of noise, against 0.01 px with the still-pixel gate (6 grey
# levels, 4 px), which keeps 77-88% of the arm's moving pixels (benchmarks/flow_background.py,
# results/flow_background_noise1.5.json). Rendered frames have no noise and need no gate.
# Re-running an ingest resumes (episodes already in the store count towards --episodes).
# bridge/0.1.0 of the current TFDS catalog and Octo's bridge_dataset both ingest as `bridge`.
# Camera: the world model here sees the third-person `agentview` camera, the one OXE and
# human video share, at 64 px from images stored at 128 px: on Lift dev episodes the agentview
# world model steered as well as BC only in a store rendered at 128 px (LPS*, no pretraining,
# steering that store's policy: 92% against BC 94%; in the 84 px store 70% against 92%), and
# pretraining it on the other robots' agentview flow lowered that to 78%
# (benchmarks/results/lift_sim_cpu_camera128/, lift_sim_cpu_camera/).
# So expect third-person pretraining to steer below BC until a setting is found where it helps.
name: real
store: data/real.zarr
preset: small
data:
  pretrain:
    - {dataset: fractal20220817_data, weight: 1.0}
    - {dataset: bridge, weight: 1.0}
    - {dataset: taco_play, weight: 1.0}
    - {dataset: kuka, weight: 1.0}
  target: Lift_Panda
  target_store: data/sim.zarr
