# Default profile: finishes the data stages in a few minutes on 2 cores (about 2,000 trajectories).
# The paper profile (25,000 trajectories) is profiles/paper.yaml; see README.
data:
  seed: 0
  n_tasks: 2000          # tasks attempted; each gives at most one trajectory
  shard_size: 250        # tasks per shard (one worker process per shard)
  samples: 64            # N samples per trajectory, uniform in time
  workers: 2
  executor: local        # local | ray
  ray_address: null      # null = start a local Ray when executor is ray
  limit_scale_min: 0.7   # per-trajectory fraction of qd/qdd/tau limits used by TOPP-RA
  limit_scale_max: 1.0
  clearance_m: 0.01      # obstacles inflated for planning only (validation uses the exact scene)
  max_iterations: 20000  # RRTConnect iteration budget (deterministic, not wall-clock)
  simplify_iterations: 20
  gridpoints: 60

# Quick training inside `dvc repro` (the models shipped in models/ come from train_ship, see README).
train:
  steps: 400
  batch_size: 128
  lr: 0.0005
  warmup_steps: 50
  log_every: 25
  down_dims: [32, 64, 128]

# The shipped models (models/*.pt): `make models` = datagen 12,000 tasks (seed 1) + this config.
train_ship:
  steps: 3000
  batch_size: 128
  lr: 0.0005
  warmup_steps: 150
  log_every: 100
  down_dims: [32, 64, 128]
