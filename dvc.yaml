# The whole chain, bags to Table I. Every stage calls an installed CLI and reads its own
# section of params.yaml, plus the robot profile that `robot:` names (robots/<name>.yaml).
# To run on your own logs, edit params.yaml only: point `bags:` at them and `robot:` at
# your robot's profile. `simulate --when-used` then writes no drive, and the
# `--ground-truth` folders stay empty, so registration and the map are not scored.
stages:
  simulate:
    # --when-used: no drive when `bags:` points elsewhere (your own logs)
    cmd: >-
      drift-data simulate --when-used --params params.yaml
      --report reports/pipeline/simulate.json
    deps:
      - pipeline/sim
      - schemas
    params:
      - bags
      - simulate
    outs:
      - data/sim:
          cache: false
      - reports/pipeline/simulate.json:
          cache: false

  extract:
    cmd: drift-data extract --out extract --params params.yaml
    deps:
      - data/sim
      - pipeline/io
      - schemas
    params:
      - bags
      - extract
      - robots/${robot}.yaml:
          - lidar_topic
          - odom_topic
          - odom_frame
          - base_frame
          - lidar_model
          - calibration
          - sensor_metadata
    outs:
      - extract:
          cache: false

  register:
    cmd: >-
      drift-data register extract --out register --ground-truth data/sim/truth
      --report reports/pipeline/register.json --params params.yaml
    deps:
      - extract
      - pipeline/geometry
      - pipeline/io
      - schemas
    params:
      - register
      - robots/${robot}.yaml:
          - base_frame
          - lidar_frame
          - lidar_min_range_m
          - odometry
    outs:
      - register:
          cache: false
      # the run's report (per-bag detail): an out, not a `dvc metrics show` column
      - reports/pipeline/register.json:
          cache: false

  map:
    cmd: >-
      drift-data map register --extract extract --out map --ground-truth data/sim/truth
      --report reports/pipeline/map.json --params params.yaml
    deps:
      - extract
      - register
      - pipeline/grids
      - pipeline/io
      - pipeline/geometry
      - schemas
    params:
      - map
      - robots/${robot}.yaml:
          - footprint_radius_m
          - lidar_min_range_m
    outs:
      - map
      # the run's report (per-bag detail): an out, not a `dvc metrics show` column
      - reports/pipeline/map.json:
          cache: false

  label:
    cmd: >-
      drift-data label extract --register register --map map --out labels
      --report reports/pipeline/label.json --params params.yaml
    deps:
      - extract
      - register
      - map
      - pipeline/labelling
      - pipeline/io
      - pipeline/geometry
      - pipeline/grids
      - schemas
    params:
      - label
      - split
      - shard.crop_radius_m
      - shard.voxel_m
      - metrics.densify_m
      - robots/${robot}.yaml:
          - collision_radius_m
          - height_band_m
    outs:
      - labels
      # the run's report (per-bag detail): an out, not a `dvc metrics show` column
      - reports/pipeline/label.json:
          cache: false

  shard:
    cmd: >-
      drift-data shard labels --extract extract --register register --map map --out dataset
      --params params.yaml
    deps:
      - labels
      - extract
      - register
      - map
      - pipeline/shards
      - pipeline/io
      - pipeline/geometry
      - pipeline/grids
      - pipeline/labelling
      - pipeline/mining
      - drift/metrics.py
      - schemas
    params:
      - shard
      - challenge
      - metrics.densify_m
      - robots/${robot}.yaml:
          - collision_radius_m
          - height_band_m
    outs:
      - dataset/train:
          cache: false
      - dataset/test:
          cache: false
      - dataset/meta:
          cache: false

  filter-challenge:
    cmd: >-
      drift-data filter-challenge dataset --no-update-info --report reports/challenge/challenge.json
      --params params.yaml
    deps:
      - dataset/test
      - dataset/meta
      - pipeline/mining
      - pipeline/shards
      - pipeline/tools
      - pipeline/geometry
      - pipeline/grids
      - pipeline/labelling
      - drift/metrics.py
      - schemas
    params:
      - challenge
    outs:
      - dataset/challenge:
          cache: false
      # the run's report (per-bag detail): an out, not a `dvc metrics show` column
      - reports/challenge/challenge.json:
          cache: false
    plots:
      - reports/challenge/hist_width_m.png:
          cache: false
      - reports/challenge/hist_clutter.png:
          cache: false
      - reports/challenge/hist_expert_jerk.png:
          cache: false
      - reports/challenge/hist_length_ratio.png:
          cache: false

  train:
    foreach:
      drift: --model drift
      bc: --model bc
      cvae: --model cvae
      s2tnet: --model s2tnet
      dtg: --model dtg
      drift_no_gnn: --model drift --ablate gnn
      drift_no_gtgru: --model drift --ablate gtgru
      drift_no_attention: --model drift --ablate attention
    do:
      cmd: drift train dataset --out runs/${key} ${item} --params params.yaml
      deps:
        - dataset/train
        - dataset/meta
        - drift/data.py
        - drift/diffusion.py
        - drift/distributed.py
        - drift/losses.py
        - drift/train.py
        - drift/models
        - pipeline/geometry/obstacles.py
        - drift/metrics.py
        - drift/refine.py
        - schemas
      params:
        - train
        - metrics
        - robots/${robot}.yaml:
            - collision_radius_m
            - height_band_m
      outs:
        - runs/${key}/model.pt
        - runs/${key}/config.json
        - runs/${key}/stats.json
        - runs/${key}/last.pt:
            persist: true
            cache: false
        - runs/${key}/train_summary.json:
            cache: false
        - runs/${key}/dvclive/metrics.json:
            cache: false
        # per-run curves: drawn all rows together by the top-level plots below
        - runs/${key}/dvclive/plots/metrics:
            cache: false

  # test and its challenge subset from one set of plans (the challenge samples are test
  # samples: `drift eval --challenge-out`); the train split on its own
  eval:
    foreach: [drift, bc, cvae, s2tnet, dtg, drift_no_gnn, drift_no_gtgru, drift_no_attention]
    do:
      cmd: >-
        drift eval runs/${item} dataset --split test
        --out runs/${item}/eval_test/metrics.json
        --challenge-out runs/${item}/eval_challenge/metrics.json --params params.yaml
      deps:
        - runs/${item}/model.pt
        - runs/${item}/config.json
        - runs/${item}/stats.json
        - dataset/test
        - dataset/challenge
        - drift/evaluate.py
        - drift/metrics.py
        - drift/data.py
        - drift/diffusion.py
        - drift/models
        - pipeline/geometry/obstacles.py
        - drift/train.py
        - drift/distributed.py
        - drift/losses.py
        - drift/refine.py
        - schemas
      params:
        - eval
        - metrics
        - robots/${robot}.yaml:
            - collision_radius_m
            - height_band_m
      outs:
        - runs/${item}/eval_test/per_sample.parquet
        - runs/${item}/eval_test/trajectories.png
        - runs/${item}/eval_test/metrics.json:
            cache: false
        - runs/${item}/eval_challenge/per_sample.parquet
        - runs/${item}/eval_challenge/trajectories.png
        - runs/${item}/eval_challenge/metrics.json:
            cache: false
  eval-train:
    foreach: [drift, bc, cvae, s2tnet, dtg, drift_no_gnn, drift_no_gtgru, drift_no_attention]
    do:
      cmd: >-
        drift eval runs/${item} dataset --split train
        --out runs/${item}/eval_train/metrics.json --params params.yaml
      deps:
        - runs/${item}/model.pt
        - runs/${item}/config.json
        - runs/${item}/stats.json
        - dataset/train
        - drift/evaluate.py
        - drift/metrics.py
        - drift/data.py
        - drift/diffusion.py
        - drift/models
        - pipeline/geometry/obstacles.py
        - drift/train.py
        - drift/distributed.py
        - drift/losses.py
        - drift/refine.py
        - schemas
      params:
        - eval
        - metrics
        - robots/${robot}.yaml:
            - collision_radius_m
            - height_band_m
      outs:
        - runs/${item}/eval_train/per_sample.parquet
        - runs/${item}/eval_train/trajectories.png
        - runs/${item}/eval_train/metrics.json:
            cache: false
  # the DRIFT checkpoint planned with every sample's cloud swapped for another anchor's
  eval-scene-shuffled:
    cmd: >-
      drift eval runs/drift dataset --split test --shuffle-scenes
      --out runs/drift_scene_shuffled/eval_test/metrics.json
      --challenge-out runs/drift_scene_shuffled/eval_challenge/metrics.json --params params.yaml
    deps:
      - runs/drift/model.pt
      - runs/drift/config.json
      - runs/drift/stats.json
      - dataset/test
      - dataset/challenge
      - drift/evaluate.py
      - drift/metrics.py
      - drift/data.py
      - drift/diffusion.py
      - drift/models
      - pipeline/geometry/obstacles.py
      - drift/train.py
      - drift/distributed.py
      - drift/losses.py
      - drift/refine.py
      - schemas
    params:
      - eval
      - metrics
      - robots/${robot}.yaml:
          - collision_radius_m
          - height_band_m
    outs:
      - runs/drift_scene_shuffled/eval_test/per_sample.parquet
      - runs/drift_scene_shuffled/eval_test/trajectories.png
      - runs/drift_scene_shuffled/eval_test/metrics.json:
          cache: false
      - runs/drift_scene_shuffled/eval_challenge/per_sample.parquet
      - runs/drift_scene_shuffled/eval_challenge/trajectories.png
      - runs/drift_scene_shuffled/eval_challenge/metrics.json:
          cache: false
  # not in the paper: DRIFT's plans and the straight line to the goal, each bent away
  # from the planner's own obstacle points (`drift eval --refine`, drift/refine.py)
  eval-refined:
    cmd: >-
      drift eval runs/drift dataset --split test --refine
      --out runs/drift_refined/eval_test/metrics.json
      --challenge-out runs/drift_refined/eval_challenge/metrics.json --params params.yaml
    deps:
      - runs/drift/model.pt
      - runs/drift/config.json
      - runs/drift/stats.json
      - dataset/test
      - dataset/challenge
      - drift/evaluate.py
      - drift/metrics.py
      - drift/data.py
      - drift/diffusion.py
      - drift/models
      - pipeline/geometry/obstacles.py
      - drift/refine.py
      - drift/losses.py
      - drift/train.py
      - drift/distributed.py
      - schemas
    params:
      - eval
      - metrics
      - robots/${robot}.yaml:
          - collision_radius_m
          - height_band_m
    outs:
      - runs/drift_refined/eval_test/per_sample.parquet
      - runs/drift_refined/eval_test/trajectories.png
      - runs/drift_refined/eval_test/metrics.json:
          cache: false
      - runs/drift_refined/eval_challenge/per_sample.parquet
      - runs/drift_refined/eval_challenge/trajectories.png
      - runs/drift_refined/eval_challenge/metrics.json:
          cache: false
  eval-refined-shuffled:
    cmd: >-
      drift eval runs/drift dataset --split test --refine --shuffle-scenes
      --out runs/drift_refined_scene_shuffled/eval_test/metrics.json
      --challenge-out runs/drift_refined_scene_shuffled/eval_challenge/metrics.json --params params.yaml
    deps:
      - runs/drift/model.pt
      - runs/drift/config.json
      - runs/drift/stats.json
      - dataset/test
      - dataset/challenge
      - drift/evaluate.py
      - drift/metrics.py
      - drift/data.py
      - drift/diffusion.py
      - drift/models
      - pipeline/geometry/obstacles.py
      - drift/refine.py
      - drift/losses.py
      - drift/train.py
      - drift/distributed.py
      - schemas
    params:
      - eval
      - metrics
      - robots/${robot}.yaml:
          - collision_radius_m
          - height_band_m
    outs:
      - runs/drift_refined_scene_shuffled/eval_test/per_sample.parquet
      - runs/drift_refined_scene_shuffled/eval_test/trajectories.png
      - runs/drift_refined_scene_shuffled/eval_test/metrics.json:
          cache: false
      - runs/drift_refined_scene_shuffled/eval_challenge/per_sample.parquet
      - runs/drift_refined_scene_shuffled/eval_challenge/trajectories.png
      - runs/drift_refined_scene_shuffled/eval_challenge/metrics.json:
          cache: false
  eval-line-refined:
    cmd: >-
      drift eval line dataset --split test --refine
      --out runs/line_refined/eval_test/metrics.json
      --challenge-out runs/line_refined/eval_challenge/metrics.json --params params.yaml
    deps:
      - dataset/test
      - dataset/challenge
      - drift/evaluate.py
      - drift/metrics.py
      - drift/data.py
      - drift/diffusion.py
      - drift/models
      - pipeline/geometry/obstacles.py
      - drift/refine.py
      - drift/losses.py
      - drift/train.py
      - drift/distributed.py
      - schemas
    params:
      - eval
      - metrics
      - robots/${robot}.yaml:
          - collision_radius_m
          - height_band_m
    outs:
      - runs/line_refined/eval_test/per_sample.parquet
      - runs/line_refined/eval_test/trajectories.png
      - runs/line_refined/eval_test/metrics.json:
          cache: false
      - runs/line_refined/eval_challenge/per_sample.parquet
      - runs/line_refined/eval_challenge/trajectories.png
      - runs/line_refined/eval_challenge/metrics.json:
          cache: false
  report:
    cmd: drift report runs --out ${report.out} --dataset dataset --params params.yaml
    deps:
      - drift/report.py
      - drift/figures.py
      # the trajectory grid plans its samples with the checkpoints
      - drift/evaluate.py
      - drift/data.py
      - drift/diffusion.py
      - drift/models
      - pipeline/geometry/obstacles.py
      - dataset/challenge
      - dataset/meta
      - reports/pipeline/register.json
      - reports/pipeline/map.json
      - reports/pipeline/label.json
      - reports/challenge/challenge.json
      - runs/drift/model.pt
      - runs/drift/config.json
      - runs/drift/eval_test/metrics.json
      - runs/drift/eval_test/per_sample.parquet
      - runs/drift/eval_challenge/metrics.json
      - runs/drift/eval_challenge/per_sample.parquet
      - runs/drift/eval_train/metrics.json
      - runs/bc/model.pt
      - runs/bc/config.json
      - runs/bc/eval_test/metrics.json
      - runs/bc/eval_test/per_sample.parquet
      - runs/bc/eval_challenge/metrics.json
      - runs/bc/eval_challenge/per_sample.parquet
      - runs/bc/eval_train/metrics.json
      - runs/cvae/model.pt
      - runs/cvae/config.json
      - runs/cvae/eval_test/metrics.json
      - runs/cvae/eval_test/per_sample.parquet
      - runs/cvae/eval_challenge/metrics.json
      - runs/cvae/eval_challenge/per_sample.parquet
      - runs/cvae/eval_train/metrics.json
      - runs/s2tnet/model.pt
      - runs/s2tnet/config.json
      - runs/s2tnet/eval_test/metrics.json
      - runs/s2tnet/eval_test/per_sample.parquet
      - runs/s2tnet/eval_challenge/metrics.json
      - runs/s2tnet/eval_challenge/per_sample.parquet
      - runs/s2tnet/eval_train/metrics.json
      - runs/dtg/model.pt
      - runs/dtg/config.json
      - runs/dtg/eval_test/metrics.json
      - runs/dtg/eval_test/per_sample.parquet
      - runs/dtg/eval_challenge/metrics.json
      - runs/dtg/eval_challenge/per_sample.parquet
      - runs/dtg/eval_train/metrics.json
      - runs/drift_no_gnn/model.pt
      - runs/drift_no_gnn/config.json
      - runs/drift_no_gnn/eval_test/metrics.json
      - runs/drift_no_gnn/eval_test/per_sample.parquet
      - runs/drift_no_gnn/eval_challenge/metrics.json
      - runs/drift_no_gnn/eval_challenge/per_sample.parquet
      - runs/drift_no_gnn/eval_train/metrics.json
      - runs/drift_no_gtgru/model.pt
      - runs/drift_no_gtgru/config.json
      - runs/drift_no_gtgru/eval_test/metrics.json
      - runs/drift_no_gtgru/eval_test/per_sample.parquet
      - runs/drift_no_gtgru/eval_challenge/metrics.json
      - runs/drift_no_gtgru/eval_challenge/per_sample.parquet
      - runs/drift_no_gtgru/eval_train/metrics.json
      - runs/drift_no_attention/model.pt
      - runs/drift_no_attention/config.json
      - runs/drift_no_attention/eval_test/metrics.json
      - runs/drift_no_attention/eval_test/per_sample.parquet
      - runs/drift_no_attention/eval_challenge/metrics.json
      - runs/drift_no_attention/eval_challenge/per_sample.parquet
      - runs/drift_no_attention/eval_train/metrics.json
      - runs/drift_scene_shuffled/eval_test/metrics.json
      - runs/drift_scene_shuffled/eval_test/per_sample.parquet
      - runs/drift_scene_shuffled/eval_challenge/metrics.json
      - runs/drift_scene_shuffled/eval_challenge/per_sample.parquet
      - runs/drift_refined/eval_test/metrics.json
      - runs/drift_refined/eval_test/per_sample.parquet
      - runs/drift_refined/eval_challenge/metrics.json
      - runs/drift_refined/eval_challenge/per_sample.parquet
      - runs/line_refined/eval_test/metrics.json
      - runs/line_refined/eval_test/per_sample.parquet
      - runs/line_refined/eval_challenge/metrics.json
      - runs/line_refined/eval_challenge/per_sample.parquet
      - runs/drift_refined_scene_shuffled/eval_test/metrics.json
      - runs/drift_refined_scene_shuffled/eval_test/per_sample.parquet
      - runs/drift_refined_scene_shuffled/eval_challenge/metrics.json
      - runs/drift_refined_scene_shuffled/eval_challenge/per_sample.parquet
      - drift/train.py
      - drift/distributed.py
      - drift/losses.py
      - drift/metrics.py
      - drift/refine.py
      - schemas
    params:
      - report
    outs:
      - ${report.out}/results.md:
          cache: false
      - ${report.out}/results.json:
          cache: false
      - ${report.out}/figures.md:
          cache: false
      - ${report.out}/dataset.json:
          cache: false
      - ${report.out}/plots:
          cache: false
    # `dvc metrics show`: a line per (split, row) and a column per headline figure; the
    # full metrics are runs/*/eval_*/metrics.json and ${report.out}/results.json
    metrics:
      - ${report.out}/metrics/test/bc.json:
          cache: false
      - ${report.out}/metrics/test/cvae.json:
          cache: false
      - ${report.out}/metrics/test/s2tnet.json:
          cache: false
      - ${report.out}/metrics/test/dtg.json:
          cache: false
      - ${report.out}/metrics/test/drift.json:
          cache: false
      - ${report.out}/metrics/test/drift_wo_gnn.json:
          cache: false
      - ${report.out}/metrics/test/drift_wo_gtgru.json:
          cache: false
      - ${report.out}/metrics/test/drift_wo_attention.json:
          cache: false
      - ${report.out}/metrics/test/drift_scene_shuffled.json:
          cache: false
      - ${report.out}/metrics/test/drift_refined.json:
          cache: false
      - ${report.out}/metrics/test/line_refined.json:
          cache: false
      - ${report.out}/metrics/test/drift_refined_scene_shuffled.json:
          cache: false
      - ${report.out}/metrics/challenge/bc.json:
          cache: false
      - ${report.out}/metrics/challenge/cvae.json:
          cache: false
      - ${report.out}/metrics/challenge/s2tnet.json:
          cache: false
      - ${report.out}/metrics/challenge/dtg.json:
          cache: false
      - ${report.out}/metrics/challenge/drift.json:
          cache: false
      - ${report.out}/metrics/challenge/drift_wo_gnn.json:
          cache: false
      - ${report.out}/metrics/challenge/drift_wo_gtgru.json:
          cache: false
      - ${report.out}/metrics/challenge/drift_wo_attention.json:
          cache: false
      - ${report.out}/metrics/challenge/drift_scene_shuffled.json:
          cache: false
      - ${report.out}/metrics/challenge/drift_refined.json:
          cache: false
      - ${report.out}/metrics/challenge/line_refined.json:
          cache: false
      - ${report.out}/metrics/challenge/drift_refined_scene_shuffled.json:
          cache: false

