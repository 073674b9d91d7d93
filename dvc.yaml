stages:
  tasks:
    cmd: supernominal stage tasks
    deps:
      - pipeline/task_sampler.py
      - pipeline/core
    params:
      - data
    outs:
      - data/tasks
  plan:
    cmd: supernominal stage plan
    deps:
      - data/tasks
      - pipeline/plan.py
      - pipeline/core
    params:
      - data
    outs:
      - data/paths
  time:
    cmd: supernominal stage time
    deps:
      - data/tasks
      - data/paths
      - pipeline/timeparam.py
      - pipeline/core
    params:
      - data
    outs:
      - data/timed
  label:
    cmd: supernominal stage label
    deps:
      - data/tasks
      - data/timed
      - pipeline/datagen.py
      - pipeline/shards.py
      - pipeline/core
    params:
      - data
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
    cmd: supernominal train --encoding ${item.encoding} --data datasets/panda-tabletop --out models/repro/${item.encoding}.pt --loss-csv reports/train/${item.encoding}.csv
    deps:
      - datasets/panda-tabletop
      - pipeline/train.py
      - pipeline/diffusion/model.py
      - pipeline/diffusion/data.py
      - pipeline/diffusion/encodings.py
      - pipeline/diffusion/checkpoint.py
    params:
      - train
    outs:
      - models/repro/${item.encoding}.pt
      - reports/train/${item.encoding}.csv:
          cache: false
  evaluate:
    cmd: supernominal evaluate
    deps:
      - models/repro/numeric.pt
      - models/repro/one-hot.pt
      - models/repro/less-than.pt
      - models/repro/supported-range.pt
      - datasets/panda-tabletop
      - pipeline/evaluate.py
      - pipeline/report.py
      - pipeline/planners
      - pipeline/diffusion/sampling.py
      - pipeline/core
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
