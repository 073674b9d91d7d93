# Default profile: finishes the data stages in a few minutes on 2 cores (about 2,000 trajectories).
# The paper profile (25,000 trajectories) is profiles/paper.sh: `dvc exp run -S` overrides of this file.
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
  families: tabletop     # scene families of the training tasks, with weights: "tabletop:0.3,shelf:0.7"

# Quick training inside `dvc repro` (the models shipped in models/ come from train_ship, see README).
train:
  steps: 100
  batch_size: 128
  lr: 0.0005
  warmup_steps: 20
  log_every: 10
  down_dims: [32, 64]
  blocks: 1

# The shipped models (models/*.pt): `make models` = datagen 12,000 tasks (seed 1) + this config. A two-level
# U-Net with one residual block per level: 0.42 ms a pass at batch 1 on this CPU against 1.39 ms for the
# earlier (32, 64, 128) x 2 blocks, and a lower validation loss (0.335 against 0.375, one-hot).
train_ship:
  steps: 4000
  batch_size: 128
  lr: 0.0005
  warmup_steps: 150
  log_every: 100
  down_dims: [32, 64]
  blocks: 1

# The first-try networks (models/<encoding>-x0.pt): train_ship predicting the clean trajectory x0 instead of the
# noise. train_ship's noise predictor stays worse than the trivial guess eps = x_t from t = 30 on, and its samples
# are noise that the projection replaces; this one samples the data's own paths (the projection moves them
# 0.07 rad, against 1.1 rad). Its single first samples are valid more often, but as the only network it solves
# fewer tasks (its batches repeat the same paths), so the planner uses it for the first tries and the noise
# predictor for the batches (README, "What carries the success").
# top_skip (the full-resolution skip that Chi et al.'s up path leaves out) helps a noise predictor (validation
# loss 0.44 -> 0.15 after 1,000 steps) but not this one (0.0056 either way), and costs 0.1 ms a pass.
train_ship_x0:
  steps: 4000
  batch_size: 128
  lr: 0.0005
  warmup_steps: 150
  log_every: 100
  down_dims: [32, 64]
  blocks: 1
  prediction: sample

# The fixed-slot scene-conditioned one-hot model (an earlier experiment; models/one-hot-scene.pt is now
# train_scene's): the earlier train_ship network (32, 64, 128) x 2 blocks plus the scene's boxes in the
# conditioning (beyond the paper, whose model sees only the payload).
train_ship_scene:
  steps: 3000
  batch_size: 128
  lr: 0.0005
  warmup_steps: 150
  log_every: 100
  down_dims: [32, 64, 128]
  obstacle_cond: true

# The scene-conditioned one-hot networks, trained on the scene mix (data/mix: tabletop, shelf, cage, bin,
# clutter, under): train_ship's U-Net plus the set encoder (DiffusionConfig.scene_encoder: set), which reads
# every box of the scene, the table included, into scene_dim numbers of the FiLM conditioning.
#   supernominal train --encoding one-hot --data data/mix --section train_scene --out models/one-hot-scene.pt
#   supernominal train --encoding one-hot --data data/mix --section train_scene_x0 --out models/one-hot-scene-x0.pt
train_scene:
  steps: 4000
  batch_size: 128
  lr: 0.0005
  warmup_steps: 150
  log_every: 100
  down_dims: [32, 64]
  blocks: 1
  scene_encoder: set
  scene_dim: 32
  scene_hidden: 64

# Its first-try sibling (models/one-hot-scene-x0.pt): the same, predicting x0 (as train_ship_x0).
train_scene_x0:
  steps: 4000
  batch_size: 128
  lr: 0.0005
  warmup_steps: 150
  log_every: 100
  down_dims: [32, 64]
  blocks: 1
  scene_encoder: set
  scene_dim: 32
  scene_hidden: 64
  prediction: sample

