# The shipped artifacts: the training data of the shipped models, the models in models/, and every
# evaluation and benchmark report under reports/ that the README quotes. Hours on 2 cores from scratch;
# `dvc pull` fetches the recorded outputs from the project's DVC remote instead (docs/sharing.md):
#
#   dvc pull shipped/dvc.yaml        # the recorded outputs, no recomputation
#   dvc repro shipped/dvc.yaml       # recompute whatever is out of date
#   dvc repro shipped/dvc.yaml:evaluate_mbm   # one stage (and what it needs)
#
# The default pipeline (`make repro`, the top-level dvc.yaml) is the quick one.
#
# Frozen (`frozen: true`): the stages that made the shipped models and the data they trained on. The
# remote holds regenerations of those datasets, not the ones the models trained on (the training
# locks keep their hashes): a regenerated dataset never has the recorded hash, as its rows carry the
# planners' wall-clock plan times. `dvc repro` therefore keeps the models in models/ (git files)
# and recomputes only the evaluations after them. To retrain one on regenerated data (hours; new
# weights, new reports), delete the `frozen: true` lines of its stage and of its data stage, then
# `dvc repro shipped/dvc.yaml:<stage>`.
# `train_scene` and `train_scene_x0` trained on an earlier generation of data/mix than `scene_mix_data`
# now records (docs/pipeline.md, "Frozen stages").
vars:
  - encodings: [numeric, one-hot, less-than, supported-range]