plots:
  - Training loss (every row):
      template: linear
      x: step
      y:
        runs/drift/dvclive/plots/metrics/train/loss.tsv: loss
        runs/bc/dvclive/plots/metrics/train/loss.tsv: loss
        runs/cvae/dvclive/plots/metrics/train/loss.tsv: loss
        runs/s2tnet/dvclive/plots/metrics/train/loss.tsv: loss
        runs/dtg/dvclive/plots/metrics/train/loss.tsv: loss
        runs/drift_no_gnn/dvclive/plots/metrics/train/loss.tsv: loss
        runs/drift_no_gtgru/dvclive/plots/metrics/train/loss.tsv: loss
        runs/drift_no_attention/dvclive/plots/metrics/train/loss.tsv: loss
      x_label: optimizer step
      y_label: training loss
  - Validation FDE (every row):
      template: linear
      x: step
      y:
        runs/drift/dvclive/plots/metrics/val/FDE.tsv: FDE
        runs/bc/dvclive/plots/metrics/val/FDE.tsv: FDE
        runs/cvae/dvclive/plots/metrics/val/FDE.tsv: FDE
        runs/s2tnet/dvclive/plots/metrics/val/FDE.tsv: FDE
        runs/dtg/dvclive/plots/metrics/val/FDE.tsv: FDE
        runs/drift_no_gnn/dvclive/plots/metrics/val/FDE.tsv: FDE
        runs/drift_no_gtgru/dvclive/plots/metrics/val/FDE.tsv: FDE
        runs/drift_no_attention/dvclive/plots/metrics/val/FDE.tsv: FDE
      x_label: optimizer step
      y_label: validation FDE (m)
  - Validation PCR (every row):
      template: linear
      x: step
      y:
        runs/drift/dvclive/plots/metrics/val/PCR.tsv: PCR
        runs/bc/dvclive/plots/metrics/val/PCR.tsv: PCR
        runs/cvae/dvclive/plots/metrics/val/PCR.tsv: PCR
        runs/s2tnet/dvclive/plots/metrics/val/PCR.tsv: PCR
        runs/dtg/dvclive/plots/metrics/val/PCR.tsv: PCR
        runs/drift_no_gnn/dvclive/plots/metrics/val/PCR.tsv: PCR
        runs/drift_no_gtgru/dvclive/plots/metrics/val/PCR.tsv: PCR
        runs/drift_no_attention/dvclive/plots/metrics/val/PCR.tsv: PCR
      x_label: optimizer step
      y_label: validation PCR (%)
  - Docking success vs FDE threshold (test):
      template: linear
      x: threshold_m
      y:
        reports/plots/success_vs_fde_test.csv: [bc, cvae, s2tnet, dtg, drift, drift_wo_gnn, drift_wo_gtgru, drift_wo_attention]
      x_label: FDE threshold (m)
      y_label: success rate (%)
  - Docking success vs FDE threshold (challenge):
      template: linear
      x: threshold_m
      y:
        reports/plots/success_vs_fde_challenge.csv: [bc, cvae, s2tnet, dtg, drift, drift_wo_gnn, drift_wo_gtgru, drift_wo_attention]
      x_label: FDE threshold (m)
      y_label: success rate (%)
  - FDE-Jerk trade-off:
      template: scatter
      x: FDE
      y:
        reports/plots/fde_jerk.json: Jerk
  - reports/plots/success_vs_fde.png
  - reports/plots/fde_jerk.png
  - reports/plots/trajectories_challenge.png
