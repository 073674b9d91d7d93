# The training mix of the scene families: params.yaml's data section with families and n_tasks set.
data:
  seed: 7                # not the seeds of the default (0) and shipped (1) tabletop datasets: no shared tasks
  n_tasks: 5000         # tasks attempted; sized to finish within the hour on 2 loaded cores (benchmarks/scene_mix.py: 2.6 tasks/s)
  shard_size: 125        # tasks per shard (one worker process per shard)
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
  families: "tabletop:0.2,shelf:0.2,cage:0.15,bin:0.15,clutter:0.15,under:0.15"