# Each stage's code deps are exactly the project modules its command imports (folders where it
# imports all of one): tests/test_dvc_stages.py walks the imports and fails on a module missing or
# one listed that the command never runs, so a change to the planners does not retrain a model.
# Stages with the same deps share one list: a YAML anchor (`deps: &name`) on the first, an alias
# (`deps: *name`) on the others.
stages:
  ship_data:
    frozen: true
    wdir: ..
    cmd: supernominal datagen --params params.yaml --n 12000 --seed 1 --out data/train-12k --report reports/data/train-12k
    deps:
      - pipeline/cli.py
      - pipeline/params.py
      - pipeline/plan.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core/clearance.py
      - pipeline/core/dynamics.py
      - pipeline/core/execution.py
      - pipeline/core/ik.py
      - pipeline/core/retime.py
      - pipeline/core/robot.py
      - pipeline/core/scene.py
      - pipeline/core/spheres.py
      - pipeline/core/tasks.py
      - pipeline/core/validity.py
      - pipeline/data/dataset.py
      - pipeline/data/executor.py
      - pipeline/data/generate.py
      - pipeline/data/scenes.py
      - pipeline/data/stages.py
    params:
      - data.shard_size
      - data.samples
      - data.limit_scale_min
      - data.limit_scale_max
      - data.clearance_m
      - data.max_iterations
      - data.simplify_iterations
      - data.gridpoints
      - data.families
    outs:
      - data/train-12k
    metrics:
      - reports/data/train-12k/datagen.json:
          cache: false

  scene_mix_data:
    wdir: ..
    cmd: supernominal datagen --params profiles/scene-mix.yaml --out data/mix --report reports/data/mix
    deps: &mix_data_deps
      - profiles/scene-mix.yaml
      - pipeline/cli.py
      - pipeline/params.py
      - pipeline/plan.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core/clearance.py
      - pipeline/core/dynamics.py
      - pipeline/core/execution.py
      - pipeline/core/ik.py
      - pipeline/core/retime.py
      - pipeline/core/robot.py
      - pipeline/core/scene.py
      - pipeline/core/spheres.py
      - pipeline/core/tasks.py
      - pipeline/core/validity.py
      - pipeline/data/dataset.py
      - pipeline/data/executor.py
      - pipeline/data/generate.py
      - pipeline/data/scenes.py
      - pipeline/data/stages.py
    outs:
      - data/mix
    metrics:
      - reports/data/mix/datagen.json:
          cache: false

  train_ship:
    foreach: ${encodings}
    do:
      frozen: true
      wdir: ..
      cmd: >-
        supernominal train --encoding ${item} --data data/train-12k --params params.yaml --section train_ship
        --out models/${item}.pt --loss-csv reports/train/ship-${item}.csv
      deps:
        - data/train-12k
        - pipeline/params.py
        - pipeline/shards.py
        - pipeline/task_sampler.py
        - pipeline/train.py
        - pipeline/core/dynamics.py
        - pipeline/core/ik.py
        - pipeline/core/robot.py
        - pipeline/core/scene.py
        - pipeline/core/spheres.py
        - pipeline/core/tasks.py
        - pipeline/data/scenes.py
        - pipeline/diffusion/checkpoint.py
        - pipeline/diffusion/conditioning.py
        - pipeline/diffusion/data.py
        - pipeline/diffusion/encodings.py
        - pipeline/diffusion/model.py
      params:
        - train_ship
      outs:
        - models/${item}.pt:
            cache: false
        - reports/train/ship-${item}.csv:
            cache: false

  train_ship_x0:
    foreach: ${encodings}
    do:
      frozen: true
      wdir: ..
      cmd: >-
        supernominal train --encoding ${item} --data data/train-12k --params params.yaml --section train_ship_x0
        --out models/${item}-x0.pt --loss-csv reports/train/ship-${item}-x0.csv
      deps:
        - data/train-12k
        - pipeline/params.py
        - pipeline/shards.py
        - pipeline/task_sampler.py
        - pipeline/train.py
        - pipeline/core/dynamics.py
        - pipeline/core/ik.py
        - pipeline/core/robot.py
        - pipeline/core/scene.py
        - pipeline/core/spheres.py
        - pipeline/core/tasks.py
        - pipeline/data/scenes.py
        - pipeline/diffusion/checkpoint.py
        - pipeline/diffusion/conditioning.py
        - pipeline/diffusion/data.py
        - pipeline/diffusion/encodings.py
        - pipeline/diffusion/model.py
      params:
        - train_ship_x0
      outs:
        - models/${item}-x0.pt:
            cache: false
        - reports/train/ship-${item}-x0.csv:
            cache: false

  train_scene:
    frozen: true
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix --params params.yaml --section train_scene
      --out models/one-hot-scene.pt --loss-csv reports/train/scene-one-hot.csv
    deps: &scene_training_deps
      - data/mix
      - pipeline/params.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/train.py
      - pipeline/core/dynamics.py
      - pipeline/core/ik.py
      - pipeline/core/robot.py
      - pipeline/core/scene.py
      - pipeline/core/spheres.py
      - pipeline/core/tasks.py
      - pipeline/data/scenes.py
      - pipeline/diffusion/checkpoint.py
      - pipeline/diffusion/conditioning.py
      - pipeline/diffusion/data.py
      - pipeline/diffusion/encodings.py
      - pipeline/diffusion/model.py
    params:
      - train_scene
    outs:
      - models/one-hot-scene.pt:
          cache: false
      - reports/train/scene-one-hot.csv:
          cache: false

  train_scene_x0:
    frozen: true
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix --params params.yaml --section train_scene_x0
      --out models/one-hot-scene-x0.pt --loss-csv reports/train/scene-one-hot-x0.csv
    deps: *scene_training_deps
    params:
      - train_scene_x0
    outs:
      - models/one-hot-scene-x0.pt:
          cache: false
      - reports/train/scene-one-hot-x0.csv:
          cache: false

  # how the scene model scales with data: the same mix, three times the tasks (its first 5,000 tasks'
  # shards are data/mix's with the same package versions), the same networks and sections; compared on
  # held-out procedural scenes
  scene_mix_15k_data:
    frozen: true
    wdir: ..
    cmd: supernominal datagen --params profiles/scene-mix.yaml --n 15000 --out data/mix-15k --report reports/data/mix-15k
    deps: *mix_data_deps
    outs:
      - data/mix-15k
    metrics:
      - reports/data/mix-15k/datagen.json:
          cache: false

  train_scene_15k:
    frozen: true
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix-15k --params params.yaml --section train_scene
      --out models/mix-15k/one-hot-scene.pt --loss-csv reports/train/scene-one-hot-15k.csv
    deps: &scene_15k_training_deps
      - data/mix-15k
      - pipeline/params.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/train.py
      - pipeline/core/dynamics.py
      - pipeline/core/ik.py
      - pipeline/core/robot.py
      - pipeline/core/scene.py
      - pipeline/core/spheres.py
      - pipeline/core/tasks.py
      - pipeline/data/scenes.py
      - pipeline/diffusion/checkpoint.py
      - pipeline/diffusion/conditioning.py
      - pipeline/diffusion/data.py
      - pipeline/diffusion/encodings.py
      - pipeline/diffusion/model.py
    params:
      - train_scene
    outs:
      - models/mix-15k/one-hot-scene.pt:
          cache: false
      - reports/train/scene-one-hot-15k.csv:
          cache: false

  train_scene_15k_x0:
    frozen: true
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix-15k --params params.yaml --section train_scene_x0
      --out models/mix-15k/one-hot-scene-x0.pt --loss-csv reports/train/scene-one-hot-15k-x0.csv
    deps: *scene_15k_training_deps
    params:
      - train_scene_x0
    outs:
      - models/mix-15k/one-hot-scene-x0.pt:
          cache: false
      - reports/train/scene-one-hot-15k-x0.csv:
          cache: false

  # the scene mix with the deep-crate family (scenes.crate_scene) in it, the same size as data/mix
  scene_mix_crate_data:
    wdir: ..
    cmd: >-
      supernominal datagen --params profiles/scene-mix.yaml
      --families tabletop:0.2,shelf:0.2,cage:0.15,bin:0.1,crate:0.15,clutter:0.1,under:0.1
      --out data/mix-crate --report reports/data/mix-crate
    deps: *mix_data_deps
    outs:
      - data/mix-crate
    metrics:
      - reports/data/mix-crate/datagen.json:
          cache: false

  # the scene networks of train_scene and train_scene_x0, the same sections, trained on data/mix-crate
  train_scene_crate:
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix-crate --params params.yaml --section train_scene
      --out models/crate/one-hot-scene.pt --loss-csv reports/train/scene-one-hot-crate.csv
    deps: &scene_crate_training_deps
      - data/mix-crate
      - pipeline/params.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/train.py
      - pipeline/core/dynamics.py
      - pipeline/core/ik.py
      - pipeline/core/robot.py
      - pipeline/core/scene.py
      - pipeline/core/spheres.py
      - pipeline/core/tasks.py
      - pipeline/data/scenes.py
      - pipeline/diffusion/checkpoint.py
      - pipeline/diffusion/conditioning.py
      - pipeline/diffusion/data.py
      - pipeline/diffusion/encodings.py
      - pipeline/diffusion/model.py
    params:
      - train_scene
    outs:
      - models/crate/one-hot-scene.pt:
          cache: false
      - reports/train/scene-one-hot-crate.csv:
          cache: false

  train_scene_crate_x0:
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix-crate --params params.yaml --section train_scene_x0
      --out models/crate/one-hot-scene-x0.pt --loss-csv reports/train/scene-one-hot-crate-x0.csv
    deps: *scene_crate_training_deps
    params:
      - train_scene_x0
    outs:
      - models/crate/one-hot-scene-x0.pt:
          cache: false
      - reports/train/scene-one-hot-crate-x0.csv:
          cache: false

  # the same scene networks trained with the collision term (TrainConfig.collision_weight)
  train_scene_collision:
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix --params params.yaml --section train_scene_collision
      --out models/collision/one-hot-scene.pt --loss-csv reports/train/scene-one-hot-collision.csv
    deps: *scene_training_deps
    params:
      - train_scene_collision
    outs:
      - models/collision/one-hot-scene.pt:
          cache: false
      - reports/train/scene-one-hot-collision.csv:
          cache: false

  train_scene_collision_x0:
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix --params params.yaml --section train_scene_collision_x0
      --out models/collision/one-hot-scene-x0.pt --loss-csv reports/train/scene-one-hot-collision-x0.csv
    deps: *scene_training_deps
    params:
      - train_scene_collision_x0
    outs:
      - models/collision/one-hot-scene-x0.pt:
          cache: false
      - reports/train/scene-one-hot-collision-x0.csv:
          cache: false

  # the scene mix timed time-optimally at each row's label, and the scene model trained on it (the same
  # sections as train_scene / train_scene_x0): a network whose own timing is near the fastest
  retime_mix:
    frozen: true
    wdir: ..
    cmd: supernominal retime data/mix --out data/mix-time-optimal --limit-scale 0.99 --workers 2
    deps:
      - data/mix
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/dataset.py
      - pipeline/data/executor.py
      - pipeline/data/retime.py
      - pipeline/data/scenes.py
      - pipeline/data/stages.py
    outs:
      - data/mix-time-optimal

  train_scene_time_optimal:
    frozen: true
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix-time-optimal --params params.yaml --section train_scene
      --out models/time-optimal/one-hot-scene.pt --loss-csv reports/train/scene-one-hot-time-optimal.csv
    deps: &time_optimal_training_deps
      - data/mix-time-optimal
      - pipeline/params.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/train.py
      - pipeline/core/dynamics.py
      - pipeline/core/ik.py
      - pipeline/core/robot.py
      - pipeline/core/scene.py
      - pipeline/core/spheres.py
      - pipeline/core/tasks.py
      - pipeline/data/scenes.py
      - pipeline/diffusion/checkpoint.py
      - pipeline/diffusion/conditioning.py
      - pipeline/diffusion/data.py
      - pipeline/diffusion/encodings.py
      - pipeline/diffusion/model.py
    params:
      - train_scene
    outs:
      - models/time-optimal/one-hot-scene.pt:
          cache: false
      - reports/train/scene-one-hot-time-optimal.csv:
          cache: false

  train_scene_time_optimal_x0:
    frozen: true
    wdir: ..
    cmd: >-
      supernominal train --encoding one-hot --data data/mix-time-optimal --params params.yaml --section train_scene_x0
      --out models/time-optimal/one-hot-scene-x0.pt --loss-csv reports/train/scene-one-hot-time-optimal-x0.csv
    deps: *time_optimal_training_deps
    params:
      - train_scene_x0
    outs:
      - models/time-optimal/one-hot-scene-x0.pt:
          cache: false
      - reports/train/scene-one-hot-time-optimal-x0.csv:
          cache: false

  # The evaluations depend on the shipped model files by name, not on the models/ folder, where the quick
  # pipeline (`make repro`) writes models/repro/: training those must not make the shipped reports stale.
  evaluate_full:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_full
    deps: &tabletop_evaluation_deps  # the section reports no label support (training_data ""): no training data needed
      - models/numeric.pt
      - models/numeric-x0.pt
      - models/one-hot.pt
      - models/one-hot-x0.pt
      - models/less-than.pt
      - models/less-than-x0.pt
      - models/supported-range.pt
      - models/supported-range-x0.pt
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - pipeline/evaluate.py
      - pipeline/mbm.py
      - pipeline/metrics.py
      - pipeline/params.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/report.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/executor.py
      - pipeline/data/scenes.py
    params:
      - evaluate_full
    outs:
      - reports/eval/tables
      - reports/eval/REPORT.md:
          cache: false
    metrics:
      - reports/metrics.json:
          cache: false
      - reports/eval/metrics.json:
          cache: false
    plots:
      - reports/eval/benchmark.png:
          cache: false

  evaluate_500:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_500
    deps: *tabletop_evaluation_deps
    params:
      - evaluate_500
    outs:
      - reports/eval-500/tables
      - reports/eval-500/REPORT.md:
          cache: false
    metrics:
      - reports/eval-500/headline.json:
          cache: false

  evaluate_mbm:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm
    deps:
      - ../shared/benchmarks/mbm/mbm-dev-small.json
      - models/numeric.pt
      - models/numeric-x0.pt
      - models/one-hot.pt
      - models/one-hot-x0.pt
      - models/less-than.pt
      - models/less-than-x0.pt
      - models/supported-range.pt
      - models/supported-range-x0.pt
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - pipeline/evaluate.py
      - pipeline/mbm.py
      - pipeline/metrics.py
      - pipeline/params.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/report.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/executor.py
      - pipeline/data/scenes.py
    params:
      - evaluate_mbm
    outs:
      - data/mbm/small
      - reports/mbm/REPORT.md:
          cache: false
    metrics:
      - reports/mbm/metrics.json:
          cache: false
    plots:
      - reports/mbm/success.png:
          cache: false

  # the paper profile: the full task file (682 tasks), the same methods but the inference ablations
  evaluate_mbm_full:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm_full
    deps: &mbm_full_deps
      - ../shared/benchmarks/mbm/mbm-dev.json
      - models/numeric.pt
      - models/numeric-x0.pt
      - models/one-hot.pt
      - models/one-hot-x0.pt
      - models/less-than.pt
      - models/less-than-x0.pt
      - models/supported-range.pt
      - models/supported-range-x0.pt
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - pipeline/evaluate.py
      - pipeline/mbm.py
      - pipeline/metrics.py
      - pipeline/params.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/report.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/executor.py
      - pipeline/data/scenes.py
    params:
      - evaluate_mbm_full
    outs:
      - data/mbm/full
      - reports/mbm-full/REPORT.md:
          cache: false
    metrics:
      - reports/mbm-full/metrics.json:
          cache: false
    plots:
      - reports/mbm-full/success.png:
          cache: false

  # the same file, another draw (seed 7), the learned models and the classical planners
  evaluate_mbm_full_seed7:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm_full_seed7
    deps: *mbm_full_deps
    params:
      - evaluate_mbm_full_seed7
    outs:
      - data/mbm/full-seed7
      - reports/mbm-full-seed7/REPORT.md:
          cache: false
    metrics:
      - reports/mbm-full-seed7/metrics.json:
          cache: false
    plots:
      - reports/mbm-full-seed7/success.png:
          cache: false

  # the full task file: the scene models of data/mix and of data/mix-crate, random weights and the
  # classical planners, side by side
  evaluate_mbm_crate:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm_crate
    deps: &mbm_crate_deps
      - ../shared/benchmarks/mbm/mbm-dev.json
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - models/crate/one-hot-scene.pt
      - models/crate/one-hot-scene-x0.pt
      - pipeline/evaluate.py
      - pipeline/mbm.py
      - pipeline/metrics.py
      - pipeline/params.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/report.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/executor.py
      - pipeline/data/scenes.py
    params:
      - evaluate_mbm_crate
    outs:
      - data/mbm/full-crate
      - reports/mbm-crate/REPORT.md:
          cache: false
    metrics:
      - reports/mbm-crate/metrics.json:
          cache: false
    plots:
      - reports/mbm-crate/success.png:
          cache: false

  # the same comparison with seed 7 (the samplers' noise, OMPL's and the random weights)
  evaluate_mbm_crate_seed7:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm_crate_seed7
    deps: *mbm_crate_deps
    params:
      - evaluate_mbm_crate_seed7
    outs:
      - data/mbm/full-crate-seed7
      - reports/mbm-crate-seed7/REPORT.md:
          cache: false
    metrics:
      - reports/mbm-crate-seed7/metrics.json:
          cache: false
    plots:
      - reports/mbm-crate-seed7/success.png:
          cache: false

  # the full task file: the default planner, the same with the repair and the avoidance alternating
  # (@repair-rounds), and toppra-torque-jerk
  evaluate_mbm_repair_rounds:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm_repair_rounds
    deps: *mbm_full_deps
    params:
      - evaluate_mbm_repair_rounds
    outs:
      - data/mbm/full-repair-rounds
      - reports/mbm-repair-rounds/REPORT.md:
          cache: false
    metrics:
      - reports/mbm-repair-rounds/metrics.json:
          cache: false
    plots:
      - reports/mbm-repair-rounds/success.png:
          cache: false

  # the same comparison with seed 7
  evaluate_mbm_repair_rounds_seed7:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm_repair_rounds_seed7
    deps: *mbm_full_deps
    params:
      - evaluate_mbm_repair_rounds_seed7
    outs:
      - data/mbm/full-repair-rounds-seed7
      - reports/mbm-repair-rounds-seed7/REPORT.md:
          cache: false
    metrics:
      - reports/mbm-repair-rounds-seed7/metrics.json:
          cache: false
    plots:
      - reports/mbm-repair-rounds-seed7/success.png:
          cache: false

  # the same tasks: the scene models of data/mix and of data/mix-15k, random weights and toppra-torque
  evaluate_mbm_15k:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm_15k
    deps:
      - ../shared/benchmarks/mbm/mbm-dev-small.json
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - models/mix-15k/one-hot-scene.pt
      - models/mix-15k/one-hot-scene-x0.pt
      - pipeline/evaluate.py
      - pipeline/mbm.py
      - pipeline/metrics.py
      - pipeline/params.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/report.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/executor.py
      - pipeline/data/scenes.py
    params:
      - evaluate_mbm_15k
    outs:
      - data/mbm/small-15k
      - reports/mbm-15k/REPORT.md:
          cache: false
    metrics:
      - reports/mbm-15k/metrics.json:
          cache: false
    plots:
      - reports/mbm-15k/success.png:
          cache: false

  evaluate_mbm_collision:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm_collision
    deps: &mbm_collision_deps
      - ../shared/benchmarks/mbm/mbm-dev-small.json
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - models/collision/one-hot-scene.pt
      - models/collision/one-hot-scene-x0.pt
      - pipeline/evaluate.py
      - pipeline/mbm.py
      - pipeline/metrics.py
      - pipeline/params.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/report.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/executor.py
      - pipeline/data/scenes.py
    params:
      - evaluate_mbm_collision
    outs:
      - data/mbm/small-collision
      - reports/mbm-collision/REPORT.md:
          cache: false
    metrics:
      - reports/mbm-collision/metrics.json:
          cache: false
    plots:
      - reports/mbm-collision/success.png:
          cache: false

  evaluate_mbm_collision_seed7:
    wdir: ..
    cmd: supernominal evaluate --params params.yaml --section evaluate_mbm_collision_seed7
    deps: *mbm_collision_deps
    params:
      - evaluate_mbm_collision_seed7
    outs:
      - data/mbm/small-collision-seed7
      - reports/mbm-collision-seed7/REPORT.md:
          cache: false
    metrics:
      - reports/mbm-collision-seed7/metrics.json:
          cache: false
    plots:
      - reports/mbm-collision-seed7/success.png:
          cache: false

  tracking:
    wdir: ..
    cmd: >-
      python benchmarks/tracking.py reports/eval/tables/diffusion-ddim__one-hot.parquet
      > reports/tracking/diffusion-ddim__one-hot.json
    deps:
      - reports/eval/tables
      - benchmarks/tracking.py
      - pipeline/shards.py
      - pipeline/simulate.py
      - pipeline/core/dynamics.py
      - pipeline/core/execution.py
      - pipeline/core/robot.py
      - pipeline/core/scene.py
      - pipeline/core/tasks.py
    metrics:
      - reports/tracking/diffusion-ddim__one-hot.json:
          cache: false

  # the latency and motion-time benchmarks: planners side by side in one process, on the evaluation's tasks
  motion_time:
    wdir: ..
    cmd: python benchmarks/motion_time.py --tasks reports/eval/tasks.json --out reports/motion_time.json
    deps:
      - reports/eval/tasks.json
      - models/one-hot.pt
      - models/one-hot-x0.pt
      - benchmarks/motion_time.py
      - benchmarks/_report.py
      - pipeline/metrics.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/scenes.py
    metrics:
      - reports/motion_time.json:
          cache: false

  latency:
    wdir: ..
    cmd: >-
      python benchmarks/latency.py --tasks reports/eval/tasks.json --n 100 --payload 3 6 9 --interleave
      --out reports/latency/payloads.json
    deps:
      - reports/eval/tasks.json
      - models/one-hot.pt
      - models/one-hot-x0.pt
      - benchmarks/latency.py
      - benchmarks/_report.py
      - pipeline/metrics.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/scenes.py
    metrics:
      - reports/latency/payloads.json:
          cache: false

  # the same tabletop tasks planned by the shipped scene networks and by those of data/mix-crate, side by side
  latency_crate:
    wdir: ..
    cmd: >-
      python benchmarks/latency.py --tasks reports/eval/tasks.json --n 100 --payload 3 6 9 --interleave
      --checkpoint models/one-hot-scene.pt models/crate/one-hot-scene.pt --out reports/latency/crate.json
    deps:
      - reports/eval/tasks.json
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - models/crate/one-hot-scene.pt
      - models/crate/one-hot-scene-x0.pt
      - benchmarks/latency.py
      - benchmarks/_report.py
      - pipeline/metrics.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/scenes.py
    metrics:
      - reports/latency/crate.json:
          cache: false

  # the scene models trained on data/mix and on data/mix-15k, and random weights, side by side on 300
  # held-out procedural scene tasks (shelf, cage, bin, clutter, under at 3 / 5 / 7 kg), with the whole
  # inference and with the network's samples alone (no guidance, avoidance or escape moves)
  scene_data_scaling:
    wdir: ..
    cmd: >-
      python benchmarks/scene_inference.py --per-family 20 --checkpoint models/one-hot-scene.pt
      --also 15k=models/mix-15k/one-hot-scene.pt
      --variants default no-guidance-no-avoidance-no-escape random-weights random-weights-no-guidance-no-avoidance-no-escape
      --out reports/scene_data_scaling.json
    deps:
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - models/mix-15k/one-hot-scene.pt
      - models/mix-15k/one-hot-scene-x0.pt
      - benchmarks/scene_inference.py
      - benchmarks/_report.py
      - pipeline/metrics.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/scenes.py
    metrics:
      - reports/scene_data_scaling.json:
          cache: false

  # which network samples the scene model's batches: its x0 sibling (the default) or its own noise predictor,
  # on held-out procedural scenes, beside random weights
  scene_batch_network:
    wdir: ..
    cmd: >-
      python benchmarks/scene_inference.py --per-family 20 --checkpoint models/one-hot-scene.pt
      --variants default own-batches no-own-batches-after first-avoid-0.15 no-guidance-no-avoidance-no-escape
      own-batches-no-guidance-no-avoidance-no-escape random-weights random-weights-no-guidance-no-avoidance-no-escape
      --out reports/scene_batch_network.json
    deps:
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - benchmarks/scene_inference.py
      - benchmarks/_report.py
      - pipeline/metrics.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/scenes.py
    metrics:
      - reports/scene_batch_network.json:
          cache: false

  # the networks trained with the collision term against the default ones, on held-out procedural scenes
  scene_collision_term:
    wdir: ..
    cmd: >-
      python benchmarks/scene_inference.py --per-family 20 --checkpoint models/one-hot-scene.pt
      --also collision=models/collision/one-hot-scene.pt
      --variants default no-guidance-no-avoidance-no-escape random-weights random-weights-no-guidance-no-avoidance-no-escape
      --out reports/scene_collision_term.json
    deps: &collision_term_deps
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - models/collision/one-hot-scene.pt
      - models/collision/one-hot-scene-x0.pt
      - benchmarks/scene_inference.py
      - benchmarks/_report.py
      - pipeline/metrics.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/scenes.py
    metrics:
      - reports/scene_collision_term.json:
          cache: false

  # the scene networks of data/mix and of data/mix-crate, and random weights, on held-out tasks of every
  # procedural family, the deep crates included
  scene_crate:
    wdir: ..
    cmd: >-
      python benchmarks/scene_inference.py --per-family 20 --families shelf cage bin crate clutter under
      --checkpoint models/one-hot-scene.pt --also crate=models/crate/one-hot-scene.pt
      --variants default random-weights --out reports/scene_crate.json
    deps:
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - models/crate/one-hot-scene.pt
      - models/crate/one-hot-scene-x0.pt
      - benchmarks/scene_inference.py
      - benchmarks/_report.py
      - pipeline/metrics.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/scenes.py
    metrics:
      - reports/scene_crate.json:
          cache: false

  # held-out tasks of every procedural family at 95% of the payload their weaker endpoint holds at rest,
  # the default planner beside the same with the repair and the avoidance alternating
  scene_repair_rounds:
    wdir: ..
    cmd: >-
      python benchmarks/scene_inference.py --per-family 20 --families shelf cage bin crate clutter under
      --near-capacity 0.95 --variants default repair-rounds-2 --out reports/scene_repair_rounds.json
    deps: &scene_inference_deps
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - benchmarks/scene_inference.py
      - benchmarks/_report.py
      - pipeline/metrics.py
      - pipeline/plan.py
      - pipeline/record.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/timeparam.py
      - pipeline/core
      - pipeline/diffusion
      - pipeline/planners
      - pipeline/refine
      - pipeline/data/scenes.py
    metrics:
      - reports/scene_repair_rounds.json:
          cache: false

  # the networks' samples alone, with a budget no plan reaches: every plan runs its 8 batches or stops
  # at a valid one, whatever the speed of the machine
  scene_collision_term_samples:
    wdir: ..
    cmd: >-
      python benchmarks/scene_inference.py --per-family 20 --budget 30 --checkpoint models/one-hot-scene.pt
      --also collision=models/collision/one-hot-scene.pt
      --variants no-guidance-no-avoidance-no-escape random-weights-no-guidance-no-avoidance-no-escape
      --out reports/scene_collision_term_samples.json
    deps: *collision_term_deps
    metrics:
      - reports/scene_collision_term_samples.json:
          cache: false

  # how far the scene networks' predicted clean trajectories reach into their boxes (the collision term),
  # and how much worse they predict with another row's scene (how much they read the scene)
  predicted_collisions:
    wdir: ..
    cmd: python benchmarks/predicted_collisions.py --data data/mix --out reports/predicted_collisions.json
    deps:
      - data/mix
      - models/one-hot-scene.pt
      - models/one-hot-scene-x0.pt
      - models/collision/one-hot-scene.pt
      - models/collision/one-hot-scene-x0.pt
      - benchmarks/predicted_collisions.py
      - benchmarks/_report.py
      - pipeline/params.py
      - pipeline/shards.py
      - pipeline/task_sampler.py
      - pipeline/train.py
      - pipeline/core/dynamics.py
      - pipeline/core/ik.py
      - pipeline/core/robot.py
      - pipeline/core/scene.py
      - pipeline/core/spheres.py
      - pipeline/core/tasks.py
      - pipeline/data/scenes.py
      - pipeline/diffusion/checkpoint.py
      - pipeline/diffusion/conditioning.py
      - pipeline/diffusion/data.py
      - pipeline/diffusion/encodings.py
      - pipeline/diffusion/model.py
    metrics:
      - reports/predicted_collisions.json:
          cache: false
