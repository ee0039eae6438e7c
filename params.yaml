# One section per stage. Every knob has its default in the stage's config dataclass;
# this file is what `dvc repro` tracks.

# Logs to process. The default points at the simulated logs; point it at your own bags
# (ROS1 .bag, ROS2 bag folders, standalone .mcap; globs allowed) and drop `simulate`.
bags:
  - data/sim/*.mcap

# Where the per-bag stages (simulate, extract, register, map, label, shard) run: `local`
# (this process, bag after bag) or `ray` (one Ray task per bag; the same bytes). Not a
# stage dependency in dvc.yaml, since it does not change what is written.
executor:
  backend: local          # local | ray (or --executor on each command)
  address: null           # ray: a cluster to join (HOST:PORT, or auto); null starts a local one
  num_cpus: null          # ray's local cluster: CPUs (null: all of this machine's)
  temp_dir: .ray          # ray's local cluster: sessions, logs and sockets (keep the path short)

# The robot: topics, frames, LiDAR, motion source, footprint and collision radii, and
# the obstacle height band, in robots/<name>.yaml (pipeline/robot.py). Its keys appear in
# the sections that use them, and must not be set in those sections as well.
robot: husky_sim

# Profiles: this file is the `quick` profile (the default `dvc repro`). The `bench`
# profile (more worlds, longer drives) is the same chain with the overrides listed in
# README "Profiles" (`dvc exp run -S ...`).
simulate:
  seed: 7
  # 3 wandering drives of 480 s: about 1,100 distinct 1 m places, so that train holds
  # >= 800 and test >= 200 (docs/DECISIONS.md "Default parameters")
  worlds: 3
  duration_s: 480.0
  out: data/sim
  # `dvc repro` only reads the standalone .mcap (see `bags:`); the other three formats
  # (bag, ros2_sqlite3, ros2_mcap) hold the same drive and are written by the tests.
  formats: [mcap]
  # a VLP-16 at 5 Hz with every second firing column: the cost of the whole data chain
  # is per point and per scan, and it limits how many places the default holds
  azimuth_step_deg: 0.4
  rate_hz: 5.0
  odom_hz: 50.0
  # the teleoperator's hard left-right swerves: enough of them that the challenge
  # subset's "expert jerk > 5 m/s^3" criterion fires on test samples
  swerves_per_100m: 2.0
  swerve_period_s: 1.0

extract:
  msg_dir: null          # folder of .msg files for ROS2 bags without type definitions
  row_group_scans: 16    # scans per Parquet row group (bounds memory while streaming)
  zstd_level: 1

register:
  icp: true                 # scan-to-local-map point-to-plane ICP on top of odometry
  voxel_m: 0.2              # scan / local-map voxel for ICP
  map_voxel_m: 0.1          # voxel of the accumulated map.pcd
  max_odom_gap_s: 0.1       # odom samples further apart around a scan -> source "gap" (one 10 Hz period)
  max_correspondence_m: 0.4
  max_iterations: 20
  min_fitness: 0.5          # below: fall back to the odometry increment
  max_rmse_m: 0.25
  max_correction_m: 0.5     # ICP moving the guess further is implausible -> fall back
  max_correction_deg: 5.0
  local_map_keyframes: 12   # rolling window: memory flat in bag length
  keyframe_dist_m: 1.0
  keyframe_angle_deg: 10.0
  normal_radius_m: 1.0
  normal_max_nn: 20
  max_source_points: 3000
  ground_share: 0.3         # of those, at most this share from the ground (structure pins x, y, yaw)
  ground_below_m: -0.3      # sensor-frame z below which a point counts as ground-ish
  seed: 0
  deskew: true              # motion-compensate sweeps with odometry (uses t_offset)
  fuse_odometry: true       # blend ICP with the odometry increment by information (degenerate scenes keep odometry)
  icp_sigma_m: 0.05
  prior_sigma_m: 0.005      # per-scan odometry increment uncertainty
  prior_sigma_deg: 0.05
  level: true               # level trajectory + map by the plane of the driven path (start tilt is unobservable)
  level_min_extent_m: 5.0
  # loop closure after the sequential pass: revisits checked by ICP, a planar pose graph
  # (pipeline/geometry/loop_closure.py; docs/DECISIONS.md "Loop closure")
  loops:
    enabled: true
    keyframe_dist_m: 2.0
    search_radius_m: 6.0    # drift at a revisit stays under this (xy, current estimate)
    min_gap_s: 30.0         # a candidate this much earlier, else it is odometry
    min_fitness: 0.6
    max_rmse_m: 0.16
    max_correction_m: 4.0

map:
  resolution_m: 0.1
  inflation_m: 0.4          # collision radius 0.3 + half a cell 0.05 + range noise, rounded up (DESIGN §6)
  clearance_weight: 1.0
  clearance_decay_m: 0.5
  unknown_is_lethal: true
  # the map's own obstacle band above the local ground. It starts 5 cm below the robot's
  # height_band_m (robots/), as it did before the profile existed; taking the profile's
  # band here would change every map and label (docs/DECISIONS.md "Robot profile")
  obstacle_z_min_m: 0.15
  obstacle_z_max_m: 1.5
  ground_tolerance_m: 0.1
  ground_cell_m: 1.0        # coarse per-cell min-z ground estimate ...
  ground_window_m: 5.0      # ... grey-opened over this window (wider than obstacle footprints)
  # returns farther than this are not used: a VLP-16 at 0.6 m sees a low obstacle
  # beyond ~20 m only at its foot, below the band (docs/DECISIONS.md "What the map
  # misses, and why"; bench/probe_map_passes.py)
  max_range_m: 20.0
  azimuth_bins: 1440        # beam traversal resolution (0.25 deg)
  free_margin_m: 0.15
  # a beam clears a cell only where it runs at most this high above the ground there
  # (null: at any height); a beam over a low rock says nothing of the rock's cells
  beam_pass_height_m: 0.3
  min_hits: 2               # evidence: scans that saw an obstacle in the cell ...
  occupied_ratio: 0.25      # ... and hits / (hits + beam passes)
  align_range_m: 12.0       # per-scan plane fit of near ground residuals (removes height/tilt offsets)
  align_tolerance_m: 0.3
  align_min_points: 200
  pad_m: 1.0
  free_check_radius_m: 1.0
  scan_stride: 1

label:
  lidar_hz: 3.0             # anchors per second (the paper's LiDAR rate)
  goals_per_anchor: 2       # samples per anchor (places, not goals, are what the default lacks)
  train_goal_max_m: 60.0    # train goals within this distance
  test_goal_min_m: 50.0     # test goals beyond this distance
  test_goal_max_m: 100.0    # ... and within this cap
  max_goal_tries: 200       # candidate draws per goal
  anchors_per_search: 3     # consecutive anchors sharing their goals (one search per goal)
  max_arc_m: 15.0           # labels cut at this arc length, 16 waypoints
  pull_margin_m: 0.2        # extra clearance of string-pulled shortcuts
  scan_obstacles: true      # plan on the map + each sample cloud's obstacles (GT PCR 0)
  seed: 0

split:
  by: block                 # block (spatial, the paper) or bag
  # 25 m, not DESIGN's 50 m: two short simulated drives cover only a few 50 m blocks, and
  # with so few the test blocks missed every swerving stretch (see docs/DECISIONS.md)
  block_m: 25.0
  test_fraction: 0.2        # share of blocks (or bags) held out
  test_bags: []             # with by: bag, bag ids or stems to hold out
  ensure_both: true         # a bag that visits >= 2 blocks feeds both splits
  # seed 2, not 0: with seed 0 the held-out blocks held no cluttered patch (see docs/DECISIONS.md)
  seed: 2

shard:
  seed: 0
  crop_radius_m: 30.0
  voxel_m: 0.1
  max_shard_mb: 96.0
  check_labels: true        # leave out labels that still hit their own cloud (metrics test)

challenge:
  width_m: 2.0
  clutter: 0.15
  expert_jerk: 5.0
  length_ratio: 1.5
  mode: any
  split: test
  clutter_radius_m: 3.0
  width_cap_m: 10.0
  jerk_hz: 10.0
  jerk_interpolation: cubic
  unknown_blocks_width: false

# the collision radius and the obstacle band come from the robot profile (robots/)
metrics:
  dt: 0.1
  success_fde_m: 0.5
  densify_m: 0.05

train:
  preset: quick
  seed: 0
  device: auto
  loss:
    simple: 1.0
    imit: 0.1
    smooth: 0.1
    coll: 1.0
    stage2_smooth_mult: 2.0
    stage2_coll_mult: 3.0
    r_safe: 0.3             # = the robot's collision_radius_m (robots/): 0.4 and 0.45 kept the overfit test off its goals (docs/DECISIONS.md)
    dtw_gamma: 0.1
    coll_step_m: 0.1        # L_coll along the densified path (null: the paper's waypoints only)
    aux_t_power: 0.5        # imit/smooth/coll of a row weighted by alpha_bar_t^0.5
  # the paper's output form for every row: waypoints straight from the network. `true`
  # predicts a residual around the straight line to the goal, which makes FDE nearly
  # free for deterministic regressors (BC FDE 0.002 m) and hides DTG's missed goals.
  model:
    target_anchor: false
    # every row plans in the goal frame (the scene turned about the robot so that the goal
    # lies on +x, the plan turned back): not in the paper; chosen with bench/probe_fit.py
    # on the train split's validation part (docs/DECISIONS.md "Goal frame")
    goal_frame: true
  data:
    max_points: 4096
    max_obstacles: 1024
    val_fraction: 0.1
    obstacle_share: 0.5     # the point cap keeps obstacle points first, up to half of it
    augment: true           # random yaw rotation and mirroring of training rows
    augment_yaw_deg: 180.0
    augment_mirror: true
    # rows whose straight line to the goal collides, drawn as this share of every batch
    # (35 % of the quick train part); with goal_frame, what teaches the detours
    line_hit_share: 0.8
  presets:
    quick:
      epochs: 15
      stage1_epochs: 10
      # 400 steps: bench/probe_fit.py's budget, where goal_frame + line_hit_share first
      # steered (val); every row is under-trained at it (see README "Measured figures")
      max_steps: 400
      batch_size: 32
      lr: 0.002
      weight_decay: 0.0001
      warmup_steps: 50
      grad_clip: 1.0
      ema_decay: 0.99
      num_workers: 0
      threads: 2                # dvc repro runs one stage at a time: use both cores
      val_every: 100
      val_samples: 64
      val_steps: 10
      checkpoint_every: 100
      model:
        ssp: {selection: pillars, max_nodes: 256, pillar_m: 0.4, ground_pillar_m: 2.0, region_m: 16.0, ground_share: 0.2, k: 8, hidden: 32, layers: 3, env_dim: 64, vel_channels: 16}
        # the w/o-GNN ablation's BEV U-Net at a capacity comparable to SSP's (37k vs 145k
        # parameters at the BEV defaults)
        bev: {hidden: 8, env_dim: 64, vel_channels: 16}
        gtgru: {hidden: 64, attn_dim: 32, k_env: 16, self_condition: true, geometry: true}
        diffusion: {steps: 100}
    # quick's model and loss at 2,000 steps on one core (~8 min per row here): how far
    # the ordering moves with training budget, outside the 20-minute default DAG
    long:
      epochs: 100
      stage1_epochs: 60
      max_steps: 2000
      batch_size: 32
      lr: 0.002
      weight_decay: 0.0001
      warmup_steps: 100
      grad_clip: 1.0
      ema_decay: 0.995
      num_workers: 0
      threads: 1
      val_every: 500
      val_samples: 64
      val_steps: 10
      checkpoint_every: 500
      model:
        ssp: {selection: pillars, max_nodes: 256, pillar_m: 0.4, ground_pillar_m: 2.0, region_m: 16.0, ground_share: 0.2, k: 8, hidden: 32, layers: 3, env_dim: 64, vel_channels: 16}
        bev: {hidden: 8, env_dim: 64, vel_channels: 16}
        gtgru: {hidden: 64, attn_dim: 32, k_env: 16, self_condition: true, geometry: true}
        diffusion: {steps: 100}
    paper:
      epochs: 200
      stage1_epochs: 120
      batch_size: 128
      lr: 0.0005
      weight_decay: 0.0001
      warmup_steps: 1000
      grad_clip: 1.0
      ema_decay: 0.999
      num_workers: 8
      val_every: 1000
      val_samples: 512
      val_steps: 10
      checkpoint_every: 1000
      data: {max_points: 16384, max_obstacles: 4096, cache: false}
      model:
        ssp: {selection: pillars, max_nodes: 1024, pillar_m: 0.3, region_m: 16.0, k: 8, hidden: 128, layers: 4, env_dim: 256}
        gtgru: {hidden: 256, attn_dim: 128, k_env: 32, self_condition: true, geometry: true}
        diffusion: {steps: 100}

eval:
  sampler: ddim
  steps: 10
  seed: 0
  batch_size: 64
  latency_runs: 20
  plot_samples: 12
  device: auto
  threads: 2                # planning the split: both cores (the plans are the same bytes at 1)
  latency_threads: 1        # every row's latency is timed on one thread
  spread_samples: 128       # rows re-planned with seed + 1 for plan_spread_m
  train_max_samples: 256    # the train split is scored on this many rows (memorising vs not seeing)
  visibility_radius_m: 0.5  # encoder_visibility: a line's first hit within this of a node
  # `drift eval --refine` (not in the paper): plans bent away from the planner's own
  # obstacle points; chosen on the train split's validation part with
  # bench/probe_guidance.py (docs/DECISIONS.md "Collision refinement")
  refinement:
    scale: 3.0
    radius_m: 0.5
    iterations: 30
    step_m: 0.15
    smooth: 0.03
    reach_m: 18.0
    cell_m: 0.1
    offsets_m: [0.0, -1.0, 1.0, -2.0, 2.0, -4.0, 4.0]
    select_deviation: 0.01

plan:
  sampler: ddim
  steps: 10
  seed: 0
  device: auto
  threads: 1
  extract:
    lidar_hz: 3.0
    frames: 3
    crop_radius_m: 30.0
    voxel_m: 0.1
    horizon_m: 15.0
    min_path_m: 1.0
    max_anchors: 50

# `drift report`: Table I (reports/results.md/.json), its plots, and the README block.
report:
  runs: runs
  out: reports
  readme: README.md
  dataset: dataset        # shards for the trajectory grid
  fde_step_m: 0.05        # success-vs-FDE curve: thresholds step, 2*step, ..., fde_max_m
  fde_max_m: 2.0
  grid_samples: 4         # trajectory grid: rows (the same samples for every method)
  grid_split: challenge
  grid_seed: 0
  grid_sampler: ddim
  grid_steps: 10