# The same two networks trained with the collision term (`train.box_set_penetration`): the sphere model's
# squared penetration of each row's boxes along the predicted clean trajectory, times alpha_bar, is added
# to the denoising loss. On the networks above, from validation rows noised to t = 30
# (reports/predicted_collisions.json), alpha_bar x the term is 0.011 against a denoising loss of 0.0034
# (x0) and 0.043 against 0.34 (noise): weights 0.3 (the two about equal) and 1 (at 10 the noise
# predictor's validation loss stayed at 0.9, against 0.4 without the term, at step 1,000).
# Planned as the `@collision` folder variant (models/collision).
#   supernominal train --encoding one-hot --data data/mix --section train_scene_collision --out models/collision/one-hot-scene.pt
train_scene_collision:
  steps: 4000
  batch_size: 128
  lr: 0.0005
  warmup_steps: 150
  log_every: 100
  down_dims: [32, 64]
  blocks: 1
  scene_encoder: set
  scene_dim: 32
  scene_hidden: 64
  collision_weight: 1.0

train_scene_collision_x0:
  steps: 4000
  batch_size: 128
  lr: 0.0005
  warmup_steps: 150
  log_every: 100
  down_dims: [32, 64]
  blocks: 1
  scene_encoder: set
  scene_dim: 32
  scene_hidden: 64
  prediction: sample
  collision_weight: 0.3

# Default profile of the evaluation (inside `make repro`): a reduced benchmark on the models trained above.
evaluate:
  out: reports/eval-quick
  metrics: reports/metrics-quick.json
  models: models/repro
  training_data: datasets/panda-tabletop
  seed: 2025
  n_tasks: 6
  payloads: [3.0, 6.0, 9.0]
  # every planner once (DDIM and DDPM, two encodings); the other encodings' models run in the sweep
  methods: [diffusion-ddim/one-hot, diffusion-ddim/numeric, diffusion-ddpm/one-hot, plan-filter, toppra-torque,
            toppra-torque-jerk, ompl-refine, slsqp, kinodynamic-rrt]
  budget_s: 2.0
  candidates: 8
  workers: 2
  chunk_tasks: 3       # tasks per side-by-side job: two jobs, one a core
  sweep_tasks: 2
  sweep_payloads: [0, 6, 12]
  sweep_encodings: [numeric, one-hot, less-than, supported-range/less-than, supported-range/one-hot]
  workspace_spacing_m: 0.2
  workspace_payloads: [0.0, 6.0, 12.0]
  record_tasks: 2

# The committed results in reports/eval (quoted in README), on the shipped models:
#   supernominal evaluate --section evaluate_full
evaluate_full:
  out: reports/eval
  tables: reports/eval/tables   # trajectory tables and recordings: a DVC output, not git
  metrics: reports/metrics.json
  cache: data/eval-cache/full
  resume: true
  models: models
  training_data: ""    # no label-support row: the stage then needs no training data (as evaluate_500)
  seed: 2025
  n_tasks: 100
  payloads: [3.0, 6.0, 9.0]
  methods: [diffusion-ddim/one-hot, diffusion-ddim/numeric, diffusion-ddim/less-than,
            diffusion-ddim/supported-range/less-than, diffusion-ddim/supported-range/one-hot,
            diffusion-ddpm/one-hot, plan-filter, toppra-torque, toppra-torque-jerk, ompl-refine, slsqp,
            kinodynamic-rrt, diffusion-ddim+ompl-refine/one-hot]
  budget_s: 2.0
  candidates: 8
  workers: 1           # one job at a time: evaluate_500 runs beside it on the other core
  chunk_tasks: 20      # tasks per side-by-side job (every method in turn on each task)
  sweep_tasks: 20
  sweep_payloads: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18]
  workspace_spacing_m: 0.05
  workspace_payloads: [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0]
  record_tasks: 5

