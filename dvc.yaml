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
