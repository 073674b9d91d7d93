# Every stage names its folders in its command, the params keys that change its output (not workers,
# executor or ray_address: they only decide where it runs) and, as deps, exactly the project modules
# its command imports (a folder where it imports all of one): tests/test_dvc_stages.py walks the
# imports and fails on a module no dep covers and on one listed that the command never imports, so a
# change to the planners does not retrain a model.
# The paper profile is a set of -S overrides of params.yaml: profiles/paper.sh.
stages:
  tasks:
    cmd: supernominal stage tasks --params params.yaml --tasks data/tasks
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
      - data.seed
      - data.n_tasks
      - data.shard_size
      - data.families
    outs:
      - data/tasks
  plan:
    cmd: supernominal stage plan --params params.yaml --tasks data/tasks --paths data/paths
    deps:
      - data/tasks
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
      - data.seed
      - data.n_tasks
      - data.shard_size
      - data.clearance_m
      - data.max_iterations
      - data.simplify_iterations
    outs:
      - data/paths
  time:
    cmd: supernominal stage time --params params.yaml --tasks data/tasks --paths data/paths --timed data/timed
    deps:
      - data/tasks
      - data/paths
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
      - data.seed
      - data.n_tasks
      - data.shard_size
      - data.samples
      - data.limit_scale_min
      - data.limit_scale_max
      - data.gridpoints
    outs:
      - data/timed
  label:
    cmd: >-
      supernominal stage label --params params.yaml --tasks data/tasks --timed data/timed
      --dataset datasets/panda-tabletop --report reports/data
    deps:
      - data/tasks
      - data/timed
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
    params:  # every key a shard record carries (DataParams.shard_job)
      - data.seed
      - data.n_tasks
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
      - datasets/panda-tabletop
    metrics:
      - reports/data/datagen.json:
          cache: false
    plots:
      - reports/data/label_histogram.png:
          cache: false
  train:
    matrix:
      encoding: [numeric, one-hot, less-than, supported-range]
    cmd: >-
      supernominal train --params params.yaml --section train --encoding ${item.encoding}
      --data datasets/panda-tabletop --out models/repro/${item.encoding}.pt
      --loss-csv reports/train/${item.encoding}.csv
    deps:
      - datasets/panda-tabletop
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
      - train
    outs:
      - models/repro/${item.encoding}.pt
      - reports/train/${item.encoding}.csv:
          cache: false
  evaluate:
    cmd: supernominal evaluate --params params.yaml --section evaluate
    deps:
      - models/repro/numeric.pt
      - models/repro/one-hot.pt
      - models/repro/less-than.pt
      - models/repro/supported-range.pt
      - datasets/panda-tabletop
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
      - evaluate
    outs:
      - reports/eval-quick
    metrics:
      - reports/metrics-quick.json:
          cache: false

plots:
  - train_loss:
      template: linear
      x: step
      y:
        reports/train/numeric.csv: [loss, val_loss]
        reports/train/one-hot.csv: [loss, val_loss]
        reports/train/less-than.csv: [loss, val_loss]
        reports/train/supported-range.csv: [loss, val_loss]