# The 500-task benchmark (the paper's size) on the shipped models, success rates only, tables outside
# git; one job at a time, as evaluate_full, so that the two can run side by side on two cores.
#   supernominal evaluate --section evaluate_500   (about 50 min here)
evaluate_500:
  out: reports/eval-500
  tables: reports/eval-500/tables   # a DVC output, not git
  metrics: reports/eval-500/headline.json
  cache: data/eval-cache/500
  resume: true
  models: models
  training_data: ""    # no label-support column: the stage then needs no training data
  seed: 2025
  n_tasks: 500
  payloads: [3.0, 6.0, 9.0]
  methods: [diffusion-ddim/one-hot, diffusion-ddim/numeric, diffusion-ddim/less-than,
            diffusion-ddim/supported-range/less-than, diffusion-ddim/supported-range/one-hot,
            diffusion-ddpm/one-hot, plan-filter, toppra-torque, toppra-torque-jerk, ompl-refine, slsqp,
            kinodynamic-rrt]
  budget_s: 2.0
  candidates: 8
  workers: 1
  sweep_tasks: 1
  sweep_payloads: [3]
  sweep_encodings: [one-hot]
  workspace_spacing_m: 0.3
  workspace_payloads: [9.0]
  workspace_methods: [diffusion-ddim/one-hot]
  record_tasks: 0

# MotionBenchMaker scenes with payloads (third-party, evaluation only: nothing is trained or tuned on them),
# each task at its own payload, reported per scene type (from the task ids) and payload: pipeline/mbm.py.
# A section with a `tasks` key is this kind of evaluation. Tables in `out` (not in git), summary in `metrics`.
#   supernominal evaluate --section evaluate_mbm        (123 tasks)
evaluate_mbm:
  tasks: ../shared/benchmarks/mbm/mbm-dev-small.json
  out: data/mbm/small
  report: reports/mbm
  metrics: reports/mbm/metrics.json
  models: models
  # one-hot: the default model (scene-conditioned where models/one-hot-scene.pt exists); @blind: the paper's
  # scene-blind models/one-hot.pt; @random: the default pipeline around randomly initialized networks;
  # @guided, @no-avoidance, @no-escape: one part of the scene-aware inference changed (evaluate.ABLATIONS)
  methods: [diffusion-ddim/one-hot, diffusion-ddim/one-hot@blind, diffusion-ddim/one-hot@random,
            diffusion-ddim/one-hot@guided, diffusion-ddim/one-hot@no-avoidance, diffusion-ddim/one-hot@no-escape,
            toppra-torque, toppra-torque-jerk, ompl-refine, diffusion-ddim+ompl-refine/one-hot]
  reference: diffusion-ddim/one-hot
  budget_s: 2.0
  candidates: 8
  workers: 2           # two side-by-side jobs at a time, one a core (one process each)
  chunk_tasks: 20      # tasks per job: every method in turn on each task
  seed: 2025
  record_tasks: 3

# The same tasks, the default scene models beside those trained on three times the scene data
# (@mix-15k: models/mix-15k, stages train_scene_15k*), random weights and toppra-torque, side by side:
# how the learned prior scales with data.
#   supernominal evaluate --section evaluate_mbm_15k
evaluate_mbm_15k: &mbm_comparison  # the settings the comparisons below share (YAML merge keys, `<<`)
  tasks: ../shared/benchmarks/mbm/mbm-dev-small.json
  out: data/mbm/small-15k
  report: reports/mbm-15k
  metrics: reports/mbm-15k/metrics.json
  models: models
  methods: [diffusion-ddim/one-hot, diffusion-ddim/one-hot@mix-15k, diffusion-ddim/one-hot@random, toppra-torque]
  reference: diffusion-ddim/one-hot
  budget_s: 2.0
  candidates: 8
  workers: 2
  chunk_tasks: 20
  seed: 2025
  record_tasks: 0

# The same tasks, the default scene models beside those trained with the collision term (@collision:
# models/collision, stages train_scene_collision*), random weights and toppra-torque, side by side.
#   supernominal evaluate --section evaluate_mbm_collision
evaluate_mbm_collision: &mbm_collision
  <<: *mbm_comparison
  out: data/mbm/small-collision
  report: reports/mbm-collision
  metrics: reports/mbm-collision/metrics.json
  methods: [diffusion-ddim/one-hot, diffusion-ddim/one-hot@collision, diffusion-ddim/one-hot@random, toppra-torque]

# The same comparison with another seed: a second draw of the samplers' noise, of OMPL's and of the random weights.
evaluate_mbm_collision_seed7:
  <<: *mbm_collision
  out: data/mbm/small-collision-seed7
  report: reports/mbm-collision-seed7
  metrics: reports/mbm-collision-seed7/metrics.json
  seed: 7

