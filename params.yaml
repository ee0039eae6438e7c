# One section per stage. Every knob has its default in the stage's config dataclass;
# this file is what `dvc repro` tracks.

# Logs to process. The default points at the simulated logs; point it at your own bags
# (ROS1 .bag, ROS2 bag folders, standalone .mcap; globs allowed) and drop `simulate`.
bags:
  - data/sim/*.mcap

simulate:
  seed: 7
  worlds: 2
  duration_s: 180.0
  out: data/sim

extract:
  lidar_topic: null
  odom_topic: null

register:
  icp: true
  voxel_m: 0.2
  map_voxel_m: 0.1

map:
  resolution_m: 0.1
  robot_radius_m: 0.35

label:
  lidar_hz: 3.0
  seed: 0

shard:
  seed: 0
  crop_radius_m: 30.0
  voxel_m: 0.1

challenge:
  width_m: 2.0
  clutter: 0.15
  expert_jerk: 5.0
  length_ratio: 1.5
  mode: any
  split: test

metrics:
  dt: 0.1
  collision_radius: 0.3
  success_fde_m: 0.5

train:
  preset: quick
