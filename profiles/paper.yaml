# Paper profile: 25,000 trajectories as in the paper. Use: cp profiles/paper.yaml params.yaml && dvc repro
data:
  seed: 0
  n_tasks: 26000         # about 25,000 valid trajectories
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