# The paper profile of the same: 682 tasks (bookshelf_small, box, cage, table_pick at 3 / 5 / 7 kg), the
# methods of evaluate_mbm but its three inference ablations, side by side.
#   supernominal evaluate --section evaluate_mbm_full       (about 36 min with two workers)
evaluate_mbm_full: &mbm_full
  tasks: ../shared/benchmarks/mbm/mbm-dev.json
  out: data/mbm/full
  report: reports/mbm-full
  metrics: reports/mbm-full/metrics.json
  models: models
  methods: [diffusion-ddim/one-hot, diffusion-ddim/one-hot@blind, diffusion-ddim/one-hot@random,
            toppra-torque, toppra-torque-jerk, ompl-refine, diffusion-ddim+ompl-refine/one-hot]
  reference: diffusion-ddim/one-hot
  budget_s: 2.0
  candidates: 8
  workers: 2
  chunk_tasks: 20
  seed: 2025
  record_tasks: 0

# A second draw on the full file (seed 7: the samplers' noise, OMPL's and the random weights), the
# learned models and the classical planners only: what of the comparison is noise.
#   supernominal evaluate --section evaluate_mbm_full_seed7   (about 28 min with two workers)
evaluate_mbm_full_seed7:
  <<: *mbm_full
  out: data/mbm/full-seed7
  report: reports/mbm-full-seed7
  metrics: reports/mbm-full-seed7/metrics.json
  methods: [diffusion-ddim/one-hot, diffusion-ddim/one-hot@blind, diffusion-ddim/one-hot@random,
            toppra-torque, toppra-torque-jerk]
  seed: 7

# The full task file with the scene models of data/mix-crate, the scene mix with deep crates in it
# (@crate: models/crate, stages train_scene_crate*), beside the default scene models, random weights and
# the classical planners, side by side.
#   supernominal evaluate --section evaluate_mbm_crate       (about 30 min with two workers)
evaluate_mbm_crate:
  <<: *mbm_full
  out: data/mbm/full-crate
  report: reports/mbm-crate
  metrics: reports/mbm-crate/metrics.json
  methods: [diffusion-ddim/one-hot, diffusion-ddim/one-hot@crate, diffusion-ddim/one-hot@random,
            toppra-torque, toppra-torque-jerk]

# The same comparison with seed 7.
#   supernominal evaluate --section evaluate_mbm_crate_seed7
evaluate_mbm_crate_seed7:
  <<: *mbm_full
  out: data/mbm/full-crate-seed7
  report: reports/mbm-crate-seed7
  metrics: reports/mbm-crate-seed7/metrics.json
  methods: [diffusion-ddim/one-hot, diffusion-ddim/one-hot@crate, diffusion-ddim/one-hot@random,
            toppra-torque, toppra-torque-jerk]
  seed: 7

# The full task file with the refiner's repair and avoidance alternating (@repair-rounds:
# RefineConfig.repair_avoid_rounds = 2) beside the default and toppra-torque-jerk, side by side.
#   supernominal evaluate --section evaluate_mbm_repair_rounds
evaluate_mbm_repair_rounds:
  <<: *mbm_full
  out: data/mbm/full-repair-rounds
  report: reports/mbm-repair-rounds
  metrics: reports/mbm-repair-rounds/metrics.json
  methods: [diffusion-ddim/one-hot, diffusion-ddim/one-hot@repair-rounds, toppra-torque-jerk]

# The same comparison with seed 7.
#   supernominal evaluate --section evaluate_mbm_repair_rounds_seed7
evaluate_mbm_repair_rounds_seed7:
  <<: *mbm_full
  out: data/mbm/full-repair-rounds-seed7
  report: reports/mbm-repair-rounds-seed7
  metrics: reports/mbm-repair-rounds-seed7/metrics.json
  methods: [diffusion-ddim/one-hot, diffusion-ddim/one-hot@repair-rounds, toppra-torque-jerk]
  seed: 7
